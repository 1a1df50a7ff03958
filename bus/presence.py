"""Who is alive on a router: the fleets with liveliness tokens, and their roles."""

from __future__ import annotations

import zenoh

from bus.keys import alive_pattern, any_fleet_alive_pattern, parse_key

__all__ = ["PRESENCE_TIMEOUT_S", "RUNNING_ROLES", "alive_roles", "running_fleets"]

PRESENCE_TIMEOUT_S = 2.0
"""How long the router may take to list the liveliness tokens it knows."""
RUNNING_ROLES = frozenset({"supervisor", "robot"})
"""Roles whose token means the fleet is running (a recorder alone is only listening)."""


def alive_roles(session: zenoh.Session, fleet: str | None = None) -> dict[str, set[str]]:
    """The fleets with a liveliness token on the router (only ``fleet``, if given), each
    with the roles alive in it (``supervisor``, ``robot``, ``recorder``, ...)."""
    pattern = any_fleet_alive_pattern() if fleet is None else alive_pattern(fleet)
    fleets: dict[str, set[str]] = {}
    for reply in session.liveliness().get(pattern, timeout=PRESENCE_TIMEOUT_S):
        if reply.ok is None:
            continue
        info = parse_key(str(reply.ok.key_expr))
        if info is not None and info.kind == "alive" and info.role is not None:
            fleets.setdefault(info.fleet, set()).add(info.role)
    return fleets


def running_fleets(session: zenoh.Session, fleet: str | None = None) -> dict[str, set[str]]:
    """``alive_roles`` of the fleets that run (a supervisor or a robot is alive)."""
    return {f: roles for f, roles in alive_roles(session, fleet).items()
            if roles & RUNNING_ROLES}
