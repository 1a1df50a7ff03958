"""Checking operator requests against the fleet before anything is sent.

Pure functions over plain values: a requested change (``FollowerChange`` or
``ShapeChange``) and a snapshot of what the supervisor knows (``FleetView``). A request
either becomes the ``PlannedChange`` of each follower that carries it out, or raises
``RequestRejectedError`` with a reason an operator can act on; nothing half-applied.
The supervisor process maps the wire's requests to these and the plan back to
formation commands. The rules one command is judged by alone (finite values, duration,
minimum separation, self-lead, the wheel speed of its blend) are ``robots.rules``', which
every robot applies again to what it receives.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from robots.errors import FormationError
from robots.reference import (
    WHEEL_MARGIN,
    FormationReference,
    ReferenceChange,
    ReferenceSchedule,
    relative_motion,
    required_speed_mps,
    shortest_duration_s,
)
from robots.rules import (
    MAX_REQUEST_DURATION_S,
    below_min_separation,
    wheel_speed_needed_rad_s,
    why_below_min_separation,
    why_duration_refused,
    why_not_finite,
    why_self_lead,
    why_too_fast,
)
from supervisor.live.shapes import SHAPES, shape_slots

__all__ = [
    "MAX_DURATION_S",
    "WHEEL_MARGIN",
    "FleetView",
    "FollowerChange",
    "PlannedChange",
    "RequestRejectedError",
    "RobotView",
    "ShapeChange",
    "plan_request",
    "required_wheel_speed_rad_s",
]

MAX_DURATION_S = MAX_REQUEST_DURATION_S
"""Longest formation change accepted (``robots.rules.MAX_REQUEST_DURATION_S``)."""


class RequestRejectedError(FormationError, ValueError):
    """A request the supervisor will not carry out; ``str()`` is the reason."""


@dataclass(frozen=True)
class FollowerChange:
    """A requested change of one follower, blended over ``duration_s``: its distance
    ``l_m`` and bearing ``phi_rad`` to its leader and/or a new ``leader``; None leaves a
    value as it is."""

    robot: str
    duration_s: float
    l_m: float | None = None
    phi_rad: float | None = None
    leader: str | None = None


@dataclass(frozen=True)
class ShapeChange:
    """A requested arrangement of every follower of fleet leader ``root`` (None: the
    first robot without a leader) in a named ``shape`` (``shapes.SHAPES``), ``spacing_m``
    apart, over ``duration_s``."""

    shape: str
    spacing_m: float
    duration_s: float
    root: str | None = None


@dataclass(frozen=True)
class PlannedChange:
    """What one follower is told to do: blend to ``l_m`` and ``phi_rad`` (None: keep
    its value) over ``duration_s``, following ``leader`` from then on (None: the leader
    it has)."""

    robot_id: str
    duration_s: float
    l_m: float | None
    phi_rad: float | None
    leader: str | None


@dataclass(frozen=True)
class RobotView:
    """One robot as the supervisor sees it. ``pose`` = ``(x_m, y_m, theta_rad)`` and
    ``twist`` = ``(v_mps, omega_rad_s)`` from its newest state (None before any);
    ``target`` = ``(l_m, phi_rad)``, the (l*, phi*) its reference ends at after every
    change sent so far, None for a robot without leader; ``schedule`` the reference it is
    on (rebuilt from its newest state), None to take it at rest at ``target``."""

    robot_id: str
    leader: str | None
    wheel_radius_m: float
    lookahead_m: float
    max_wheel_speed_rad_s: float
    pose: tuple[float, float, float] | None = None
    twist: tuple[float, float] | None = None
    target: tuple[float, float] | None = None
    schedule: ReferenceSchedule | None = None


@dataclass(frozen=True)
class FleetView:
    """Every robot of the fleet by id, and the smallest l* a change may ask for."""

    robots: dict[str, RobotView]
    min_separation_m: float

    def root_of(self, robot_id: str) -> str:
        """The fleet leader at the top of ``robot_id``'s chain of leaders (where a cycle
        closes, the last robot before it)."""
        seen = {robot_id}
        current = robot_id
        while (lead := self.robots[current].leader) is not None:
            if lead in seen:
                break
            seen.add(lead)
            current = lead
        return current


def required_wheel_speed_rad_s(
    leader_twist: tuple[float, float],
    start: tuple[float, float],
    target: tuple[float, float],
    duration_s: float,
    wheel_radius_m: float,
) -> float:
    """Estimated peak wheel speed (rad/s) a follower needs for a change from rest.

    The look-ahead point must move with the leader (|v_i| + |w_i| l) plus the blend's
    own peak rates, 1.875 |delta| / T for l* and l* times that for phi* from rest
    (``robots.reference.required_speed_mps``).
    """
    blend = FormationReference.constant(*start).changed(0.0, duration_s, *target)
    return required_speed_mps(blend, [leader_twist], 0.0) / wheel_radius_m


def _shortest_duration_s(
    leader_twist: tuple[float, float], before: FormationReference, change: ReferenceChange,
    robot: RobotView,
) -> float | None:
    budget = WHEEL_MARGIN * robot.max_wheel_speed_rad_s * robot.wheel_radius_m
    return shortest_duration_s(before, change, [leader_twist], budget, MAX_DURATION_S)


def _finite(name: str, value: float | None) -> None:
    if (why := why_not_finite(name, value)) is not None:
        raise RequestRejectedError(why)


def _check_change(
    view: FleetView, req: FollowerChange, start_s: float, *, check_cycle: bool
) -> tuple[RobotView, str, tuple[float, float], tuple[float, float]]:
    """Validate one follower's change starting at sim time ``start_s``; returns (robot,
    leader, start (l, phi), target (l, phi))."""
    if req.robot not in view.robots:
        raise RequestRejectedError(
            f"robot {req.robot!r}: no such robot; expected one of {', '.join(sorted(view.robots))}"
        )
    robot = view.robots[req.robot]
    if robot.leader is None:
        raise RequestRejectedError(
            f"robot {req.robot!r}: it has no leader (it leads the fleet); only followers take "
            "formation changes"
        )
    _finite("l_m", req.l_m)
    _finite("phi", req.phi_rad)
    _finite("duration_s", req.duration_s)
    if req.l_m is None and req.phi_rad is None and req.leader is None:
        raise RequestRejectedError("nothing to change: give l_m, phi and/or leader")
    if (why := (why_duration_refused(req.duration_s, MAX_DURATION_S, step_allowed=False)
                or why_below_min_separation(req.l_m, view.min_separation_m))) is not None:
        raise RequestRejectedError(why)
    leader = robot.leader if req.leader is None else req.leader
    if req.leader is not None:
        if req.leader not in view.robots:
            raise RequestRejectedError(f"leader {req.leader!r}: no such robot")
        if (why := why_self_lead(req.robot, req.leader)) is not None:
            raise RequestRejectedError(why)
        walk: str | None = req.leader if check_cycle else None
        while walk is not None:
            if walk == req.robot:
                raise RequestRejectedError(
                    f"leader {req.leader!r}: {req.robot!r} would end up leading itself "
                    "(a cycle of leaders)"
                )
            walk = view.robots[walk].leader
    current = robot.target
    start = current
    here = None
    if req.leader is not None and req.leader != robot.leader:
        lead = view.robots[req.leader]
        if robot.pose is None or lead.pose is None:
            raise RequestRejectedError(
                f"leader {req.leader!r}: no state yet from {req.robot!r} or its new leader"
            )
        here = relative_motion(robot.pose, robot.twist or (0.0, 0.0), lead.pose,
                               lead.twist or (0.0, 0.0), robot.lookahead_m)
        start = (float(here.l_m), float(here.phi_rad))
    if start is None or current is None:
        raise RequestRejectedError(f"robot {req.robot!r}: no state from it yet; try again shortly")
    target = (req.l_m if req.l_m is not None else current[0],
              req.phi_rad if req.phi_rad is not None else current[1])
    lead_twist = view.robots[leader].twist or (0.0, 0.0)
    # The blend that will actually run: from the relative motion taken over at a leader
    # change, else from the state the robot's reference will be in at the start.
    if here is not None:
        before = FormationReference.from_state(here, start_s, req.duration_s, *target)
        change = ReferenceChange(start_s, req.duration_s, *target)
    else:
        before = (robot.schedule.at(start_s) if robot.schedule is not None
                  else FormationReference.constant(*start))
        change = ReferenceChange(start_s, req.duration_s, req.l_m, req.phi_rad)
    need = wheel_speed_needed_rad_s(before, change, lead_twist, robot.wheel_radius_m)
    if (why := why_too_fast(need, robot.max_wheel_speed_rad_s, WHEEL_MARGIN)) is not None:
        shortest = _shortest_duration_s(lead_twist, before, change, robot)
        hint = (f"; a duration_s of at least {shortest:g} s would do"
                if shortest is not None else "")
        raise RequestRejectedError(f"robot {req.robot!r}: {why}{hint}")
    return robot, leader, start, target


def plan_request(
    view: FleetView, request: FollowerChange | ShapeChange, *, start_s: float
) -> list[PlannedChange]:
    """The change of each follower that carries out ``request`` from sim time ``start_s``,
    all or nothing: either every change is valid against ``view`` (judged on the blend
    that will actually run from each robot's reference at ``start_s``) or
    ``RequestRejectedError`` says why not."""
    if isinstance(request, FollowerChange):
        checked = [(request, _check_change(view, request, start_s, check_cycle=True)[0])]
    else:
        # shape_slots builds a tree under the root (each slot follows the root or an
        # earlier slot), so the new topology has no cycle whatever the old one was.
        checked = [(s, _check_change(view, s, start_s, check_cycle=False)[0])
                   for s in _shape_changes(view, request)]
    planned = []
    for s, robot in checked:
        change_leader = s.leader is not None and s.leader != robot.leader
        planned.append(PlannedChange(
            robot_id=s.robot, duration_s=s.duration_s, l_m=s.l_m, phi_rad=s.phi_rad,
            leader=s.leader if change_leader else None,
        ))
    return planned


def _shape_changes(view: FleetView, req: ShapeChange) -> list[FollowerChange]:
    if req.shape not in SHAPES:
        raise RequestRejectedError(f"shape {req.shape!r}: expected one of {', '.join(SHAPES)}")
    _finite("spacing_m", req.spacing_m)
    _finite("duration_s", req.duration_s)
    if not req.spacing_m > 0.0:
        raise RequestRejectedError(f"spacing_m: {req.spacing_m:g} m; expected more than 0")
    roots = [rid for rid, r in view.robots.items() if r.leader is None]
    root = req.root if req.root is not None else (roots[0] if roots else None)
    if root is None or root not in view.robots:
        raise RequestRejectedError(f"root {req.root!r}: no such robot")
    if view.robots[root].leader is not None:
        raise RequestRejectedError(f"root {root!r}: it has a leader; expected a fleet leader")
    followers = [rid for rid in view.robots if rid != root and view.root_of(rid) == root]
    if not followers:
        raise RequestRejectedError(f"root {root!r}: it has no followers to arrange")
    sets = []
    for slot in shape_slots(req.shape, req.spacing_m, root, followers):
        if not math.isfinite(slot.l_m):
            raise RequestRejectedError(
                f"spacing_m: {req.spacing_m:g} m puts {slot.robot_id!r} out of any range"
            )
        if below_min_separation(slot.l_m, view.min_separation_m):
            raise RequestRejectedError(
                f"spacing_m: {req.spacing_m:g} m puts {slot.robot_id!r} {slot.l_m:g} m from its "
                f"leader, below min_separation_m {view.min_separation_m:g} m"
            )
        sets.append(FollowerChange(robot=slot.robot_id, l_m=slot.l_m, phi_rad=slot.phi_rad,
                                   duration_s=req.duration_s, leader=slot.leader))
    return sets
