"""The one rule for identifiers in a fleet: robot ids, fleet and scenario names, roles."""

from __future__ import annotations

__all__ = ["ID_PATTERN"]

ID_PATTERN = r"^[A-Za-z0-9_][A-Za-z0-9_.-]{0,63}$"
"""1 to 64 letters, digits, ``_``, ``.`` or ``-``, not starting with ``.`` or ``-``: a
regular expression for pydantic's ``pattern``. Match it with ``re.fullmatch`` (its ``$``
alone would also match before a trailing newline)."""
