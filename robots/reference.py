"""Formation references l*(t), phi*(t): constant, or quintic blends that never jolt.

A change of a value to a target x_T over T seconds, starting at t_1 while the value is at
x_0 with rate v_0 and acceleration a_0, follows the quintic of MATH.md ("Formation
changes: blends that never jolt"), written here in the basis of its three starting terms:

    x(tau) = x_0 + h s(tau) + v_0 T p_v(tau) + a_0 T^2 p_a(tau),   tau = (t - t_1) / T
    s(tau)   = tau^3 (10 - 15 tau + 6 tau^2)      the minimum-jerk blend
    p_v(tau) = tau (1 - tau)^3 (1 + 3 tau)
    p_a(tau) = tau^2 (1 - tau)^3 / 2

with h = x_T - x_0; expanded, these are MATH.md's coefficients c3, c4, c5. It starts with
the value, rate and acceleration it was given and ends at x_T at rest, so value, rate and
acceleration stay continuous through any sequence of changes, and from rest it is the
minimum-jerk blend. l* and phi* blend independently; phi* moves by the target-minus-start
difference wrapped into (-pi, pi].

The feasibility of a change (``required_speed_mps``, ``shortest_duration_s``,
``first_infeasible_change``) is judged on the blend that will actually run, from the state
it starts in.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.polynomial import Polynomial
from numpy.typing import NDArray

from robots.angles import wrap_angle

__all__ = [
    "STEP_S",
    "WHEEL_MARGIN",
    "Blend",
    "FormationReference",
    "ReferenceChange",
    "ReferenceSample",
    "ReferenceSchedule",
    "first_infeasible_change",
    "min_jerk",
    "relative_motion",
    "required_speed_mps",
    "shortest_duration_s",
    "stack_samples",
]

FloatOrArray = float | NDArray[np.float64]
Twist = tuple[float, float]
"""``(v_mps, omega_rad_s)``."""

WHEEL_MARGIN = 0.9
"""Share of the wheel limit a change may plan to use; the rest is for error correction."""


@dataclass(frozen=True)
class ReferenceSample:
    """l* (m), phi* (rad) and their first and second time derivatives at one instant;
    fields are floats or arrays of one shape (a batch of robots)."""

    l_m: FloatOrArray
    phi_rad: FloatOrArray
    dl_mps: FloatOrArray
    dphi_rad_s: FloatOrArray
    ddl_mps2: FloatOrArray = 0.0
    ddphi_rad_s2: FloatOrArray = 0.0


def stack_samples(samples: list[ReferenceSample]) -> ReferenceSample:
    """Stack scalar samples into one batched sample with fields of shape ``(len(samples),)``."""
    return ReferenceSample(
        l_m=np.array([s.l_m for s in samples], dtype=np.float64),
        phi_rad=np.array([s.phi_rad for s in samples], dtype=np.float64),
        dl_mps=np.array([s.dl_mps for s in samples], dtype=np.float64),
        dphi_rad_s=np.array([s.dphi_rad_s for s in samples], dtype=np.float64),
        ddl_mps2=np.array([s.ddl_mps2 for s in samples], dtype=np.float64),
        ddphi_rad_s2=np.array([s.ddphi_rad_s2 for s in samples], dtype=np.float64),
    )


def min_jerk(tau: float) -> tuple[float, float]:
    """s(tau) and ds/dtau of the minimum-jerk profile, tau clipped to [0, 1]."""
    tau = min(max(tau, 0.0), 1.0)
    t2 = tau * tau
    return t2 * tau * (10.0 + tau * (-15.0 + 6.0 * tau)), 30.0 * t2 * (1.0 - tau) ** 2


STEP_S = 1e-9
"""A blend this short or shorter is a step: its rates (``delta / T``) and accelerations
(``delta / T**2``) would overflow a float or be meaningless beside millisecond ticks."""


@dataclass(frozen=True)
class Blend:
    """One scalar moving from ``start`` to ``start + delta`` between t0_s and t0_s + duration_s.

    It starts with rate ``start_rate`` (per second) and acceleration ``start_accel`` (per
    second squared) and ends at rest. ``duration_s`` up to ``STEP_S`` is a step at t0_s
    (shorter blends' rates would overflow a float, and no control tick sees them). A constant is
    a blend with delta 0 that starts at rest. Before t0_s a blend holds its start value at
    rest (in a schedule the previous reference is in force then).
    """

    start: float
    delta: float = 0.0
    t0_s: float = 0.0
    duration_s: float = 0.0
    start_rate: float = 0.0
    start_accel: float = 0.0

    def state(self, t_s: float) -> tuple[float, float, float]:
        """(value, rate per second, acceleration per second squared) at ``t_s``."""
        if t_s < self.t0_s or self._constant():
            return self.start, 0.0, 0.0
        T = self.duration_s
        if T <= STEP_S or t_s >= self.t0_s + T:
            return self.start + self.delta, 0.0, 0.0
        tau = (t_s - self.t0_s) / T
        t2 = tau * tau
        u = 1.0 - tau
        u2 = u * u
        v0, a0 = self.start_rate, self.start_accel
        s = t2 * tau * (10.0 + tau * (-15.0 + 6.0 * tau))
        ds = 30.0 * t2 * u2
        dds = 60.0 * tau * u * (1.0 - 2.0 * tau)
        value = (self.start + self.delta * s + v0 * T * (tau * u2 * u * (1.0 + 3.0 * tau))
                 + a0 * T * T * (0.5 * t2 * u2 * u))
        rate = (self.delta * ds / T + v0 * (u2 * (1.0 + 5.0 * tau) * (1.0 - 3.0 * tau))
                + a0 * T * (0.5 * tau * u2 * (2.0 - 5.0 * tau)))
        accel = ((self.delta * dds / T + v0 * (-12.0 * tau * u * (3.0 - 5.0 * tau))) / T
                 + a0 * (u * (1.0 + tau * (-8.0 + 10.0 * tau))))
        return value, rate, accel

    def sample(self, t_s: float) -> tuple[float, float]:
        """(value, rate per second) at ``t_s``."""
        value, rate, _ = self.state(t_s)
        return value, rate

    def end_s(self) -> float:
        """Instant after which the value is constant."""
        return self.t0_s + self.duration_s

    def peak(self, order: int, from_s: float = -math.inf, until_s: float = math.inf) -> float:
        """Largest |value| (``order`` 0), |rate| (1) or |acceleration| (2) between
        ``from_s`` and ``until_s`` (``from_s <= until_s``); a step has no rates. Exact: the
        largest of the window's ends and the extremes inside it (roots of the next
        derivative)."""
        T = self.duration_s
        if self._constant() or T <= STEP_S:
            if order:
                return 0.0
            held = [self.start] if from_s < self.t0_s else []
            reached = [self.start + self.delta] if until_s >= self.t0_s else []
            return max(abs(v) for v in held + reached)
        if order and (until_s < self.t0_s or from_s > self.end_s()):
            return 0.0
        lo = min(max((from_s - self.t0_s) / T, 0.0), 1.0)
        hi = min(max((until_s - self.t0_s) / T, 0.0), 1.0)
        poly = self._polynomial().deriv(order) if order else self._polynomial()
        if not np.all(np.isfinite(poly.coef)):
            return math.inf
        roots = np.asarray(poly.deriv().roots(), dtype=np.complex128)
        real = roots.real[np.abs(roots.imag) < 1e-6]
        taus = np.concatenate([[lo, hi], real[(real > lo) & (real < hi)]])
        return float(np.abs(poly(taus)).max()) / T**order

    def _constant(self) -> bool:
        return self.delta == 0.0 and self.start_rate == 0.0 and self.start_accel == 0.0

    def _polynomial(self) -> Polynomial:
        """x(tau) on [0, 1] with MATH.md's coefficients."""
        h, T = self.delta, self.duration_s
        V, A = self.start_rate * T, self.start_accel * T * T
        return Polynomial([self.start, V, 0.5 * A, 10.0 * h - 6.0 * V - 1.5 * A,
                           -15.0 * h + 8.0 * V + 1.5 * A, 6.0 * h - 3.0 * V - 0.5 * A])


