"""Tests for robots.reference: minimum-jerk blends, formation references and schedules."""

from __future__ import annotations

import math
import random

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose

from robots.controller import relative_position
from robots.decision import LeaderRef, LeaderSample, decide
from robots.fleet import build_fleet
from robots.plant import step_pose
from robots.reference import (
    WHEEL_MARGIN,
    Blend,
    FormationReference,
    ReferenceChange,
    ReferenceSample,
    ReferenceSchedule,
    first_infeasible_change,
    min_jerk,
    relative_motion,
    required_speed_mps,
    shortest_duration_s,
    stack_samples,
)
from robots.scenario import Scenario

PI = math.pi


def _same_angle(a: float, b: float, atol: float = 1e-12) -> bool:
    return abs(math.remainder(a - b, 2.0 * PI)) <= atol


@pytest.mark.parametrize(
    ("tau", "s", "ds"),
    [
        (0.0, 0.0, 0.0),
        (0.25, 10 / 64 - 15 / 256 + 6 / 1024, 30 * (1 / 16) * (9 / 16)),
        (0.5, 0.5, 1.875),
        (0.75, 1.0 - (10 / 64 - 15 / 256 + 6 / 1024), 30 * (1 / 16) * (9 / 16)),
        (1.0, 1.0, 0.0),
        (-0.5, 0.0, 0.0),
        (-1e9, 0.0, 0.0),
        (1.5, 1.0, 0.0),
        (1e9, 1.0, 0.0),
    ],
    ids=["start", "quarter", "half", "three quarters", "end", "before clips", "far before clips",
         "after clips", "far after clips"],
)
def test_min_jerk_takes_the_closed_form_values(tau: float, s: float, ds: float) -> None:
    assert_allclose(min_jerk(tau), (s, ds), rtol=1e-15, atol=1e-15)


@given(st.floats(1e-3, 1.0 - 1e-3))
def test_min_jerk_rate_is_the_derivative_of_its_value(tau: float) -> None:
    h = 1e-6
    numeric = (min_jerk(tau + h)[0] - min_jerk(tau - h)[0]) / (2.0 * h)
    assert_allclose(min_jerk(tau)[1], numeric, rtol=0.0, atol=1e-8)


@given(st.floats(0.0, 1.0))
def test_min_jerk_is_symmetric_about_its_midpoint(tau: float) -> None:
    assert_allclose(min_jerk(tau)[0] + min_jerk(1.0 - tau)[0], 1.0, rtol=0.0, atol=1e-14)
    assert_allclose(min_jerk(tau)[1], min_jerk(1.0 - tau)[1], rtol=0.0, atol=1e-13)


def test_min_jerk_rises_monotonically() -> None:
    values = [min_jerk(tau)[0] for tau in np.linspace(0.0, 1.0, 1001)]
    assert np.all(np.diff(values) > 0.0)


@pytest.mark.parametrize(
    ("blend", "t_s", "value", "rate"),
    [
        (Blend(0.3), 12.0, 0.3, 0.0),
        (Blend(0.3, 0.2, 1.0, 4.0), 0.0, 0.3, 0.0),
        (Blend(0.3, 0.2, 1.0, 4.0), 1.0, 0.3, 0.0),
        (Blend(0.3, 0.2, 1.0, 4.0), 3.0, 0.4, 0.2 * 1.875 / 4.0),
        (Blend(0.3, 0.2, 1.0, 4.0), 5.0, 0.5, 0.0),
        (Blend(0.3, 0.2, 1.0, 4.0), 100.0, 0.5, 0.0),
        (Blend(1.0, -0.5, 2.0, 0.0), 1.999, 1.0, 0.0),
        (Blend(1.0, -0.5, 2.0, 0.0), 2.0, 0.5, 0.0),
    ],
    ids=["constant", "before start", "at start", "midway", "at end", "long after",
         "before a step", "at a step"],
)
def test_a_blend_samples_its_value_and_rate(
    blend: Blend, t_s: float, value: float, rate: float
) -> None:
    assert_allclose(blend.sample(t_s), (value, rate), rtol=1e-14, atol=1e-15)


