"""What runs on a robot: plant, controller, formation reference, leader plans."""
