"""One robot's decision at a control tick: pure functions shared by every runtime.

The robot process (real-time and lockstep) calls ``decide`` each tick with its own pose
and the leader state it has; nothing here touches a clock or the network.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from bus.messages import (
    LeaderStamp,
    RobotMode,
    RobotState,
)
from robots.controller import law_terms_float, twist_from_terms
from robots.fleet import RobotSpec
from robots.plant import limit_twist, step_pose
from robots.reference import ReferenceSample, ReferenceSchedule

__all__ = ["Decision", "Pose", "decide", "leader_pose_at", "make_state", "state_fields"]

Pose = tuple[float, float, float]
"""One robot's ``(x_m, y_m, theta_rad)`` in plain floats: the robot process's own pose."""


@dataclass(frozen=True)
class Decision:
    """What a robot applies from this tick on, and why."""

    mode: RobotMode
    v_mps: float
    omega_rad_s: float
    left_rad_s: float
    right_rad_s: float
    saturated: bool
    leader: LeaderStamp | None = None
    reference: ReferenceSample | None = None
    error: tuple[float, float, float] | None = None


_STOP = (0.0, 0.0, 0.0, 0.0, False)


def leader_pose_at(leader: RobotState, t_s: float, predict: bool) -> Pose:
    """The leader's pose at ``t_s``: its reported pose, or, with ``predict``, that pose
    carried forward along the twist it reported (exact for a held command)."""
    p = leader.pose
    pose = (p.x_m, p.y_m, p.theta_rad)
    horizon_s = t_s - leader.sim_time_s
    if predict and horizon_s != 0.0:
        return step_pose(pose, leader.twist.v_mps, leader.twist.omega_rad_s, horizon_s)
    return pose


def decide(
    spec: RobotSpec,
    pose: Pose,
    t_s: float,
    *,
    reference: ReferenceSchedule | None,
    leader: RobotState | None,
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
    stamp = LeaderStamp(id=leader.robot_id, seq=leader.seq, stamp_ns=leader.stamp_ns)
    leader_pose = leader_pose_at(leader, t_s, predict)
    # The simulator's steps (law terms, then the leader's twist and the wheel limit), in
    # plain floats: one robot's numbers through numpy would cost most of the tick.
    t = law_terms_float(pose, leader_pose, sample, spec.gains_per_s, spec.lookahead_m)
    error = (t.ex_m, t.ey_m, t.etheta_rad)
    if not leader_fresh:
        return Decision("holding", *_STOP, leader=stamp, reference=sample, error=error)
    fv, fw = twist_from_terms(t.a1, t.b1, t.a2, t.b2, t.cos_e, t.sin_e, spec.lookahead_m,
                              leader.twist.v_mps, leader.twist.omega_rad_s)
    return Decision("tracking", *limit_twist(float(fv), float(fw), g), leader=stamp,
                    reference=sample, error=error)


def state_fields(
    robot_id: str,
    seq: int,
    stamp_ns: int,
    t_s: float,
    pose: Sequence[float],
    decision: Decision,
    rejected_messages: int = 0,
) -> dict[str, Any]:
    """The fields of the RobotState for ``pose`` (x, y, theta) at ``t_s`` and the decision
    taken, as plain Python values in the message's layout (not yet validated)."""
    ref = decision.reference
    err = decision.error
    lead = decision.leader
    return {
        "robot_id": robot_id,
        "seq": seq,
        "stamp_ns": stamp_ns,
        "sim_time_s": t_s,
        "mode": decision.mode,
        "pose": {"x_m": float(pose[0]), "y_m": float(pose[1]), "theta_rad": float(pose[2])},
        "twist": {"v_mps": decision.v_mps, "omega_rad_s": decision.omega_rad_s},
        "wheels": {"left_rad_s": decision.left_rad_s, "right_rad_s": decision.right_rad_s},
        "saturated": decision.saturated,
        "leader": None if lead is None else {"id": lead.id, "seq": lead.seq,
                                             "stamp_ns": lead.stamp_ns},
        "reference": None if ref is None else {
            "l_m": float(ref.l_m), "phi_rad": math.remainder(float(ref.phi_rad), math.tau),
            "dl_mps": float(ref.dl_mps), "dphi_rad_s": float(ref.dphi_rad_s)},
        "error": None if err is None else {"ex_m": err[0], "ey_m": err[1],
                                           "etheta_rad": err[2]},
        "rejected_messages": rejected_messages,
    }


def make_state(
    robot_id: str,
    seq: int,
    stamp_ns: int,
    t_s: float,
    pose: Sequence[float],
    decision: Decision,
    rejected_messages: int = 0,
) -> RobotState:
    """The RobotState message for ``pose`` (x, y, theta) at ``t_s`` and the decision taken."""
    # One validation of the whole nested message: pydantic-core does it in a single pass,
    # about twice as fast as building each nested model.
    return RobotState.model_validate(
        state_fields(robot_id, seq, stamp_ns, t_s, pose, decision, rejected_messages))