@given(
    start=st.floats(-5.0, 5.0),
    delta=st.floats(-5.0, 5.0),
    t0=st.floats(0.0, 10.0),
    duration=st.floats(0.1, 20.0),
    frac=st.floats(0.0, 1.0),
)
def test_a_blend_rate_is_the_derivative_of_its_value(
    start: float, delta: float, t0: float, duration: float, frac: float
) -> None:
    blend = Blend(start, delta, t0, duration)
    t = t0 - 0.1 * duration + 1.2 * duration * frac
    h = 1e-6 * duration
    numeric = (blend.sample(t + h)[0] - blend.sample(t - h)[0]) / (2.0 * h)
    assert_allclose(blend.sample(t)[1], numeric, rtol=0.0, atol=1e-6 * (1.0 + abs(delta)))


def test_a_blend_ends_after_its_duration() -> None:
    assert Blend(0.0, 1.0, 2.5, 4.0).end_s() == 6.5


def test_peak_rates_are_the_min_jerk_maximum() -> None:
    ref = FormationReference(Blend(0.3, 0.2, 1.0, 4.0), Blend(0.0, -1.0, 0.0, 2.0))
    dl, dphi = ref.peak_rates()
    assert_allclose((dl, dphi), (1.875 * 0.2 / 4.0, 1.875 * 1.0 / 2.0), rtol=1e-15)
    times = np.linspace(0.0, 6.0, 6001)
    rates = np.array([[ref.sample(t).dl_mps, ref.sample(t).dphi_rad_s] for t in times])
    assert_allclose(np.abs(rates).max(axis=0), (dl, dphi), rtol=1e-6)
    assert FormationReference.constant(0.3, 1.0).peak_rates() == (0.0, 0.0)


def test_a_constant_reference_samples_its_values_with_zero_rates() -> None:
    sample = FormationReference.constant(0.3, 2.0).sample(7.0)
    assert sample == ReferenceSample(0.3, 2.0, 0.0, 0.0)


@pytest.mark.parametrize(
    ("start_deg", "target_deg", "move_deg"),
    [
        (170.0, -170.0, 20.0),
        (-170.0, 170.0, -20.0),
        (10.0, 350.0, -20.0),
        (120.0, 60.0, -60.0),
        (120.0, -150.0, 90.0),
        (0.0, 180.0, 180.0),
        (0.0, -180.0, 180.0),
        (45.0, 45.0 + 720.0, 0.0),
    ],
)
def test_phi_moves_by_the_wrapped_difference(
    start_deg: float, target_deg: float, move_deg: float
) -> None:
    ref = FormationReference.constant(0.3, math.radians(start_deg)).changed(
        1.0, 5.0, phi_rad=math.radians(target_deg)
    )
    start = ref.sample(1.0).phi_rad
    end = ref.sample(6.0).phi_rad
    assert _same_angle(float(start), math.radians(start_deg))
    assert_allclose(float(end) - float(start), math.radians(move_deg), rtol=0.0, atol=1e-12)
    assert _same_angle(float(end), math.radians(target_deg))
    phis = np.array([ref.sample(t).phi_rad for t in np.linspace(1.0, 6.0, 501)])
    steps = np.diff(phis) * math.copysign(1.0, move_deg)
    assert np.all(steps >= 0.0)  # the short way round, never doubling back


def test_a_change_during_another_change_starts_from_the_value_at_that_instant() -> None:
    first = FormationReference.constant(0.3, math.radians(170.0)).changed(
        0.0, 4.0, l_m=0.5, phi_rad=math.radians(-150.0)
    )
    before = first.sample(2.0)
    second = first.changed(2.0, 3.0, l_m=0.2, phi_rad=math.radians(0.0))
    after = second.sample(2.0)
    assert_allclose(after.l_m, before.l_m, rtol=0.0, atol=1e-15)
    assert_allclose(before.l_m, 0.3 + 0.2 * 0.5, rtol=1e-15)
    assert _same_angle(float(after.phi_rad), float(before.phi_rad))
    tiny = 1e-9
    assert_allclose(second.sample(2.0 + tiny).l_m, before.l_m, atol=1e-9)
    end = second.sample(5.0)
    assert_allclose(end.l_m, 0.2, rtol=1e-15)
    assert _same_angle(float(end.phi_rad), 0.0)
    assert end.dl_mps == 0.0
    assert end.dphi_rad_s == 0.0