def _blend_from(
    state: tuple[float, float, float], target: float, t0_s: float, duration_s: float,
    angle: bool = False,
) -> Blend:
    """The blend from ``state`` (value, rate, acceleration) at t0_s to ``target`` at rest;
    an ``angle`` starts from its wrapped value and moves the short way round."""
    start, rate, accel = state
    if angle:
        start = float(wrap_angle(start))
        return Blend(start, float(wrap_angle(target - start)), t0_s, duration_s, rate, accel)
    return Blend(start, target - start, t0_s, duration_s, rate, accel)


@dataclass(frozen=True)
class FormationReference:
    """The pair of blends that make up a follower's l*(t) and phi*(t)."""

    length: Blend
    phi: Blend

    @classmethod
    def constant(cls, l_m: float, phi_rad: float) -> FormationReference:
        return cls(Blend(l_m), Blend(phi_rad))

    @classmethod
    def from_state(
        cls,
        state: ReferenceSample,
        t0_s: float,
        duration_s: float,
        l_m: float | None = None,
        phi_rad: float | None = None,
    ) -> FormationReference:
        """Both values blending from ``state`` (scalar fields) at ``t0_s`` to their
        targets, at rest after ``duration_s``; a target left out (None) is the value the
        state has now."""
        l0, phi0 = float(state.l_m), float(state.phi_rad)
        return cls(
            _blend_from((l0, float(state.dl_mps), float(state.ddl_mps2)),
                        l0 if l_m is None else l_m, t0_s, duration_s),
            _blend_from((phi0, float(state.dphi_rad_s), float(state.ddphi_rad_s2)),
                        phi0 if phi_rad is None else phi_rad, t0_s, duration_s, angle=True),
        )

    def sample(self, t_s: float) -> ReferenceSample:
        l_m, dl, ddl = self.length.state(t_s)
        phi, dphi, ddphi = self.phi.state(t_s)
        return ReferenceSample(l_m, phi, dl, dphi, ddl, ddphi)

    def changed(
        self,
        t0_s: float,
        duration_s: float,
        l_m: float | None = None,
        phi_rad: float | None = None,
    ) -> FormationReference:
        """A change starting at ``t0_s`` from the state (value, rate, acceleration) at
        that instant.

        A value left out (None) keeps its own blend, which goes on if it is moving.
        """
        new_l, new_phi = self.length, self.phi
        if l_m is not None:
            new_l = _blend_from(self.length.state(t0_s), l_m, t0_s, duration_s)
        if phi_rad is not None:
            new_phi = _blend_from(self.phi.state(t0_s), phi_rad, t0_s, duration_s, angle=True)
        return FormationReference(new_l, new_phi)

    def peak_rates(
        self, from_s: float = -math.inf, until_s: float = math.inf
    ) -> tuple[float, float]:
        """Largest |dl*/dt| (m/s) and |dphi*/dt| (rad/s) of the blends between ``from_s``
        and ``until_s`` (1.875 |delta| / T for a blend from rest)."""
        return self.length.peak(1, from_s, until_s), self.phi.peak(1, from_s, until_s)

    def peak_accelerations(
        self, from_s: float = -math.inf, until_s: float = math.inf
    ) -> tuple[float, float]:
        """Largest |d2l*/dt2| (m/s^2) and |d2phi*/dt2| (rad/s^2) between the instants."""
        return self.length.peak(2, from_s, until_s), self.phi.peak(2, from_s, until_s)

    def breakpoints(self) -> tuple[float, ...]:
        """Instants where a blend starts or ends (its jerk jumps there)."""
        return tuple(sorted({b.t0_s for b in (self.length, self.phi) if not b._constant()}
                            | {b.end_s() for b in (self.length, self.phi)
                               if not b._constant()}))


