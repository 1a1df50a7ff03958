"""Formation references l*(t), phi*(t): constant, or minimum-jerk changes between values.

A change moves a value from its current level by ``delta`` over ``duration_s`` along
s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5, tau = (t - t0)/T clipped to [0, 1], so value,
rate and acceleration are continuous. l* and phi* blend independently; phi* moves by the
target-minus-start difference wrapped into (-pi, pi].
"""

from __future__ import annotations

import bisect
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from robots.angles import wrap_angle

__all__ = [
    "Blend",
    "FormationReference",
    "ReferenceChange",
    "ReferenceSample",
    "ReferenceSchedule",
    "min_jerk",
    "stack_samples",
]

FloatOrArray = float | NDArray[np.float64]


@dataclass(frozen=True)
class ReferenceSample:
    """l* (m), phi* (rad) and their time derivatives at one instant; fields are floats or
    arrays of one shape (a batch of robots)."""

    l_m: FloatOrArray
    phi_rad: FloatOrArray
    dl_mps: FloatOrArray
    dphi_rad_s: FloatOrArray


def stack_samples(samples: list[ReferenceSample]) -> ReferenceSample:
    """Stack scalar samples into one batched sample with fields of shape ``(len(samples),)``."""
    return ReferenceSample(
        l_m=np.array([s.l_m for s in samples], dtype=np.float64),
        phi_rad=np.array([s.phi_rad for s in samples], dtype=np.float64),
        dl_mps=np.array([s.dl_mps for s in samples], dtype=np.float64),
        dphi_rad_s=np.array([s.dphi_rad_s for s in samples], dtype=np.float64),
    )


def min_jerk(tau: float) -> tuple[float, float]:
    """s(tau) and ds/dtau of the minimum-jerk profile, tau clipped to [0, 1]."""
    tau = min(max(tau, 0.0), 1.0)
    t2 = tau * tau
    return t2 * tau * (10.0 + tau * (-15.0 + 6.0 * tau)), 30.0 * t2 * (1.0 - tau) ** 2


@dataclass(frozen=True)
class Blend:
    """One scalar moving from ``start`` to ``start + delta`` between t0_s and t0_s + duration_s.

    ``duration_s == 0`` is a step at t0_s. A constant is a blend with delta 0.
    """

    start: float
    delta: float = 0.0
    t0_s: float = 0.0
    duration_s: float = 0.0

    def sample(self, t_s: float) -> tuple[float, float]:
        """(value, rate per second) at ``t_s``."""
        if self.delta == 0.0:
            return self.start, 0.0
        if self.duration_s <= 0.0:
            return (self.start + self.delta, 0.0) if t_s >= self.t0_s else (self.start, 0.0)
        s, ds = min_jerk((t_s - self.t0_s) / self.duration_s)
        return self.start + self.delta * s, self.delta * ds / self.duration_s

    def end_s(self) -> float:
        """Instant after which the value is constant."""
        return self.t0_s + self.duration_s


@dataclass(frozen=True)
class FormationReference:
    """The pair of blends that make up a follower's l*(t) and phi*(t)."""

    length: Blend
    phi: Blend

    @classmethod
    def constant(cls, l_m: float, phi_rad: float) -> FormationReference:
        return cls(Blend(l_m), Blend(phi_rad))

    def sample(self, t_s: float) -> ReferenceSample:
        l_m, dl = self.length.sample(t_s)
        phi, dphi = self.phi.sample(t_s)
        return ReferenceSample(l_m, phi, dl, dphi)

    def changed(
        self,
        t0_s: float,
        duration_s: float,
        l_m: float | None = None,
        phi_rad: float | None = None,
    ) -> FormationReference:
        """A change starting at ``t0_s`` from the values at that instant.

        A value left out (None) keeps its own blend, which goes on if it is moving.
        """
        new_l, new_phi = self.length, self.phi
        if l_m is not None:
            start, _ = self.length.sample(t0_s)
            new_l = Blend(start, l_m - start, t0_s, duration_s)
        if phi_rad is not None:
            start, _ = self.phi.sample(t0_s)
            start = float(wrap_angle(start))
            delta = float(wrap_angle(phi_rad - start))
            new_phi = Blend(start, delta, t0_s, duration_s)
        return FormationReference(new_l, new_phi)

    def peak_rates(self) -> tuple[float, float]:
        """Largest |dl*/dt| (m/s) and |dphi*/dt| (rad/s) over the blends: 1.875 delta / T."""

        def peak(b: Blend) -> float:
            return 0.0 if b.duration_s <= 0.0 else 1.875 * abs(b.delta) / b.duration_s

        return peak(self.length), peak(self.phi)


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
    re-applied on top of it, each from the value at its own start.
    """

    initial: FormationReference
    changes: tuple[ReferenceChange, ...] = ()
    references: tuple[FormationReference, ...] = ()

    @classmethod
    def constant(cls, l_m: float, phi_rad: float) -> ReferenceSchedule:
        return cls(FormationReference.constant(l_m, phi_rad))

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
