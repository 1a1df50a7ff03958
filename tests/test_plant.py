"""Tests for robots.plant: wheel mapping, wheel limit and exact constant-twist integration."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from numpy.testing import assert_allclose, assert_array_equal

from robots.plant import (
    integrate_pose,
    pose_rate,
    saturate_wheels,
    twist_to_wheels,
    wheels_to_twist,
)

PI = math.pi
PAPER_R_M = 0.01
PAPER_D_M = 0.03


def _arc(
    pose: tuple[float, float, float], v_mps: float, omega_rad_s: float, t_s: float
) -> np.ndarray:
    """The analytic circle solution of x' = v cos th, y' = v sin th, th' = w (w != 0)."""
    x0, y0, th0 = pose
    th = th0 + omega_rad_s * t_s
    rho = v_mps / omega_rad_s
    return np.array(
        [
            x0 + rho * (math.sin(th) - math.sin(th0)),
            y0 - rho * (math.cos(th) - math.cos(th0)),
            math.remainder(th, 2.0 * PI),
        ]
    )


def _assert_same_pose(actual: np.ndarray, expected: np.ndarray, atol: float) -> None:
    assert_allclose(actual[..., :2], expected[..., :2], rtol=0.0, atol=atol)
    heading_gap = np.remainder(actual[..., 2] - expected[..., 2] + PI, 2.0 * PI) - PI
    assert_allclose(heading_gap, 0.0, rtol=0.0, atol=atol)


@pytest.mark.parametrize(
    ("pose", "v_mps", "omega_rad_s", "dt_s"),
    [
        ((0.0, 0.0, 0.0), 1.0, 1.0, 0.5),
        ((0.0, 0.0, 0.0), 1.0, 1.0, 2.0 * PI),
        ((1.0, -2.0, 0.3), 0.05, 0.1, 0.02),
        ((1.0, -2.0, 0.3), 0.05, -0.1, 3.0),
        ((-0.5, 0.7, 2.9), -0.2, 0.8, 1.5),
        ((0.0, 0.0, -3.0), 0.3, -2.5, 10.0),
        ((2.0, 2.0, PI), 1.0, 1e-3, 1.0),
        ((2.0, 2.0, 1.0), 1.0, 10.0, 0.01),
    ],
)
def test_a_constant_twist_follows_the_analytic_circle(
    pose: tuple[float, float, float], v_mps: float, omega_rad_s: float, dt_s: float
) -> None:
    out = integrate_pose(np.array(pose), v_mps, omega_rad_s, dt_s)
    _assert_same_pose(out, _arc(pose, v_mps, omega_rad_s, dt_s), atol=1e-12)


@pytest.mark.parametrize("omega_rad_s", [1e-6, -1e-6, 1e-9, -1e-9, 1e-12, 1e-300])
@pytest.mark.parametrize("pose", [(0.0, 0.0, 0.0), (1.0, -1.0, 2.0), (0.0, 3.0, -PI / 2.0)])
def test_a_vanishing_turn_rate_is_the_circle_s_straight_limit(
    omega_rad_s: float, pose: tuple[float, float, float]
) -> None:
    # Taylor series of the circle solution in w; the omitted terms are O(v w^3 t^4).
    v, t = 0.7, 2.0
    x0, y0, th0 = pose
    c, s = math.cos(th0), math.sin(th0)
    first = 0.5 * omega_rad_s * t * t
    second = omega_rad_s**2 * t**3 / 6.0
    expected = np.array(
        [
            x0 + v * (t * c - first * s - second * c),
            y0 + v * (t * s + first * c - second * s),
            th0 + omega_rad_s * t,
        ]
    )
    out = integrate_pose(np.array(pose), v, omega_rad_s, t)
    _assert_same_pose(out, expected, atol=1e-13)


@pytest.mark.parametrize(
    ("pose", "v_mps", "dt_s"),
    [((0.0, 0.0, 0.0), 1.0, 1.0), ((1.0, 2.0, 0.4), 0.05, 3.0), ((1.0, 2.0, -2.0), -0.3, 2.0)],
)
def test_zero_turn_rate_drives_straight_along_the_heading(
    pose: tuple[float, float, float], v_mps: float, dt_s: float
) -> None:
    x0, y0, th0 = pose
    out = integrate_pose(np.array(pose), v_mps, 0.0, dt_s)
    expected = np.array(
        [x0 + v_mps * dt_s * math.cos(th0), y0 + v_mps * dt_s * math.sin(th0), th0]
    )
    assert_allclose(out, expected, rtol=0.0, atol=1e-15)


@pytest.mark.parametrize(("omega_rad_s", "dt_s"), [(1.0, 0.5), (-2.0, 1.0), (0.3, 30.0)])
def test_zero_speed_turns_on_the_spot(omega_rad_s: float, dt_s: float) -> None:
    pose = np.array([0.4, -0.2, 1.0])
    out = integrate_pose(pose, 0.0, omega_rad_s, dt_s)
    assert_array_equal(out[:2], pose[:2])
    assert_allclose(out[2], math.remainder(1.0 + omega_rad_s * dt_s, 2.0 * PI), atol=1e-12)


