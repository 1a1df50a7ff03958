"""Tests for robots.simulation: the simulated fleet against the closed form of Theorem 1."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from robots.fleet import build_fleet
from robots.plant import integrate_pose
from robots.scenario import Scenario
from robots.simulation import Trace, simulate

CLOSED_FORM_TOL_M = 1e-6
NO_LIMIT: dict[str, Any] = {"max_wheel_speed_rad_s": 1e4}
PAPER_E0_M = (0.10, 0.10)
PAPER_ETHETA0_RAD = math.radians(30.0)


def _paper(gains: tuple[float, float]) -> Scenario:
    return Scenario.model_validate({"robot": {**NO_LIMIT, "gains": list(gains)}})


def _circling(commands: list[dict[str, Any]]) -> Scenario:
    return Scenario.model_validate(
        {
            "duration_s": 12.0,
            "robot": NO_LIMIT,
            "robots": [
                {"id": "leader",
                 "trajectory": {"kind": "circle", "speed_mps": 0.05, "radius_m": 0.5}},
                {"id": "follower", "leader": "leader", "gains": [2.0, 0.7],
                 "initial_error": {"ex_m": 0.10, "ey_m": 0.10, "etheta_deg": 30.0}},
            ],
            "commands": [
                {"at_s": 2.0, "robot": "follower", "duration_s": 5.0, **c} for c in commands
            ],
        }
    )


def _chain() -> Scenario:
    return Scenario.model_validate(
        {
            "robot": NO_LIMIT,
            "robots": [
                {"id": "lead", "trajectory": {"kind": "line", "speed_mps": 0.05}},
                {"id": "f1", "leader": "lead",
                 "initial_error": {"ex_m": 0.1, "ey_m": -0.05, "etheta_deg": 20.0}},
                {"id": "f2", "leader": "f1", "l_m": 0.25, "phi_deg": -120.0,
                 "initial_error": {"ex_m": -0.05, "ey_m": 0.08, "etheta_deg": -25.0}},
            ],
        }
    )


def _closed_form_gap(
    trace: Trace, robot_id: str, e0_m: tuple[float, float], gains: tuple[float, float]
) -> np.ndarray:
    """Largest |e(t) - e(0) exp(-k t)| over the run, for e^x and e^y."""
    i = trace.robot_ids.index(robot_id)
    t = trace.time_s
    expected = np.column_stack([e0_m[0] * np.exp(-gains[0] * t), e0_m[1] * np.exp(-gains[1] * t)])
    gap: np.ndarray = np.abs(trace.error[:, i, :2] - expected).max(axis=0)
    return gap


@pytest.fixture(scope="module")
def paper_continuous() -> Trace:
    return simulate(_paper((1.0, 1.0)))


@pytest.fixture(scope="module")
def paper_sampled() -> Trace:
    return simulate(_paper((1.0, 1.0)), sampled=True)


@pytest.mark.parametrize("gains", [(1.0, 1.0), (2.0, 0.7)], ids=["k=(1,1)", "k=(2,0.7)"])
def test_continuous_paper_errors_follow_the_closed_form_exponentials(
    gains: tuple[float, float],
) -> None:
    trace = simulate(_paper(gains))
    assert not trace.saturated.any()
    i = trace.robot_ids.index("follower")
    assert_allclose(trace.error[0, i], (*PAPER_E0_M, PAPER_ETHETA0_RAD), rtol=0.0, atol=1e-12)
    gap = _closed_form_gap(trace, "follower", PAPER_E0_M, gains)
    assert np.all(gap < CLOSED_FORM_TOL_M), gap
    # Zero dynamics behind a straight leader: e^theta' = -(v_i / d) sin e^theta -> 0.
    assert abs(trace.error[-1, i, 2]) < 1e-4
    assert abs(trace.error[-1, i, 2]) < 1e-3 * PAPER_ETHETA0_RAD


@pytest.mark.parametrize(
    "commands",
    [
        [],
        [{"phi_deg": 60.0}],
        [{"l_m": 0.5}],
        [{"l_m": 0.4, "phi_deg": -150.0}],
    ],
    ids=["case 1 constant", "case 2 phi* varies", "case 3 l* varies", "case 4 both vary"],
)
def test_continuous_errors_follow_the_closed_form_behind_a_circling_leader_in_all_four_cases(
    commands: list[dict[str, Any]],
) -> None:
    scenario = _circling(commands)
    trace = simulate(scenario)
    assert not trace.saturated.any()
    gap = _closed_form_gap(trace, "follower", PAPER_E0_M, (2.0, 0.7))
    assert np.all(gap < CLOSED_FORM_TOL_M), gap
    i = trace.robot_ids.index("follower")
    ref = trace.reference[:, i]
    # The leader drives its circle, 0.5 m to the left of its start: x = R sin(w t),
    # y = R (1 - cos(w t)), w = v / R; RK4 of this smooth field is nearly exact.
    wt = 0.1 * trace.time_s
    assert_allclose(trace.pose[:, 0, 0], 0.5 * np.sin(wt), rtol=0.0, atol=1e-9)
    assert_allclose(trace.pose[:, 0, 1], 0.5 * (1.0 - np.cos(wt)), rtol=0.0, atol=1e-9)
    assert_allclose(trace.pose[:, 0, 2], wt, rtol=0.0, atol=1e-9)
    # The requested change really happened: rates during it, targets at its end.
    change = commands[0] if commands else {}
    target_phi = math.radians(change.get("phi_deg", 120.0))
    assert_allclose(ref[-1, 0], change.get("l_m", 0.30), rtol=1e-12)
    assert abs(math.remainder(ref[-1, 1] - target_phi, 2.0 * math.pi)) < 1e-12
    assert (np.abs(ref[:, 2]).max() > 0.0) == ("l_m" in change)
    assert (np.abs(ref[:, 3]).max() > 0.0) == ("phi_deg" in change)


def test_a_trace_holds_every_tick_and_nan_errors_for_leaders(paper_continuous: Trace) -> None:
    trace = paper_continuous
    assert trace.robot_ids == ("leader", "follower")
    assert trace.leader_ids == (None, "leader")
    assert_allclose(trace.time_s, np.arange(1001) * 0.02, rtol=0.0, atol=1e-12)
    assert trace.pose.shape == (1001, 2, 3)
    assert trace.twist.shape == trace.wheels.shape == (1001, 2, 2)
    assert trace.saturated.shape == (1001, 2)
    assert trace.reference.shape == (1001, 2, 4)
    assert trace.error.shape == (1001, 2, 3)
    assert np.isnan(trace.error[:, 0]).all()
    assert np.isnan(trace.reference[:, 0]).all()
    assert np.isfinite(trace.error[:, 1]).all()
    specs = build_fleet(_paper((1.0, 1.0)))
    assert_array_equal(trace.pose[0, 1], specs["follower"].initial_pose)
    # A straight leader at 5 cm/s: x = v t, exactly up to RK4 of a constant field.
    assert_allclose(trace.pose[:, 0, 0], 0.05 * trace.time_s, rtol=0.0, atol=1e-12)
    assert_allclose(trace.pose[:, 0, 1:], 0.0, rtol=0.0, atol=1e-15)


def test_the_duration_can_be_shortened_for_one_run() -> None:
    trace = simulate(_paper((1.0, 1.0)), sampled=True, duration_s=0.5)
    assert trace.time_s.shape == (26,)
    assert_allclose(trace.time_s[-1], 0.5, rtol=1e-12)


def test_sampled_mode_holds_each_command_for_one_tick(paper_sampled: Trace) -> None:
    trace = paper_sampled
    dt = 0.02
    for k in (0, 1, 10, 500, 999):
        expected = integrate_pose(trace.pose[k], trace.twist[k, :, 0], trace.twist[k, :, 1], dt)
        assert_allclose(trace.pose[k + 1], expected, rtol=0.0, atol=1e-15)


def test_sampled_errors_converge_but_miss_the_closed_form_by_more_than_continuous(
    paper_continuous: Trace, paper_sampled: Trace
) -> None:
    assert not paper_sampled.saturated.any()
    i = paper_sampled.robot_ids.index("follower")
    assert np.abs(paper_sampled.error[-1, i]).max() < 1e-6
    continuous_gap = _closed_form_gap(paper_continuous, "follower", PAPER_E0_M, (1.0, 1.0))
    sampled_gap = _closed_form_gap(paper_sampled, "follower", PAPER_E0_M, (1.0, 1.0))
    assert np.all(sampled_gap > 1e-5)  # what holding the command for 20 ms costs
    assert np.all(sampled_gap > 100.0 * continuous_gap)
    assert np.all(sampled_gap < 1e-2)  # but it stays close


@pytest.mark.parametrize("sampled", [False, True], ids=["continuous", "sampled"])
def test_a_three_robot_chain_converges(sampled: bool) -> None:
    trace = simulate(_chain(), sampled=sampled)
    assert trace.robot_ids == ("lead", "f1", "f2")
    assert not trace.saturated.any()
    for robot_id, e0 in (("f1", (0.1, -0.05, 20.0)), ("f2", (-0.05, 0.08, -25.0))):
        i = trace.robot_ids.index(robot_id)
        assert_allclose(
            trace.error[0, i], (e0[0], e0[1], math.radians(e0[2])), rtol=0.0, atol=1e-12
        )
        assert np.abs(trace.error[-1, i, :2]).max() < 1e-4
        assert abs(trace.error[-1, i, 2]) < 1e-3
        gap = _closed_form_gap(trace, robot_id, (e0[0], e0[1]), (1.0, 1.0))
        if sampled:
            assert np.all(gap < 1e-2)
        else:
            # Exact even for a follower of a follower: its leader's twist is used as is.
            assert np.all(gap < CLOSED_FORM_TOL_M), gap


def test_a_low_wheel_limit_saturates_and_breaks_the_closed_form() -> None:
    scenario = Scenario.model_validate({"robot": {"max_wheel_speed_rad_s": 10.0}})
    trace = simulate(scenario, duration_s=4.0)
    i = trace.robot_ids.index("follower")
    assert trace.saturated[0, i]
    assert np.abs(trace.wheels).max() <= 10.0 * (1.0 + 1e-12)
    gap = _closed_form_gap(trace, "follower", PAPER_E0_M, (1.0, 1.0))
    assert gap.max() > 1e-3


# -- formation changes without a jolt (issue 12) ------------------------------------------

EXACT_M = 1e-9
ISSUE_GAINS = (1.5, 1.2)


def _changing(commands: list[dict[str, Any]], phi_deg: float = 120.0) -> Scenario:
    """The issue's setup: a circling leader, gains (1.5, 1.2), changes of one follower."""
    return Scenario.model_validate(
        {
            "duration_s": 20.0,
            "robot": {**NO_LIMIT, "gains": list(ISSUE_GAINS)},
            "robots": [
                {"id": "leader",
                 "trajectory": {"kind": "circle", "speed_mps": 0.05, "radius_m": 0.5}},
                {"id": "follower", "leader": "leader", "phi_deg": phi_deg,
                 "initial_error": {"ex_m": 0.10, "ey_m": 0.10, "etheta_deg": 30.0}},
            ],
            "commands": [{"robot": "follower", **c} for c in commands],
        }
    )


