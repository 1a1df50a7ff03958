"""Tests for robots.decision: a robot's mode and command at one tick, and the leader's
pose it is computed against."""

from __future__ import annotations

import math

import numpy as np
import pytest

from robots.controller import follower_command
from robots.decision import LeaderRef, LeaderSample, Pose, decide, leader_pose_at
from robots.fleet import RobotSpec, build_fleet
from robots.plant import step_pose
from robots.scenario import Scenario

SPECS = build_fleet(Scenario())
LEADER = SPECS["leader"]
FOLLOWER = SPECS["follower"]
REF = LeaderRef("leader", 12, 1_000)


def _pose(spec: RobotSpec) -> Pose:
    p = spec.initial_pose
    return (float(p[0]), float(p[1]), float(p[2]))


def _sample(sim_time_s: float = 1.0, v_mps: float = 0.05, omega_rad_s: float = 0.2
            ) -> LeaderSample:
    return LeaderSample(REF, sim_time_s, (0.05, 0.0, 0.1), v_mps, omega_rad_s)


@pytest.mark.parametrize(
    ("t_s", "predict", "expected"),
    [
        (1.0, True, (0.05, 0.0, 0.1)),
        (1.5, False, (0.05, 0.0, 0.1)),
        (1.5, True, step_pose((0.05, 0.0, 0.1), 0.05, 0.2, 0.5)),
        (0.5, True, step_pose((0.05, 0.0, 0.1), 0.05, 0.2, -0.5)),
    ],
    ids=["at its own sim time", "not predicted", "carried forward along its twist",
         "carried back for an earlier tick"],
)
def test_the_leader_pose_is_the_reported_one_unless_predicted(
    t_s: float, predict: bool, expected: Pose
) -> None:
    assert leader_pose_at(_sample(), t_s, predict) == pytest.approx(expected, abs=1e-15)


def test_a_robot_without_a_leader_follows_its_plan() -> None:
    decision = decide(LEADER, _pose(LEADER), 3.0, reference=None, leader=None, predict=True)
    assert decision.mode == "leading"
    assert (decision.v_mps, decision.omega_rad_s) == pytest.approx(LEADER.plan.twist_at(3.0))
    assert decision.leader is None and decision.error is None


def test_a_follower_with_no_leader_state_yet_waits_at_a_standstill() -> None:
    decision = decide(FOLLOWER, _pose(FOLLOWER), 0.0, reference=FOLLOWER.reference,
                      leader=None, predict=True)
    assert decision.mode == "waiting"
    assert (decision.v_mps, decision.omega_rad_s, decision.left_rad_s,
            decision.right_rad_s, decision.saturated) == (0.0, 0.0, 0.0, 0.0, False)
    assert decision.reference is not None and decision.reference.l_m == pytest.approx(0.3)


def test_a_follower_with_a_stale_leader_state_holds_and_still_reports_its_error() -> None:
    fresh = decide(FOLLOWER, _pose(FOLLOWER), 1.0, reference=FOLLOWER.reference,
                   leader=_sample(), predict=True)
    held = decide(FOLLOWER, _pose(FOLLOWER), 1.0, reference=FOLLOWER.reference,
                  leader=_sample(), predict=True, leader_fresh=False)
    assert held.mode == "holding"
    assert (held.v_mps, held.omega_rad_s) == (0.0, 0.0)
    assert held.leader == REF
    assert held.error == fresh.error


@pytest.mark.parametrize("predict", [True, False])
def test_a_tracking_follower_commands_what_the_array_law_commands(predict: bool) -> None:
    pose = _pose(FOLLOWER)
    leader = _sample(sim_time_s=0.9)
    decision = decide(FOLLOWER, pose, 1.0, reference=FOLLOWER.reference, leader=leader,
                      predict=predict)
    assert FOLLOWER.reference is not None
    want = follower_command(
        np.array(pose), np.array(leader_pose_at(leader, 1.0, predict)), leader.v_mps,
        leader.omega_rad_s, FOLLOWER.reference.sample(1.0), FOLLOWER.gains_per_s,
        FOLLOWER.lookahead_m, FOLLOWER.geometry)
    assert decision.mode == "tracking"
    assert decision.leader == REF
    assert (decision.v_mps, decision.omega_rad_s) == pytest.approx(
        (float(want.v_mps), float(want.omega_rad_s)), rel=1e-12, abs=1e-15)
    assert (decision.left_rad_s, decision.right_rad_s) == pytest.approx(
        (float(want.left_rad_s), float(want.right_rad_s)), rel=1e-12, abs=1e-12)
    assert decision.error == pytest.approx(
        (float(want.error.ex_m), float(want.error.ey_m), float(want.error.etheta_rad)),
        abs=1e-15)


def test_a_follower_far_off_saturates_its_wheels() -> None:
    decision = decide(FOLLOWER, (50.0, -40.0, math.pi), 1.0, reference=FOLLOWER.reference,
                      leader=_sample(), predict=False)
    assert decision.saturated
    assert max(abs(decision.left_rad_s), abs(decision.right_rad_s)) == pytest.approx(
        FOLLOWER.geometry.max_wheel_speed_rad_s)