@dataclass(frozen=True)
class ReferenceChange:
    """A requested change: target values (None = untouched) from ``t0_s`` over ``duration_s``."""

    t0_s: float
    duration_s: float
    l_m: float | None = None
    phi_rad: float | None = None


@dataclass(frozen=True)
class ReferenceSchedule:
    """A follower's reference over time: the reference in force from each change's start.

    Changes are kept in start order, so a change may be scheduled ahead of time (the
    common start instant of a fleet-wide change) while the current blend keeps running
    until then. A change inserted before others is applied first and the later ones are
    re-applied on top of it, each from the state at its own start.
    """

    initial: FormationReference
    changes: tuple[ReferenceChange, ...] = ()
    references: tuple[FormationReference, ...] = ()

    @classmethod
    def constant(cls, l_m: float, phi_rad: float) -> ReferenceSchedule:
        return cls(FormationReference.constant(l_m, phi_rad))

    @classmethod
    def resumed(
        cls, state: ReferenceSample, t_s: float, changes: Sequence[ReferenceChange]
    ) -> ReferenceSchedule:
        """The schedule that goes on from ``state`` (value, rate, acceleration; scalar
        fields) at ``t_s``, given every change requested so far, in the order requested.

        A value whose latest change (started at or before ``t_s``) has not ended goes on
        to that change's target, at rest when it ends: a quintic is fixed by its state at
        both ends, so this is the blend it was on. Any other value is at rest. Changes
        that start after ``t_s`` are applied as scheduled. This is how a restarted robot,
        or the supervisor from a robot's newest state, rebuilds the reference.
        """
        in_order = sorted(changes, key=lambda c: c.t0_s)
        started = [c for c in in_order if c.t0_s <= t_s]
        last_l = next((c for c in reversed(started) if c.l_m is not None), None)
        last_phi = next((c for c in reversed(started) if c.phi_rad is not None), None)
        l0, phi0 = float(state.l_m), float(state.phi_rad)
        length, phi = Blend(l0), Blend(phi0)
        if last_l is not None and last_l.l_m is not None and t_s < _end(last_l):
            length = _blend_from((l0, float(state.dl_mps), float(state.ddl_mps2)),
                                 last_l.l_m, t_s, _end(last_l) - t_s)
        if last_phi is not None and last_phi.phi_rad is not None and t_s < _end(last_phi):
            phi = _blend_from((phi0, float(state.dphi_rad_s), float(state.ddphi_rad_s2)),
                              last_phi.phi_rad, t_s, _end(last_phi) - t_s, angle=True)
        schedule = cls(FormationReference(length, phi))
        for c in in_order[len(started):]:
            schedule = schedule.with_change(c)
        return schedule

    def at(self, t_s: float) -> FormationReference:
        """The reference in force at ``t_s``."""
        i = bisect.bisect_right([c.t0_s for c in self.changes], t_s)
        return self.initial if i == 0 else self.references[i - 1]

    def sample(self, t_s: float) -> ReferenceSample:
        return self.at(t_s).sample(t_s)

    def with_change(self, change: ReferenceChange) -> ReferenceSchedule:
        """This schedule with ``change`` added (after any change with the same start)."""
        starts = [c.t0_s for c in self.changes]
        i = bisect.bisect_right(starts, change.t0_s)
        changes = (*self.changes[:i], change, *self.changes[i:])
        refs = list(self.references[:i])
        current = self.initial if i == 0 else refs[-1]
        for c in changes[i:]:
            current = current.changed(c.t0_s, c.duration_s, c.l_m, c.phi_rad)
            refs.append(current)
        return ReferenceSchedule(self.initial, changes, tuple(refs))

    def pruned(self, t_s: float) -> ReferenceSchedule:
        """The same schedule from ``t_s`` on, without the changes that no longer matter."""
        i = bisect.bisect_right([c.t0_s for c in self.changes], t_s)
        if i == 0:
            return self
        return ReferenceSchedule(self.references[i - 1], self.changes[i:], self.references[i:])

    def breakpoints(self) -> tuple[float, ...]:
        """Instants where a change starts or a blend starts or ends: between two of them
        the reference is one smooth polynomial of each value."""
        points = {c.t0_s for c in self.changes}
        for ref in (self.initial, *self.references):
            points.update(ref.breakpoints())
        return tuple(sorted(points))


