"""Key expressions: every key a builder makes parses back to what it was built from, and
nothing else parses."""

from __future__ import annotations

from collections.abc import Callable

import pytest

from bus import keys
from bus.keys import KEY_KINDS, KeyInfo, parse_key
from bus.messages import MESSAGE_TYPES
from bus.recording import message_type_for_topic

_ROUND_TRIPS: list[tuple[Callable[..., str], tuple[str, ...], KeyInfo]] = [
    (keys.state_key, ("f", "r1"), KeyInfo("f", "state", "r1")),
    (keys.command_key, ("f", "r1"), KeyInfo("f", "command", "r1")),
    (keys.scenario_key, ("f",), KeyInfo("f", "scenario")),
    (keys.start_key, ("f",), KeyInfo("f", "start")),
    (keys.tick_key, ("f",), KeyInfo("f", "tick")),
    (keys.replies_key, ("f",), KeyInfo("f", "reply")),
    (keys.request_key, ("f",), KeyInfo("f", "request")),
    (keys.status_key, ("f",), KeyInfo("f", "status")),
    (keys.resume_key, ("f", "r1"), KeyInfo("f", "resume", "r1")),
    (keys.alive_key, ("f", "robot", "r1"), KeyInfo("f", "alive", "r1", "robot")),
    (keys.alive_key, ("fleet-2", "supervisor", "supervisor"),
     KeyInfo("fleet-2", "alive", "supervisor", "supervisor")),
    (keys.alive_key, ("f", "recorder", "rec.0"), KeyInfo("f", "alive", "rec.0", "recorder")),
    (keys.settle_key, ("f",), KeyInfo("f", "settle")),
]


@pytest.mark.parametrize(("builder", "args", "expected"), _ROUND_TRIPS,
                         ids=lambda v: getattr(v, "__name__", None))
def test_every_built_key_parses_back_to_what_it_was_built_from(
    builder: Callable[..., str], args: tuple[str, ...], expected: KeyInfo
) -> None:
    assert parse_key(builder(*args)) == expected


def test_the_round_trips_cover_every_kind_of_key() -> None:
    assert {info.kind for _, _, info in _ROUND_TRIPS} == set(KEY_KINDS)


def test_every_message_kind_is_a_key_kind() -> None:
    assert set(MESSAGE_TYPES) <= set(KEY_KINDS)


def test_an_alive_key_gives_its_role_and_name() -> None:
    info = parse_key("formation/f/alive/robot/follower")
    assert info is not None and (info.role, info.name) == ("robot", "follower")


def test_only_an_alive_key_has_a_role() -> None:
    for builder, args, _ in _ROUND_TRIPS:
        info = parse_key(builder(*args))
        assert info is not None and (info.role is not None) == (info.kind == "alive")


@pytest.mark.parametrize("builder", [keys.fleet_pattern, keys.state_pattern,
                                     keys.resume_pattern, keys.alive_pattern],
                         ids=lambda b: b.__name__)
def test_a_pattern_is_not_a_key(builder: Callable[[str], str]) -> None:
    assert parse_key(builder("f")) is None


@pytest.mark.parametrize("key", [
    "",
    "formation",
    "formation/f",
    "robots/f/robot/r1/state",
    "formation//robot/r1/state",
    "formation/f g/scenario",
    "formation/f/robot/r1",
    "formation/f/robot/r1/pose",
    "formation/f/robot/r1/state/extra",
    "formation/f/robot//state",
    "formation/f/robot/-r1/state",
    "formation/f/scenario/",
    "formation/f/scenario/extra",
    "formation/f/clock",
    "formation/f/clock/stop",
    "formation/f/supervisor",
    "formation/f/supervisor/reply",
    "formation/f/supervisor/resume",
    "formation/f/supervisor/resume/",
    "formation/f/supervisor/resume/r1/extra",
    "formation/f/supervisor/resume/*",
    "formation/f/alive",
    "formation/f/alive/robot",
    "formation/f/alive/robot/r1/extra",
    "formation/f/alive/ro le/r1",
    "formation/f/alive/settle/",
    "formation/f/tf",
])
def test_a_malformed_key_parses_to_none(key: str) -> None:
    assert parse_key(key) is None


@pytest.mark.parametrize("key", [keys.request_key("f"), keys.status_key("f"),
                                 keys.resume_key("f", "r1"), keys.settle_key("f"),
                                 keys.alive_key("f", "robot", "r1")])
def test_keys_that_carry_no_samples_have_no_message_type(key: str) -> None:
    assert message_type_for_topic(key) is None


def test_every_message_key_has_its_message_type() -> None:
    for kind, key in [("state", keys.state_key("f", "r1")),
                      ("command", keys.command_key("f", "r1")),
                      ("scenario", keys.scenario_key("f")), ("start", keys.start_key("f")),
                      ("tick", keys.tick_key("f")), ("reply", keys.replies_key("f"))]:
        assert message_type_for_topic(key) is MESSAGE_TYPES[kind]