INTERRUPTED = [
    {"at_s": 9.0, "l_m": 0.45, "phi_deg": -150.0, "duration_s": 5.0},
    {"at_s": 12.0, "l_m": 0.35, "phi_deg": -170.0, "duration_s": 4.0},
]
CHANGE_CASES = {
    "overlapping l* and phi* changes": (INTERRUPTED, 120.0),
    "changes starting between ticks": (
        [{"at_s": 9.013, "l_m": 0.45, "phi_deg": -150.0, "duration_s": 5.0},
         {"at_s": 12.0071, "l_m": 0.35, "phi_deg": -170.0, "duration_s": 4.0}], 120.0),
    "three changes each interrupting the last": (
        [{"at_s": 3.0, "l_m": 0.5, "phi_deg": 60.0, "duration_s": 6.0},
         {"at_s": 5.007, "l_m": 0.25, "phi_deg": 170.0, "duration_s": 5.0},
         {"at_s": 7.5, "l_m": 0.4, "phi_deg": -100.0, "duration_s": 4.0}], 120.0),
    "a phi* change across 180 degrees, interrupted": (
        [{"at_s": 4.0, "phi_deg": -170.0, "duration_s": 5.0},
         {"at_s": 6.5, "phi_deg": 178.0, "duration_s": 3.0}], 170.0),
    "an l* change overlapped by a phi* change": (
        [{"at_s": 4.0, "l_m": 0.5, "duration_s": 6.0},
         {"at_s": 6.0, "phi_deg": 60.0, "duration_s": 5.0}], 120.0),
}