def _end(change: ReferenceChange) -> float:
    return change.t0_s + change.duration_s


def relative_motion(
    follower_pose: tuple[float, float, float],
    follower_twist: Twist,
    leader_pose: tuple[float, float, float],
    leader_twist: Twist,
    lookahead_m: float,
) -> ReferenceSample:
    """Where the follower's look-ahead point is in the leader's body frame, as (l, phi),
    and how it moves (first and second derivatives) while both robots hold their twists.

    Poses are ``(x_m, y_m, theta_rad)`` in the world frame, twists ``(v_mps,
    omega_rad_s)``. A leader change takes this over as the new reference's starting
    state, so that neither the formation error nor the follower's command jumps. With
    r = R(theta_i)^T (p_j + d h(theta_j) - p_i) and S the rotation by +90 degrees:
    r' = R^T w - w_i S r and r'' = R^T w' - 2 w_i S r' + w_i^2 r, w the world velocity of
    the look-ahead point relative to the leader.
    """
    xj, yj, thj = follower_pose
    xi, yi, thi = leader_pose
    vj, wj = follower_twist
    vi, wi = leader_twist
    d = lookahead_m
    cj, sj, ci, si = math.cos(thj), math.sin(thj), math.cos(thi), math.sin(thi)
    # World frame: position, velocity and acceleration of the look-ahead point relative
    # to the leader's axle centre.
    px, py = xj + d * cj - xi, yj + d * sj - yi
    wx, wy = vj * cj - d * wj * sj - vi * ci, vj * sj + d * wj * cj - vi * si
    ax = -vj * wj * sj - d * wj * wj * cj + vi * wi * si
    ay = vj * wj * cj - d * wj * wj * sj - vi * wi * ci
    # Leader frame.
    rx, ry = px * ci + py * si, -px * si + py * ci
    ux, uy = wx * ci + wy * si, -wx * si + wy * ci
    drx, dry = ux + wi * ry, uy - wi * rx
    bx, by = ax * ci + ay * si, -ax * si + ay * ci
    ddrx = bx + 2.0 * wi * dry + wi * wi * rx
    ddry = by - 2.0 * wi * drx + wi * wi * ry
    # Polar: r = l (cos phi, sin phi).
    l_m = math.hypot(rx, ry)
    phi = math.atan2(ry, rx)
    cu, su = math.cos(phi), math.sin(phi)
    dl = drx * cu + dry * su
    if l_m == 0.0:  # on top of the leader: no bearing to turn
        return ReferenceSample(l_m, phi, dl, 0.0, ddrx * cu + ddry * su, 0.0)
    dphi = (-drx * su + dry * cu) / l_m
    ddl = ddrx * cu + ddry * su + l_m * dphi * dphi
    ddphi = (-ddrx * su + ddry * cu - 2.0 * dl * dphi) / l_m
    return ReferenceSample(l_m, phi, dl, dphi, ddl, ddphi)


