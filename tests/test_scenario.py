"""Tests for robots.scenario: defaults, validation errors that name the field, TOML loading."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import pytest

from robots.errors import FormationError, ScenarioError
from robots.scenario import (
    CircleTrajectory,
    LineTrajectory,
    Scenario,
    load_scenario,
    parse_scenario,
    tick_count,
)

LEADER: dict[str, Any] = {"id": "leader"}
FOLLOWER: dict[str, Any] = {"id": "follower", "leader": "leader"}


def test_the_default_scenario_is_the_paper_setup() -> None:
    scenario = Scenario()
    assert scenario.duration_s == 20.0
    assert scenario.control_rate_hz == 50.0
    assert scenario.tick_s() == 0.02
    assert scenario.tick_count() == 1000
    assert scenario.robot.lookahead_m == 0.04
    assert scenario.robot.wheel_radius_m == 0.01
    assert scenario.robot.half_axle_m == 0.03
    assert scenario.robot.gains == (1.0, 1.0)
    assert scenario.commands == []
    leader, follower = scenario.robots
    assert leader.leader is None
    assert leader.trajectory == LineTrajectory(kind="line", speed_mps=0.05)
    assert follower.leader == leader.id
    assert follower.l_m == 0.30
    assert follower.phi_deg == 120.0
    assert follower.pose is None
    assert follower.initial_error is not None
    assert (
        follower.initial_error.ex_m,
        follower.initial_error.ey_m,
        follower.initial_error.etheta_deg,
    ) == (0.10, 0.10, 30.0)


def test_an_empty_mapping_and_no_file_both_give_the_paper_scenario() -> None:
    assert parse_scenario({}) == Scenario()
    assert load_scenario(None) == Scenario()


def test_a_robot_s_own_values_override_the_fleet_defaults() -> None:
    scenario = parse_scenario(
        {
            "robot": {"lookahead_m": 0.05, "gains": [2.0, 3.0]},
            "robots": [LEADER, {**FOLLOWER, "gains": [0.5, 0.7], "wheel_radius_m": 0.02}],
        }
    )
    leader = scenario.robot_by_id("leader").physical(scenario.robot)
    follower = scenario.robot_by_id("follower").physical(scenario.robot)
    assert (leader.gains, leader.lookahead_m, leader.wheel_radius_m) == ((2.0, 3.0), 0.05, 0.01)
    assert (follower.gains, follower.lookahead_m, follower.wheel_radius_m) == (
        (0.5, 0.7), 0.05, 0.02,
    )


def test_an_unknown_robot_id_is_a_key_error() -> None:
    with pytest.raises(KeyError):
        Scenario().robot_by_id("nobody")


@pytest.mark.parametrize(
    ("control_rate_hz", "duration_s", "ticks"),
    [(50.0, 20.0, 1000), (100.0, 0.5, 50), (3.0, 1.0, 3), (10.0, 0.01, 1)],
)
def test_tick_count_covers_the_duration(
    control_rate_hz: float, duration_s: float, ticks: int
) -> None:
    scenario = Scenario(control_rate_hz=control_rate_hz, duration_s=duration_s)
    assert scenario.tick_count() == ticks


@pytest.mark.parametrize(
    ("duration_s", "control_rate_hz", "ticks"),
    [(20.0, 50.0, 1000), (0.58, 50.0, 29), (0.299999999999, 10.0, 3), (0.29, 10.0, 2),
     (0.001, 50.0, 1)],
    ids=["the paper run", "29 periods whose product is 28.999999999999996",
         "a rounding error short of a whole tick", "a real fraction short",
         "shorter than one period"],
)
def test_tick_count_of_a_duration_counts_whole_periods_and_at_least_one(
    duration_s: float, control_rate_hz: float, ticks: int
) -> None:
    assert tick_count(duration_s, control_rate_hz) == ticks


def test_a_scenario_s_tick_count_is_that_of_its_duration_and_rate() -> None:
    scenario = Scenario(duration_s=7.3, control_rate_hz=30.0)
    assert scenario.tick_count() == tick_count(7.3, 30.0) == 219


def test_the_leader_timeout_in_effect_is_the_given_one_or_five_periods() -> None:
    assert Scenario(control_rate_hz=50.0).effective_leader_timeout_s() == pytest.approx(0.1)
    assert Scenario(leader_timeout_s=0.3).effective_leader_timeout_s() == 0.3


def test_the_min_separation_in_effect_keeps_two_robot_bodies_apart_by_default() -> None:
    # 2 (D + r) + d of the largest robot: the paper robot is D = 3 cm, r = 1 cm, d = 4 cm.
    assert Scenario().effective_min_separation_m() == pytest.approx(0.12)
    big = parse_scenario({"robots": [LEADER, {**FOLLOWER, "half_axle_m": 0.1}]})
    assert big.effective_min_separation_m() == pytest.approx(2 * 0.11 + 0.04)
    assert Scenario(min_separation_m=0.5).effective_min_separation_m() == 0.5


def test_a_circle_trajectory_is_parsed_by_its_kind() -> None:
    scenario = parse_scenario(
        {"robots": [{"id": "a", "trajectory": {"kind": "circle", "radius_m": -0.4}}]}
    )
    assert scenario.robots[0].trajectory == CircleTrajectory(
        kind="circle", speed_mps=0.05, radius_m=-0.4
    )


BAD_SCENARIOS: list[tuple[str, dict[str, Any], str]] = [
    ("unknown top-level key", {"nmae": "x"}, "nmae"),
    ("unknown robot key", {"robots": [{"id": "a", "colour": "red"}]}, "robots[0].colour"),
    ("unknown trajectory key",
     {"robots": [{"id": "a", "trajectory": {"kind": "line", "sped_mps": 1.0}}]},
     "robots[0].trajectory.sped_mps"),
    ("missing id", {"robots": [LEADER, {"leader": "leader"}]}, "robots[1].id"),
    ("malformed id", {"robots": [{"id": "a b"}]}, "robots[0].id"),
    ("wrong type", {"duration_s": "long"}, "duration_s"),
    ("wrong type in a pair", {"robot": {"gains": ["fast", 1.0]}}, "robot.gains[0]"),
    ("NaN", {"duration_s": math.nan}, "duration_s"),
    ("infinity", {"robots": [LEADER, {**FOLLOWER, "l_m": math.inf}]}, "robots[1].l_m"),
    ("NaN in a pose", {"robots": [{"id": "a", "pose": {"x_m": math.nan}}]}, "robots[0].pose.x_m"),
    ("zero lookahead", {"robot": {"lookahead_m": 0.0}}, "robot.lookahead_m"),
    ("negative lookahead",
     {"robots": [LEADER, {**FOLLOWER, "lookahead_m": -0.01}]}, "robots[1].lookahead_m"),
    ("leader missing", {"robots": [LEADER, {**FOLLOWER, "leader": "ghost"}]}, "robots[1].leader"),
    ("cycle of leaders",
     {"robots": [{"id": "a", "leader": "b"}, {"id": "b", "leader": "a"}]}, "robots[0].leader"),
    ("longer cycle",
     {"robots": [LEADER, {"id": "a", "leader": "c"}, {"id": "b", "leader": "a"},
                 {"id": "c", "leader": "b"}]},
     "robots[1].leader"),
    ("own leader", {"robots": [{"id": "a", "leader": "a"}]}, "robots[0].leader"),
    ("duplicate ids", {"robots": [LEADER, FOLLOWER, LEADER]}, "robots[2].id"),
    ("command for a non-follower",
     {"robots": [LEADER, FOLLOWER], "commands": [{"at_s": 1.0, "robot": "leader", "l_m": 0.2}]},
     "commands[0].robot"),
    ("command for an unknown robot",
     {"robots": [LEADER, FOLLOWER], "commands": [{"at_s": 1.0, "robot": "x", "l_m": 0.2}]},
     "commands[0].robot"),
    ("command changing nothing",
     {"robots": [LEADER, FOLLOWER], "commands": [{"at_s": 1.0, "robot": "follower"}]},
     "commands[0].l_m, phi_deg"),
    ("command in the past",
     {"robots": [LEADER, FOLLOWER],
      "commands": [{"at_s": -1.0, "robot": "follower", "l_m": 0.2}]},
     "commands[0].at_s"),
    ("pose and initial_error both given",
     {"robots": [LEADER, {**FOLLOWER, "pose": {}, "initial_error": {}}]},
     "robots[1].pose, initial_error"),
    ("initial_error on a leader", {"robots": [{"id": "a", "initial_error": {}}]},
     "robots[0].initial_error"),
    ("trajectory on a follower",
     {"robots": [LEADER, {**FOLLOWER, "trajectory": {"kind": "line"}}]}, "robots[1].trajectory"),
    ("unknown trajectory kind", {"robots": [{"id": "a", "trajectory": {"kind": "spiral"}}]},
     "robots[0].trajectory"),
    ("zero circle radius",
     {"robots": [{"id": "a", "trajectory": {"kind": "circle", "radius_m": 0.0}}]},
     "robots[0].trajectory.radius_m"),
    ("no waypoints",
     {"robots": [{"id": "a", "trajectory": {"kind": "waypoints", "points": []}}]},
     "robots[0].trajectory.points"),
    ("heading error beyond 180 degrees",
     {"robots": [LEADER, {**FOLLOWER, "initial_error": {"etheta_deg": 181.0}}]},
     "robots[1].initial_error.etheta_deg"),
    ("no robots", {"robots": []}, "robots"),
    ("zero control rate", {"control_rate_hz": 0.0}, "control_rate_hz"),
]


@pytest.mark.parametrize(
    ("data", "field"),
    [(data, field) for _, data, field in BAD_SCENARIOS],
    ids=[name for name, _, _ in BAD_SCENARIOS],
)
def test_a_bad_scenario_raises_scenario_error_naming_the_field(
    data: dict[str, Any], field: str
) -> None:
    with pytest.raises(ScenarioError) as info:
        parse_scenario(data, "fleet.toml")
    error = info.value
    assert error.field == field
    assert str(error).startswith(f"fleet.toml: {field}: ")
    assert error.problem
    assert isinstance(error, ValueError)
    assert isinstance(error, FormationError)


def test_several_problems_are_counted_in_the_message() -> None:
    with pytest.raises(ScenarioError, match=r"\(and 1 more problem\)$"):
        parse_scenario({"duration_s": "long", "control_rate_hz": "fast"})


def test_a_missing_file_raises_scenario_error_naming_the_file(tmp_path: Path) -> None:
    path = tmp_path / "absent.toml"
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    assert str(info.value) == f"{path}: no such file"


def test_invalid_toml_raises_scenario_error_naming_the_file(tmp_path: Path) -> None:
    path = tmp_path / "broken.toml"
    path.write_text('name = "paper"\n[[robots]\nid = 1\n', encoding="utf-8")
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    assert str(info.value).startswith(f"{path}: invalid TOML: ")


def test_a_file_that_is_not_utf8_raises_scenario_error(tmp_path: Path) -> None:
    path = tmp_path / "latin1.toml"
    path.write_bytes(b'name = "caf\xe9"\n')
    with pytest.raises(ScenarioError, match="cannot read"):
        load_scenario(path)


def test_a_valid_file_is_loaded_and_errors_in_it_name_file_and_field(tmp_path: Path) -> None:
    path = tmp_path / "chain.toml"
    path.write_text(
        """
