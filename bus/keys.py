"""Zenoh key expressions of a fleet, built and parsed in this one place.

Layout, all under ``formation/<fleet>/``:

* ``robot/<id>/state``    RobotState, published by robot ``<id>`` every control tick
* ``robot/<id>/command``  FormationCommand, from the supervisor to robot ``<id>``
* ``scenario``            ScenarioMessage, the run's scenario, from the supervisor
* ``clock/...``           lockstep and start-of-run messages from the supervisor
* ``supervisor/replies``  CommandReply: every operator request and the supervisor's answer
* ``supervisor/request``  queryable: formation change requests (set, shape)
* ``supervisor/status``   queryable: the fleet's health
* ``supervisor/resume/<id>`` queryable: what a restarted robot needs to rejoin
* ``alive/<role>/<id>``   liveliness tokens (never carry samples)
* ``alive/settle``        no token: asked about only to make a round trip through the router

``parse_key`` knows every one of them, so no caller splits a key by hand.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Literal

from robots.ids import ID_PATTERN

__all__ = [
    "KEY_KINDS",
    "ROOT",
    "KeyInfo",
    "KeyKind",
    "alive_key",
    "alive_pattern",
    "any_fleet_alive_pattern",
    "command_key",
    "concrete_key_problem",
    "fleet_pattern",
    "parse_key",
    "remap_fleet",
    "replies_key",
    "request_key",
    "resume_key",
    "resume_pattern",
    "scenario_key",
    "settle_key",
    "start_key",
    "state_key",
    "state_pattern",
    "status_key",
    "tick_key",
]

ROOT = "formation"
_NAME = re.compile(ID_PATTERN)


def _checked(name: str, what: str) -> str:
    if not _NAME.fullmatch(name):
        raise ValueError(
            f"{what} {name!r}: expected 1-64 characters of letters, digits, '_', '.', '-'"
        )
    return name


def fleet_pattern(fleet: str) -> str:
    """Every data key of ``fleet``: what the recorder subscribes to."""
    return f"{ROOT}/{_checked(fleet, 'fleet')}/**"


def state_key(fleet: str, robot_id: str) -> str:
    return f"{ROOT}/{_checked(fleet, 'fleet')}/robot/{_checked(robot_id, 'robot id')}/state"


def state_pattern(fleet: str) -> str:
    """Every robot's state key of ``fleet``."""
    return f"{ROOT}/{_checked(fleet, 'fleet')}/robot/*/state"


def command_key(fleet: str, robot_id: str) -> str:
    return f"{ROOT}/{_checked(fleet, 'fleet')}/robot/{_checked(robot_id, 'robot id')}/command"


def scenario_key(fleet: str) -> str:
    return f"{ROOT}/{_checked(fleet, 'fleet')}/scenario"


def start_key(fleet: str) -> str:
    return f"{ROOT}/{_checked(fleet, 'fleet')}/clock/start"


def tick_key(fleet: str) -> str:
    return f"{ROOT}/{_checked(fleet, 'fleet')}/clock/tick"


def replies_key(fleet: str) -> str:
    return f"{ROOT}/{_checked(fleet, 'fleet')}/supervisor/replies"


def request_key(fleet: str) -> str:
    return f"{ROOT}/{_checked(fleet, 'fleet')}/supervisor/request"


def status_key(fleet: str) -> str:
    return f"{ROOT}/{_checked(fleet, 'fleet')}/supervisor/status"


def resume_key(fleet: str, robot_id: str) -> str:
    return f"{ROOT}/{_checked(fleet, 'fleet')}/supervisor/resume/{_checked(robot_id, 'robot id')}"


def resume_pattern(fleet: str) -> str:
    return f"{ROOT}/{_checked(fleet, 'fleet')}/supervisor/resume/*"


def alive_key(fleet: str, role: str, name: str) -> str:
    prefix = f"{ROOT}/{_checked(fleet, 'fleet')}/alive"
    return f"{prefix}/{_checked(role, 'role')}/{_checked(name, 'name')}"


def alive_pattern(fleet: str) -> str:
    return f"{ROOT}/{_checked(fleet, 'fleet')}/alive/**"