def test_a_value_left_out_keeps_its_own_blend_going() -> None:
    moving = FormationReference(Blend(0.3, 0.2, 0.0, 4.0), Blend(2.0))
    changed = moving.changed(1.0, 5.0, phi_rad=1.0)
    assert changed.length == moving.length
    for t in np.linspace(0.0, 10.0, 41):
        assert changed.sample(t).l_m == moving.sample(t).l_m
        assert changed.sample(t).dl_mps == moving.sample(t).dl_mps
    assert_allclose(changed.sample(6.0).phi_rad, 1.0, rtol=1e-15)
    only_length = moving.changed(1.0, 5.0, l_m=0.1)
    assert only_length.phi == moving.phi


def _lengths(schedule: ReferenceSchedule, times: np.ndarray) -> np.ndarray:
    return np.array([schedule.sample(float(t)).l_m for t in times])


def test_a_change_scheduled_ahead_leaves_the_running_blend_alone_until_it_starts() -> None:
    running = ReferenceSchedule.constant(0.3, 0.0).with_change(ReferenceChange(0.0, 10.0, 0.5))
    ahead = running.with_change(ReferenceChange(4.0, 2.0, 0.1))
    before = np.linspace(0.0, 3.999, 50)
    assert_allclose(_lengths(ahead, before), _lengths(running, before), rtol=0.0, atol=0.0)
    at_start = 0.3 + 0.2 * min_jerk(0.4)[0]
    assert_allclose(ahead.sample(4.0).l_m, at_start, rtol=1e-15)
    # It starts from the running blend's rate and acceleration (MATH.md's quintic): at
    # tau = 1/2, x = x0 + V/2 + A/8 + c3/8 + c4/16 + c5/32.
    v0 = 0.2 * 30.0 * 0.4**2 * 0.6**2 / 10.0
    a0 = 0.2 * 60.0 * 0.4 * 0.6 * (1.0 - 0.8) / 100.0
    h, V, A = 0.1 - at_start, v0 * 2.0, a0 * 4.0
    c3, c4, c5 = 10 * h - 6 * V - 1.5 * A, -15 * h + 8 * V + 1.5 * A, 6 * h - 3 * V - 0.5 * A
    midway = at_start + V / 2 + A / 8 + c3 / 8 + c4 / 16 + c5 / 32
    assert_allclose(ahead.sample(5.0).l_m, midway, rtol=1e-14)
    assert_allclose(ahead.sample(6.0).l_m, 0.1, rtol=1e-15)
    assert_allclose(ahead.sample(50.0).l_m, 0.1, rtol=1e-15)


def test_inserting_a_change_before_a_later_one_reapplies_the_later_one_on_top() -> None:
    later = ReferenceChange(10.0, 2.0, l_m=0.5)
    earlier = ReferenceChange(2.0, 2.0, l_m=0.4)
    schedule = ReferenceSchedule.constant(0.3, 0.0).with_change(later).with_change(earlier)
    assert schedule.changes == (earlier, later)
    assert_allclose(schedule.sample(3.0).l_m, 0.35, rtol=1e-15)
    assert_allclose(schedule.sample(6.0).l_m, 0.4, rtol=1e-15)
    assert_allclose(schedule.sample(11.0).l_m, 0.45, rtol=1e-15)  # from 0.4, not from 0.3
    assert_allclose(schedule.sample(13.0).l_m, 0.5, rtol=1e-15)
    in_order = ReferenceSchedule.constant(0.3, 0.0).with_change(earlier).with_change(later)
    times = np.linspace(0.0, 15.0, 151)
    assert_allclose(_lengths(schedule, times), _lengths(in_order, times), rtol=0.0, atol=0.0)


def test_a_change_with_the_same_start_goes_on_top_of_the_earlier_one() -> None:
    schedule = (
        ReferenceSchedule.constant(0.3, 0.0)
        .with_change(ReferenceChange(1.0, 2.0, l_m=0.5))
        .with_change(ReferenceChange(1.0, 2.0, l_m=0.7))
    )
    assert_allclose(schedule.sample(2.0).l_m, 0.5, rtol=1e-15)
    assert_allclose(schedule.sample(3.0).l_m, 0.7, rtol=1e-15)


