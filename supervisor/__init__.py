"""What commands and launches the fleet, and the operator's tools around its logs."""