def required_speed_mps(
    reference: FormationReference,
    leader_twists: Sequence[Twist],
    from_s: float,
    until_s: float = math.inf,
) -> float:
    """Estimated peak speed (m/s) of a follower's look-ahead point while ``reference``
    runs from ``from_s`` to ``until_s``, its leader driving any of ``leader_twists``.

    It moves with the leader, |v_i| + |w_i| l, plus the reference's own motion, at most
    |dl*/dt| + l |dphi*/dt|; each term is taken at its peak over the window (l at its
    largest), so this bounds the true speed from above.
    """
    l_max = reference.length.peak(0, from_s, until_s)
    dl, dphi = reference.peak_rates(from_s, until_s)
    leader = max((abs(v) + abs(w) * l_max for v, w in leader_twists), default=0.0)
    need = leader + dl + l_max * dphi
    return math.inf if math.isnan(need) else need


_DURATION_GRID = 160
_BISECTIONS = 48


def shortest_duration_s(
    before: FormationReference,
    change: ReferenceChange,
    leader_twists: Sequence[Twist],
    budget_mps: float,
    longest_s: float,
    until_s: float = math.inf,
    step_s: float = 0.1,
) -> float | None:
    """A duration for ``change``, applied to ``before``, whose blend stays within
    ``budget_mps`` (``required_speed_mps`` up to ``until_s``): the shortest one found,
    rounded up to a multiple of ``step_s`` (or of a tenth or a hundredth of it) that still
    passes. None if no duration up to ``longest_s`` does.

    From a moving state the need is not monotone in the duration (a long blend carries
    the starting acceleration far), so durations are scanned on a geometric grid and
    the first that passes is refined by bisection.
    """

    def passes(duration_s: float) -> bool:
        after = before.changed(change.t0_s, duration_s, change.l_m, change.phi_rad)
        return required_speed_mps(after, leader_twists, change.t0_s, until_s) <= budget_mps

    if longest_s < step_s:
        return None
    grid = np.geomspace(step_s, longest_s, _DURATION_GRID)
    first = next((k for k, d in enumerate(grid) if passes(float(d))), None)
    if first is None:
        return None
    if first == 0:
        return step_s
    lo, hi = float(grid[first - 1]), float(grid[first])
    for _ in range(_BISECTIONS):
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if passes(mid) else (mid, hi)
    for step in (step_s, step_s / 10.0, step_s / 100.0):
        rounded = math.ceil(hi / step - 1e-9) * step
        if rounded <= longest_s and passes(rounded):
            return rounded
    return hi


def first_infeasible_change(
    initial: FormationReference,
    changes: Sequence[ReferenceChange],
    leader_twists: Sequence[Twist],
    budget_mps: float,
    longest_s: float,
) -> tuple[int, float, float | None] | None:
    """The first of ``changes`` (scheduled for one follower, in any order) whose blend,
    while it runs (until the next change starts), needs more than ``budget_mps``:
    ``(index in changes, need_mps, shortest duration that passes or None)``; None if
    every change stays within it. Changes apply in start order, each from the state the
    earlier ones leave, as in ``ReferenceSchedule``."""
    order = sorted(range(len(changes)), key=lambda i: changes[i].t0_s)
    current = initial
    for n, i in enumerate(order):
        c = changes[i]
        until = changes[order[n + 1]].t0_s if n + 1 < len(order) else math.inf
        after = current.changed(c.t0_s, c.duration_s, c.l_m, c.phi_rad)
        need = required_speed_mps(after, leader_twists, c.t0_s, until)
        if need > budget_mps:
            return i, need, shortest_duration_s(current, c, leader_twists, budget_mps,
                                                longest_s, until)
        current = after
    return None
