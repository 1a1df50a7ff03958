"""Tests for robots.controller: the error definition and the linearising formation law."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose

from robots.controller import (
    follower_command,
    formation_error,
    formation_twist,
    place_follower,
    relative_position,
)
from robots.plant import DriveGeometry, integrate_pose, twist_to_wheels
from robots.reference import Blend, FormationReference, ReferenceSample

PI = math.pi

coordinates = st.floats(-2.0, 2.0)
headings = st.floats(-PI, PI)
lookaheads = st.floats(0.01, 0.2)
gains = st.floats(0.1, 5.0)


def _pose(x: float, y: float, theta: float) -> np.ndarray:
    return np.array([x, y, theta], dtype=np.float64)


def _b_matrix(etheta_rad: float, d_m: float) -> np.ndarray:
    """B of MATH.md: z' = A z + B u + f with u = (v_j, w_j)."""
    return np.array(
        [
            [-math.cos(etheta_rad), d_m * math.sin(etheta_rad)],
            [-math.sin(etheta_rad), -d_m * math.cos(etheta_rad)],
        ]
    )


def _error_rate(
    ex: float, ey: float, etheta: float, ref: ReferenceSample, vi: float, wi: float,
    vj: float, wj: float, d: float,
) -> tuple[float, float, float]:
    """MATH.md error dynamics, written out term by term."""
    length, phi = float(ref.l_m), float(ref.phi_rad)
    dl, dphi = float(ref.dl_mps), float(ref.dphi_rad_s)
    lsx, lsy = length * math.cos(phi), length * math.sin(phi)
    dlsx = dl * math.cos(phi) - length * dphi * math.sin(phi)
    dlsy = dl * math.sin(phi) + length * dphi * math.cos(phi)
    dex = dlsx + vi - wi * (lsy - ey) - vj * math.cos(etheta) + d * wj * math.sin(etheta)
    dey = dlsy + wi * (lsx - ex) - vj * math.sin(etheta) - d * wj * math.cos(etheta)
    return dex, dey, wj - wi


def _drift(ref: ReferenceSample, vi: float, wi: float) -> np.ndarray:
    """f of MATH.md: f1 = dl*x/dt + v_i - w_i l*y, f2 = dl*y/dt + w_i l*x."""
    c, s = math.cos(ref.phi_rad), math.sin(ref.phi_rad)
    lsx, lsy = ref.l_m * c, ref.l_m * s
    dlsx = ref.dl_mps * c - ref.l_m * ref.dphi_rad_s * s
    dlsy = ref.dl_mps * s + ref.l_m * ref.dphi_rad_s * c
    return np.array([dlsx + vi - wi * lsy, dlsy + wi * lsx])


@st.composite
def moving_references(draw: st.DrawFn) -> tuple[FormationReference, float]:
    """A reference with both l* and phi* mid-blend at the returned instant."""
    l0 = draw(st.floats(0.1, 1.0))
    phi0 = draw(headings)
    t0, duration = draw(st.floats(0.0, 5.0)), draw(st.floats(0.5, 10.0))
    ref = FormationReference(
        Blend(l0, draw(st.floats(-0.09, 1.0)), t0, duration),
        Blend(phi0, draw(st.floats(-PI, PI)), t0, duration),
    )
    return ref, t0 + duration * draw(st.floats(0.0, 1.0))


@pytest.mark.parametrize(
    ("follower", "leader", "d_m", "expected"),
    [
        ((-0.5, 0.3, 0.0), (0.0, 0.0, 0.0), 0.0, (-0.5, 0.3)),
        ((-0.3, -0.5, PI / 2.0), (0.0, 0.0, PI / 2.0), 0.0, (-0.5, 0.3)),
        ((0.5, 0.3, 0.0), (0.0, 0.0, PI), 0.0, (-0.5, -0.3)),
        ((3.0, 0.0, -PI / 2.0), (2.0, -1.0, -PI / 2.0), 0.0, (-1.0, 1.0)),
        ((1.0, 1.0, 0.0), (1.0, 1.0, 0.0), 0.04, (0.04, 0.0)),
        ((0.0, 0.0, PI / 2.0), (0.0, 0.0, 0.0), 0.04, (0.0, 0.04)),
        ((1.0, 1.5, PI / 2.0), (1.0, 2.0, PI / 2.0), 0.1, (-0.4, 0.0)),
    ],
    ids=[
        "behind on the left, leader heading +x",
        "behind on the left, leader heading +y",
        "behind on the right, leader heading -x",
        "behind on the left, leader heading -y",
        "the controlled point lies d ahead of the axle",
        "the controlled point follows the follower's heading",
        "directly behind",
    ],
)
def test_relative_position_is_in_the_leader_body_frame(
    follower: tuple[float, float, float],
    leader: tuple[float, float, float],
    d_m: float,
    expected: tuple[float, float],
) -> None:
    rel = relative_position(_pose(*follower), _pose(*leader), d_m)
    assert_allclose(rel, expected, rtol=0.0, atol=1e-15)


