"""Tests for robots.rules: leader freshness, states from the future, a link's clock
offset, the limits a formation command is judged by (in the supervisor and on receipt),
and the reference a leader switch starts from."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from robots.controller import formation_error, place_follower
from robots.decision import LeaderRef, LeaderSample, Pose
from robots.plant import step_pose
from robots.reference import (
    FormationReference,
    ReferenceChange,
    ReferenceSample,
    ReferenceSchedule,
)
from robots.rules import (
    CLOCK_WINDOW_NS,
    FUTURE_TOLERANCE_NS,
    MAX_CLOCK_OFFSET_NS,
    CommandLimits,
    LinkClock,
    below_min_separation,
    formation_coordinates,
    leader_is_fresh,
    reference_after_switch,
    supersedes,
    wheel_speed_needed_rad_s,
    why_below_min_separation,
    why_command_refused,
    why_duration_refused,
    why_from_the_future,
    why_not_finite,
    why_self_lead,
    why_too_fast,
)

NOW_NS = 1_700_000_000_000_000_000
TIMEOUT_NS = 100_000_000


@pytest.mark.parametrize(
    ("received_age_ns", "stamp_age_ns", "fresh"),
    [
        (0, 0, True),
        (TIMEOUT_NS, TIMEOUT_NS, True),
        (TIMEOUT_NS + 1, 0, False),
        (0, TIMEOUT_NS + 1, False),
        (0, 10 * TIMEOUT_NS, False),
        (10 * TIMEOUT_NS, 0, False),
        (0, -5 * TIMEOUT_NS, True),
    ],
    ids=[
        "received and stamped just now",
        "both ages exactly the timeout",
        "received one ns too long ago",
        "stamped one ns too long ago",
        "a backlog arriving now after a cut",
        "stamped recently but received long ago",
        "stamped ahead of this clock (skew)",
    ],
)
def test_a_leader_state_is_fresh_only_if_received_and_stamped_within_the_timeout(
    received_age_ns: int, stamp_age_ns: int, fresh: bool
) -> None:
    assert leader_is_fresh(NOW_NS, NOW_NS - received_age_ns, NOW_NS - stamp_age_ns,
                           TIMEOUT_NS) is fresh


START_NS = NOW_NS - 2_000_000_000
"""A real-time run that started 2 s ago: the fleet's clock reads 2.0 s."""


@pytest.mark.parametrize(
    ("stamp_ns", "sim_time_s", "start_ns", "reason"),
    [
        (NOW_NS, 2.0, START_NS, None),
        (NOW_NS + FUTURE_TOLERANCE_NS, 2.0, START_NS, None),
        (NOW_NS + FUTURE_TOLERANCE_NS + 1, 2.0, START_NS, "stamped in the future"),
        (NOW_NS, 3.0, START_NS, None),
        (NOW_NS, 3.001, START_NS, "sim time 3.001 is ahead of the fleet's clock"),
        (NOW_NS, 1_000.0, None, None),
        (NOW_NS + 2 * FUTURE_TOLERANCE_NS, 1_000.0, None, "stamped in the future"),
        (NOW_NS + 2 * FUTURE_TOLERANCE_NS, 1_000.0, START_NS, "stamped in the future"),
    ],
    ids=[
        "now, at the fleet's time",
        "stamped exactly the tolerated skew ahead",
        "stamped one ns beyond the tolerated skew",
        "sim time exactly the tolerance ahead of the fleet's clock",
        "sim time beyond the tolerance",
        "lockstep sim time may run far ahead",
        "lockstep still checks the stamp",
        "the stamp is named first when both are off",
    ],
)
def test_a_leader_state_from_the_future_is_named_with_its_reason(
    stamp_ns: int, sim_time_s: float, start_ns: int | None, reason: str | None
) -> None:
    assert why_from_the_future(stamp_ns, sim_time_s, NOW_NS, start_ns) == reason


@pytest.mark.parametrize(
    ("l_m", "min_separation_m", "below"),
    [(None, 0.2, False), (0.19, 0.2, True), (0.2, 0.2, False), (0.21, 0.2, False),
     (math.nan, 0.2, False)],
    ids=["untouched l*", "below", "exactly the minimum", "above", "NaN is left to the caller"],
)
def test_a_command_is_below_the_minimum_separation_only_strictly_below(
    l_m: float | None, min_separation_m: float, below: bool
) -> None:
    assert below_min_separation(l_m, min_separation_m) is below


