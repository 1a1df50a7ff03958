"""Request validation: each rule, the wheel-speed estimate, all-or-nothing shapes.

Most requests are written as the wire's models and go the supervisor's way: mapped to
plain changes, planned, and the plan mapped to formation commands.
"""

from __future__ import annotations

import math
from itertools import count

import pytest

from bus.messages import FormationCommand, SetRequest, ShapeRequest
from supervisor.live.coordinator import formation_commands, requested_change
from supervisor.live.validation import (
    WHEEL_MARGIN,
    FleetView,
    FollowerChange,
    PlannedChange,
    RequestRejectedError,
    RobotView,
    ShapeChange,
    plan_request,
    required_wheel_speed_rad_s,
)


def _robot(rid: str, leader: str | None, x: float = 0.0, ref: tuple[float, float] | None = None
           ) -> RobotView:
    return RobotView(
        robot_id=rid, leader=leader, wheel_radius_m=0.01, lookahead_m=0.04,
        max_wheel_speed_rad_s=100.0, pose=(x, 0.0, 0.0), twist=(0.05, 0.0),
        target=ref if leader is not None else None,
    )


def _view() -> FleetView:
    ref = (0.3, math.pi)
    return FleetView(
        {"lead": _robot("lead", None), "a": _robot("a", "lead", -0.34, ref),
         "b": _robot("b", "a", -0.68, ref)},
        min_separation_m=0.12,
    )


def _plan(req: SetRequest | ShapeRequest, view: FleetView | None = None
          ) -> list[FormationCommand]:
    seqs = count()
    planned = plan_request(view or _view(), requested_change(req), start_s=5.0)
    return formation_commands(planned, 5.0, 123, lambda _rid: next(seqs))


def test_required_wheel_speed_adds_the_leader_motion_and_the_blend_peak_rates() -> None:
    need = required_wheel_speed_rad_s((0.05, 0.1), (0.3, 0.0), (0.5, math.pi / 2), 2.0, 0.01)
    expected = (0.05 + 0.1 * 0.5 + 1.875 * 0.2 / 2.0 + 0.5 * 1.875 * (math.pi / 2) / 2.0) / 0.01
    assert need == pytest.approx(expected)


def test_a_valid_set_becomes_one_command_starting_at_the_given_instant() -> None:
    (cmd,) = _plan(SetRequest(robot="a", l_m=0.4, phi_rad=2.5, duration_s=4.0))
    assert (cmd.robot_id, cmd.start_s, cmd.l_m, cmd.phi_rad, cmd.duration_s) == (
        "a", 5.0, 0.4, 2.5, 4.0)
    assert cmd.leader is None and cmd.stamp_ns == 123


@pytest.mark.parametrize(
    ("request_", "reason"),
    [
        (SetRequest(robot="ghost", l_m=0.4), "no such robot"),
        (SetRequest(robot="lead", l_m=0.4), "has no leader"),
        (SetRequest(robot="a"), "nothing to change"),
        (SetRequest(robot="a", l_m=0.05), "min_separation_m"),
        (SetRequest(robot="a", l_m=0.4, duration_s=0.0), "duration_s"),
        (SetRequest(robot="a", l_m=0.4, duration_s=-1.0), "duration_s"),
        (SetRequest(robot="a", l_m=0.4, duration_s=1e6), "duration_s"),
        (SetRequest(robot="a", leader="b"), "cycle"),
        (SetRequest(robot="a", leader="a"), "cannot lead itself"),
        (SetRequest(robot="a", leader="nobody"), "no such robot"),
        (SetRequest(robot="a", phi_rad=0.0, duration_s=0.5), "rad/s at the wheels"),
        (ShapeRequest(shape="line", spacing_m=0.05), "min_separation_m"),
        (ShapeRequest(shape="line", spacing_m=-1.0), "spacing_m"),
        (ShapeRequest(shape="line", spacing_m=0.3, root="a"), "has a leader"),
    ],
)
def test_an_invalid_request_is_rejected_with_its_reason(
    request_: SetRequest | ShapeRequest, reason: str
) -> None:
    with pytest.raises(RequestRejectedError, match=reason):
        _plan(request_)


def test_a_wheel_rejection_suggests_a_duration_that_would_pass() -> None:
    with pytest.raises(RequestRejectedError, match="at least") as err:
        _plan(SetRequest(robot="a", phi_rad=0.0, duration_s=0.5))
    suggested = float(str(err.value).split("at least ")[1].split(" s")[0])
    (cmd,) = _plan(SetRequest(robot="a", phi_rad=0.0, duration_s=suggested))
    assert cmd.duration_s == suggested
    need = required_wheel_speed_rad_s((0.05, 0.0), (0.3, math.pi), (0.3, 0.0), suggested, 0.01)
    assert need <= WHEEL_MARGIN * 100.0


def test_a_leader_change_starts_from_the_measured_relative_position() -> None:
    # b is 0.68 m behind lead (look-ahead point 0.64 m): switching to lead with l* = 0.64
    # needs no motion at all, so even a short change passes the wheel check.
    (cmd,) = _plan(SetRequest(robot="b", leader="lead", l_m=0.64, duration_s=0.2))
    assert cmd.leader == "lead"


def test_a_shape_that_rewires_leaders_is_checked_against_its_final_topology() -> None:
    # Column makes a follow lead and b follow a (as now); a wedge makes b follow lead.
    cmds = _plan(ShapeRequest(shape="wedge", spacing_m=0.3, duration_s=6.0))
    assert {c.robot_id: c.leader for c in cmds} == {"a": None, "b": "lead"}


def test_a_shape_is_all_or_nothing() -> None:
    view = _view()
    crowded = FleetView(view.robots, min_separation_m=0.5)
    with pytest.raises(RequestRejectedError):
        _plan(ShapeRequest(shape="diamond", spacing_m=0.45), crowded)


def test_a_plain_follower_change_plans_plain_values_and_keeps_an_unchanged_leader() -> None:
    planned = plan_request(_view(), FollowerChange(robot="b", duration_s=4.0, l_m=0.4,
                                                   leader="a"), start_s=5.0)
    assert planned == [PlannedChange(robot_id="b", duration_s=4.0, l_m=0.4, phi_rad=None,
                                     leader=None)]


def test_a_plain_shape_change_plans_one_change_per_follower() -> None:
    planned = plan_request(_view(), ShapeChange(shape="column", spacing_m=0.3, duration_s=6.0),
                           start_s=5.0)
    assert [(p.robot_id, p.l_m, p.phi_rad) for p in planned] == [
        ("a", 0.3, math.pi), ("b", 0.3, math.pi)]


def test_an_unknown_shape_is_rejected_with_the_shapes_there_are() -> None:
    with pytest.raises(RequestRejectedError, match="expected one of line, column"):
        plan_request(_view(), ShapeChange(shape="circle", spacing_m=0.3, duration_s=6.0),
                     start_s=5.0)
