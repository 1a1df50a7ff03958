"""The rules a robot applies to what it receives: leader states and formation commands.

Pure functions of plain values: nothing here reads a clock or touches the network, so
every time comes in as an argument (``now_ns``, integer ns since the Unix epoch, the
bus's clock). The robot process (``robots.node``) and the supervisor's request
validation call them, so a rule holds in one place.
"""

from __future__ import annotations

import numpy as np

from robots.controller import relative_position
from robots.decision import LeaderSample, Pose, leader_pose_at
from robots.reference import (
    FormationReference,
    ReferenceChange,
    ReferenceSchedule,
    relative_motion,
)

__all__ = [
    "FUTURE_TOLERANCE_NS",
    "below_min_separation",
    "formation_coordinates",
    "leader_is_fresh",
    "reference_after_switch",
    "why_from_the_future",
]

FUTURE_TOLERANCE_NS = 1_000_000_000
"""Clock skew tolerated between machines before a leader state counts as from the future."""


def leader_is_fresh(now_ns: int, received_ns: int, stamp_ns: int, timeout_ns: int) -> bool:
    """Whether a leader state may still be tracked at ``now_ns``: received *and* stamped
    within ``timeout_ns`` (both ages inclusive). A backlog that arrives in a burst after a
    network cut is old news however new its arrival."""
    return now_ns - received_ns <= timeout_ns and now_ns - stamp_ns <= timeout_ns


def why_from_the_future(
    stamp_ns: int, sim_time_s: float, now_ns: int, realtime_start_ns: int | None
) -> str | None:
    """Why a leader state cannot be genuine, or None when it may be.

    It is from the future when stamped more than ``FUTURE_TOLERANCE_NS`` after ``now_ns``,
    or, in a real-time run that started at ``realtime_start_ns``, when its sim time is
    more than that tolerance ahead of the fleet's clock ``(now_ns - start) / 1e9``. With
    ``realtime_start_ns`` None (lockstep, or before the start message) sim time is not
    checked: lockstep sim time runs ahead of the wall clock at will.
    """
    if stamp_ns > now_ns + FUTURE_TOLERANCE_NS:
        return "stamped in the future"
    if (realtime_start_ns is not None
            and sim_time_s > (now_ns - realtime_start_ns) / 1e9 + FUTURE_TOLERANCE_NS / 1e9):
        return f"sim time {sim_time_s} is ahead of the fleet's clock"
    return None


def below_min_separation(l_m: float | None, min_separation_m: float) -> bool:
    """Whether a requested l* (``l_m``, None for untouched) is below the fleet's smallest
    allowed one; l* equal to the minimum is allowed. A NaN is not below anything: callers
    reject non-finite numbers before."""
    return l_m is not None and l_m < min_separation_m


def formation_coordinates(pose: Pose, leader_pose: Pose, lookahead_m: float) -> tuple[float, float]:
    """``(l_m, phi_rad)`` of a robot at ``pose`` relative to a leader at ``leader_pose``
    (both ``(x_m, y_m, theta_rad)``, world frame): its look-ahead point in polar
    coordinates of the leader's body frame, phi in (-pi, pi]."""
    rel = relative_position(np.asarray(pose), np.asarray(leader_pose), lookahead_m)
    return float(np.hypot(rel[0], rel[1])), float(np.arctan2(rel[1], rel[0]))


def reference_after_switch(
    pose: Pose,
    leader: LeaderSample,
    lookahead_m: float,
    reference: ReferenceSchedule,
    change: ReferenceChange,
    t_s: float,
    *,
    twist: tuple[float, float],
) -> ReferenceSchedule:
    """The reference of a robot at ``pose``, holding ``twist`` = ``(v_mps, omega_rad_s)``,
    that takes ``leader`` as its new leader at sim time ``t_s``.

    It starts from where and how the robot moves relative to the new leader at ``t_s``
    (``robots.reference.relative_motion``, the leader's reported pose carried forward to
    ``t_s``): value, rate and acceleration, so neither the formation error nor the
    command jumps at the switch. It blends from ``t_s`` over ``change.duration_s`` to the
    change's targets, or to the values of ``reference`` (the schedule in force) at ``t_s``
    where the change gives none, at rest at the end. A switch that happens later than due
    (``change.t0_s``) still blends for the whole duration.
    """
    here = relative_motion(pose, twist, leader_pose_at(leader, t_s, True),
                           (leader.v_mps, leader.omega_rad_s), lookahead_m)
    now = reference.sample(t_s)
    target_l = change.l_m if change.l_m is not None else float(now.l_m)
    target_phi = change.phi_rad if change.phi_rad is not None else float(now.phi_rad)
    return ReferenceSchedule(
        FormationReference.from_state(here, t_s, change.duration_s, target_l, target_phi))