@pytest.mark.parametrize(("commands", "phi_deg"), CHANGE_CASES.values(), ids=CHANGE_CASES.keys())
def test_continuous_errors_stay_on_the_closed_form_within_a_nanometre_through_every_change(
    commands: list[dict[str, Any]], phi_deg: float
) -> None:
    trace = simulate(_changing(commands, phi_deg))
    assert not trace.saturated.any()
    gap = _closed_form_gap(trace, "follower", PAPER_E0_M, ISSUE_GAINS)
    assert np.all(gap < EXACT_M), gap
    # Every change ran to its end: the last one's targets, at rest.
    last = commands[-1]
    i = trace.robot_ids.index("follower")
    ref = trace.reference[-1, i]
    if "l_m" in last:
        assert_allclose(ref[0], last["l_m"], rtol=1e-12)
    assert abs(math.remainder(ref[1] - math.radians(last["phi_deg"]), 2 * math.pi)) < 1e-12
    assert np.all(ref[2:] == 0.0) and np.all(trace.reference_accel[-1, i] == 0.0)


def test_the_traced_reference_keeps_its_rates_and_accelerations_through_an_interruption(
) -> None:
    trace = simulate(_changing(INTERRUPTED))
    i = trace.robot_ids.index("follower")
    dt = 0.02
    at = round(12.0 / dt)
    rates, accel = trace.reference[:, i, 2:], trace.reference_accel[:, i]
    assert np.abs(rates[at - 1]).min() > 0.05  # both values were moving at the interruption
    # Over one tick a rate moves by about its acceleration times dt, an acceleration by
    # its jerk times dt (here under a tenth of itself); a restart from rest would drop
    # both rates to zero.
    most_accel = np.abs(accel[at - 1:at + 1]).max(axis=0)
    assert np.all(np.abs(rates[at] - rates[at - 1]) <= 1.5 * dt * most_accel)
    assert np.all(np.abs(accel[at] - accel[at - 1]) <= 0.1 * np.abs(accel[at - 1]))