def test_a_schedule_changes_phi_independently_of_l() -> None:
    schedule = (
        ReferenceSchedule.constant(0.3, math.radians(170.0))
        .with_change(ReferenceChange(0.0, 4.0, l_m=0.5))
        .with_change(ReferenceChange(2.0, 2.0, phi_rad=math.radians(-170.0)))
    )
    assert_allclose(schedule.sample(3.0).l_m, 0.3 + 0.2 * min_jerk(0.75)[0], rtol=1e-15)
    assert_allclose(schedule.sample(4.0).phi_rad, math.radians(190.0), rtol=1e-14)


changes = st.builds(
    ReferenceChange,
    t0_s=st.floats(0.0, 20.0),
    duration_s=st.floats(0.0, 5.0),
    l_m=st.one_of(st.none(), st.floats(0.1, 1.0)),
    phi_rad=st.one_of(st.none(), st.floats(-PI, PI)),
)


@given(st.lists(changes, max_size=6), st.floats(0.0, 25.0))
# A blend of a denormal duration once gave infinite rates and a NaN phi* (it is a step).
@example([ReferenceChange(0.0, 2.2250738585072014e-308, None, 0.0),
          ReferenceChange(0.5, 0.0, None, 0.0), ReferenceChange(5e-324, 1.0, None, 0.0)], 0.0)
def test_a_pruned_schedule_gives_the_same_samples_from_then_on(
    requested: list[ReferenceChange], prune_s: float
) -> None:
    schedule = ReferenceSchedule.constant(0.3, 2.0)
    for change in requested:
        schedule = schedule.with_change(change)
    pruned = schedule.pruned(prune_s)
    assert all(c.t0_s > prune_s for c in pruned.changes)
    assert len(pruned.changes) == sum(c.t0_s > prune_s for c in requested)
    for t in np.linspace(prune_s, 30.0, 40):
        assert pruned.sample(float(t)) == schedule.sample(float(t))


@given(st.lists(changes, min_size=1, max_size=6), st.randoms(use_true_random=False))
def test_the_order_changes_arrive_in_does_not_matter_for_distinct_starts(
    requested: list[ReferenceChange], rng: random.Random
) -> None:
    starts = [c.t0_s for c in requested]
    if len(set(starts)) < len(starts):
        return
    shuffled = list(requested)
    rng.shuffle(shuffled)
    a = ReferenceSchedule.constant(0.3, 2.0)
    b = ReferenceSchedule.constant(0.3, 2.0)
    for x, y in zip(requested, shuffled, strict=True):
        a, b = a.with_change(x), b.with_change(y)
    for t in np.linspace(0.0, 30.0, 61):
        assert a.sample(float(t)) == b.sample(float(t))


def test_stacked_samples_have_one_entry_per_robot() -> None:
    stacked = stack_samples(
        [ReferenceSample(0.3, 1.0, 0.0, 0.1), ReferenceSample(0.4, -1.0, 0.2, 0.0)]
    )
    assert_allclose(stacked.l_m, [0.3, 0.4])
    assert_allclose(stacked.phi_rad, [1.0, -1.0])
    assert_allclose(stacked.dl_mps, [0.0, 0.2])
    assert_allclose(stacked.dphi_rad_s, [0.1, 0.0])


# -- quintic blends from the full state (MATH.md "blends that never jolt") --------------

UNTIMED = settings(deadline=None)
"""Property tests of numbers, not of speed: a loaded shared machine must not fail them."""


def _motion(sample: ReferenceSample) -> np.ndarray:
    """``[dl_mps, dphi_rad_s, ddl_mps2, ddphi_rad_s2]`` of a scalar sample."""
    return np.array([sample.dl_mps, sample.dphi_rad_s, sample.ddl_mps2, sample.ddphi_rad_s2],
                    dtype=np.float64)

