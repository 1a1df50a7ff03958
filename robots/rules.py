"""The rules a robot applies to what it receives: leader states and formation commands.

Pure functions of plain values: nothing here reads a clock or touches the network, so
every time comes in as an argument (``now_ns``, integer ns since the Unix epoch, the
bus's clock). The robot process (``robots.node``) and the supervisor's request
validation call them, so a rule holds in one place.

Two machines' clocks are never compared as they read: a leader's stamps are judged
only against each other, through the offset of its clock from this one that the stamps
of its own recent states give (``LinkClock``), and a state's freshness is when it was
received here. A follower whose clock is off by seconds tracks as well as one on time.

A formation command is judged by the same rules in the supervisor, before it is sent,
and in the robot, on receipt: a command put straight on a robot's key by anyone else
than the supervisor (nothing authenticates a sender without ``--secure``) is refused if
it would not have passed. Each ``why_*`` rule returns the reason as one line, or None
when the value passes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from robots.controller import relative_position
from robots.decision import LeaderSample, Pose, leader_pose_at
from robots.reference import (
    FormationReference,
    ReferenceChange,
    ReferenceSchedule,
    relative_motion,
    required_speed_mps,
)

__all__ = [
    "CLOCK_WINDOW_NS",
    "FUTURE_TOLERANCE_NS",
    "MAX_CLOCK_OFFSET_NS",
    "MAX_COMMAND_DURATION_S",
    "MAX_REQUEST_DURATION_S",
    "RECEIPT_WHEEL_MARGIN",
    "CommandLimits",
    "LinkClock",
    "ScheduledChange",
    "below_min_separation",
    "formation_coordinates",
    "leader_is_fresh",
    "reference_after_switch",
    "supersedes",
    "wheel_speed_needed_rad_s",
    "wheel_speed_of_rad_s",
    "why_below_min_separation",
    "why_command_refused",
    "why_duration_refused",
    "why_from_the_future",
    "why_not_finite",
    "why_self_lead",
    "why_too_fast",
]

FUTURE_TOLERANCE_NS = 1_000_000_000
"""How far a leader state's stamp may run ahead of what its link's clock offset predicts
(or of this clock, for a sender on the same clock) before it counts as from the future."""
MAX_CLOCK_OFFSET_NS = 600_000_000_000
"""The largest offset between two machines' clocks taken for skew (10 minutes): the first
state of a link, before its offset is known, is refused only beyond it."""
MAX_COMMAND_DURATION_S = 3600.0
"""Longest blend a scheduled change (a scenario's ``commands``) may carry."""
MAX_REQUEST_DURATION_S = 600.0
"""Longest blend an operator may ask for; anything longer is almost surely a typo."""
RECEIPT_WHEEL_MARGIN = 1.0
"""The share of its wheels' limit a robot lets a received command's blend need. The
supervisor plans within ``robots.reference.WHEEL_MARGIN`` (less) of it on a view a moment
old; the robot, judging on its own reference and its leader's newest twist, refuses only
what no such view could excuse: more than its wheels can turn."""
CLOCK_WINDOW_NS = 10_000_000_000
"""A link's clock offset is estimated from the states received in this long (10 s): long
enough that a backlog released after a cut of up to that long still reads as old."""


@dataclass(frozen=True)
class LinkClock:
    """How far a sender's clock runs ahead of this one (ns; negative: behind), as the
    states received from it over the last ``CLOCK_WINDOW_NS`` tell: the largest
    ``stamp - received`` among them, that is the offset less the fastest delivery. No
    clock is compared with another as it reads; a backlog, a hung sender or a skewed
    clock all show as stamps older or newer than that estimate.

    ``seconds`` holds, per second of receipt (``received_ns // 1e9``), the largest
    ``stamp - received`` of that second, oldest first, at most ``CLOCK_WINDOW_NS`` of
    them: a bounded value whatever the rate.
    """

    seconds: tuple[tuple[int, int], ...] = ()

    @property
    def offset_ns(self) -> int | None:
        """The sender's clock offset from this one, or None before any state came."""
        return max((gap for _, gap in self.seconds), default=None)

    def observed(self, received_ns: int, stamp_ns: int) -> LinkClock:
        """This estimate with a state stamped ``stamp_ns`` and received at ``received_ns``."""
        second = received_ns // 1_000_000_000
        oldest = second - CLOCK_WINDOW_NS // 1_000_000_000
        kept = [(s, g) for s, g in self.seconds if s > oldest]
        gap = stamp_ns - received_ns
        if kept and kept[-1][0] == second:
            kept[-1] = (second, max(kept[-1][1], gap))
        else:
            kept.append((second, gap))
        return LinkClock(tuple(kept))


def leader_is_fresh(now_ns: int, received_ns: int, stamp_ns: int, timeout_ns: int,
                    offset_ns: int = 0) -> bool:
    """Whether a leader state may still be tracked at ``now_ns``: received within
    ``timeout_ns`` *and* sent within it, its stamp read through the link's clock offset
    ``offset_ns`` (``LinkClock.offset_ns``; 0 for a sender on this clock), both ages
    inclusive. A backlog that arrives in a burst after a network cut is old news however
    new its arrival; a clock that is merely off is not."""
    return (now_ns - received_ns <= timeout_ns
            and now_ns - (stamp_ns - offset_ns) <= timeout_ns)


def supersedes(seq: int, sim_time_s: float, current_seq: int, current_sim_time_s: float,
               current_fresh: bool) -> bool:
    """Whether a leader state (``seq``, ``sim_time_s``) replaces the one in use: it is
    later by both its sequence and its sim time, or the one in use is no longer fresh
    (a leader restarted afresh counts from 0 again)."""
    if not current_fresh:
        return True
    return seq > current_seq and sim_time_s >= current_sim_time_s


def why_from_the_future(
    stamp_ns: int, sim_time_s: float, now_ns: int, realtime_start_ns: int | None,
    offset_ns: int | None = 0,
) -> str | None:
    """Why a leader state cannot be genuine, or None when it may be.

    It is stamped in the future when its stamp, read through its link's clock offset
    ``offset_ns`` (0: the sender shares this clock), is more than ``FUTURE_TOLERANCE_NS``
    after ``now_ns``; with the offset not known yet (None, the link's first state) only
    beyond ``MAX_CLOCK_OFFSET_NS``. In a real-time run that started at
    ``realtime_start_ns`` its sim time is also checked against its own stamp: a leader
    stamps tick k no earlier than ``start + k * period`` on its clock, so a sim time more
    than the tolerance ahead of ``(stamp - start) / 1e9`` is ahead of the fleet's clock,
    whatever the offset between the machines. With ``realtime_start_ns`` None (lockstep,
    or before the start message) sim time is not checked: lockstep sim time runs ahead
    of the wall clock at will.
    """
    if offset_ns is None:
        if stamp_ns > now_ns + MAX_CLOCK_OFFSET_NS:
            return "stamped in the future"
    elif stamp_ns - offset_ns > now_ns + FUTURE_TOLERANCE_NS:
        return "stamped in the future"
    if (realtime_start_ns is not None
            and sim_time_s > (stamp_ns - realtime_start_ns) / 1e9 + FUTURE_TOLERANCE_NS / 1e9):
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


# -- formation commands -----------------------------------------------------------------------


def why_not_finite(name: str, value: float | None) -> str | None:
    """Why ``value`` (named ``name``; None: not given) is refused: it is NaN or infinite."""
    if value is not None and not math.isfinite(value):
        return f"{name}: {value!r} is not a finite number"
    return None


def why_duration_refused(duration_s: float, longest_s: float, *, step_allowed: bool
                         ) -> str | None:
    """Why a blend of ``duration_s`` is refused: longer than ``longest_s``, negative, or 0
    where a step is not allowed (an operator's request; a scheduled change may be a step
    of a value its wheels can follow at once, which ``why_too_fast`` judges)."""
    if step_allowed and 0.0 <= duration_s <= longest_s:
        return None
    if not step_allowed and 0.0 < duration_s <= longest_s:
        return None
    lowest = "0 or more" if step_allowed else "more than 0"
    return f"duration_s: {duration_s:g} s; expected {lowest} and at most {longest_s:g} s"


def why_below_min_separation(l_m: float | None, min_separation_m: float) -> str | None:
    """Why an l* of ``l_m`` is refused: below the fleet's ``min_separation_m``."""
    if below_min_separation(l_m, min_separation_m):
        return (f"l_m: {l_m:g} m is below the fleet's min_separation_m of "
                f"{min_separation_m:g} m")
    return None


def why_self_lead(robot_id: str, leader: str | None) -> str | None:
    """Why ``leader`` is refused as ``robot_id``'s new leader: it is the robot itself."""
    if leader is not None and leader == robot_id:
        return f"leader {leader!r}: a robot cannot lead itself"
    return None


def wheel_speed_of_rad_s(
    reference: FormationReference, from_s: float, leader_twist: tuple[float, float],
    wheel_radius_m: float,
) -> float:
    """Estimated peak wheel speed (rad/s) of a follower on ``reference`` from sim time
    ``from_s`` on, its leader driving ``leader_twist`` = ``(v_mps, omega_rad_s)``
    (``robots.reference.required_speed_mps``). A step has no rates: only the leader's
    motion at the new l* counts for it."""
    return required_speed_mps(reference, [leader_twist], from_s) / wheel_radius_m


def wheel_speed_needed_rad_s(
    before: FormationReference, change: ReferenceChange, leader_twist: tuple[float, float],
    wheel_radius_m: float,
) -> float:
    """``wheel_speed_of_rad_s`` of a follower whose reference is ``before`` once ``change``
    is applied to it, from the change's start on."""
    after = before.changed(change.t0_s, change.duration_s, change.l_m, change.phi_rad)
    return wheel_speed_of_rad_s(after, change.t0_s, leader_twist, wheel_radius_m)


def why_too_fast(need_rad_s: float, max_wheel_speed_rad_s: float, margin: float) -> str | None:
    """Why a change needing ``need_rad_s`` at the wheels is refused: more than ``margin``
    (a fraction) of the wheels' ``max_wheel_speed_rad_s``."""
    if need_rad_s > margin * max_wheel_speed_rad_s:
        return (f"the change needs about {need_rad_s:.0f} rad/s at the wheels, above "
                f"{margin:.0%} of the {max_wheel_speed_rad_s:g} rad/s limit")
    return None


ScheduledChange = tuple[float, float, float | None, float | None]
"""A scenario's scheduled change of one robot as its command carries it: ``(start_s,
duration_s, l_m, phi_rad)``."""


@dataclass(frozen=True)
class CommandLimits:
    """What robot ``robot_id`` accepts in a formation command on what the command says
    alone: an l* of at least ``min_separation_m``, and a blend an operator could ask
    for (more than 0 s, at most ``MAX_REQUEST_DURATION_S``) unless the command is one of
    the robot's ``scheduled`` changes, which the scenario's validation let through (a step
    of 0 s, or up to ``MAX_COMMAND_DURATION_S``). Whether its wheels can follow is
    ``why_too_fast``'s to say."""

    robot_id: str
    min_separation_m: float
    scheduled: frozenset[ScheduledChange] = frozenset()


def why_command_refused(
    limits: CommandLimits, robot_id: str, start_s: float, duration_s: float,
    l_m: float | None, phi_rad: float | None, leader: str | None,
) -> str | None:
    """Why a command to ``robot_id`` (blend ``l_m`` / ``phi_rad`` over ``duration_s`` from
    sim time ``start_s``, and/or a new ``leader``) is refused by the robot ``limits``
    are of, on what the command says alone; None if it passes. Its wheel speed needs the
    robot's reference as well (``wheel_speed_needed_rad_s``, ``why_too_fast``). A command
    that changes nothing is harmless and passes (the supervisor sends one when a request
    names the leader a robot already has). These are the checks the supervisor makes
    (``supervisor.live.validation``, the scenario's for scheduled changes), so a command
    it sent passes and one put on the robot's key by anyone else must pass them too."""
    if robot_id != limits.robot_id:
        return f"addressed to {robot_id!r}"
    for name, value in (("start_s", start_s), ("duration_s", duration_s), ("l_m", l_m),
                        ("phi_rad", phi_rad)):
        if (why := why_not_finite(name, value)) is not None:
            return why
    scheduled = leader is None and (start_s, duration_s, l_m, phi_rad) in limits.scheduled
    longest_s = MAX_COMMAND_DURATION_S if scheduled else MAX_REQUEST_DURATION_S
    return (why_duration_refused(duration_s, longest_s, step_allowed=scheduled)
            or why_self_lead(robot_id, leader)
            or why_below_min_separation(l_m, limits.min_separation_m))