def test_the_integrated_heading_is_wrapped_into_the_half_open_interval() -> None:
    out = integrate_pose(np.array([0.0, 0.0, 3.0]), 0.0, 1.0, 1.0)
    assert -PI < out[2] <= PI
    assert_allclose(out[2], 4.0 - 2.0 * PI, atol=1e-15)


@pytest.mark.parametrize(
    ("heading_rad", "direction"),
    [(0.0, (1.0, 0.0)), (PI / 2.0, (0.0, 1.0)), (PI, (-1.0, 0.0)), (-PI / 2.0, (0.0, -1.0))],
    ids=["heading 0 drives +x", "heading pi/2 drives +y", "heading pi drives -x",
         "heading -pi/2 drives -y"],
)
def test_heading_conventions(heading_rad: float, direction: tuple[float, float]) -> None:
    out = integrate_pose(np.array([0.0, 0.0, heading_rad]), 2.0, 0.0, 0.5)
    assert_allclose(out[:2], direction, rtol=0.0, atol=1e-15)
    rate = pose_rate(np.array([0.0, 0.0, heading_rad]), 2.0, 0.0)
    assert_allclose(rate, [2.0 * direction[0], 2.0 * direction[1], 0.0], rtol=0.0, atol=1e-15)


def test_positive_turn_rate_turns_left_counter_clockwise() -> None:
    out = integrate_pose(np.array([0.0, 0.0, 0.0]), 1.0, 1.0, 0.1)
    assert out[1] > 0.0  # the robot curves to its left (+y when heading +x)
    assert out[2] > 0.0  # and its heading grows counter-clockwise
    right = integrate_pose(np.array([0.0, 0.0, 0.0]), 1.0, -1.0, 0.1)
    assert right[1] < 0.0
    assert right[2] < 0.0


def test_positive_turn_rate_drives_the_right_wheel_faster() -> None:
    left, right = twist_to_wheels(0.0, 1.0, PAPER_R_M, PAPER_D_M)
    assert right > 0.0 > left


@given(
    x=st.floats(-10.0, 10.0),
    y=st.floats(-10.0, 10.0),
    theta=st.floats(-PI, PI),
    v=st.floats(-2.0, 2.0),
    omega=st.floats(-5.0, 5.0),
    dt=st.floats(0.0, 5.0),
    steps=st.integers(1, 200),
)
def test_many_small_steps_of_one_twist_equal_one_big_step(
    x: float, y: float, theta: float, v: float, omega: float, dt: float, steps: int
) -> None:
    start = np.array([x, y, theta])
    pose = start
    for _ in range(steps):
        pose = integrate_pose(pose, v, omega, dt / steps)
    _assert_same_pose(pose, integrate_pose(start, v, omega, dt), atol=1e-10)


@given(
    theta=st.floats(-PI, PI),
    v=st.floats(-2.0, 2.0),
    omega=st.floats(-5.0, 5.0),
    dt=st.floats(1e-3, 5.0),
)
def test_a_step_backwards_in_time_undoes_the_step(
    theta: float, v: float, omega: float, dt: float
) -> None:
    start = np.array([0.3, -0.1, theta])
    back = integrate_pose(integrate_pose(start, v, omega, dt), v, omega, -dt)
    _assert_same_pose(back, start, atol=1e-12)


def test_integration_is_vectorised_over_a_batch_of_robots() -> None:
    poses = np.array([[0.0, 0.0, 0.0], [1.0, 1.0, 1.0], [-1.0, 2.0, -2.0]])
    v = np.array([1.0, 0.5, -0.2])
    w = np.array([0.0, 1.0, -0.7])
    out = integrate_pose(poses, v, w, 0.8)
    assert out.shape == (3, 3)
    for i in range(3):
        assert_allclose(out[i], integrate_pose(poses[i], v[i], w[i], 0.8), rtol=0.0, atol=0.0)


def test_the_pose_rate_is_the_unicycle_field() -> None:
    poses = np.array([[0.0, 0.0, 0.3], [5.0, -1.0, -2.0]])
    rate = pose_rate(poses, np.array([0.5, 2.0]), np.array([0.1, -0.4]))
    expected = np.array(
        [
            [0.5 * math.cos(0.3), 0.5 * math.sin(0.3), 0.1],
            [2.0 * math.cos(-2.0), 2.0 * math.sin(-2.0), -0.4],
        ]
    )
    assert_allclose(rate, expected, rtol=0.0, atol=1e-15)


def test_the_pose_rate_is_the_derivative_of_the_exact_step() -> None:
    pose = np.array([0.2, 0.4, 0.9])
    v, w, h = 0.3, -1.2, 1e-5
    numeric = (integrate_pose(pose, v, w, h) - integrate_pose(pose, v, w, -h)) / (2.0 * h)
    assert_allclose(numeric, pose_rate(pose, v, w), rtol=0.0, atol=1e-9)


