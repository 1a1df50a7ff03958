"""One robot's decision at a control tick: pure functions shared by every runtime.

The robot process (real-time and lockstep) calls ``decide`` each tick with its own pose
and what it knows of its leader, as plain values (``LeaderSample``); nothing here
touches a clock, the network or a wire model. ``bus.messages`` maps a decision onto the
``RobotState`` message.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from robots.controller import law_terms_float, twist_from_terms
from robots.fleet import RobotSpec
from robots.plant import limit_twist, step_pose
from robots.reference import ReferenceSample, ReferenceSchedule

__all__ = ["Decision", "LeaderRef", "LeaderSample", "Pose", "RobotMode", "decide",
           "leader_pose_at"]

Pose = tuple[float, float, float]
"""One robot's ``(x_m, y_m, theta_rad)`` in plain floats: the robot process's own pose."""

RobotMode = Literal["waiting", "leading", "tracking", "holding", "stopped"]
"""What a robot is doing: no leader state yet, following its plan, tracking its leader,
holding (stopped, its leader's state stale), stopped (by the supervisor)."""


@dataclass(frozen=True, slots=True)
class LeaderRef:
    """Which leader state a decision was computed from: the leader's id, ``seq`` and stamp."""

    id: str
    seq: int
    stamp_ns: int


@dataclass(frozen=True, slots=True)
class LeaderSample:
    """What a follower knows of its leader at a tick: the leader's reported pose at its
    own sim time ``sim_time_s`` and the twist it applies from then on."""

    ref: LeaderRef
    sim_time_s: float
    pose: Pose
    v_mps: float
    omega_rad_s: float


@dataclass(frozen=True)
class Decision:
    """What a robot applies from this tick on, and why."""

    mode: RobotMode
    v_mps: float
    omega_rad_s: float
    left_rad_s: float
    right_rad_s: float
    saturated: bool
    leader: LeaderRef | None = None
    reference: ReferenceSample | None = None
    error: tuple[float, float, float] | None = None


_STOP = (0.0, 0.0, 0.0, 0.0, False)


def leader_pose_at(leader: LeaderSample, t_s: float, predict: bool) -> Pose:
    """The leader's pose at ``t_s``: its reported pose, or, with ``predict``, that pose
    carried forward along the twist it reported (exact for a held command)."""
    horizon_s = t_s - leader.sim_time_s
    if predict and horizon_s != 0.0:
        return step_pose(leader.pose, leader.v_mps, leader.omega_rad_s, horizon_s)
    return leader.pose


def decide(
    spec: RobotSpec,
    pose: Pose,
    t_s: float,
    *,
    reference: ReferenceSchedule | None,
    leader: LeaderSample | None,
    predict: bool,
    leader_fresh: bool = True,
) -> Decision:
    """The command of robot ``spec`` at sim time ``t_s`` from its pose.

    A robot without a leader follows its plan. A follower tracks its leader's state
    (predicted to ``t_s`` when ``predict``); with no leader state yet it waits, and with
    a stale one (``leader_fresh`` False) it holds: stops and keeps its reference.
    """
    g = spec.geometry
    if spec.leader_id is None:
        v, w = spec.plan.twist_at(t_s)
        return Decision("leading", *limit_twist(v, w, g))
    assert reference is not None, "a follower always has a reference schedule"
    sample = reference.sample(t_s)
    if leader is None:
        return Decision("waiting", *_STOP, reference=sample)
    stamp = leader.ref
    leader_pose = leader_pose_at(leader, t_s, predict)
    # The simulator's steps (law terms, then the leader's twist and the wheel limit), in
    # plain floats: one robot's numbers through numpy would cost most of the tick.
    t = law_terms_float(pose, leader_pose, sample, spec.gains_per_s, spec.lookahead_m)
    error = (t.ex_m, t.ey_m, t.etheta_rad)
    if not leader_fresh:
        return Decision("holding", *_STOP, leader=stamp, reference=sample, error=error)
    fv, fw = twist_from_terms(t.a1, t.b1, t.a2, t.b2, t.cos_e, t.sin_e, spec.lookahead_m,
                              leader.v_mps, leader.omega_rad_s)
    return Decision("tracking", *limit_twist(float(fv), float(fw), g), leader=stamp,
                    reference=sample, error=error)
