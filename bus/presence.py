"""Who is alive on a router: the fleets with liveliness tokens, their roles, and which
sessions hold a token."""

from __future__ import annotations

import json

import zenoh

from bus.keys import alive_pattern, any_fleet_alive_pattern, parse_key

__all__ = ["MAX_ROUTERS_ASKED", "PRESENCE_TIMEOUT_S", "RUNNING_ROLES", "alive_roles",
           "canonical_zid", "running_fleets", "token_holders"]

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


MAX_ROUTERS_ASKED = 64
"""Most routers ``token_holders`` asks, following the routers one lists as holders (a
fleet across hosts: a token declared behind another host's router)."""


def token_holders(session: zenoh.Session, key: str) -> set[str] | None:
    """The zenoh ids (``canonical_zid``) of the client and peer sessions that hold the
    liveliness token ``key``, as the routers ``session`` is connected to list them in
    their admin space (``@/<router>/router/token/<key>``; an empty set when it is
    reachable but lists no holder); None when no router answers (an admin space that is
    off or closed to this session). Liveliness samples carry no source, so the admin
    space is the one place that says who declared a token. A router that lists another
    router as a holder (the token came over a link between hosts' routers) is asked in
    turn, up to ``MAX_ROUTERS_ASKED`` routers."""
    holders: set[str] = set()
    answered = False
    to_ask = [str(z) for z in session.info.routers_zid()]
    asked: set[str] = set()
    while to_ask and len(asked) < MAX_ROUTERS_ASKED:
        router = to_ask.pop(0)
        if canonical_zid(router) in asked:
            continue
        asked.add(canonical_zid(router))
        listed = [r.ok.payload.to_bytes() for r in session.get(
            f"@/{router}/router/token/{key}", timeout=PRESENCE_TIMEOUT_S) if r.ok is not None]
        answered = answered or bool(listed) or any(
            r.ok is not None
            for r in session.get(f"@/{router}/router", timeout=PRESENCE_TIMEOUT_S))
        for data in listed:
            holders.update(_listed_sessions(data))
            to_ask.extend(_listed_routers(data))
    return holders if answered else None


def _entry(data: bytes) -> dict[str, object]:
    """An admin-space entry ``{"routers": [...], "peers": [...], "clients": [...]}``, or
    an empty one if it does not read."""
    try:
        entry = json.loads(data)
    except ValueError:
        return {}
    return entry if isinstance(entry, dict) else {}


def _ids(entry: dict[str, object], kind: str) -> set[str]:
    listed = entry.get(kind) or ()
    return {canonical_zid(z) for z in listed if isinstance(z, str)} if isinstance(
        listed, list) else set()


def _listed_sessions(data: bytes) -> set[str]:
    """The client and peer ids of an admin-space entry; nothing from one that does not
    read."""
    entry = _entry(data)
    return _ids(entry, "clients") | _ids(entry, "peers")


def _listed_routers(data: bytes) -> list[str]:
    """The router ids of an admin-space entry as written (an admin-space key names them
    so), in a stable order."""
    listed = _entry(data).get("routers") or ()
    return sorted(z for z in listed if isinstance(z, str)) if isinstance(listed, list) else []
