"""Live requests checked on the blend that will actually run, from the state it starts in
(issue 12): a robot mid-change, and a leader change that takes over the relative motion."""

from __future__ import annotations

import math
from itertools import count

import pytest

from bus.messages import FormationCommand, SetRequest
from robots.reference import (
    WHEEL_MARGIN,
    FormationReference,
    ReferenceChange,
    ReferenceSchedule,
    relative_motion,
    required_speed_mps,
)
from supervisor.live.coordinator import formation_commands, requested_change
from supervisor.live.validation import FleetView, RequestRejectedError, RobotView, plan_request

START_S = 5.0
MOVING = ReferenceSchedule.constant(0.3, math.pi).with_change(
    ReferenceChange(3.0, 4.0, 0.5, math.pi - 1.2))
"""Robot a's reference: at 5 s it is halfway through turning phi* down by 1.2 rad."""


def _view(schedule: ReferenceSchedule | None, b_twist: tuple[float, float] = (0.05, 0.0)
          ) -> FleetView:
    def robot(rid: str, leader: str | None, x: float, twist: tuple[float, float],
              reference: tuple[float, float] | None = None,
              schedule: ReferenceSchedule | None = None) -> RobotView:
        return RobotView(robot_id=rid, leader=leader, wheel_radius_m=0.01, lookahead_m=0.04,
                         max_wheel_speed_rad_s=100.0, pose=(x, 0.0, 0.0), twist=twist,
                         target=reference, schedule=schedule)
    return FleetView({"lead": robot("lead", None, 0.0, (0.05, 0.0)),
                      "a": robot("a", "lead", -0.34, (0.05, 0.0), (0.5, math.pi - 1.2),
                                 schedule),
                      "b": robot("b", "a", -0.68, b_twist, (0.3, math.pi))},
                     min_separation_m=0.12)


def _plan(request: SetRequest, view: FleetView) -> list[FormationCommand]:
    seqs = count()
    planned = plan_request(view, requested_change(request), start_s=START_S)
    return formation_commands(planned, START_S, 1, lambda _rid: next(seqs))


def _suggested(error: pytest.ExceptionInfo[RequestRejectedError]) -> float:
    return float(str(error.value).split("at least ")[1].split(" s")[0])


def test_a_change_that_re_aims_a_running_blend_is_judged_on_the_blend_that_runs() -> None:
    sooner = SetRequest(robot="a", phi_rad=math.pi - 1.2, duration_s=0.5)
    # From rest at its target the request asks for nothing; from the state it is really
    # in (0.6 rad short of the target, turning at its peak rate) it must cover the rest
    # in half a second, which needs more than the wheels allow.
    (cmd,) = _plan(sooner, _view(None))
    assert cmd.duration_s == 0.5
    with pytest.raises(RequestRejectedError, match="rad/s at the wheels") as err:
        _plan(sooner, _view(MOVING))
    suggested = _suggested(err)
    assert suggested > 0.5
    (cmd,) = _plan(sooner.model_copy(update={"duration_s": suggested}), _view(MOVING))
    after = MOVING.at(START_S).changed(START_S, suggested, None, math.pi - 1.2)
    assert required_speed_mps(after, [(0.05, 0.0)], START_S) <= WHEEL_MARGIN
    shorter = MOVING.at(START_S).changed(START_S, suggested - 0.1, None, math.pi - 1.2)
    assert required_speed_mps(shorter, [(0.05, 0.0)], START_S) > WHEEL_MARGIN


def test_a_value_left_out_is_judged_on_its_own_running_blend() -> None:
    # Only l* is asked for (its own target, sooner); phi* goes on with its running blend,
    # and that blend's rate counts too.
    quick = SetRequest(robot="a", l_m=0.5, duration_s=0.3)
    (cmd,) = _plan(quick, _view(None))
    assert cmd.l_m == 0.5
    with pytest.raises(RequestRejectedError, match="rad/s at the wheels"):
        _plan(quick, _view(MOVING))
    alone = MOVING.at(START_S).changed(START_S, 0.3, 0.5, None)
    assert alone.phi == MOVING.at(START_S).phi
    assert required_speed_mps(alone, [(0.05, 0.0)], START_S) > WHEEL_MARGIN


def test_a_leader_change_is_judged_from_the_relative_motion_it_takes_over() -> None:
    # b, 0.68 m behind lead, closes on it at 0.45 m/s: backing off to 0.75 m has to
    # reverse that motion first, which a start from rest would ignore.
    switch = SetRequest(robot="b", leader="lead", l_m=0.75, phi_rad=math.pi, duration_s=0.3)
    (cmd,) = _plan(switch, _view(None))  # b in step with lead: a short change will do
    assert cmd.leader == "lead"
    with pytest.raises(RequestRejectedError, match="rad/s at the wheels") as err:
        _plan(switch, _view(None, b_twist=(0.5, 0.0)))
    suggested = _suggested(err)
    (cmd,) = _plan(switch.model_copy(update={"duration_s": suggested}),
                   _view(None, b_twist=(0.5, 0.0)))
    here = relative_motion((-0.68, 0.0, 0.0), (0.5, 0.0), (0.0, 0.0, 0.0), (0.05, 0.0), 0.04)
    assert here.dl_mps == pytest.approx(-0.45)
    after = FormationReference.from_state(here, START_S, suggested, 0.75, math.pi)
    assert required_speed_mps(after, [(0.05, 0.0)], START_S) <= WHEEL_MARGIN
