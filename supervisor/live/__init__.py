"""The live fleet (floor 5): the launcher and its restart policy, the supervisor process,
request validation, formation shapes and the operator's commands.

The launcher may summarise a finished run with the offline tools; nothing offline
imports from here.
"""