def _quintic(x0: float, h: float, v0: float, a0: float, duration: float, tau: float
             ) -> tuple[float, float, float]:
    """MATH.md's polynomial, written out independently: x, dx/dt, d2x/dt2 at ``tau``."""
    V, A = v0 * duration, a0 * duration**2
    c = [x0, V, A / 2, 10 * h - 6 * V - 1.5 * A, -15 * h + 8 * V + 1.5 * A, 6 * h - 3 * V - 0.5 * A]
    x = sum(ck * tau**k for k, ck in enumerate(c))
    dx = sum(k * ck * tau ** (k - 1) for k, ck in enumerate(c) if k >= 1) / duration
    ddx = sum(k * (k - 1) * ck * tau ** (k - 2) for k, ck in enumerate(c) if k >= 2) / duration**2
    return x, dx, ddx


states = st.tuples(st.floats(-3.0, 3.0), st.floats(-3.0, 3.0), st.floats(-2.0, 2.0),
                   st.floats(-2.0, 2.0))  # start, delta, start rate, start acceleration
durations = st.floats(0.2, 20.0)


@UNTIMED
@given(states, st.floats(-5.0, 5.0), durations, st.floats(0.0, 1.0))
def test_a_blend_is_the_quintic_of_the_spec_with_exact_derivatives(
    state: tuple[float, float, float, float], t0: float, duration: float, tau: float
) -> None:
    x0, h, v0, a0 = state
    blend = Blend(x0, h, t0, duration, v0, a0)
    got = blend.state(t0 + tau * duration)
    want = _quintic(x0, h, v0, a0, duration, min(tau, 1.0 - 1e-12))
    scale = 1.0 + abs(x0) + abs(h) + abs(v0) * duration + abs(a0) * duration**2
    assert_allclose(got[0], want[0], rtol=0.0, atol=1e-12 * scale)
    assert_allclose(got[1], want[1], rtol=0.0, atol=1e-10 * scale / duration)
    assert_allclose(got[2], want[2], rtol=0.0, atol=1e-10 * scale / duration**2)


@UNTIMED
@given(states, st.floats(-5.0, 5.0), durations)
def test_a_blend_starts_in_its_given_state_and_ends_at_its_target_at_rest(
    state: tuple[float, float, float, float], t0: float, duration: float
) -> None:
    x0, h, v0, a0 = state
    blend = Blend(x0, h, t0, duration, v0, a0)
    assert blend.state(t0) == pytest.approx((x0, v0, a0), rel=1e-14, abs=1e-14)
    assert blend.state(t0 + duration) == (x0 + h, 0.0, 0.0)
    assert blend.state(t0 + 2.0 * duration) == (x0 + h, 0.0, 0.0)
    near_end = blend.state(t0 + duration * (1.0 - 1e-7))
    scale = 1.0 + abs(h) + abs(v0) * duration + abs(a0) * duration**2
    assert_allclose(near_end, (x0 + h, 0.0, 0.0), rtol=0.0,
                    atol=1e-5 * scale * max(1.0, 1.0 / duration**2))


@UNTIMED
@given(states, durations, st.floats(0.01, 0.99))
def test_a_blend_rate_and_acceleration_are_the_derivatives_of_its_value_and_rate(
    state: tuple[float, float, float, float], duration: float, tau: float
) -> None:
    x0, h, v0, a0 = state
    blend = Blend(x0, h, 1.0, duration, v0, a0)
    t = 1.0 + tau * duration
    step = 1e-5 * duration
    ahead, here, back = blend.state(t + step), blend.state(t), blend.state(t - step)
    scale = 1.0 + abs(h) + abs(v0) * duration + abs(a0) * duration**2
    assert_allclose(here[1], (ahead[0] - back[0]) / (2 * step), rtol=0.0,
                    atol=1e-6 * scale / duration)
    assert_allclose(here[2], (ahead[1] - back[1]) / (2 * step), rtol=0.0,
                    atol=1e-6 * scale / duration**2)


@UNTIMED
@given(st.floats(-3.0, 3.0), st.floats(-3.0, 3.0), st.floats(0.0, 5.0), durations,
       st.floats(-1e9, 1e9))
def test_a_blend_from_rest_is_the_minimum_jerk_blend(
    start: float, delta: float, t0: float, duration: float, t: float
) -> None:
    blend = Blend(start, delta, t0, duration)
    s, ds = min_jerk((t - t0) / duration)
    value, rate = blend.sample(t)
    assert value == start + delta * s
    assert rate == (delta * ds / duration if t0 <= t < t0 + duration else 0.0)