@pytest.mark.parametrize("leader_theta_rad", [0.0, math.pi / 2, -2.5, math.pi])
def test_a_robot_straight_behind_its_leader_is_at_phi_pi_whatever_the_heading(
    leader_theta_rad: float,
) -> None:
    leader: Pose = (1.0, 2.0, leader_theta_rad)
    d = 0.04
    # Its look-ahead point 0.3 m behind the leader, and it faces the same way.
    behind = (1.0 - 0.3 * math.cos(leader_theta_rad) - d * math.cos(leader_theta_rad),
              2.0 - 0.3 * math.sin(leader_theta_rad) - d * math.sin(leader_theta_rad),
              leader_theta_rad)
    l_m, phi_rad = formation_coordinates(behind, leader, d)
    assert l_m == pytest.approx(0.3, abs=1e-12)
    assert abs(phi_rad) == pytest.approx(math.pi, abs=1e-12)


def test_formation_coordinates_invert_place_follower() -> None:
    leader = np.array([0.5, -1.0, 0.7])
    reference = ReferenceSample(0.45, -2.0, 0.0, 0.0)
    pose = place_follower(leader, reference, 0.05)
    l_m, phi_rad = formation_coordinates((pose[0], pose[1], pose[2]),
                                         (leader[0], leader[1], leader[2]), 0.05)
    assert (l_m, phi_rad) == pytest.approx((0.45, -2.0), abs=1e-12)


def _leader(pose: Pose, sim_time_s: float, v_mps: float = 0.0, omega_rad_s: float = 0.0
            ) -> LeaderSample:
    return LeaderSample(LeaderRef("new", 7, 0), sim_time_s, pose, v_mps, omega_rad_s)


def _pose_at(leader: Pose, l_m: float, phi_rad: float, d: float) -> Pose:
    p = place_follower(np.array(leader), ReferenceSample(l_m, phi_rad, 0.0, 0.0), d)
    return (float(p[0]), float(p[1]), float(p[2]))


OLD = ReferenceSchedule.constant(0.3, math.radians(120.0))
"""The reference a robot tracks with its old leader."""


def test_after_a_switch_the_reference_starts_from_where_the_robot_is_to_the_new_leader() -> None:
    new_leader: Pose = (2.0, 1.0, 0.3)
    pose = _pose_at(new_leader, 0.5, -1.0, 0.04)
    ref = reference_after_switch(pose, _leader(new_leader, 4.0), 0.04, OLD,
                                 ReferenceChange(4.0, 2.0, 0.35, 1.5), 4.0,
                                 twist=(0.0, 0.0))
    start = ref.sample(4.0)
    assert (float(start.l_m), float(start.phi_rad)) == pytest.approx((0.5, -1.0), abs=1e-12)
    # So the switch itself is no jump: the errors against the new leader are zero.
    e = formation_error(np.array(pose), np.array(new_leader), start, 0.04)
    assert_allclose([e.ex_m, e.ey_m], [0.0, 0.0], atol=1e-12)


def test_after_a_switch_the_reference_blends_to_the_targets_over_the_duration() -> None:
    new_leader: Pose = (0.0, 0.0, 0.0)
    pose = _pose_at(new_leader, 0.5, -1.0, 0.04)
    ref = reference_after_switch(pose, _leader(new_leader, 4.0), 0.04, OLD,
                                 ReferenceChange(4.0, 2.0, 0.35, 1.5), 4.0,
                                 twist=(0.0, 0.0))
    middle = ref.sample(5.0)
    assert 0.35 < float(middle.l_m) < 0.5
    assert float(middle.dl_mps) < 0.0
    end = ref.sample(6.0)
    assert (float(end.l_m), float(end.phi_rad)) == pytest.approx((0.35, 1.5), abs=1e-12)
    assert ref.sample(60.0).dl_mps == 0.0


