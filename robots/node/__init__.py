"""The robot process (floor 3): one robot's plant and controller around a zenoh session.

It wires the bus (``bus``) to the pure parts of ``robots``: the decision, the rules on
leader states and commands, the plant. ``process`` is the shell that ``formation robot``
runs.
"""