def test_the_paper_formation_puts_the_follower_behind_on_the_left() -> None:
    ref = ReferenceSample(0.3, math.radians(120.0), 0.0, 0.0)
    follower = place_follower(_pose(0.0, 0.0, 0.0), ref, 0.04)
    rel = relative_position(follower, _pose(0.0, 0.0, 0.0), 0.04)
    assert rel[0] < 0.0 < rel[1]
    assert_allclose(rel, [-0.15, 0.15 * math.sqrt(3.0)], rtol=0.0, atol=1e-15)


def test_the_error_is_desired_minus_actual_with_a_wrapped_heading() -> None:
    # Leader heading -x, so the follower at world (0.4, -0.1) sits at l = (-0.4, 0.1);
    # desired is 0.5 m straight behind, l* = (-0.5, 0).
    ref = ReferenceSample(0.5, PI, 0.0, 0.0)
    err = formation_error(_pose(0.4, -0.1, -3.0), _pose(0.0, 0.0, PI), ref, 0.0)
    assert_allclose(err.ex_m, -0.5 - (-0.4), rtol=0.0, atol=1e-15)
    assert_allclose(err.ey_m, 0.0 - 0.1, rtol=0.0, atol=1e-15)
    assert_allclose(err.etheta_rad, PI - 3.0, rtol=0.0, atol=1e-15)  # -3 - pi, wrapped


@given(etheta=st.floats(-10.0, 10.0), d=st.floats(1e-3, 1.0))
def test_the_input_matrix_has_determinant_d(etheta: float, d: float) -> None:
    assert_allclose(np.linalg.det(_b_matrix(etheta, d)), d, rtol=1e-12)


@settings(max_examples=200)
@given(
    follower=st.tuples(coordinates, coordinates, headings),
    leader=st.tuples(coordinates, coordinates, headings),
    vi=st.floats(-1.0, 1.0),
    wi=st.floats(-2.0, 2.0),
    k=st.tuples(gains, gains),
    d=lookaheads,
    moving=moving_references(),
)
def test_the_law_makes_the_error_dynamics_linear_and_decoupled(
    follower: tuple[float, float, float],
    leader: tuple[float, float, float],
    vi: float,
    wi: float,
    k: tuple[float, float],
    d: float,
    moving: tuple[FormationReference, float],
) -> None:
    reference, t = moving
    ref = reference.sample(t)
    vj, wj, err = formation_twist(_pose(*follower), _pose(*leader), vi, wi, ref, k, d)
    ex, ey, eth = float(err.ex_m), float(err.ey_m), float(err.etheta_rad)
    dex, dey, deth = _error_rate(ex, ey, eth, ref, vi, wi, float(vj), float(wj), d)
    scale = 1.0 + abs(ex) + abs(ey)
    assert_allclose(dex, -k[0] * ex, rtol=0.0, atol=1e-12 * scale * (1 + k[0]))
    assert_allclose(dey, -k[1] * ey, rtol=0.0, atol=1e-12 * scale * (1 + k[1]))
    assert_allclose(deth, float(wj) - wi, rtol=0.0, atol=0.0)
    # The same statement in matrix form: A z + B u + f = -K z.
    a = np.array([[0.0, wi], [-wi, 0.0]])
    z = np.array([ex, ey])
    u = np.array([float(vj), float(wj)])
    zdot = a @ z + _b_matrix(eth, d) @ u + _drift(ref, vi, wi)
    assert_allclose(zdot, [-k[0] * ex, -k[1] * ey], rtol=0.0, atol=1e-12 * scale * (1 + max(k)))