def test_a_switch_without_targets_blends_to_the_values_in_force() -> None:
    moving = ReferenceSchedule.constant(0.3, 2.0).with_change(ReferenceChange(0.0, 10.0, 0.6))
    new_leader: Pose = (0.0, 0.0, 0.0)
    pose = _pose_at(new_leader, 0.5, -1.0, 0.04)
    ref = reference_after_switch(pose, _leader(new_leader, 4.0), 0.04, moving,
                                 ReferenceChange(4.0, 2.0), 4.0,
                                 twist=(0.0, 0.0))
    in_force = moving.sample(4.0)
    end = ref.sample(6.0)
    assert (float(end.l_m), float(end.phi_rad)) == pytest.approx(
        (float(in_force.l_m), float(in_force.phi_rad)), abs=1e-12)


def test_a_late_switch_blends_from_when_it_happens_for_the_whole_duration() -> None:
    new_leader: Pose = (0.0, 0.0, 0.0)
    pose = _pose_at(new_leader, 0.5, -1.0, 0.04)
    ref = reference_after_switch(pose, _leader(new_leader, 7.0), 0.04, OLD,
                                 ReferenceChange(4.0, 2.0, 0.35), 7.0,
                                 twist=(0.0, 0.0))
    assert float(ref.sample(7.0).l_m) == pytest.approx(0.5, abs=1e-12)
    assert 0.35 < float(ref.sample(8.0).l_m) < 0.5
    assert float(ref.sample(9.0).l_m) == pytest.approx(0.35, abs=1e-12)


def test_a_switch_measures_against_the_new_leader_carried_forward_to_the_switch() -> None:
    # The leader reported its pose at 3.9 s driving 0.1 m/s; at 4.0 s it is 1 cm further.
    reported: Pose = (0.0, 0.0, 0.0)
    at_switch = step_pose(reported, 0.1, 0.0, 0.1)
    pose = _pose_at(at_switch, 0.5, -1.0, 0.04)
    ref = reference_after_switch(pose, _leader(reported, 3.9, v_mps=0.1), 0.04, OLD,
                                 ReferenceChange(4.0, 2.0, 0.35), 4.0,
                                 twist=(0.0, 0.0))
    start = ref.sample(4.0)
    assert (float(start.l_m), float(start.phi_rad)) == pytest.approx((0.5, -1.0), abs=1e-12)


SECOND_NS = 1_000_000_000


def test_a_link_clock_knows_no_offset_before_its_first_state() -> None:
    assert LinkClock().offset_ns is None


def test_a_link_clock_takes_the_fastest_delivery_as_the_offset_of_a_skewed_sender() -> None:
    # A sender 2 s ahead; its states take 1 to 5 ms to arrive.
    clock = LinkClock()
    for k, delay_ns in enumerate((5_000_000, 1_000_000, 3_000_000)):
        received = NOW_NS + k * 20_000_000
        clock = clock.observed(received, received + 2 * SECOND_NS - delay_ns)
    assert clock.offset_ns == 2 * SECOND_NS - 1_000_000


def test_a_link_clock_forgets_states_older_than_its_window() -> None:
    clock = LinkClock().observed(NOW_NS, NOW_NS + 5 * SECOND_NS)  # once 5 s ahead
    later = NOW_NS + CLOCK_WINDOW_NS + SECOND_NS
    clock = clock.observed(later, later)  # now on time
    assert clock.offset_ns == 0
    assert len(clock.seconds) == 1


def test_a_link_clock_stays_bounded_whatever_the_rate() -> None:
    clock = LinkClock()
    for k in range(5_000):  # 5,000 states over 50 s
        received = NOW_NS + k * 10_000_000
        clock = clock.observed(received, received)
    assert len(clock.seconds) <= CLOCK_WINDOW_NS // SECOND_NS


@pytest.mark.parametrize("offset_ns", [-2 * SECOND_NS, -150_000_000, 0, 150_000_000,
                                       2 * SECOND_NS])
def test_a_leader_state_from_a_skewed_clock_is_fresh_when_just_received(offset_ns: int) -> None:
    stamp = NOW_NS + offset_ns - 1_000_000  # sent 1 ms ago by the sender's clock
    assert leader_is_fresh(NOW_NS, NOW_NS, stamp, TIMEOUT_NS, offset_ns)
    assert why_from_the_future(stamp, 2.0, NOW_NS, None, offset_ns) is None


