"""robots.scenario_toml: the scenario writer reads back as its data and as its scenario."""

from __future__ import annotations

import math
import tomllib
from typing import Any

import pytest

from benchmarks.fleets import wedge_fleet, wedge_fleet_toml
from robots.errors import ScenarioError
from robots.scenario import parse_scenario
from robots.scenario_toml import scenario_toml, toml_value

CHAIN: dict[str, Any] = {
    "name": "chain",
    "duration_s": 4.0,
    "predict_leader": False,
    "robot": {"gains": [1.5, 1.2], "max_wheel_speed_rad_s": 50.0},
    "network": {"delay_ms": 10.0, "jitter_ms": 1.0, "loss": 0.0, "seed": 3},
    "robots": [
        {"id": "leader", "trajectory": {"kind": "circle", "speed_mps": 0.05, "radius_m": 2.0}},
        {"id": "f1", "leader": "leader", "l_m": 0.3, "phi_deg": 150.0,
         "initial_error": {"ex_m": 0.01, "ey_m": -0.01}},
        {"id": "f-2.x", "leader": "f1", "l_m": 0.3, "phi_deg": -150.0},
    ],
    "commands": [{"at_s": 1.0, "robot": "f1", "l_m": 0.4, "duration_s": 2.0}],
}


def test_a_scenario_written_reads_back_as_the_same_data_and_scenario() -> None:
    text = scenario_toml(CHAIN)
    assert tomllib.loads(text) == CHAIN
    assert parse_scenario(tomllib.loads(text)) == parse_scenario(CHAIN)


def test_the_benchmark_wedge_file_is_the_benchmark_wedge() -> None:
    text = wedge_fleet_toml(7, 3.0, name="w")
    assert parse_scenario(tomllib.loads(text)) == wedge_fleet(7, 3.0, name="w")


def test_a_typo_fails_when_written_naming_the_field() -> None:
    with pytest.raises(ScenarioError, match=r"robots\[1\]\.l_mm"):
        scenario_toml({**CHAIN, "robots": [CHAIN["robots"][0],
                                           {"id": "f1", "leader": "leader", "l_mm": 0.3}]})


def test_a_deliberately_bad_file_can_be_written_unvalidated() -> None:
    text = scenario_toml({"duration_s": -1.0}, validate=False)
    assert tomllib.loads(text) == {"duration_s": -1.0}


@pytest.mark.parametrize(("value", "text"), [
    (True, "true"), (3, "3"), (0.1, "0.1"), ('a "q" \\ b', '"a \\"q\\" \\\\ b"'),
    ([1, 2.5], "[1, 2.5]"), ({"x_m": 1.0}, "{ x_m = 1.0 }"),
])
def test_values_are_written_as_toml_reads_them(value: object, text: str) -> None:
    assert toml_value(value) == text
    assert tomllib.loads(f"v = {text}")["v"] == value


@pytest.mark.parametrize("bad", [math.nan, math.inf, None, object()])
def test_what_toml_cannot_hold_is_refused(bad: object) -> None:
    with pytest.raises((TypeError, ValueError)):
        toml_value(bad)
