"""A scenario turned into the runtime description of each robot: geometry, plan, reference.

This is what both the one-process simulator and each robot process start from, so they
compute the same initial poses, plans and reference schedules.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from robots.controller import place_follower
from robots.plant import DriveGeometry
from robots.reference import ReferenceChange, ReferenceSchedule
from robots.scenario import (
    CircleTrajectory,
    FigureEightTrajectory,
    LineTrajectory,
    RobotConfig,
    Scenario,
    WaypointsTrajectory,
)
from robots.trajectory import SegmentPlan, circle, figure_eight, line, standstill, waypoints

__all__ = [
    "RobotSpec",
    "build_fleet",
    "depth_levels",
    "initial_reference",
    "scheduled_change",
    "tick_phases",
]


@dataclass(frozen=True)
class RobotSpec:
    """Everything fixed about one robot for a run.

    ``initial_pose`` is ``(3,)`` = ``[x_m, y_m, theta_rad]`` in the world frame.
    ``plan`` is set for robots without a leader; ``reference`` holds the schedule of a
    follower's l*, phi* including the scenario's scheduled changes.
    """

    robot_id: str
    leader_id: str | None
    geometry: DriveGeometry
    lookahead_m: float
    gains_per_s: tuple[float, float]
    initial_pose: NDArray[np.float64]
    plan: SegmentPlan
    reference: ReferenceSchedule | None


def _plan(config: RobotConfig, pose: NDArray[np.float64]) -> SegmentPlan:
    traj = config.trajectory
    if traj is None:
        return standstill()
    if isinstance(traj, LineTrajectory):
        return line(traj.speed_mps)
    if isinstance(traj, CircleTrajectory):
        return circle(traj.speed_mps, traj.radius_m)
    if isinstance(traj, FigureEightTrajectory):
        return figure_eight(traj.speed_mps, traj.radius_m)
    if isinstance(traj, WaypointsTrajectory):
        start = (float(pose[0]), float(pose[1]), float(pose[2]))
        return waypoints(start, traj.points, traj.speed_mps, traj.turn_rate_rad_s, traj.repeat)
    raise TypeError(f"unknown trajectory {traj!r}")


def scheduled_change(
    l_m: float | None, phi_deg: float | None, t0_s: float, duration_s: float
) -> ReferenceChange:
    """A reference change from user units (degrees at the edge)."""
    phi = None if phi_deg is None else math.radians(phi_deg)
    return ReferenceChange(t0_s=t0_s, duration_s=duration_s, l_m=l_m, phi_rad=phi)


def initial_reference(config: RobotConfig) -> ReferenceSchedule:
    """A follower's reference as its scenario entry sets it, before any scheduled change."""
    return ReferenceSchedule.constant(config.l_m, math.radians(config.phi_deg))


def build_fleet(scenario: Scenario) -> dict[str, RobotSpec]:
    """Robot specs keyed by id, in an order where every leader comes before its followers."""
    configs = {r.id: r for r in scenario.robots}
    specs: dict[str, RobotSpec] = {}

    def build(robot_id: str) -> RobotSpec:
        if robot_id in specs:
            return specs[robot_id]
        cfg = configs[robot_id]
        phys = cfg.physical(scenario.robot)
        geometry = DriveGeometry(phys.wheel_radius_m, phys.half_axle_m, phys.max_wheel_speed_rad_s)
        reference: ReferenceSchedule | None = None
        if cfg.leader is None:
            p = cfg.pose
            pose = np.array(
                [p.x_m, p.y_m, math.radians(p.theta_deg)] if p else [0.0, 0.0, 0.0],
                dtype=np.float64,
            )
        else:
            leader = build(cfg.leader)
            reference = initial_reference(cfg)
            for c in scenario.commands:
                if c.robot == robot_id:
                    reference = reference.with_change(
                        scheduled_change(c.l_m, c.phi_deg, c.at_s, c.duration_s)
                    )
            if cfg.pose is not None:
                pose = np.array(
                    [cfg.pose.x_m, cfg.pose.y_m, math.radians(cfg.pose.theta_deg)],
                    dtype=np.float64,
                )
            else:
                e = cfg.initial_error
                pose = place_follower(
                    leader.initial_pose,
                    reference.sample(0.0),
                    phys.lookahead_m,
                    e.ex_m if e else 0.0,
                    e.ey_m if e else 0.0,
                    math.radians(e.etheta_deg) if e else 0.0,
                )
        spec = RobotSpec(
            robot_id=robot_id,
            leader_id=cfg.leader,
            geometry=geometry,
            lookahead_m=phys.lookahead_m,
            gains_per_s=(phys.gains[0], phys.gains[1]),
            initial_pose=pose,
            plan=_plan(cfg, pose),
            reference=reference,
        )
        specs[robot_id] = spec
        return spec

    for r in scenario.robots:
        build(r.id)
    return specs


def tick_phases(specs: dict[str, RobotSpec]) -> dict[str, float]:
    """Each robot's real-time tick offset, as a fraction of the control period: robots
    spread evenly over the period, leaders before their followers (``specs`` order).

    Tick k of a robot is due at ``start + (k + phase) * period`` and still computes sim
    time ``k * period``. Spreading keeps a fleet from waking all at once (on a machine with
    few cores the last of N simultaneous wake-ups would run N/cores ticks late), and a
    follower that ticks after its leader finds that tick's state already there.
    """
    n = len(specs)
    return {robot_id: i / n for i, robot_id in enumerate(specs)}


def depth_levels(specs: dict[str, RobotSpec]) -> list[list[str]]:
    """Robot ids grouped by distance from their root leader: level 0 are the leaders."""
    depth: dict[str, int] = {}
    for robot_id, spec in specs.items():  # leaders precede followers in ``specs``
        depth[robot_id] = 0 if spec.leader_id is None else depth[spec.leader_id] + 1
    levels: list[list[str]] = [[] for _ in range(max(depth.values(), default=-1) + 1)]
    for robot_id, dep in depth.items():
        levels[dep].append(robot_id)
    return levels