@UNTIMED
@given(
    st.floats(0.1, 1.0), st.floats(-PI, PI),                   # where it starts, at rest
    st.floats(0.1, 1.0), st.floats(-PI, PI), durations,         # the first change
    st.floats(0.0, 1.0),                                        # interrupted at tau
    st.one_of(st.none(), st.floats(0.1, 1.0)), st.one_of(st.none(), st.floats(-PI, PI)),
    durations,                                                  # by the second change
)
def test_a_blend_interrupted_at_any_tau_ends_exactly_at_the_new_target_at_rest(
    l0: float, phi0: float, l1: float, phi1: float, d1: float, tau: float,
    l2: float | None, phi2: float | None, d2: float,
) -> None:
    first = FormationReference.constant(l0, phi0).changed(2.0, d1, l1, phi1)
    t1 = 2.0 + tau * d1
    second = first.changed(t1, d2, l2, phi2)
    # Both sides of the interruption: value, rate and acceleration agree.
    before, after = first.sample(t1), second.sample(t1)
    assert_allclose(after.l_m, before.l_m, rtol=0.0, atol=1e-9)
    assert _same_angle(float(after.phi_rad), float(before.phi_rad), atol=1e-9)
    assert_allclose(_motion(after), _motion(before), rtol=0.0, atol=1e-9)
    # And the end: each value at its newest target (untouched ones at the first's), at rest.
    end = second.sample(max(t1 + d2, 2.0 + d1))
    assert end.l_m == pytest.approx(l1 if l2 is None else l2, abs=1e-12)
    assert _same_angle(float(end.phi_rad), phi1 if phi2 is None else phi2, atol=1e-12)
    assert (end.dl_mps, end.dphi_rad_s, end.ddl_mps2, end.ddphi_rad_s2) == (0.0, 0.0, 0.0, 0.0)


@UNTIMED
@given(st.lists(changes, max_size=5), st.floats(0.0, 25.0))
def test_a_schedule_resumed_from_its_state_at_any_instant_goes_on_the_same(
    requested: list[ReferenceChange], resume_s: float
) -> None:
    requested = [c if c.duration_s == 0.0 or c.duration_s >= 0.05 else
                 ReferenceChange(c.t0_s, 0.05, c.l_m, c.phi_rad) for c in requested]
    schedule = ReferenceSchedule.constant(0.3, 2.0)
    for change in requested:
        schedule = schedule.with_change(change)
    resumed = ReferenceSchedule.resumed(schedule.sample(resume_s), resume_s, requested)
    for t in np.linspace(resume_s, 30.0, 40):
        want, got = schedule.sample(float(t)), resumed.sample(float(t))
        assert_allclose(got.l_m, want.l_m, rtol=0.0, atol=1e-9)
        assert _same_angle(float(got.phi_rad), float(want.phi_rad), atol=1e-9)
        assert_allclose(_motion(got), _motion(want), rtol=0.0, atol=1e-6)


@UNTIMED
@given(states, durations, st.floats(0.0, 1.0), st.floats(0.0, 1.0))
def test_peaks_are_the_largest_values_over_the_window(
    state: tuple[float, float, float, float], duration: float, a: float, b: float
) -> None:
    x0, h, v0, a0 = state
    blend = Blend(x0, h, 1.0, duration, v0, a0)
    lo, hi = sorted((1.0 + a * duration, 1.0 + b * duration))
    times = np.linspace(lo, hi, 2001)
    sampled = np.abs(np.array([blend.state(float(t)) for t in times])).max(axis=0)
    for order in (0, 1, 2):
        peak = blend.peak(order, lo, hi)
        assert peak >= sampled[order] * (1.0 - 1e-9) - 1e-12
        # between samples an extreme rises by at most a sample spacing's worth of the next
        # derivative, bounded generously by the blend's size
        size = 1.0 + abs(h) + abs(v0) * duration + abs(a0) * duration**2
        scale = size / duration ** (order + 1)
        slack = (hi - lo) / 2000 * 400.0 * scale
        # (plus rounding: a peak at a blend's very end is a polynomial summed to about
        # zero, a few ulps of its terms, e.g. 1.4e-12 m/s^2 for 1.9 m in 0.2 s)
        assert peak <= sampled[order] + slack + 1e-13 * scale + 1e-12


