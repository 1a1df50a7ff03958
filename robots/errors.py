"""The project's exception hierarchy: one base, subclasses that also inherit a builtin."""

from __future__ import annotations

__all__ = ["FormationError", "LogError", "ScenarioError"]


class FormationError(Exception):
    """Base of every error this project raises on purpose."""


class ScenarioError(FormationError, ValueError):
    """A scenario file or object that does not describe a valid fleet.

    ``str()`` is the one line shown to users: ``<file>: <field>: <what was expected>``.
    """

    def __init__(self, source: str, field: str, problem: str) -> None:
        self.source = source
        self.field = field
        self.problem = problem
        where = f"{source}: " if source else ""
        super().__init__(f"{where}{field}: {problem}" if field else f"{where}{problem}")


class LogError(FormationError, ValueError):
    """An MCAP file that cannot be read as a formation log."""
