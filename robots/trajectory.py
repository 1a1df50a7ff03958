"""Leader plans: open-loop twists as a function of time (line, circle, figure eight, waypoints).

A plan is a sequence of constant-twist segments, optionally repeated; after the last
segment of a non-repeating plan the robot stops. The twist goes through the wheel
mapping and limit of the plant like any other command.
"""

from __future__ import annotations

import bisect
import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

from robots.angles import wrap_angle

__all__ = ["Segment", "SegmentPlan", "circle", "figure_eight", "line", "standstill", "waypoints"]


@dataclass(frozen=True)
class Segment:
    """``duration_s`` of constant forward speed ``v_mps`` and turn rate ``omega_rad_s``."""

    duration_s: float
    v_mps: float
    omega_rad_s: float


@dataclass(frozen=True)
class SegmentPlan:
    """Piecewise-constant twist plan starting at t = 0; ``repeat`` cycles it forever."""

    segments: tuple[Segment, ...]
    repeat: bool = False
    _ends_s: tuple[float, ...] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(
            self, "_ends_s", tuple(itertools.accumulate(s.duration_s for s in self.segments))
        )

    @property
    def period_s(self) -> float:
        return self._ends_s[-1] if self._ends_s else 0.0

    def twist_at(self, t_s: float) -> tuple[float, float]:
        """Planned (v_mps, omega_rad_s) at sim time ``t_s``; zero before t = 0 and after
        the end of a non-repeating plan."""
        period = self.period_s
        if t_s < 0.0 or period <= 0.0:
            return 0.0, 0.0
        if self.repeat:
            t_s = math.fmod(t_s, period)
        elif t_s >= period:
            return 0.0, 0.0
        i = bisect.bisect_right(self._ends_s, t_s)
        seg = self.segments[min(i, len(self.segments) - 1)]
        return seg.v_mps, seg.omega_rad_s

    def breakpoints(self, until_s: float) -> tuple[float, ...]:
        """Instants in [0, ``until_s``] where the planned twist may jump: the plan's start
        and every segment boundary (of every lap, when repeating)."""
        period = self.period_s
        points = [0.0]
        if period <= 0.0 or not math.isfinite(period):
            points += [e for e in self._ends_s if e <= until_s]
            return tuple(points)
        laps = math.floor(until_s / period) + 1 if self.repeat else 1
        for lap in range(laps):
            points += [lap * period + e for e in self._ends_s if lap * period + e <= until_s]
        return tuple(points)


def standstill() -> SegmentPlan:
    return SegmentPlan(())


def line(speed_mps: float) -> SegmentPlan:
    """Straight ahead forever."""
    return SegmentPlan((Segment(math.inf, speed_mps, 0.0),))


def circle(speed_mps: float, radius_m: float) -> SegmentPlan:
    """A circle of ``radius_m``; positive turns left (counter-clockwise)."""
    return SegmentPlan((Segment(math.inf, speed_mps, speed_mps / radius_m),))


def figure_eight(speed_mps: float, radius_m: float) -> SegmentPlan:
    """Two tangent circles of ``radius_m``: a full left loop, then a full right loop."""
    lap_s = 2.0 * math.pi * abs(radius_m) / abs(speed_mps)
    w = abs(speed_mps) / abs(radius_m)
    return SegmentPlan((Segment(lap_s, speed_mps, w), Segment(lap_s, speed_mps, -w)), repeat=True)


def waypoints(
    start_xy_theta: tuple[float, float, float],
    points_m: Sequence[tuple[float, float]],
    speed_mps: float,
    turn_rate_rad_s: float,
    repeat: bool = False,
) -> SegmentPlan:
    """Turn on the spot towards each point, then drive straight to it; stop at the last.

    With ``repeat`` the robot returns to its start and goes round again.
    """
    x, y, theta = start_xy_theta
    targets = list(points_m) + ([(x, y)] if repeat else [])
    segments: list[Segment] = []
    for px, py in targets:
        dist = math.hypot(px - x, py - y)
        if dist == 0.0:
            continue
        heading = math.atan2(py - y, px - x)
        turn = float(wrap_angle(heading - theta))
        if turn != 0.0:
            rate = math.copysign(turn_rate_rad_s, turn)
            segments.append(Segment(abs(turn) / turn_rate_rad_s, 0.0, rate))
        segments.append(Segment(dist / speed_mps, speed_mps, 0.0))
        x, y, theta = px, py, heading
    if repeat and segments:
        turn = float(wrap_angle(start_xy_theta[2] - theta))
        if turn != 0.0:
            segments.append(Segment(abs(turn) / turn_rate_rad_s, 0.0,
                                    math.copysign(turn_rate_rad_s, turn)))
    return SegmentPlan(tuple(segments), repeat=repeat and bool(segments))