def test_peaks_count_only_the_part_of_a_blend_that_runs() -> None:
    blend = Blend(0.3, 0.2, 1.0, 4.0)
    assert blend.peak(1, 3.0) == pytest.approx(1.875 * 0.2 / 4.0, rel=1e-12)  # midway on
    assert blend.peak(1, 4.0) == pytest.approx(blend.sample(4.0)[1], rel=1e-12)  # falling
    assert blend.peak(1, -10.0, 0.5) == 0.0 and blend.peak(1, 6.0) == 0.0
    assert blend.peak(0) == pytest.approx(0.5) and blend.peak(0, until_s=0.5) == 0.3
    assert Blend(1.0, -0.5, 2.0, 0.0).peak(1) == 0.0  # a step has no rates


# -- a leader change takes over the relative motion ---------------------------------------

poses = st.tuples(st.floats(-2.0, 2.0), st.floats(-2.0, 2.0), st.floats(-PI, PI))
twists = st.tuples(st.floats(-0.2, 0.2), st.floats(-1.0, 1.0))


def _polar(follower: tuple[float, float, float], leader: tuple[float, float, float]
           ) -> tuple[float, float]:
    rel = relative_position(np.array(follower), np.array(leader), 0.04)
    return float(np.hypot(rel[0], rel[1])), float(np.arctan2(rel[1], rel[0]))


@UNTIMED
@given(poses, twists, poses, twists)
def test_the_relative_motion_is_where_the_look_ahead_point_goes_while_both_hold_their_twists(
    follower: tuple[float, float, float], follower_twist: tuple[float, float],
    leader: tuple[float, float, float], leader_twist: tuple[float, float],
) -> None:
    here = relative_motion(follower, follower_twist, leader, leader_twist, 0.04)
    l_m, phi = _polar(follower, leader)
    if l_m < 0.05:
        return  # the bearing of a point on top of the leader is ill-conditioned
    assert_allclose(np.array([here.l_m, here.phi_rad]), np.array([l_m, phi]), rtol=0.0,
                    atol=1e-12)
    h = 1e-4
    ahead = _polar(step_pose(follower, *follower_twist, h), step_pose(leader, *leader_twist, h))
    back = _polar(step_pose(follower, *follower_twist, -h), step_pose(leader, *leader_twist, -h))
    dphi = [math.remainder(ahead[1] - phi, 2 * PI), math.remainder(back[1] - phi, 2 * PI)]
    assert_allclose(here.dl_mps, (ahead[0] - back[0]) / (2 * h), rtol=0.0, atol=1e-6)
    assert_allclose(here.dphi_rad_s, (dphi[0] - dphi[1]) / (2 * h), rtol=0.0, atol=1e-6 / l_m)
    assert_allclose(here.ddl_mps2, (ahead[0] - 2 * l_m + back[0]) / h**2, rtol=0.0, atol=1e-3)
    assert_allclose(here.ddphi_rad_s2, (dphi[0] + dphi[1]) / h**2, rtol=0.0, atol=1e-3 / l_m)


@UNTIMED
@given(twists, poses, twists, st.floats(0.2, 0.6), st.floats(-PI, PI))
def test_a_leader_change_from_the_relative_motion_keeps_the_command_the_robot_holds(
    held: tuple[float, float], leader: tuple[float, float, float],
    leader_twist: tuple[float, float], l_target: float, phi_target: float,
) -> None:
    spec = build_fleet(Scenario.model_validate({"robot": {"max_wheel_speed_rad_s": 1e6}})
                       )["follower"]
    pose = (leader[0] - 0.4 * math.cos(leader[2] + 0.5), leader[1] - 0.4 * math.sin(leader[2]),
            leader[2] + 0.3)
    here = relative_motion(pose, held, leader, leader_twist, spec.lookahead_m)
    schedule = ReferenceSchedule(FormationReference.from_state(here, 7.0, 3.0, l_target,
                                                               phi_target))
    decision = decide(spec, pose, 7.0, reference=schedule,
                      leader=LeaderSample(LeaderRef("other", 1, 0), 7.0, leader, *leader_twist),
                      predict=False)
    assert decision.error is not None
    assert_allclose(decision.error[:2], 0.0, atol=1e-12)  # no error jump
    assert_allclose((decision.v_mps, decision.omega_rad_s), held, rtol=0.0, atol=1e-9)