@pytest.mark.parametrize("sampled", [False, True], ids=["continuous", "sampled"])
def test_wheel_speeds_do_not_step_when_a_change_interrupts_another(sampled: bool) -> None:
    trace = simulate(_changing(INTERRUPTED), sampled=sampled)
    i = trace.robot_ids.index("follower")
    wheels = trace.wheels[:, i]
    step = np.abs(np.diff(wheels, axis=0)).max(axis=1)  # change from tick k to k + 1
    bend = np.abs(np.diff(wheels, 2, axis=0)).max(axis=1)
    at = round(12.0 / 0.02)
    near = slice(at - 2, at + 2)
    before = slice(int(9.0 / 0.02) + 2, at - 2)  # the first blend, away from both starts
    # A restart from rest steps the wheels by about 24 rad/s here; a full-state start
    # changes them from tick to tick no more than the first blend already did.
    assert step[near].max() <= step[before].max()
    assert bend[near].max() <= bend[before].max()
    assert step[near].max() < 0.1


def test_sampled_mode_applies_a_change_between_ticks_from_the_first_tick_after_its_start(
) -> None:
    scenario = _changing([{"at_s": 9.013, "l_m": 0.45, "duration_s": 5.0}])
    trace = simulate(scenario, sampled=True, duration_s=10.0)
    i = trace.robot_ids.index("follower")
    ref = trace.reference[:, i]
    k = round(9.0 / 0.02)
    assert np.all(ref[: k + 1, 0] == 0.30) and np.all(ref[: k + 1, 2] == 0.0)
    schedule = build_fleet(scenario)["follower"].reference
    assert schedule is not None
    for j in (k + 1, k + 2, k + 30):  # 9.02 s on: the blend as it is at each tick
        want = schedule.sample(float(trace.time_s[j]))
        assert ref[j, 0] == want.l_m and ref[j, 2] == want.dl_mps
    assert ref[k + 1, 2] > 0.0
