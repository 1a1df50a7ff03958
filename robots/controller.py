"""Leader-follower formation law by input-output linearisation (../shared/MATH.md).

All functions are element-wise over a leading batch of robots: a pose is ``(..., 3)``
= ``[x_m, y_m, theta_rad]`` (axle centre, world frame), scalars are ``(...)``. The
follower's controlled point is its look-ahead point ``p + d h(theta)``; errors are in
the leader's body frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from robots.angles import wrap_angle, wrap_angle_float
from robots.plant import DriveGeometry, saturate_wheels, twist_to_wheels, wheels_to_twist
from robots.reference import ReferenceSample

FloatOrArray = float | NDArray[np.float64]

__all__ = [
    "ErrorTerms",
    "FollowerCommand",
    "LawTerms",
    "ScalarLawTerms",
    "follower_command",
    "formation_error",
    "formation_twist",
    "law_terms",
    "law_terms_float",
    "place_follower",
    "relative_position",
    "twist_from_terms",
]

Array = NDArray[np.float64]


@dataclass(frozen=True)
class ErrorTerms:
    """A follower's formation errors: e^x, e^y (leader body frame, m) and
    e^theta = theta_j - theta_i (rad), each ``(...)`` over the batch of robots."""

    ex_m: Array
    ey_m: Array
    etheta_rad: Array


@dataclass(frozen=True)
class FollowerCommand:
    """A follower's command after the wheel limit, and the error it was computed from.

    ``v_mps``/``omega_rad_s`` are the twist actually applied, i.e. recomputed from the
    saturated wheel speeds.
    """

    v_mps: Array
    omega_rad_s: Array
    left_rad_s: Array
    right_rad_s: Array
    saturated: NDArray[np.bool_]
    error: ErrorTerms


def relative_position(follower_pose: Array, leader_pose: Array, lookahead_m: ArrayLike) -> Array:
    """l = R(theta_i)^T (p_j + d h(theta_j) - p_i): ``(..., 2)`` = ``[l^x, l^y]``."""
    d = np.asarray(lookahead_m, dtype=np.float64)
    dx = follower_pose[..., 0] + d * np.cos(follower_pose[..., 2]) - leader_pose[..., 0]
    dy = follower_pose[..., 1] + d * np.sin(follower_pose[..., 2]) - leader_pose[..., 1]
    c, s = np.cos(leader_pose[..., 2]), np.sin(leader_pose[..., 2])
    return np.stack((dx * c + dy * s, -dx * s + dy * c), axis=-1)


def formation_error(
    follower_pose: Array, leader_pose: Array, reference: ReferenceSample, lookahead_m: ArrayLike
) -> ErrorTerms:
    """e = l* - l in the leader frame, and the heading error wrapped into (-pi, pi]."""
    rel = relative_position(follower_pose, leader_pose, lookahead_m)
    lsx = reference.l_m * np.cos(reference.phi_rad)
    lsy = reference.l_m * np.sin(reference.phi_rad)
    return ErrorTerms(
        ex_m=lsx - rel[..., 0],
        ey_m=lsy - rel[..., 1],
        etheta_rad=wrap_angle(follower_pose[..., 2] - leader_pose[..., 2]),
    )


@dataclass(frozen=True)
class LawTerms:
    """The law with the leader's twist factored out: P = a1 + v_i + w_i b1 and
    Q = a2 + w_i b2, where a1 = k1 e^x + dl*^x/dt, b1 = e^y - l*^y, a2 = k2 e^y + dl*^y/dt,
    b2 = l*^x - e^x. Everything here depends on poses and the reference only, so a whole
    fleet's terms are computed at once and only the cheap rest follows the chain."""

    a1: Array
    b1: Array
    a2: Array
    b2: Array
    cos_e: Array
    sin_e: Array
    lookahead_m: Array
    error: ErrorTerms


def law_terms(
    follower_pose: Array,
    leader_pose: Array,
    reference: ReferenceSample,
    gains_per_s: tuple[ArrayLike, ArrayLike],
    lookahead_m: ArrayLike,
) -> LawTerms:
    """The parts of the law that do not depend on the leader's twist (see ``LawTerms``)."""
    k1 = np.asarray(gains_per_s[0], dtype=np.float64)
    k2 = np.asarray(gains_per_s[1], dtype=np.float64)
    d = np.asarray(lookahead_m, dtype=np.float64)
    err = formation_error(follower_pose, leader_pose, reference, d)
    cphi, sphi = np.cos(reference.phi_rad), np.sin(reference.phi_rad)
    lsx, lsy = reference.l_m * cphi, reference.l_m * sphi
    dlsx = reference.dl_mps * cphi - reference.l_m * reference.dphi_rad_s * sphi
    dlsy = reference.dl_mps * sphi + reference.l_m * reference.dphi_rad_s * cphi
    return LawTerms(
        a1=k1 * err.ex_m + dlsx, b1=err.ey_m - lsy, a2=k2 * err.ey_m + dlsy, b2=lsx - err.ex_m,
        cos_e=np.cos(err.etheta_rad), sin_e=np.sin(err.etheta_rad), lookahead_m=d, error=err,
    )


class ScalarLawTerms(NamedTuple):
    """``LawTerms`` of one follower in plain floats, with its errors."""

    a1: float
    b1: float
    a2: float
    b2: float
    cos_e: float
    sin_e: float
    ex_m: float
    ey_m: float
    etheta_rad: float


