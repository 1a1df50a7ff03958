"""The robot process (floor 3): one robot's plant and controller around a zenoh session.

It wires the bus (``bus``) to the pure parts of ``robots``: the decision, the rules on
leader states and commands (``robots.rules``), the plant. ``process`` is the shell that
``formation robot`` runs; ``robot`` is one robot on a session (its declarations and
its tick); ``inbox`` is what the zenoh callbacks hand over; ``feeds`` the subscriptions
to leaders; ``realtime`` and ``lockstep`` are the two runtimes.
"""