@pytest.mark.parametrize(
    ("v_mps", "omega_rad_s", "left_rad_s", "right_rad_s"),
    [
        (0.05, 0.0, 5.0, 5.0),
        (0.0, 1.0, -3.0, 3.0),
        (0.0, -1.0, 3.0, -3.0),
        (0.1, 2.0, 4.0, 16.0),
        (-0.1, 0.5, -11.5, -8.5),
    ],
)
def test_twists_map_to_the_paper_wheel_speeds(
    v_mps: float, omega_rad_s: float, left_rad_s: float, right_rad_s: float
) -> None:
    # phi_R = (v + D w) / r, phi_L = (v - D w) / r with r = 1 cm, D = 3 cm.
    left, right = twist_to_wheels(v_mps, omega_rad_s, PAPER_R_M, PAPER_D_M)
    assert_allclose([left, right], [left_rad_s, right_rad_s], rtol=1e-12, atol=1e-12)
    v, w = wheels_to_twist(left_rad_s, right_rad_s, PAPER_R_M, PAPER_D_M)
    assert_allclose([v, w], [v_mps, omega_rad_s], rtol=1e-12, atol=1e-12)


@given(
    v=st.floats(-5.0, 5.0),
    omega=st.floats(-50.0, 50.0),
    r=st.floats(1e-3, 0.5),
    half_axle=st.floats(1e-3, 0.5),
)
def test_twist_to_wheels_to_twist_round_trips(
    v: float, omega: float, r: float, half_axle: float
) -> None:
    left, right = twist_to_wheels(v, omega, r, half_axle)
    v_back, w_back = wheels_to_twist(left, right, r, half_axle)
    assert_allclose([v_back, w_back], [v, omega], rtol=1e-12, atol=1e-12)


@given(
    left=st.floats(-1e3, 1e3),
    right=st.floats(-1e3, 1e3),
    r=st.floats(1e-3, 0.5),
    half_axle=st.floats(1e-3, 0.5),
)
def test_wheels_to_twist_to_wheels_round_trips(
    left: float, right: float, r: float, half_axle: float
) -> None:
    v, w = wheels_to_twist(left, right, r, half_axle)
    back = twist_to_wheels(v, w, r, half_axle)
    assert_allclose(back, [left, right], rtol=1e-12, atol=1e-9)


@pytest.mark.parametrize(
    ("left", "right", "limit", "scale"),
    [
        (20.0, 10.0, 10.0, 0.5),
        (-30.0, 15.0, 10.0, 1.0 / 3.0),
        (5.0, -40.0, 8.0, 0.2),
        (-12.0, -12.0, 3.0, 0.25),
    ],
)
def test_wheels_over_the_limit_are_scaled_by_one_common_factor(
    left: float, right: float, limit: float, scale: float
) -> None:
    wheels = saturate_wheels(left, right, limit)
    assert bool(wheels.saturated)
    assert_allclose([wheels.left_rad_s, wheels.right_rad_s], [scale * left, scale * right],
                    rtol=1e-14)
    assert_allclose(max(abs(wheels.left_rad_s), abs(wheels.right_rad_s)), limit, rtol=1e-14)


@pytest.mark.parametrize(
    ("left", "right", "limit"),
    [(5.0, -7.0, 10.0), (10.0, 10.0, 10.0), (0.0, 0.0, 1.0), (-10.0, 3.0, 10.0)],
)
def test_wheels_within_the_limit_are_left_untouched(
    left: float, right: float, limit: float
) -> None:
    wheels = saturate_wheels(left, right, limit)
    assert not bool(wheels.saturated)
    assert float(wheels.left_rad_s) == left
    assert float(wheels.right_rad_s) == right


@given(
    v=st.floats(-2.0, 2.0),
    omega=st.floats(-50.0, 50.0),
    limit=st.floats(1.0, 100.0),
)
def test_saturation_keeps_the_path_curvature(v: float, omega: float, limit: float) -> None:
    left, right = twist_to_wheels(v, omega, PAPER_R_M, PAPER_D_M)
    wheels = saturate_wheels(left, right, limit)
    v_out, w_out = wheels_to_twist(wheels.left_rad_s, wheels.right_rad_s, PAPER_R_M, PAPER_D_M)
    peak = max(abs(float(left)), abs(float(right)))
    assert bool(wheels.saturated) == (peak > limit)
    assert np.maximum(np.abs(wheels.left_rad_s), np.abs(wheels.right_rad_s)) <= limit * (
        1.0 + 1e-12
    )
    scale = min(1.0, limit / peak) if peak > 0.0 else 1.0
    # The same factor on both wheels scales v and w alike, so w / v (curvature) holds.
    assert_allclose([v_out, w_out], [scale * v, scale * omega], rtol=1e-12, atol=1e-12)


def test_saturation_is_element_wise_over_a_batch() -> None:
    left = np.array([1.0, 30.0, -5.0])
    right = np.array([2.0, 10.0, -20.0])
    wheels = saturate_wheels(left, right, np.array([10.0, 10.0, 4.0]))
    assert_array_equal(wheels.saturated, [False, True, True])
    assert_allclose(wheels.left_rad_s, [1.0, 10.0, -1.0], rtol=1e-14)
    assert_allclose(wheels.right_rad_s, [2.0, 10.0 / 3.0, -4.0], rtol=1e-14)