def law_terms_float(
    follower_pose: tuple[float, float, float],
    leader_pose: tuple[float, float, float],
    reference: ReferenceSample,
    gains_per_s: tuple[float, float],
    lookahead_m: float,
) -> ScalarLawTerms:
    """``law_terms`` of one follower in plain floats, step for step the same arithmetic
    (``relative_position`` and ``formation_error`` included), for the robot process's tick,
    where numpy's per-call cost on single numbers would dominate (equal to it, tested)."""
    xf, yf, thf = follower_pose
    xl, yl, thl = leader_pose
    d = lookahead_m
    dx = xf + d * math.cos(thf) - xl
    dy = yf + d * math.sin(thf) - yl
    c, s = math.cos(thl), math.sin(thl)
    l_m, phi = float(reference.l_m), float(reference.phi_rad)
    dl, dphi = float(reference.dl_mps), float(reference.dphi_rad_s)
    cphi, sphi = math.cos(phi), math.sin(phi)
    lsx, lsy = l_m * cphi, l_m * sphi
    ex = lsx - (dx * c + dy * s)
    ey = lsy - (-dx * s + dy * c)
    eth = wrap_angle_float(thf - thl)
    return ScalarLawTerms(
        a1=gains_per_s[0] * ex + (dl * cphi - l_m * dphi * sphi), b1=ey - lsy,
        a2=gains_per_s[1] * ey + (dl * sphi + l_m * dphi * cphi), b2=lsx - ex,
        cos_e=math.cos(eth), sin_e=math.sin(eth), ex_m=ex, ey_m=ey, etheta_rad=eth,
    )


def twist_from_terms(
    a1: FloatOrArray, b1: FloatOrArray, a2: FloatOrArray, b2: FloatOrArray,
    cos_e: FloatOrArray, sin_e: FloatOrArray, lookahead_m: FloatOrArray,
    leader_v_mps: FloatOrArray, leader_omega_rad_s: FloatOrArray,
) -> tuple[FloatOrArray, FloatOrArray]:
    """(v_j, w_j) from the terms and the leader's twist; plain arithmetic, so it runs on
    floats as well as on arrays."""
    p = a1 + leader_v_mps + leader_omega_rad_s * b1
    q = a2 + leader_omega_rad_s * b2
    return p * cos_e + q * sin_e, (-p * sin_e + q * cos_e) / lookahead_m


def formation_twist(
    follower_pose: Array,
    leader_pose: Array,
    leader_v_mps: ArrayLike,
    leader_omega_rad_s: ArrayLike,
    reference: ReferenceSample,
    gains_per_s: tuple[ArrayLike, ArrayLike],
    lookahead_m: ArrayLike,
) -> tuple[Array, Array, ErrorTerms]:
    """The linearising law: the (v_j, w_j) that make de^x/dt = -k1 e^x, de^y/dt = -k2 e^y.

    P = k1 e^x + w_i e^y + f1, Q = k2 e^y - w_i e^x + f2 with
    f1 = dl*^x/dt + v_i - w_i l*^y, f2 = dl*^y/dt + w_i l*^x; then
    v_j = P cos e^theta + Q sin e^theta, w_j = (-P sin e^theta + Q cos e^theta)/d.
    """
    t = law_terms(follower_pose, leader_pose, reference, gains_per_s, lookahead_m)
    v, w = twist_from_terms(
        t.a1, t.b1, t.a2, t.b2, t.cos_e, t.sin_e, t.lookahead_m,
        np.asarray(leader_v_mps, dtype=np.float64),
        np.asarray(leader_omega_rad_s, dtype=np.float64),
    )
    return np.asarray(v), np.asarray(w), t.error


def follower_command(
    follower_pose: Array,
    leader_pose: Array,
    leader_v_mps: ArrayLike,
    leader_omega_rad_s: ArrayLike,
    reference: ReferenceSample,
    gains_per_s: tuple[ArrayLike, ArrayLike],
    lookahead_m: ArrayLike,
    geometry: DriveGeometry,
) -> FollowerCommand:
    """The law followed by the wheel mapping and the wheel limit (common scale factor)."""
    v, w, err = formation_twist(
        follower_pose, leader_pose, leader_v_mps, leader_omega_rad_s, reference, gains_per_s,
        lookahead_m,
    )
    left, right = twist_to_wheels(v, w, geometry.wheel_radius_m, geometry.half_axle_m)
    wheels = saturate_wheels(left, right, geometry.max_wheel_speed_rad_s)
    v_out, w_out = wheels_to_twist(
        wheels.left_rad_s, wheels.right_rad_s, geometry.wheel_radius_m, geometry.half_axle_m
    )
    return FollowerCommand(v_out, w_out, wheels.left_rad_s, wheels.right_rad_s, wheels.saturated,
                           err)


def place_follower(
    leader_pose: Array,
    reference: ReferenceSample,
    lookahead_m: ArrayLike,
    ex_m: ArrayLike = 0.0,
    ey_m: ArrayLike = 0.0,
    etheta_rad: ArrayLike = 0.0,
) -> Array:
    """The follower pose whose errors against ``leader_pose`` are exactly (ex, ey, etheta).

    Inverts ``formation_error``: theta_j = theta_i + e^theta, l = l* - e, and
    p_j = p_i + R(theta_i) l - d h(theta_j). Returns ``(..., 3)``.
    """
    d = np.asarray(lookahead_m, dtype=np.float64)
    lx = reference.l_m * np.cos(reference.phi_rad) - np.asarray(ex_m, dtype=np.float64)
    ly = reference.l_m * np.sin(reference.phi_rad) - np.asarray(ey_m, dtype=np.float64)
    thi = leader_pose[..., 2]
    thj = thi + np.asarray(etheta_rad, dtype=np.float64)
    c, s = np.cos(thi), np.sin(thi)
    x = leader_pose[..., 0] + c * lx - s * ly - d * np.cos(thj)
    y = leader_pose[..., 1] + s * lx + c * ly - d * np.sin(thj)
    return np.stack((x, y, wrap_angle(thj)), axis=-1)
