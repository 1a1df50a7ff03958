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
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from robots.ids import ID_PATTERN

__all__ = [
    "ROOT",
    "KeyInfo",
    "alive_key",
    "alive_pattern",
    "command_key",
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


def settle_key(fleet: str) -> str:
    """What a process of ``fleet`` asks the router about before it closes its session or
    stops receiving (``bus.session.settle``): a liveliness key no token ever has."""
    return f"{ROOT}/{_checked(fleet, 'fleet')}/alive/settle"


@dataclass(frozen=True)
class KeyInfo:
    """A parsed key: its fleet, its kind (``state``, ``command``, ``scenario``, ``start``,
    ``tick``, ``alive``) and the robot or process it concerns, if any."""

    fleet: str
    kind: str
    name: str | None = None


def parse_key(key: str) -> KeyInfo | None:
    """The meaning of ``key``, or None when it is not one of a fleet's keys."""
    parts = key.split("/")
    if len(parts) < 3 or parts[0] != ROOT or not _NAME.fullmatch(parts[1]):
        return None
    fleet, rest = parts[1], parts[2:]
    if len(rest) == 3 and rest[0] == "robot" and rest[2] in ("state", "command"):
        return KeyInfo(fleet, rest[2], rest[1]) if _NAME.fullmatch(rest[1]) else None
    if rest == ["scenario"]:
        return KeyInfo(fleet, "scenario")
    if len(rest) == 2 and rest[0] == "clock" and rest[1] in ("start", "tick"):
        return KeyInfo(fleet, rest[1])
    if len(rest) == 3 and rest[0] == "alive":
        ok = _NAME.fullmatch(rest[1]) and _NAME.fullmatch(rest[2])
        return KeyInfo(fleet, "alive", rest[2]) if ok else None
    if rest == ["supervisor", "replies"]:
        return KeyInfo(fleet, "reply")
    return None


def remap_fleet(key: str, fleet: str) -> str:
    """``key`` with its fleet segment replaced by ``fleet``."""
    parts = key.split("/")
    if len(parts) < 3 or parts[0] != ROOT:
        raise ValueError(f"key {key!r}: expected '{ROOT}/<fleet>/...'")
    parts[1] = _checked(fleet, "fleet")
    return "/".join(parts)
