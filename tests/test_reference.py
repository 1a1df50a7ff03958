"""Tests for robots.reference: minimum-jerk blends, formation references and schedules."""

from __future__ import annotations

import math
import random

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from numpy.testing import assert_allclose

from robots.reference import (
    Blend,
    FormationReference,
    ReferenceChange,
    ReferenceSample,
    ReferenceSchedule,
    min_jerk,
    stack_samples,
)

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
