"""Offline log tools (floor 4): everything that reads or writes a recording after the fact.

``info``, ``analyze``, ``replay``, ``repair``, ``export`` and ``simulate`` (the ideal
system, written as a log), with the analysis, plots and reports they share. Nothing
here talks to a running fleet except ``replay``, which republishes a log.
"""
