"""Who is alive on a router: the fleets with liveliness tokens, their roles, and which
sessions hold a token."""

from __future__ import annotations

import json

import zenoh

from bus.keys import alive_pattern, any_fleet_alive_pattern, parse_key

__all__ = ["PRESENCE_TIMEOUT_S", "RUNNING_ROLES", "alive_roles", "canonical_zid", "running_fleets",
           "token_holders"]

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


def canonical_zid(zid: object) -> str:
    """A zenoh id as text that compares equal however it was written (lower case, no
    leading zeros: ``ZenohId`` prints without them, a config may have them)."""
    return str(zid).strip().lower().lstrip("0")


def token_holders(session: zenoh.Session, key: str) -> set[str] | None:
    """The zenoh ids (``canonical_zid``) of the client and peer sessions that hold the
    liveliness token ``key``, as the routers ``session`` is connected to list them in
    their admin space (``@/<router>/router/token/<key>``; an empty set when it is
    reachable but lists no holder); None when no router answers (an admin space that is
    off or closed to this session). Liveliness samples carry no source, so the admin
    space is the one place that says who declared a token."""
    holders: set[str] = set()
    answered = False
    for router in session.info.routers_zid():
        listed = [r.ok.payload.to_bytes() for r in session.get(
            f"@/{router}/router/token/{key}", timeout=PRESENCE_TIMEOUT_S) if r.ok is not None]
        answered = answered or bool(listed) or any(
            r.ok is not None
            for r in session.get(f"@/{router}/router", timeout=PRESENCE_TIMEOUT_S))
        for data in listed:
            holders.update(_listed_sessions(data))
    return holders if answered else None


def _listed_sessions(data: bytes) -> set[str]:
    """The client and peer ids of an admin-space entry ``{"routers": [...], "peers":
    [...], "clients": [...]}``; nothing from one that does not read."""
    try:
        entry = json.loads(data)
    except ValueError:
        return set()
    if not isinstance(entry, dict):
        return set()
    return {canonical_zid(z) for kind in ("clients", "peers")
            for z in entry.get(kind) or () if isinstance(z, str)}
