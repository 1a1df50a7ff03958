"""One robot's decision at a control tick: pure functions shared by every runtime.

The robot process (real-time and lockstep) calls ``decide`` each tick with its own pose
and the leader state it has; nothing here touches a clock or the network.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from bus.messages import (
    LeaderStamp,
    RobotMode,
    RobotState,
)
from robots.controller import follower_command
from robots.fleet import RobotSpec
from robots.plant import integrate_pose, saturate_wheels, twist_to_wheels, wheels_to_twist
from robots.reference import ReferenceSample, ReferenceSchedule

__all__ = ["Decision", "decide", "leader_pose_at", "make_state"]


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


def leader_pose_at(leader: RobotState, t_s: float, predict: bool) -> np.ndarray:
    """The leader's pose ``(3,)`` at ``t_s``: its reported pose, or, with ``predict``,
    that pose carried forward along the twist it reported (exact for a held command)."""
    p = leader.pose
    pose = np.array([p.x_m, p.y_m, p.theta_rad], dtype=np.float64)
    horizon_s = t_s - leader.sim_time_s
    if predict and horizon_s != 0.0:
        return integrate_pose(pose, leader.twist.v_mps, leader.twist.omega_rad_s, horizon_s)
    return pose


def decide(
    spec: RobotSpec,
    pose: np.ndarray,
    t_s: float,
    *,
    reference: ReferenceSchedule | None,
    leader: RobotState | None,
    predict: bool,
    leader_fresh: bool = True,
) -> Decision:
    """The command of robot ``spec`` at sim time ``t_s`` from its pose ``(3,)``.

    A robot without a leader follows its plan. A follower tracks its leader's state
    (predicted to ``t_s`` when ``predict``); with no leader state yet it waits, and with
    a stale one (``leader_fresh`` False) it holds: stops and keeps its reference.
    """
    g = spec.geometry
    if spec.leader_id is None:
        v, w = spec.plan.twist_at(t_s)
        left, right = twist_to_wheels(v, w, g.wheel_radius_m, g.half_axle_m)
        wheels = saturate_wheels(left, right, g.max_wheel_speed_rad_s)
        v_out, w_out = wheels_to_twist(
            wheels.left_rad_s, wheels.right_rad_s, g.wheel_radius_m, g.half_axle_m
        )
        return Decision("leading", float(v_out), float(w_out), float(wheels.left_rad_s),
                        float(wheels.right_rad_s), bool(wheels.saturated))
    assert reference is not None, "a follower always has a reference schedule"
    sample = reference.sample(t_s)
    if leader is None:
        return Decision("waiting", *_STOP, reference=sample)
    stamp = LeaderStamp(id=leader.robot_id, seq=leader.seq, stamp_ns=leader.stamp_ns)
    leader_pose = leader_pose_at(leader, t_s, predict)
    cmd = follower_command(
        pose, leader_pose, leader.twist.v_mps, leader.twist.omega_rad_s, sample,
        spec.gains_per_s, spec.lookahead_m, g,
    )
    error = (float(cmd.error.ex_m), float(cmd.error.ey_m), float(cmd.error.etheta_rad))
    if not leader_fresh:
        return Decision("holding", *_STOP, leader=stamp, reference=sample, error=error)
    return Decision(
        "tracking", float(cmd.v_mps), float(cmd.omega_rad_s), float(cmd.left_rad_s),
        float(cmd.right_rad_s), bool(cmd.saturated), leader=stamp, reference=sample,
        error=error,
    )


def make_state(
    robot_id: str,
    seq: int,
    stamp_ns: int,
    t_s: float,
    pose: np.ndarray | list[float],
    decision: Decision,
    rejected_messages: int = 0,
) -> RobotState:
    """The RobotState message for ``pose`` ``(3,)`` at ``t_s`` and the decision taken."""
    ref = decision.reference
    err = decision.error
    lead = decision.leader
    # One validation of the whole nested message: pydantic-core does it in a single pass,
    # about twice as fast as building each nested model.
    return RobotState.model_validate({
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
    })