@settings(max_examples=100)
@given(
    follower=st.tuples(coordinates, coordinates, headings),
    leader=st.tuples(coordinates, coordinates, headings),
    vi=st.floats(-1.0, 1.0),
    wi=st.floats(-2.0, 2.0),
    k=st.tuples(gains, gains),
    d=lookaheads,
    moving=moving_references(),
)
def test_differentiating_the_error_along_the_motion_gives_minus_k_times_the_error(
    follower: tuple[float, float, float],
    leader: tuple[float, float, float],
    vi: float,
    wi: float,
    k: tuple[float, float],
    d: float,
    moving: tuple[FormationReference, float],
) -> None:
    # Independent of the error-dynamics formula: move both robots exactly for +-h with
    # their twists, advance the reference, and take central differences of the error.
    reference, t = moving
    pose_f = _pose(*follower)
    pose_l = _pose(*leader)
    vj, wj, err = formation_twist(pose_f, pose_l, vi, wi, reference.sample(t), k, d)
    h = 1e-5

    def error_at(sign: float) -> np.ndarray:
        e = formation_error(
            integrate_pose(pose_f, vj, wj, sign * h),
            integrate_pose(pose_l, vi, wi, sign * h),
            reference.sample(t + sign * h),
            d,
        )
        return np.array([e.ex_m, e.ey_m, e.etheta_rad])

    plus, minus = error_at(1.0), error_at(-1.0)
    rate = (plus - minus) / (2.0 * h)
    rate[2] = math.remainder(plus[2] - minus[2], 2.0 * PI) / (2.0 * h)
    scale = 1.0 + abs(float(vj)) + abs(float(wj))
    assert_allclose(rate[0], -k[0] * float(err.ex_m), rtol=0.0, atol=1e-6 * scale)
    assert_allclose(rate[1], -k[1] * float(err.ey_m), rtol=0.0, atol=1e-6 * scale)
    assert_allclose(rate[2], float(wj) - wi, rtol=0.0, atol=1e-6 * scale)


def test_a_follower_in_formation_behind_a_straight_leader_copies_its_speed() -> None:
    ref = ReferenceSample(0.3, math.radians(120.0), 0.0, 0.0)
    leader = _pose(1.0, -2.0, 0.7)
    follower = place_follower(leader, ref, 0.04)
    vj, wj, err = formation_twist(follower, leader, 0.05, 0.0, ref, (1.0, 1.0), 0.04)
    assert_allclose([err.ex_m, err.ey_m, err.etheta_rad], 0.0, atol=1e-15)
    assert_allclose([vj, wj], [0.05, 0.0], atol=1e-15)


def test_the_paper_initial_command_follows_the_closed_form() -> None:
    # e = (0.1, 0.1, 30 deg), leader straight at 5 cm/s, k = (1, 1), d = 4 cm:
    # P = 0.1 + 0.05, Q = 0.1, v = P cos 30 + Q sin 30, w = (-P sin 30 + Q cos 30) / d.
    ref = ReferenceSample(0.3, math.radians(120.0), 0.0, 0.0)
    leader = _pose(0.0, 0.0, 0.0)
    eth = math.radians(30.0)
    follower = place_follower(leader, ref, 0.04, 0.1, 0.1, eth)
    vj, wj, _ = formation_twist(follower, leader, 0.05, 0.0, ref, (1.0, 1.0), 0.04)
    p, q = 0.15, 0.1
    assert_allclose(vj, p * math.cos(eth) + q * math.sin(eth), rtol=1e-13)
    assert_allclose(wj, (-p * math.sin(eth) + q * math.cos(eth)) / 0.04, rtol=1e-13)


@given(
    leader=st.tuples(coordinates, coordinates, headings),
    l_m=st.floats(0.05, 1.0),
    phi=st.floats(-10.0, 10.0),
    errors=st.tuples(st.floats(-0.5, 0.5), st.floats(-0.5, 0.5), st.floats(-PI, PI)),
    d=lookaheads,
)
def test_place_follower_inverts_formation_error(
    leader: tuple[float, float, float],
    l_m: float,
    phi: float,
    errors: tuple[float, float, float],
    d: float,
) -> None:
    ref = ReferenceSample(l_m, phi, 0.0, 0.0)
    ex, ey, eth = errors
    if eth == -PI:
        eth = PI
    follower = place_follower(_pose(*leader), ref, d, ex, ey, eth)
    err = formation_error(follower, _pose(*leader), ref, d)
    assert_allclose([err.ex_m, err.ey_m], [ex, ey], rtol=0.0, atol=1e-12)
    assert_allclose(math.remainder(float(err.etheta_rad) - eth, 2.0 * PI), 0.0, atol=1e-12)
    assert -PI < follower[2] <= PI


