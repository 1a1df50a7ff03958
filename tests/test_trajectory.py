"""Tests for robots.trajectory: leader plans as piecewise-constant twists."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from numpy.testing import assert_allclose

from robots.plant import integrate_pose
from robots.trajectory import (
    Segment,
    SegmentPlan,
    circle,
    figure_eight,
    line,
    standstill,
    waypoints,
)

PI = math.pi


def _drive(plan: SegmentPlan, start: np.ndarray, until_s: float) -> list[np.ndarray]:
    """Integrate a plan exactly, segment by segment, using the twist the plan reports at
    each segment's midpoint; returns the pose at the end of every segment."""
    poses = []
    pose = start
    t = 0.0
    while t < until_s - 1e-12:
        for seg in plan.segments:
            v, w = plan.twist_at(t + 0.5 * seg.duration_s)
            assert (v, w) == (seg.v_mps, seg.omega_rad_s)
            pose = integrate_pose(pose, v, w, seg.duration_s)
            poses.append(pose)
            t += seg.duration_s
    return poses


def _assert_same_pose(actual: np.ndarray, expected: np.ndarray, atol: float) -> None:
    assert_allclose(actual[:2], expected[:2], rtol=0.0, atol=atol)
    assert abs(math.remainder(float(actual[2] - expected[2]), 2.0 * PI)) <= atol


@pytest.mark.parametrize("t_s", [0.0, 1.0, 1e6])
def test_a_line_drives_straight_at_its_speed_for_ever(t_s: float) -> None:
    assert line(0.05).twist_at(t_s) == (0.05, 0.0)


@pytest.mark.parametrize(
    "plan", [line(0.05), circle(0.05, 0.5), figure_eight(0.05, 0.5), standstill()],
    ids=["line", "circle", "figure eight", "standstill"],
)
def test_no_plan_moves_before_time_zero(plan: SegmentPlan) -> None:
    assert plan.twist_at(-1e-9) == (0.0, 0.0)


def test_standstill_never_moves() -> None:
    plan = standstill()
    assert plan.period_s == 0.0
    assert [plan.twist_at(t) for t in (0.0, 5.0)] == [(0.0, 0.0), (0.0, 0.0)]


@pytest.mark.parametrize(
    ("speed_mps", "radius_m", "omega_rad_s"),
    [(0.05, 0.5, 0.1), (0.05, -0.5, -0.1), (1.0, 2.0, 0.5), (0.2, -0.1, -2.0)],
    ids=["positive radius turns left", "negative radius turns right", "fast", "tight right"],
)
def test_a_circle_turns_at_speed_over_radius(
    speed_mps: float, radius_m: float, omega_rad_s: float
) -> None:
    v, w = circle(speed_mps, radius_m).twist_at(3.0)
    assert v == speed_mps
    assert_allclose(w, omega_rad_s, rtol=1e-15)


@pytest.mark.parametrize("radius_m", [0.5, -0.5, 2.0])
def test_a_circle_stays_on_its_circle_and_closes_after_one_lap(radius_m: float) -> None:
    plan = circle(0.05, radius_m)
    start = np.array([1.0, -1.0, 0.4])
    # The centre lies |R| to the left of the start heading for R > 0, to the right for R < 0.
    centre = start[:2] + radius_m * np.array([-math.sin(0.4), math.cos(0.4)])
    lap_s = 2.0 * PI * abs(radius_m) / 0.05
    pose = start
    for t in np.linspace(0.0, lap_s, 33)[:-1]:
        v, w = plan.twist_at(float(t))
        pose = integrate_pose(pose, v, w, lap_s / 32)
        assert_allclose(np.hypot(*(pose[:2] - centre)), abs(radius_m), rtol=1e-12)
    _assert_same_pose(pose, start, atol=1e-12)


def test_a_figure_eight_alternates_a_left_and_a_right_loop() -> None:
    speed, radius = 0.05, 0.5
    plan = figure_eight(speed, radius)
    lap_s = 2.0 * PI * radius / speed
    assert plan.repeat
    assert_allclose(plan.period_s, 2.0 * lap_s, rtol=1e-15)
    w = speed / radius
    for t in (0.001 * lap_s, 0.5 * lap_s, 0.999 * lap_s):
        assert plan.twist_at(t) == (speed, w)
        assert plan.twist_at(t + lap_s) == (speed, -w)
        assert plan.twist_at(t + 2.0 * lap_s) == (speed, w)
        assert plan.twist_at(t + 7.0 * lap_s) == (speed, -w)


@pytest.mark.parametrize(("speed_mps", "radius_m"), [(0.05, 0.5), (0.3, 0.2), (1.0, 3.0)])
def test_a_figure_eight_closes_its_loop_after_one_period(speed_mps: float, radius_m: float) -> None:
    plan = figure_eight(speed_mps, radius_m)
    start = np.array([0.0, 0.0, 0.0])
    after_left, after_right = _drive(plan, start, plan.period_s)
    _assert_same_pose(after_left, start, atol=1e-12)
    _assert_same_pose(after_right, start, atol=1e-12)
    half = 0.5 * plan.segments[0].duration_s
    top = integrate_pose(start, *plan.twist_at(0.0), half)
    bottom = integrate_pose(start, *plan.twist_at(plan.period_s - half), -half)
    assert_allclose(top, [0.0, 2.0 * radius_m, PI], rtol=0.0, atol=1e-12)
    assert_allclose(bottom[:2], [0.0, -2.0 * radius_m], rtol=0.0, atol=1e-12)


