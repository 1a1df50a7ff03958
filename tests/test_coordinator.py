"""The supervisor process's pure edges: wire requests to validation's plain changes and
back to formation commands, field for field, and the keys it reads."""

from __future__ import annotations

import dataclasses
import math

import pytest

from bus.keys import alive_key, resume_key, settle_key, state_key
from bus.messages import FormationCommand, SetRequest, ShapeRequest
from supervisor.live.coordinator import (
    _alive_role,
    _resume_robot,
    formation_commands,
    lockstep_batch,
    lockstep_release,
    requested_change,
)
from supervisor.live.validation import FollowerChange, PlannedChange, ShapeChange


def _fields(cls: type) -> set[str]:
    return {f.name for f in dataclasses.fields(cls)}


def test_a_set_request_maps_to_a_follower_change_field_for_field() -> None:
    assert _fields(FollowerChange) == set(SetRequest.model_fields) - {"kind"}
    request = SetRequest(robot="f1", l_m=0.4, phi_rad=2.5, duration_s=3.0, leader="f2")
    change = requested_change(request)
    assert isinstance(change, FollowerChange)
    assert dataclasses.asdict(change) == request.model_dump(exclude={"kind"})


def test_a_shape_request_maps_to_a_shape_change_field_for_field() -> None:
    assert _fields(ShapeChange) == set(ShapeRequest.model_fields) - {"kind"}
    request = ShapeRequest(shape="diamond", spacing_m=0.3, duration_s=4.0, root="leader")
    change = requested_change(request)
    assert isinstance(change, ShapeChange)
    assert dataclasses.asdict(change) == request.model_dump(exclude={"kind"})


def test_a_set_request_keeps_the_wire_default_duration() -> None:
    assert requested_change(SetRequest(robot="f1", l_m=0.4)).duration_s == 5.0


def test_a_plan_maps_to_commands_that_start_together_with_their_own_sequence_numbers() -> None:
    command_only = {"seq", "stamp_ns", "start_s"}
    assert _fields(PlannedChange) == set(FormationCommand.model_fields) - command_only
    planned = [PlannedChange("a", 4.0, 0.4, None, None),
               PlannedChange("b", 4.0, None, math.pi, "lead")]
    seqs = {"a": 7, "b": 2}
    commands = formation_commands(planned, 5.0, 123, seqs.__getitem__)
    assert [c.model_dump(exclude=command_only) for c in commands] == [
        dataclasses.asdict(p) for p in planned]
    assert [(c.seq, c.stamp_ns, c.start_s) for c in commands] == [(7, 123, 5.0), (2, 123, 5.0)]


@pytest.mark.parametrize(
    ("key", "role"),
    [
        (alive_key("fleet", "robot", "f1"), "robot"),
        (alive_key("fleet", "recorder", "recorder"), "recorder"),
        (alive_key("fleet", "supervisor", "supervisor"), "supervisor"),
        (settle_key("fleet"), None),
        (state_key("fleet", "f1"), None),
        ("elsewhere/fleet/alive/robot/f1", None),
    ],
)
def test_an_alive_key_gives_its_role_and_any_other_key_none(key: str, role: str | None) -> None:
    assert _alive_role(key) == role


def test_a_resume_key_gives_its_robot_and_any_other_key_none() -> None:
    assert _resume_robot(resume_key("fleet", "f1")) == "f1"
    assert _resume_robot(state_key("fleet", "f1")) is None


def _released_ticks(ticks: int, window: int) -> list[int]:
    """The ticks the clock hands out, one message each, when every tick is answered in
    turn (``done`` from -1 to ``ticks``)."""
    released, sent = -1, []
    for done in range(-1, ticks + 1):
        upto = lockstep_release(done, released, ticks, window, lockstep_batch(window))
        if upto is not None:
            assert upto > released
            sent.append(upto)
            released = upto
        # Robots must always hold a tick beyond the last one answered, else the run stops.
        assert released > done or done == ticks
        assert released <= done + window
    return sent


@pytest.mark.parametrize(("ticks", "window", "sent"), [
    (50, 16, [15, 23, 31, 39, 47, 50]),
    (5, 16, [5]),
    (16, 16, [15, 16]),
    (4, 1, [0, 1, 2, 3, 4]),
    (10, 3, [2, 3, 4, 5, 6, 7, 8, 9, 10]),
])
def test_the_clock_hands_out_ticks_in_batches_of_half_its_window_and_always_the_last(
        ticks: int, window: int, sent: list[int]) -> None:
    assert _released_ticks(ticks, window) == sent


def test_a_tick_already_handed_out_is_not_handed_out_again() -> None:
    assert lockstep_release(3, 19, 100, 16, 8) is None
    assert lockstep_release(-1, 15, 100, 16, 8) is None
