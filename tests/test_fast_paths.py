"""The float fast paths (the simulator's inner loop, the robot process's tick) equal the
array versions."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from robots.angles import wrap_angle, wrap_angle_float
from robots.controller import formation_twist, law_terms, law_terms_float, twist_from_terms
from robots.plant import (
    DriveGeometry,
    integrate_pose,
    limit_twist,
    saturate_wheels,
    step_pose,
    twist_to_wheels,
    wheels_to_twist,
)
from robots.reference import ReferenceSample

speed = st.floats(-3.0, 3.0)


@given(v=speed, w=st.floats(-60.0, 60.0), limit=st.floats(1.0, 200.0))
def test_limit_twist_equals_the_array_wheel_mapping_and_limit(v: float, w: float,
                                                              limit: float) -> None:
    g = DriveGeometry(0.01, 0.03, limit)
    fv, fw, fl, fr, fsat = limit_twist(v, w, g)
    left, right = twist_to_wheels(np.array([v]), np.array([w]), 0.01, 0.03)
    wheels = saturate_wheels(left, right, limit)
    av, aw = wheels_to_twist(wheels.left_rad_s, wheels.right_rad_s, 0.01, 0.03)
    np.testing.assert_allclose([fv, fw, fl, fr], [av[0], aw[0], wheels.left_rad_s[0],
                                                  wheels.right_rad_s[0]], rtol=1e-12,
                               atol=1e-12)
    assert fsat == bool(wheels.saturated[0])
    assert max(abs(fl), abs(fr)) <= limit * (1 + 1e-12)


@given(st.lists(st.floats(-2.0, 2.0), min_size=12, max_size=12))
def test_the_factored_law_on_floats_equals_the_law_on_arrays(x: list[float]) -> None:
    follower = np.array([x[0], x[1], x[2]])
    leader = np.array([x[3], x[4], x[5]])
    ref = ReferenceSample(0.2 + abs(x[6]), x[7], x[8], x[9])
    v, w, _ = formation_twist(follower, leader, x[10], x[11], ref, (1.3, 0.7), 0.04)
    t = law_terms(follower, leader, ref, (1.3, 0.7), 0.04)
    fv, fw = twist_from_terms(float(t.a1), float(t.b1), float(t.a2), float(t.b2),
                              float(t.cos_e), float(t.sin_e), 0.04, x[10], x[11])
    np.testing.assert_allclose(np.array([fv, fw]), np.array([float(v), float(w)]),
                               rtol=1e-12, atol=1e-12)


@given(st.floats(-1e4, 1e4) | st.sampled_from([math.pi, -math.pi, 3 * math.pi, -math.tau,
                                                0.0, -0.0, 1e-300, math.nextafter(math.pi, 4)]))
def test_wrap_angle_float_equals_wrap_angle(a: float) -> None:
    w = wrap_angle_float(a)
    assert w == float(wrap_angle(a))
    assert -math.pi < w <= math.pi


@given(st.lists(st.floats(-5.0, 5.0), min_size=3, max_size=3), speed,
       st.floats(-60.0, 60.0) | st.sampled_from([0.0, 1e-12, -1e-9]), st.floats(0.0, 2.0))
def test_step_pose_equals_integrate_pose(pose: list[float], v: float, w: float,
                                         dt: float) -> None:
    got = step_pose((pose[0], pose[1], pose[2]), v, w, dt)
    want = integrate_pose(np.array(pose), v, w, dt)
    np.testing.assert_allclose(got[:2], want[:2], rtol=0, atol=1e-12)
    # The heading may land on either side of +-pi by one rounding: compare the wrapped gap.
    assert abs(wrap_angle_float(got[2] - float(want[2]))) <= 1e-12


@given(st.lists(st.floats(-2.0, 2.0), min_size=10, max_size=10))
def test_law_terms_float_equals_law_terms(x: list[float]) -> None:
    follower, leader = (x[0], x[1], x[2]), (x[3], x[4], x[5])
    ref = ReferenceSample(0.2 + abs(x[6]), x[7], x[8], x[9])
    t = law_terms(np.array(follower), np.array(leader), ref, (1.3, 0.7), 0.04)
    f = law_terms_float(follower, leader, ref, (1.3, 0.7), 0.04)
    want = [t.a1, t.b1, t.a2, t.b2, t.cos_e, t.sin_e, t.error.ex_m, t.error.ey_m,
            t.error.etheta_rad]
    np.testing.assert_allclose(list(f), [float(v) for v in want], rtol=1e-12, atol=1e-12)