@pytest.mark.parametrize("offset_ns", [-2 * SECOND_NS, 0, 2 * SECOND_NS])
def test_a_backlog_from_a_skewed_clock_is_still_old_news(offset_ns: int) -> None:
    stamp = NOW_NS + offset_ns - 10 * TIMEOUT_NS  # sent long ago, received just now
    assert not leader_is_fresh(NOW_NS, NOW_NS, stamp, TIMEOUT_NS, offset_ns)


def test_a_stamp_beyond_the_links_offset_is_from_the_future() -> None:
    offset = 2 * SECOND_NS
    assert why_from_the_future(NOW_NS + offset + FUTURE_TOLERANCE_NS, 0.0, NOW_NS, None,
                               offset) is None
    assert why_from_the_future(NOW_NS + offset + FUTURE_TOLERANCE_NS + 1, 0.0, NOW_NS, None,
                               offset) == "stamped in the future"


def test_the_first_state_of_a_link_is_refused_only_beyond_the_largest_offset_taken_for_skew(
) -> None:
    assert why_from_the_future(NOW_NS + 30 * SECOND_NS, 0.0, NOW_NS, None, None) is None
    assert why_from_the_future(NOW_NS + MAX_CLOCK_OFFSET_NS + 1, 0.0, NOW_NS, None,
                               None) == "stamped in the future"


@pytest.mark.parametrize("offset_ns", [-2 * SECOND_NS, 2 * SECOND_NS])
def test_sim_time_is_checked_against_the_leaders_own_stamp_not_this_clock(offset_ns: int
                                                                          ) -> None:
    # The leader is 2 s into the run by its own clock, whatever this clock reads.
    stamp = START_NS + 2 * SECOND_NS + offset_ns
    assert why_from_the_future(stamp, 2.0 + offset_ns / 1e9, NOW_NS, START_NS,
                               offset_ns) is None
    assert why_from_the_future(stamp, 2.0 + offset_ns / 1e9 + 1.001, NOW_NS, START_NS,
                               offset_ns) is not None


@pytest.mark.parametrize(
    ("seq", "sim_time_s", "current_fresh", "replaces"),
    [
        (5, 0.10, True, True),
        (4, 0.08, True, False),
        (3, 0.06, True, False),
        (10**6, 0.0, True, False),
        (0, 0.0, False, True),
    ],
    ids=["later by seq and sim time", "the one in use again", "older", "a later seq with an "
         "earlier sim time", "anything, once the one in use is stale"],
)
def test_a_leader_state_supersedes_the_one_in_use_only_if_later_by_both_or_that_one_is_stale(
    seq: int, sim_time_s: float, current_fresh: bool, replaces: bool
) -> None:
    assert supersedes(seq, sim_time_s, 4, 0.08, current_fresh) is replaces


# -- formation commands -----------------------------------------------------------------------

LIMITS = CommandLimits("f1", min_separation_m=0.2,
                       scheduled=frozenset({(2.0, 0.0, 0.4, 1.0), (2.0, 1800.0, 0.4, 1.0)}))
"""Robot f1, with a scheduled step of (l*, phi*) to (0.4 m, 1 rad) at 2 s and a slow one."""


@pytest.mark.parametrize(
    ("value", "reason"),
    [(1.0, None), (None, None), (math.nan, "l_m: nan is not a finite number"),
     (math.inf, "l_m: inf is not a finite number"), (-math.inf, "l_m: -inf is not")],
)
def test_a_value_must_be_finite_or_not_given(value: float | None, reason: str | None) -> None:
    why = why_not_finite("l_m", value)
    assert why is None if reason is None else (why is not None and why.startswith(reason))


@pytest.mark.parametrize(
    ("duration_s", "step_allowed", "refused"),
    [(5.0, False, False), (600.0, False, False), (600.001, False, True), (0.0, False, True),
     (-1.0, False, True), (0.0, True, False), (600.0, True, False), (-1e-9, True, True)],
)
def test_a_duration_is_bounded_and_a_step_allowed_only_where_asked(
    duration_s: float, step_allowed: bool, refused: bool
) -> None:
    why = why_duration_refused(duration_s, 600.0, step_allowed=step_allowed)
    assert (why is not None) is refused
    if why is not None:
        assert why.startswith("duration_s:") and "at most 600 s" in why