# -- feasibility from the profile that will run -------------------------------------------

def test_the_required_speed_of_a_change_from_rest_is_the_min_jerk_estimate() -> None:
    change = FormationReference.constant(0.3, 0.0).changed(1.0, 2.0, 0.5, PI / 2)
    need = required_speed_mps(change, [(0.05, 0.1)], 1.0)
    assert need == pytest.approx(0.05 + 0.1 * 0.5 + 1.875 * 0.2 / 2.0
                                 + 0.5 * 1.875 * (PI / 2) / 2.0, rel=1e-12)
    assert required_speed_mps(change, [(0.05, 0.1), (0.0, 0.5)], 1.0) > need  # worst twist
    assert required_speed_mps(change, [(0.05, 0.1)], 3.0) == pytest.approx(0.05 + 0.1 * 0.5)


def test_a_change_that_interrupts_a_moving_blend_needs_more_than_one_from_rest() -> None:
    moving = FormationReference.constant(0.3, 0.0).changed(0.0, 4.0, 0.5, 1.5)
    from_rest = FormationReference.constant(*[float(v) for v in (moving.sample(2.0).l_m,
                                                                 moving.sample(2.0).phi_rad)])
    # Reversing while moving: the blend that runs first has to stop the motion.
    real = required_speed_mps(moving.changed(2.0, 1.0, 0.3, 0.0), [(0.05, 0.0)], 2.0)
    naive = required_speed_mps(from_rest.changed(2.0, 1.0, 0.3, 0.0), [(0.05, 0.0)], 2.0)
    assert real > 1.2 * naive
    rates = np.array([moving.changed(2.0, 1.0, 0.3, 0.0).sample(t).dphi_rad_s
                      for t in np.linspace(2.0, 3.0, 2001)])
    assert moving.changed(2.0, 1.0, 0.3, 0.0).peak_rates(2.0)[1] == pytest.approx(
        np.abs(rates).max(), rel=1e-6)


@pytest.mark.parametrize("moving", [False, True], ids=["from rest", "interrupting"])
def test_the_shortest_duration_passes_and_a_tenth_of_a_second_less_does_not(
    moving: bool,
) -> None:
    before = FormationReference.constant(0.3, 0.0)
    if moving:
        before = before.changed(0.0, 4.0, 0.5, 1.5)
    change = ReferenceChange(2.0, 0.3, l_m=0.3, phi_rad=-1.0)
    budget = 0.9 * 100.0 * 0.01
    shortest = shortest_duration_s(before, change, [(0.05, 0.1)], budget, 600.0)
    assert shortest is not None and shortest > 0.3
    assert round(shortest * 10) == pytest.approx(shortest * 10, abs=1e-9)  # 0.1 s steps

    def need(duration: float) -> float:
        after = before.changed(2.0, duration, change.l_m, change.phi_rad)
        return required_speed_mps(after, [(0.05, 0.1)], 2.0)

    assert need(shortest) <= budget < need(shortest - 0.1)
    assert shortest_duration_s(before, change, [(2.0, 0.0)], budget, 600.0) is None


def test_the_first_infeasible_scheduled_change_is_named_with_a_duration_that_passes() -> None:
    initial = FormationReference.constant(0.3, 2.0)
    ok = ReferenceChange(1.0, 5.0, l_m=0.4)
    fast = ReferenceChange(3.0, 0.5, phi_rad=-2.0)
    later = ReferenceChange(20.0, 0.2, l_m=0.3)
    budget = WHEEL_MARGIN * 100.0 * 0.01
    assert first_infeasible_change(initial, [ok], [(0.05, 0.0)], budget, 3600.0) is None
    found = first_infeasible_change(initial, [later, fast, ok], [(0.05, 0.0)], budget, 3600.0)
    assert found is not None
    index, need, shortest = found
    assert index == 1 and need > budget and shortest is not None
    fixed = ReferenceChange(3.0, shortest, phi_rad=-2.0)
    assert first_infeasible_change(initial, [ok, fixed], [(0.05, 0.0)], budget, 3600.0) is None
