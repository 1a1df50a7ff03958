"""One-process simulation of a whole fleet: the ideal system every distributed run is
judged against.

Two modes:

* continuous: the controllers are evaluated inside every RK4 stage, so the closed loop
  is the ideal continuous-time system of the paper's Theorem 1. A step is split where a
  leader's planned twist may jump or a reference blend starts or ends, and each piece
  sees the plans and references in force inside it (its last stage the left-hand
  limit), so the integrator only ever meets smooth fields, whenever a change starts;
  while a reference blends, RK4 steps are at most a thousandth of the blend;
* sampled: at every control tick each robot computes its command from its own state
  and its leader's state at that tick, and holds it for one period (integrated
  exactly). This is what the distributed lockstep mode reproduces.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from robots.angles import wrap_angle
from robots.controller import law_terms, twist_from_terms
from robots.fleet import RobotSpec, build_fleet, depth_levels
from robots.plant import integrate_pose, limit_twist, pose_rate
from robots.reference import STEP_S, stack_samples
from robots.scenario import Scenario

__all__ = ["FleetCommand", "Trace", "simulate"]

Array = NDArray[np.float64]
_STEPS_PER_BLEND = 1000
"""Continuous mode: RK4 steps per blend duration while a reference blends. RK4's error
on a quintic depends on the step as a share of the blend (its fifth derivative goes as
1/T^5): at a 20 ms tick a 5 s change of l* and phi* behind a circling leader costs about
1.4e-9 m against the closed form; at T/1000 it stays below what the initial transient
costs, 4e-10 m (measured)."""
ProgressCallback = Callable[[float, float], None]
"""``progress(sim_time_s, duration_s)``, called about once per simulated second."""


@dataclass(frozen=True)
class FleetCommand:
    """Commands of every robot at one instant; each field ``(n,)`` in fleet order
    (``reference``, ``error`` and ``reference_accel`` are ``(n, 4)``, ``(n, 3)`` and
    ``(n, 2)``, laid out as in ``Trace``, NaN for leaders)."""

    v_mps: Array
    omega_rad_s: Array
    left_rad_s: Array
    right_rad_s: Array
    saturated: NDArray[np.bool_]
    reference: Array
    error: Array
    reference_accel: Array


@dataclass(frozen=True)
class Trace:
    """A simulated run sampled at every control tick k = 0..K.

    ``pose[k, i]`` = ``[x_m, y_m, theta_rad]`` of robot ``robot_ids[i]`` at
    ``time_s[k]``; ``twist[k, i]`` = ``[v_mps, omega_rad_s]`` and ``wheels[k, i]`` =
    ``[left_rad_s, right_rad_s]`` are the command applied from that instant (in
    continuous mode, the controller's output at that state); ``reference[k, i]`` =
    ``[l_m, phi_rad, dl_mps, dphi_rad_s]``, ``reference_accel[k, i]`` =
    ``[ddl_mps2, ddphi_rad_s2]`` and ``error[k, i]`` = ``[ex_m, ey_m, etheta_rad]`` are NaN
    for robots without a leader.
    """

    robot_ids: tuple[str, ...]
    leader_ids: tuple[str | None, ...]
    time_s: Array
    pose: Array
    twist: Array
    wheels: Array
    saturated: NDArray[np.bool_]
    reference: Array
    error: Array
    reference_accel: Array


class _Fleet:
    """The fleet in the order the law needs: leaders first, every follower after its
    leader, with per-robot parameters gathered into arrays once."""

    def __init__(self, specs: dict[str, RobotSpec]) -> None:
        self.specs = list(specs.values())
        self.ids = [s.robot_id for s in self.specs]
        pos = {rid: i for i, rid in enumerate(self.ids)}
        order = [specs[r] for level in depth_levels(specs) for r in level]
        self.leaders = [(pos[m.robot_id], m) for m in order if m.leader_id is None]
        followers = [m for m in order if m.leader_id is not None]
        self.followers = followers
        self.f_idx = np.array([pos[m.robot_id] for m in followers], dtype=np.intp)
        self.l_idx = np.array([pos[m.leader_id] for m in followers  # type: ignore[index]
                               ], dtype=np.intp)
        self.f_pairs = list(zip(self.f_idx.tolist(), self.l_idx.tolist(), strict=True))
        self.gains = (np.array([m.gains_per_s[0] for m in followers]),
                      np.array([m.gains_per_s[1] for m in followers]))
        self.lookahead = np.array([m.lookahead_m for m in followers])
        self.schedules = [m.reference for m in followers if m.reference is not None]
        self.blends = sorted({(b.t0_s, b.end_s()) for sch in self.schedules
                              for ref in (sch.initial, *sch.references)
                              for b in (ref.length, ref.phi) if b.duration_s > STEP_S})

    def integration_grid(self, until_s: float) -> tuple[Array, Array]:
        """The sorted instants up to ``until_s`` where a plan's twist may jump or a
        reference blend starts or ends, and for the span from each to the next the
        longest RK4 step there (``_STEPS_PER_BLEND`` per shortest blend under way, inf
        where none is)."""
        points: set[float] = {0.0}
        for _, m in self.leaders:
            points.update(m.plan.breakpoints(until_s))
        for schedule in self.schedules:
            points.update(schedule.breakpoints())
        breaks = sorted(p for p in points if 0.0 <= p <= until_s)
        mids = [0.5 * (a + b) for a, b in itertools.pairwise([*breaks, until_s + 1.0])]
        steps = [min(((t1 - t0) / _STEPS_PER_BLEND for t0, t1 in self.blends if t0 < m < t1),
                     default=math.inf) for m in mids]
        return np.array(breaks, dtype=np.float64), np.array(steps, dtype=np.float64)

    def command(self, pose: Array, t_s: float, in_force_s: float | None = None) -> FleetCommand:
        """Every robot's command at ``t_s`` for the poses ``(n, 3)``: the terms of the law
        for all followers at once, then down the chains in plain floats.

        Plans and references are those in force at ``in_force_s`` (default ``t_s``),
        evaluated at ``t_s``: an integrator stage at the end of a piece of a step takes
        them from inside the piece.
        """
        when = t_s if in_force_s is None else in_force_s
        n = len(self.ids)
        v = [0.0] * n
        w = [0.0] * n
        left = [0.0] * n
        right = [0.0] * n
        sat = [False] * n
        for i, m in self.leaders:
            pv, pw = m.plan.twist_at(when)
            v[i], w[i], left[i], right[i], sat[i] = limit_twist(pv, pw, m.geometry)
        ref = np.full((n, 4), np.nan)
        accel = np.full((n, 2), np.nan)
        err = np.full((n, 3), np.nan)
        if self.followers:
            samples = [schedule.at(when).sample(t_s) for schedule in self.schedules]
            sample = stack_samples(samples)
            terms = law_terms(pose[self.f_idx], pose[self.l_idx], sample, self.gains,
                              self.lookahead)
            columns = zip(terms.a1.tolist(), terms.b1.tolist(), terms.a2.tolist(),
                          terms.b2.tolist(), terms.cos_e.tolist(), terms.sin_e.tolist(),
                          self.lookahead.tolist(), self.f_pairs, self.followers, strict=True)
            for a1, b1, a2, b2, ce, se, d, (i, lead), m in columns:
                fv, fw = twist_from_terms(a1, b1, a2, b2, ce, se, d, v[lead], w[lead])
                v[i], w[i], left[i], right[i], sat[i] = limit_twist(
                    float(fv), float(fw), m.geometry
                )
            ref[self.f_idx] = np.column_stack(
                [sample.l_m, sample.phi_rad, sample.dl_mps, sample.dphi_rad_s]
            )
            accel[self.f_idx] = np.column_stack([sample.ddl_mps2, sample.ddphi_rad_s2])
            e = terms.error
            err[self.f_idx] = np.column_stack([e.ex_m, e.ey_m, e.etheta_rad])
        return FleetCommand(np.array(v), np.array(w), np.array(left), np.array(right),
                            np.array(sat, dtype=bool), ref, err, accel)


def simulate(
    scenario: Scenario,
    *,
    sampled: bool = False,
    duration_s: float | None = None,
    progress: ProgressCallback | None = None,
) -> Trace:
    """Simulate ``scenario`` for ``duration_s`` (default: the scenario's) in one process."""
    fleet = _Fleet(build_fleet(scenario))
    dt = scenario.tick_s()
    duration = scenario.duration_s if duration_s is None else duration_s
    ticks = max(1, int(np.floor(duration / dt + 1e-9)))
    n = len(fleet.ids)
    time_s = np.arange(ticks + 1, dtype=np.float64) * dt
    poses = np.empty((ticks + 1, n, 3))
    twist = np.empty((ticks + 1, n, 2))
    wheels = np.empty((ticks + 1, n, 2))
    saturated = np.empty((ticks + 1, n), dtype=bool)
    reference = np.empty((ticks + 1, n, 4))
    reference_accel = np.empty((ticks + 1, n, 2))
    error = np.empty((ticks + 1, n, 3))
    grid = fleet.integration_grid(float(time_s[-1]))
    pose = np.stack([s.initial_pose for s in fleet.specs])
    report_every = max(1, round(1.0 / dt))
    for k in range(ticks + 1):
        t = float(time_s[k])
        cmd = fleet.command(pose, t)
        poses[k] = pose
        twist[k, :, 0], twist[k, :, 1] = cmd.v_mps, cmd.omega_rad_s
        wheels[k, :, 0], wheels[k, :, 1] = cmd.left_rad_s, cmd.right_rad_s
        saturated[k] = cmd.saturated
        reference[k] = cmd.reference
        reference_accel[k] = cmd.reference_accel
        error[k] = cmd.error
        if k == ticks:
            break
        if sampled:
            pose = integrate_pose(pose, cmd.v_mps, cmd.omega_rad_s, dt)
        else:
            pose = _continuous_step(fleet, pose, t, float(time_s[k + 1]), cmd, grid)
        if progress is not None and k % report_every == 0:
            progress(t, duration)
    if progress is not None:
        progress(duration, duration)
    return Trace(
        robot_ids=tuple(fleet.ids),
        leader_ids=tuple(s.leader_id for s in fleet.specs),
        time_s=time_s,
        pose=poses,
        twist=twist,
        wheels=wheels,
        saturated=saturated,
        reference=reference,
        error=error,
        reference_accel=reference_accel,
    )


def _continuous_step(
    fleet: _Fleet, pose: Array, t0_s: float, t1_s: float, first: FleetCommand,
    grid: tuple[Array, Array],
) -> Array:
    """Poses at ``t1_s`` from ``pose`` at ``t0_s``: RK4 over each piece between the
    breakpoints inside the step, in steps no longer than the grid allows there;
    ``first`` is the command at ``t0_s``."""
    breaks, longest = grid
    margin = 1e-9 * (t1_s - t0_s)
    lo, hi = np.searchsorted(breaks, [t0_s + margin, t1_s - margin], side="left")
    edges = [t0_s, *breaks[lo:hi].tolist(), t1_s]
    for a, b in itertools.pairwise(edges):
        span = int(np.searchsorted(breaks, 0.5 * (a + b), side="right")) - 1
        steps = max(1, math.ceil((b - a) / float(longest[span]) - 1e-9))
        h = (b - a) / steps
        for j in range(steps):
            pose = _rk4_step(fleet, pose, a + j * h, h, first if a == t0_s and j == 0 else None)
    return pose


def _rk4_step(
    fleet: _Fleet, pose: Array, t_s: float, dt_s: float, first: FleetCommand | None
) -> Array:
    """One RK4 step over a piece with no breakpoint inside: every stage takes the plans
    and references in force at the piece's middle."""
    mid = t_s + 0.5 * dt_s

    def rate(p: Array, t: float, cmd: FleetCommand | None = None) -> Array:
        c = cmd if cmd is not None else fleet.command(p, t, in_force_s=mid)
        return pose_rate(p, c.v_mps, c.omega_rad_s)

    k1 = rate(pose, t_s, first)
    k2 = rate(pose + 0.5 * dt_s * k1, mid)
    k3 = rate(pose + 0.5 * dt_s * k2, mid)
    k4 = rate(pose + dt_s * k3, t_s + dt_s)
    out = pose + (dt_s / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    out[:, 2] = wrap_angle(out[:, 2])
    return out