def test_an_l_star_below_the_minimum_separation_is_refused_and_the_minimum_is_not() -> None:
    assert why_below_min_separation(0.2, 0.2) is None
    assert why_below_min_separation(None, 0.2) is None
    assert why_below_min_separation(0.19, 0.2) == (
        "l_m: 0.19 m is below the fleet's min_separation_m of 0.2 m")


def test_a_robot_cannot_be_given_itself_as_leader() -> None:
    assert why_self_lead("f1", "f1") == "leader 'f1': a robot cannot lead itself"
    assert why_self_lead("f1", "leader") is None
    assert why_self_lead("f1", None) is None


def test_a_step_has_no_rates_and_needs_only_the_leader_speed_at_its_new_l_star() -> None:
    # A step is judged by its duration (only a scheduled change may be one), not here.
    before = FormationReference.constant(0.3, math.pi)
    need = wheel_speed_needed_rad_s(before, ReferenceChange(2.0, 0.0, 3.0, None),
                                    (0.05, 0.1), 0.01)
    assert need == pytest.approx((0.05 + 0.1 * 3.0) / 0.01)


def test_a_blend_of_three_metres_in_a_tenth_of_a_second_is_too_fast() -> None:
    before = FormationReference.constant(0.3, math.pi)
    need = wheel_speed_needed_rad_s(before, ReferenceChange(2.0, 0.1, 3.0, None),
                                    (0.05, 0.0), 0.01)
    assert need == pytest.approx((0.05 + 1.875 * 2.7 / 0.1) / 0.01)
    assert why_too_fast(need, 100.0, 1.0) == (
        "the change needs about 5068 rad/s at the wheels, above 100% of the 100 rad/s limit")


def test_a_slow_blend_needs_the_leader_speed_plus_its_own_rate_at_the_wheels() -> None:
    before = FormationReference.constant(0.3, math.pi)
    need = wheel_speed_needed_rad_s(before, ReferenceChange(2.0, 10.0, 0.4, None),
                                    (0.05, 0.0), 0.01)
    # |v| plus the min-jerk peak rate 1.875 * 0.1 m / 10 s, over a 1 cm wheel.
    assert need == pytest.approx((0.05 + 1.875 * 0.1 / 10.0) / 0.01)
    assert why_too_fast(need, 100.0, 0.9) is None
    assert why_too_fast(need, 5.0, 1.0) is not None


@pytest.mark.parametrize(
    ("command", "reason"),
    [
        ({}, None),
        ({"l_m": None, "phi_rad": None}, None),
        ({"duration_s": 0.0}, None),
        ({"duration_s": 1800.0}, None),
        ({"duration_s": 0.0, "l_m": 3.0}, "duration_s: 0 s; expected more than 0 and at "
         "most 600 s"),
        ({"duration_s": 0.0, "leader": "leader"}, "duration_s: 0 s; expected more than 0"),
        ({"duration_s": 601.0}, "duration_s: 601 s; expected more than 0 and at most 600 s"),
        ({"robot_id": "f2"}, "addressed to 'f2'"),
        ({"start_s": math.nan}, "start_s: nan is not a finite number"),
        ({"phi_rad": math.inf}, "phi_rad: inf is not a finite number"),
        ({"duration_s": -1.0}, "duration_s: -1 s; expected more than 0 and at most 600 s"),
        ({"leader": "f1"}, "leader 'f1': a robot cannot lead itself"),
        ({"l_m": 0.1}, "l_m: 0.1 m is below the fleet's min_separation_m of 0.2 m"),
    ],
    ids=["a valid change", "a change of nothing", "a scheduled step",
         "a scheduled half-hour blend", "a step not scheduled (3 m in 0 s)",
         "a step with a leader switch", "longer than an operator may ask", "another robot's",
         "a NaN start", "an infinite phi", "a negative duration",
         "self-lead", "below the minimum separation"],
)
def test_a_command_is_refused_on_receipt_with_the_first_rule_it_breaks(
    command: dict[str, object], reason: str | None
) -> None:
    fields: dict[str, object] = {"robot_id": "f1", "start_s": 2.0, "duration_s": 5.0,
                                 "l_m": 0.4, "phi_rad": 1.0, "leader": None}
    why = why_command_refused(LIMITS, **(fields | command))  # type: ignore[arg-type]
    assert why is None if reason is None else (why is not None and why.startswith(reason))