def test_a_segment_plan_switches_at_segment_ends_and_stops_after_the_last() -> None:
    plan = SegmentPlan((Segment(1.0, 0.1, 0.0), Segment(2.0, 0.0, 0.5)))
    assert plan.period_s == 3.0
    assert plan.twist_at(0.999) == (0.1, 0.0)
    assert plan.twist_at(1.0) == (0.0, 0.5)
    assert plan.twist_at(2.999) == (0.0, 0.5)
    assert plan.twist_at(3.0) == (0.0, 0.0)
    repeating = SegmentPlan(plan.segments, repeat=True)
    assert repeating.twist_at(3.0) == (0.1, 0.0)
    assert repeating.twist_at(4.5) == (0.0, 0.5)


def _reach_every_waypoint(
    start: tuple[float, float, float],
    points: list[tuple[float, float]],
    speed: float,
    turn_rate: float,
    repeat: bool,
) -> None:
    plan = waypoints(start, points, speed, turn_rate, repeat)
    pose = np.array(start)
    reached: list[np.ndarray] = []
    t = 0.0
    for seg in plan.segments:
        v, w = seg.v_mps, seg.omega_rad_s
        if seg.duration_s > 1e-9 * max(1.0, t):
            # A segment too short to show in the accumulated time cannot be sampled.
            assert plan.twist_at(t + 0.5 * seg.duration_s) == (v, w)
        if v == 0.0:
            assert abs(w) == turn_rate  # turning on the spot
            assert abs(w) * seg.duration_s <= PI + 1e-12  # the short way round
        else:
            assert (v, w) == (speed, 0.0)
        pose = integrate_pose(pose, v, w, seg.duration_s)
        if v != 0.0:
            reached.append(pose[:2])
        t += seg.duration_s
    targets = [p for i, p in enumerate(points) if p != (points[i - 1] if i else start[:2])]
    if repeat and targets and targets[-1] != start[:2]:
        targets.append(start[:2])
    assert len(reached) == len(targets)
    for got, want in zip(reached, targets, strict=True):
        assert_allclose(got, want, rtol=0.0, atol=1e-9)
    if repeat and plan.segments:
        _assert_same_pose(pose, np.array(start), atol=1e-9)
        first = plan.segments[0]
        if first.duration_s > 1e-9 * plan.period_s:
            assert plan.twist_at(plan.period_s + 0.5 * first.duration_s) == (
                first.v_mps, first.omega_rad_s,
            )
    else:
        assert plan.twist_at(plan.period_s + 1.0) == (0.0, 0.0)


@pytest.mark.parametrize("repeat", [False, True])
@pytest.mark.parametrize(
    ("start", "points"),
    [
        ((0.0, 0.0, 0.0), [(1.0, 0.0), (1.0, 1.0), (0.0, 1.0)]),
        ((0.0, 0.0, PI / 2.0), [(-1.0, 0.0)]),
        ((0.5, -0.5, -3.0), [(0.5, 0.5), (0.5, 0.5), (-2.0, -1.0), (3.0, 3.0)]),
        ((0.0, 0.0, 0.0), [(-1.0, 0.0), (0.0, 0.0)]),
    ],
    ids=["square", "turn left a quarter", "with a repeated point", "out and back"],
)
def test_waypoints_reach_each_point(
    start: tuple[float, float, float], points: list[tuple[float, float]], repeat: bool
) -> None:
    _reach_every_waypoint(start, points, 0.05, 0.5, repeat)


def test_waypoints_turn_towards_the_point_the_short_way() -> None:
    plan = waypoints((0.0, 0.0, 0.0), [(0.0, -1.0)], 0.1, 0.5)
    turn, drive = plan.segments
    assert turn.v_mps == 0.0
    assert turn.omega_rad_s == -0.5  # a right turn of 90 degrees
    assert_allclose(turn.duration_s, (PI / 2.0) / 0.5, rtol=1e-15)
    assert drive == Segment(10.0, 0.1, 0.0)


def test_waypoints_straight_ahead_need_no_turn() -> None:
    plan = waypoints((0.0, 0.0, 0.0), [(2.0, 0.0)], 0.5, 1.0)
    assert plan.segments == (Segment(4.0, 0.5, 0.0),)


points_m = st.tuples(st.floats(-5.0, 5.0), st.floats(-5.0, 5.0))


@given(
    start=st.tuples(st.floats(-5.0, 5.0), st.floats(-5.0, 5.0), st.floats(-PI, PI)),
    points=st.lists(points_m, min_size=1, max_size=6),
    speed=st.floats(0.01, 2.0),
    turn_rate=st.floats(0.1, 3.0),
    repeat=st.booleans(),
)
def test_any_waypoint_list_is_reached_point_by_point(
    start: tuple[float, float, float],
    points: list[tuple[float, float]],
    speed: float,
    turn_rate: float,
    repeat: bool,
) -> None:
    _reach_every_waypoint(start, points, speed, turn_rate, repeat)
