"""Differential-drive plant: wheel-speed kinematics integrated exactly over a step.

Vector layout used throughout: a pose is ``(..., 3)`` = ``[x_m, y_m, theta_rad]`` of
the axle centre in the world frame, heading measured from +x towards +y. A twist is
forward speed ``v_mps`` and turn rate ``omega_rad_s``; wheel speeds are
``(left_rad_s, right_rad_s)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from robots.angles import wrap_angle, wrap_angle_float

__all__ = [
    "DriveGeometry",
    "Wheels",
    "integrate_pose",
    "limit_twist",
    "pose_rate",
    "saturate_wheels",
    "step_pose",
    "twist_to_wheels",
    "wheels_to_twist",
]

Array = NDArray[np.float64]


@dataclass(frozen=True)
class DriveGeometry:
    """Wheel geometry of one robot (paper: r = 1 cm, D = 3 cm)."""

    wheel_radius_m: float
    half_axle_m: float
    max_wheel_speed_rad_s: float


@dataclass(frozen=True)
class Wheels:
    """Wheel speeds after saturation and whether the limit scaled them down."""

    left_rad_s: Array
    right_rad_s: Array
    saturated: NDArray[np.bool_]


def twist_to_wheels(
    v_mps: ArrayLike, omega_rad_s: ArrayLike, wheel_radius_m: ArrayLike, half_axle_m: ArrayLike
) -> tuple[Array, Array]:
    """Map a twist to (left, right) wheel speeds: phi_R = (v + D w)/r, phi_L = (v - D w)/r."""
    v = np.asarray(v_mps, dtype=np.float64)
    w = np.asarray(omega_rad_s, dtype=np.float64)
    r = np.asarray(wheel_radius_m, dtype=np.float64)
    half = np.asarray(half_axle_m, dtype=np.float64)
    return (v - half * w) / r, (v + half * w) / r


def wheels_to_twist(
    left_rad_s: ArrayLike, right_rad_s: ArrayLike, wheel_radius_m: ArrayLike, half_axle_m: ArrayLike
) -> tuple[Array, Array]:
    """Map (left, right) wheel speeds to a twist: v = r(R+L)/2, w = r(R-L)/(2D)."""
    left = np.asarray(left_rad_s, dtype=np.float64)
    right = np.asarray(right_rad_s, dtype=np.float64)
    r = np.asarray(wheel_radius_m, dtype=np.float64)
    half = np.asarray(half_axle_m, dtype=np.float64)
    return r * (right + left) / 2.0, r * (right - left) / (2.0 * half)


def saturate_wheels(
    left_rad_s: ArrayLike, right_rad_s: ArrayLike, max_wheel_speed_rad_s: ArrayLike
) -> Wheels:
    """Scale both wheels by one factor so that neither exceeds the limit.

    A common factor keeps the ratio of the wheels, hence the path curvature; only the
    speed along the path drops. Inputs broadcast against each other.
    """
    left = np.asarray(left_rad_s, dtype=np.float64)
    right = np.asarray(right_rad_s, dtype=np.float64)
    limit = np.asarray(max_wheel_speed_rad_s, dtype=np.float64)
    peak = np.maximum(np.abs(left), np.abs(right))
    saturated = peak > limit
    scale = np.where(saturated, limit / np.where(saturated, peak, 1.0), 1.0)
    return Wheels(left * scale, right * scale, saturated)


def limit_twist(
    v_mps: float, omega_rad_s: float, geometry: DriveGeometry
) -> tuple[float, float, float, float, bool]:
    """One robot's ``twist_to_wheels``, ``saturate_wheels`` and ``wheels_to_twist`` in plain
    floats, for the simulator's inner loop (equal to the array versions; tested).

    Returns (v_mps, omega_rad_s, left_rad_s, right_rad_s, saturated) after the limit.
    """
    r, half, limit = geometry.wheel_radius_m, geometry.half_axle_m, geometry.max_wheel_speed_rad_s
    left = (v_mps - half * omega_rad_s) / r
    right = (v_mps + half * omega_rad_s) / r
    peak = max(abs(left), abs(right))
    if peak <= limit:
        return v_mps, omega_rad_s, left, right, False
    scale = limit / peak
    left, right = left * scale, right * scale
    return r * (right + left) / 2.0, r * (right - left) / (2.0 * half), left, right, True


def pose_rate(pose: Array, v_mps: ArrayLike, omega_rad_s: ArrayLike) -> Array:
    """Time derivative of poses ``(..., 3)`` under twists broadcast to ``(...)``."""
    theta = pose[..., 2]
    v = np.asarray(v_mps, dtype=np.float64)
    w = np.asarray(omega_rad_s, dtype=np.float64)
    return np.stack(
        np.broadcast_arrays(v * np.cos(theta), v * np.sin(theta), w), axis=-1
    )


def integrate_pose(pose: Array, v_mps: ArrayLike, omega_rad_s: ArrayLike, dt_s: float) -> Array:
    """Exact pose after ``dt_s`` of a constant twist: a straight segment or a circular arc.

    The chord of an arc swept by dtheta = w dt has length v dt sinc(dtheta/2) and
    points along the mean heading theta + dtheta/2; written with sinc it stays exact
    and well-conditioned as w -> 0 (a straight segment). Returns ``(..., 3)`` with
    theta wrapped into (-pi, pi].
    """
    theta = pose[..., 2]
    v = np.asarray(v_mps, dtype=np.float64)
    w = np.asarray(omega_rad_s, dtype=np.float64)
    dtheta = w * dt_s
    chord = v * dt_s * np.sinc(dtheta / (2.0 * np.pi))
    mid = theta + dtheta / 2.0
    out = np.empty(np.broadcast_shapes(pose.shape, (*np.shape(dtheta), 3)), dtype=np.float64)
    out[..., 0] = pose[..., 0] + chord * np.cos(mid)
    out[..., 1] = pose[..., 1] + chord * np.sin(mid)
    out[..., 2] = wrap_angle(theta + dtheta)
    return out


def step_pose(
    pose: tuple[float, float, float], v_mps: float, omega_rad_s: float, dt_s: float
) -> tuple[float, float, float]:
    """``integrate_pose`` of one robot in plain floats: the same exact arc, for the robot
    process's per-tick step, where numpy's per-call cost on single numbers would dominate
    (equal to the array version to rounding, tested)."""
    x_m, y_m, theta_rad = pose
    half = 0.5 * omega_rad_s * dt_s
    chord = v_mps * dt_s * (math.sin(half) / half if half != 0.0 else 1.0)
    mid = theta_rad + half
    return (x_m + chord * math.cos(mid), y_m + chord * math.sin(mid),
            wrap_angle_float(theta_rad + omega_rad_s * dt_s))
