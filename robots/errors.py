"""The project's exception hierarchy: one base, subclasses that also inherit a builtin."""

from __future__ import annotations

__all__ = ["FormationError", "LogError", "ScenarioError"]


class FormationError(Exception):
    """Base of every error this project raises on purpose."""


class ScenarioError(FormationError, ValueError):
    """A scenario file or object that does not describe a valid fleet.

    ``str()`` is one line: ``<file>: <field>: <what was expected>`` (with a count of the
    other problems, if any); ``lines()`` gives every problem, one line each.
    """

    def __init__(self, source: str, field: str, problem: str,
                 problems: tuple[tuple[str, str], ...] = ()) -> None:
        self.source = source
        self.field = field
        self.problem = problem
        self.problems = problems or ((field, problem),)
        """Every (field, problem) found, in the order found."""
        super().__init__(self._line(field, problem))

    def _line(self, field: str, problem: str) -> str:
        where = f"{self.source}: " if self.source else ""
        return f"{where}{field}: {problem}" if field else f"{where}{problem}"

    def lines(self) -> list[str]:
        """Every problem as ``<file>: <field>: <problem>``, one per line."""
        if len(self.problems) == 1:
            return [str(self)]
        return [self._line(field, problem) for field, problem in self.problems]


class LogError(FormationError, ValueError):
    """An MCAP file that cannot be read as a formation log."""
