"""Tests for robots.fleet: initial placement, per-robot parameters and depth levels."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from robots.controller import formation_error
from robots.fleet import RobotSpec, build_fleet, depth_levels, tick_phases
from robots.scenario import Scenario

CHAIN: dict[str, Any] = {
    "robot": {"lookahead_m": 0.05},
    "robots": [
        {"id": "f2", "leader": "f1", "l_m": 0.25, "phi_deg": -135.0, "lookahead_m": 0.06,
         "initial_error": {"ex_m": -0.02, "ey_m": 0.04, "etheta_deg": -15.0}},
        {"id": "lead", "pose": {"x_m": 1.0, "y_m": 2.0, "theta_deg": 30.0},
         "trajectory": {"kind": "circle", "speed_mps": 0.1, "radius_m": 0.8}},
        {"id": "f1", "leader": "lead", "l_m": 0.4, "phi_deg": 150.0, "gains": [2.0, 0.7],
         "initial_error": {"ex_m": 0.05, "ey_m": -0.03, "etheta_deg": 180.0}},
        {"id": "f3", "leader": "f1"},
        {"id": "f4", "leader": "lead", "pose": {"x_m": -1.0, "y_m": 0.5, "theta_deg": -90.0}},
    ],
    "commands": [{"at_s": 2.0, "robot": "f1", "l_m": 0.6, "duration_s": 4.0}],
}


@pytest.fixture(scope="module")
def chain() -> dict[str, RobotSpec]:
    return build_fleet(Scenario.model_validate(CHAIN))


def _initial_error(specs: dict[str, RobotSpec], robot_id: str) -> np.ndarray:
    spec = specs[robot_id]
    assert spec.leader_id is not None
    assert spec.reference is not None
    leader = specs[spec.leader_id]
    e = formation_error(
        spec.initial_pose, leader.initial_pose, spec.reference.sample(0.0), spec.lookahead_m
    )
    return np.array([e.ex_m, e.ey_m, e.etheta_rad])


@pytest.mark.parametrize(
    ("robot_id", "expected"),
    [
        ("f1", (0.05, -0.03, math.pi)),
        ("f2", (-0.02, 0.04, math.radians(-15.0))),
        ("f3", (0.0, 0.0, 0.0)),
    ],
    ids=["follower of the leader", "follower of a follower", "no pose nor error"],
)
def test_followers_start_with_exactly_the_requested_errors(
    chain: dict[str, RobotSpec], robot_id: str, expected: tuple[float, float, float]
) -> None:
    assert_allclose(_initial_error(chain, robot_id), expected, rtol=0.0, atol=1e-12)


def test_the_paper_follower_starts_with_the_paper_errors() -> None:
    specs = build_fleet(Scenario())
    assert_allclose(
        _initial_error(specs, "follower"), (0.10, 0.10, math.radians(30.0)), rtol=0.0, atol=1e-15
    )
    assert_array_equal(specs["leader"].initial_pose, [0.0, 0.0, 0.0])


def test_a_given_pose_is_used_as_is_in_radians(chain: dict[str, RobotSpec]) -> None:
    assert_allclose(chain["lead"].initial_pose, [1.0, 2.0, math.radians(30.0)], rtol=1e-15)
    assert_allclose(chain["f4"].initial_pose, [-1.0, 0.5, -math.pi / 2.0], rtol=1e-15)


def test_leaders_come_before_their_followers(chain: dict[str, RobotSpec]) -> None:
    order = list(chain)
    assert order == ["lead", "f1", "f2", "f3", "f4"]
    for robot_id, spec in chain.items():
        if spec.leader_id is not None:
            assert order.index(spec.leader_id) < order.index(robot_id)


def test_depth_levels_group_robots_by_distance_from_their_root(
    chain: dict[str, RobotSpec],
) -> None:
    assert depth_levels(chain) == [["lead"], ["f1", "f4"], ["f2", "f3"]]


def test_depth_levels_of_independent_leaders_are_one_level() -> None:
    specs = build_fleet(Scenario.model_validate({"robots": [{"id": "a"}, {"id": "b"}]}))
    assert depth_levels(specs) == [["a", "b"]]
    assert depth_levels({}) == []


def test_each_robot_gets_its_own_geometry_and_gains(chain: dict[str, RobotSpec]) -> None:
    assert chain["f1"].gains_per_s == (2.0, 0.7)
    assert chain["f2"].gains_per_s == (1.0, 1.0)
    assert chain["f1"].lookahead_m == 0.05
    assert chain["f2"].lookahead_m == 0.06
    geometry = chain["f2"].geometry
    assert (geometry.wheel_radius_m, geometry.half_axle_m, geometry.max_wheel_speed_rad_s) == (
        0.01, 0.03, 100.0,
    )


def test_only_robots_without_a_leader_follow_a_plan(chain: dict[str, RobotSpec]) -> None:
    assert chain["lead"].plan.twist_at(10.0) == (0.1, 0.1 / 0.8)
    assert chain["lead"].reference is None
    for robot_id in ("f1", "f2", "f3", "f4"):
        assert chain[robot_id].plan.twist_at(10.0) == (0.0, 0.0)


def test_scheduled_commands_land_in_the_follower_s_reference(
    chain: dict[str, RobotSpec],
) -> None:
    f1 = chain["f1"].reference
    f2 = chain["f2"].reference
    assert f1 is not None
    assert f2 is not None
    assert_allclose(f1.sample(2.0).l_m, 0.4)
    assert_allclose(f1.sample(4.0).l_m, 0.5, rtol=1e-15)
    assert_allclose(f1.sample(6.0).l_m, 0.6, rtol=1e-15)
    assert_allclose(f1.sample(9.0).phi_rad, math.radians(150.0), rtol=1e-15)
    assert_allclose(f2.sample(9.0).l_m, 0.25)
    assert_allclose(f2.sample(9.0).phi_rad, math.radians(-135.0), rtol=1e-15)


def test_a_waypoint_plan_starts_from_the_leader_s_pose() -> None:
    scenario = Scenario.model_validate(
        {
            "robots": [
                {"id": "a", "pose": {"x_m": 1.0, "y_m": 1.0, "theta_deg": 90.0},
                 "trajectory": {"kind": "waypoints", "points": [[1.0, 2.0]], "speed_mps": 0.5}}
            ]
        }
    )
    plan = build_fleet(scenario)["a"].plan
    # The point is straight ahead of the start pose: no turn, 1 m at 0.5 m/s.
    assert len(plan.segments) == 1
    assert_allclose(plan.segments[0].duration_s, 2.0, rtol=1e-12)
    assert plan.segments[0].v_mps == 0.5


def test_tick_phases_spread_the_fleet_over_the_period_leaders_first(
    chain: dict[str, RobotSpec],
) -> None:
    phases = tick_phases(chain)
    assert list(phases) == list(chain)
    values = sorted(phases.values())
    assert values[0] == 0.0 and values[-1] < 1.0
    assert np.allclose(np.diff(values), 1.0 / len(chain))
    for robot_id, spec in chain.items():
        if spec.leader_id is not None:
            assert phases[spec.leader_id] < phases[robot_id]