def any_fleet_alive_pattern() -> str:
    """The liveliness tokens of every fleet on a router (to find which fleets run there)."""
    return f"{ROOT}/*/alive/**"


def settle_key(fleet: str) -> str:
    """What a process of ``fleet`` asks the router about before it closes its session or
    stops receiving (``bus.session.settle``): a liveliness key no token ever has."""
    return f"{ROOT}/{_checked(fleet, 'fleet')}/alive/settle"


KeyKind = Literal["state", "command", "scenario", "start", "tick", "reply", "request",
                  "status", "resume", "alive", "settle"]
"""What a key is for: one kind per builder above (patterns excepted)."""
KEY_KINDS: tuple[KeyKind, ...] = (
    "state", "command", "scenario", "start", "tick", "reply", "request", "status", "resume",
    "alive", "settle")

_ROBOT_KEYS: dict[str, KeyKind] = {"state": "state", "command": "command"}
_CLOCK_KEYS: dict[str, KeyKind] = {"start": "start", "tick": "tick"}
_SUPERVISOR_KEYS: dict[str, KeyKind] = {
    "replies": "reply", "request": "request", "status": "status"}


@dataclass(frozen=True)
class KeyInfo:
    """A parsed key: its fleet, its kind, and the robot or process it concerns, if any.

    ``name`` is the robot's id for ``state``, ``command`` and ``resume`` keys and the
    process's name for ``alive`` keys; ``role`` is the role of an ``alive`` key (``robot``,
    ``supervisor``, ``recorder``, ...). Both are None for every other kind.
    """

    fleet: str
    kind: KeyKind
    name: str | None = None
    role: str | None = None


def _named(fleet: str, kind: KeyKind, name: str, role: str | None = None) -> KeyInfo | None:
    if not _NAME.fullmatch(name) or (role is not None and not _NAME.fullmatch(role)):
        return None
    return KeyInfo(fleet, kind, name, role)


def parse_key(key: str) -> KeyInfo | None:
    """The meaning of ``key``, or None when it is not one of a fleet's keys (a pattern, a
    key of no kind above, or a segment that is not a valid name)."""
    parts = key.split("/")
    if len(parts) < 3 or parts[0] != ROOT or not _NAME.fullmatch(parts[1]):
        return None
    fleet, rest = parts[1], parts[2:]
    match rest:
        case ["robot", robot_id, leaf] if leaf in _ROBOT_KEYS:
            return _named(fleet, _ROBOT_KEYS[leaf], robot_id)
        case ["scenario"]:
            return KeyInfo(fleet, "scenario")
        case ["clock", leaf] if leaf in _CLOCK_KEYS:
            return KeyInfo(fleet, _CLOCK_KEYS[leaf])
        case ["supervisor", leaf] if leaf in _SUPERVISOR_KEYS:
            return KeyInfo(fleet, _SUPERVISOR_KEYS[leaf])
        case ["supervisor", "resume", robot_id]:
            return _named(fleet, "resume", robot_id)
        case ["alive", role, name]:
            return _named(fleet, "alive", name, role)
        case ["alive", "settle"]:
            return KeyInfo(fleet, "settle")
    return None


_WILDCARDS = ("*", "$*")


def concrete_key_problem(key: str) -> str | None:
    """Why ``key`` is not one concrete key to publish on (a wildcard such as ``*``, ``**``
    or ``$*`` would reach every key it matches; an empty segment is no key at all), or
    None when it is one."""
    if not key:
        return "an empty key"
    for segment in key.split("/"):
        if not segment:
            return "an empty segment"
        if any(w in segment for w in _WILDCARDS):
            return f"a wildcard segment {segment!r}"
    return None


def remap_fleet(key: str, fleet: str) -> str:
    """``key`` with its fleet segment replaced by ``fleet``."""
    parts = key.split("/")
    if len(parts) < 3 or parts[0] != ROOT:
        raise ValueError(f"key {key!r}: expected '{ROOT}/<fleet>/...'")
    parts[1] = _checked(fleet, "fleet")
    return "/".join(parts)