def test_the_law_is_vectorised_over_a_batch_of_followers() -> None:
    rng = np.random.default_rng(20240611)
    n = 7
    followers = np.column_stack([rng.uniform(-1, 1, (n, 2)), rng.uniform(-PI, PI, n)])
    leaders = np.column_stack([rng.uniform(-1, 1, (n, 2)), rng.uniform(-PI, PI, n)])
    vi, wi = rng.uniform(-0.5, 0.5, n), rng.uniform(-1, 1, n)
    ref = ReferenceSample(
        rng.uniform(0.1, 1.0, n), rng.uniform(-PI, PI, n), rng.uniform(-0.1, 0.1, n),
        rng.uniform(-0.5, 0.5, n),
    )
    k = (rng.uniform(0.5, 2.0, n), rng.uniform(0.5, 2.0, n))
    d = rng.uniform(0.02, 0.1, n)
    vj, wj, err = formation_twist(followers, leaders, vi, wi, ref, k, d)
    assert vj.shape == wj.shape == err.ex_m.shape == (n,)
    for i in range(n):
        one = ReferenceSample(ref.l_m[i], ref.phi_rad[i], ref.dl_mps[i], ref.dphi_rad_s[i])  # type: ignore[index]
        v1, w1, _ = formation_twist(
            followers[i], leaders[i], vi[i], wi[i], one, (k[0][i], k[1][i]), d[i]
        )
        assert_allclose([vj[i], wj[i]], [v1, w1], rtol=1e-14, atol=1e-15)


def _paper_case() -> tuple[np.ndarray, np.ndarray, ReferenceSample]:
    ref = ReferenceSample(0.3, math.radians(120.0), 0.0, 0.0)
    leader = _pose(0.0, 0.0, 0.0)
    follower = place_follower(leader, ref, 0.04, 0.1, 0.1, math.radians(30.0))
    return follower, leader, ref


def test_follower_command_below_the_limit_applies_the_law_unchanged() -> None:
    follower, leader, ref = _paper_case()
    geometry = DriveGeometry(0.01, 0.03, 1e4)
    cmd = follower_command(follower, leader, 0.05, 0.0, ref, (1.0, 1.0), 0.04, geometry)
    vj, wj, err = formation_twist(follower, leader, 0.05, 0.0, ref, (1.0, 1.0), 0.04)
    assert not bool(cmd.saturated)
    assert_allclose([cmd.v_mps, cmd.omega_rad_s], [vj, wj], rtol=1e-13)
    assert_allclose([cmd.left_rad_s, cmd.right_rad_s], twist_to_wheels(vj, wj, 0.01, 0.03),
                    rtol=1e-13)
    assert_allclose([cmd.error.ex_m, cmd.error.ey_m, cmd.error.etheta_rad],
                    [err.ex_m, err.ey_m, err.etheta_rad], rtol=0.0, atol=0.0)


def test_follower_command_over_the_limit_slows_down_along_the_same_curve() -> None:
    follower, leader, ref = _paper_case()
    limit = 5.0
    geometry = DriveGeometry(0.01, 0.03, limit)
    cmd = follower_command(follower, leader, 0.05, 0.0, ref, (1.0, 1.0), 0.04, geometry)
    vj, wj, _ = formation_twist(follower, leader, 0.05, 0.0, ref, (1.0, 1.0), 0.04)
    left, right = twist_to_wheels(vj, wj, 0.01, 0.03)
    scale = limit / max(abs(left), abs(right))
    assert scale < 1.0
    assert bool(cmd.saturated)
    assert_allclose(max(abs(cmd.left_rad_s), abs(cmd.right_rad_s)), limit, rtol=1e-13)
    assert_allclose([cmd.v_mps, cmd.omega_rad_s], [scale * vj, scale * wj], rtol=1e-13)