name = "chain"
duration_s = 5.0

[robot]
gains = [2.0, 0.7]

[[robots]]
id = "lead"
trajectory = { kind = "circle", speed_mps = 0.1, radius_m = 1.0 }

[[robots]]
id = "f1"
leader = "lead"
initial_error = { ex_m = 0.05, etheta_deg = -10.0 }

[[commands]]
at_s = 1.0
robot = "f1"
phi_deg = -120.0
""",
        encoding="utf-8",
    )
    scenario = load_scenario(path)
    assert scenario.name == "chain"
    assert scenario.duration_s == 5.0
    assert scenario.robot.gains == (2.0, 0.7)
    assert [r.id for r in scenario.robots] == ["lead", "f1"]
    assert scenario.robots[1].initial_error is not None
    assert scenario.robots[1].initial_error.etheta_deg == -10.0
    assert scenario.commands[0].phi_deg == -120.0
    assert scenario.commands[0].duration_s == 5.0
    bad = tmp_path / "bad.toml"
    bad.write_text('[[robots]]\nid = "a"\nlookahead_m = -1.0\n', encoding="utf-8")
    with pytest.raises(ScenarioError) as info:
        load_scenario(str(bad))
    assert str(info.value).startswith(f"{bad}: robots[0].lookahead_m: ")
