"""Tests for robots.ids: one rule for identifiers, and every place that checks one applies
it alike (scenario files, wire messages, key expressions)."""

from __future__ import annotations

import re

import pytest
from pydantic import ValidationError

from bus.keys import parse_key, state_key
from bus.messages import FormationCommand
from robots.errors import ScenarioError
from robots.ids import ID_PATTERN
from robots.scenario import parse_scenario

NAMES = [
    ("a", True), ("leader", True), ("robot_07", True), ("_hidden", True), ("a.b-c", True),
    ("9" * 64, True), ("9" * 65, False), ("", False), (".a", False), ("-a", False),
    ("a/b", False), ("a b", False), ("a*", False), ("a\n", False), ("é", False),
]
IDS = [repr(name) if len(name) < 10 else f"{len(name)} characters" for name, _ in NAMES]


@pytest.mark.parametrize(("name", "valid"), NAMES, ids=IDS)
def test_the_id_pattern_takes_1_to_64_safe_characters_not_led_by_a_dot_or_dash(
    name: str, valid: bool
) -> None:
    assert (re.fullmatch(ID_PATTERN, name) is not None) is valid


def _scenario_accepts(name: str) -> bool:
    try:
        parse_scenario({"robots": [{"id": name}]})
    except ScenarioError:
        return False
    return True


def _wire_accepts(name: str) -> bool:
    try:
        FormationCommand(seq=0, stamp_ns=0, robot_id=name, start_s=0.0, duration_s=1.0)
    except ValidationError:
        return False
    return True


def _keys_accept(name: str) -> bool:
    try:
        key = state_key("fleet", name)
    except ValueError:
        return False
    info = parse_key(key)
    return info is not None and info.name == name


@pytest.mark.parametrize(("name", "valid"), NAMES, ids=IDS)
def test_scenarios_messages_and_keys_accept_exactly_the_same_ids(name: str, valid: bool) -> None:
    assert (_scenario_accepts(name), _wire_accepts(name), _keys_accept(name)) == (
        valid, valid, valid)
