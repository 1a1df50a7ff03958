"""Tests for robots.node.inbox: what a robot's callbacks accept, reject and hand over.

The callbacks read only ``sample.payload.to_bytes()`` and ``sample.key_expr``, so these
tests feed them stand-in samples: no session, no process.
"""

from __future__ import annotations

import time
from typing import Any, cast

import numpy as np
import pytest

from bus.impairment import LinkImpairment
from bus.keys import command_key, start_key, state_key, tick_key
from bus.messages import (
    FormationCommand,
    Pose2D,
    RobotState,
    StartMessage,
    TickMessage,
    Twist2D,
    WheelSpeeds,
)
from fleet_helpers import StandInSample
from robots.node.inbox import Inbox
from robots.rules import FUTURE_TOLERANCE_NS

FLEET = "inbox"
MIN_SEPARATION_M = 0.2




def _sample(message: Any, key: str) -> Any:
    return StandInSample(message.model_dump_json().encode(), key)


def _inbox(delay_ms: float = 0.0, loss: float = 0.0) -> Inbox:
    return Inbox("follower", MIN_SEPARATION_M, LinkImpairment(
        delay_ms, 0.0, loss, np.random.default_rng(0)))


def _state(robot_id: str = "leader", seq: int = 0, sim_time_s: float = 0.0,
           stamp_ns: int | None = None) -> RobotState:
    return RobotState(
        robot_id=robot_id, seq=seq, stamp_ns=time.time_ns() if stamp_ns is None else stamp_ns,
        sim_time_s=sim_time_s, mode="leading", pose=Pose2D(x_m=0.0, y_m=0.0, theta_rad=0.0),
        twist=Twist2D(v_mps=0.05, omega_rad_s=0.0),
        wheels=WheelSpeeds(left_rad_s=5.0, right_rad_s=5.0))


def _command(**changes: Any) -> FormationCommand:
    fields: dict[str, Any] = {"seq": 0, "stamp_ns": 1, "robot_id": "follower", "start_s": 1.0,
                              "duration_s": 2.0, "l_m": 0.4, "phi_rad": 1.5}
    return FormationCommand(**(fields | changes))


def _start(inbox: Inbox, *, lockstep: bool) -> None:
    inbox.on_start(_sample(StartMessage(seq=0, stamp_ns=1, start_ns=time.time_ns(),
                                        lockstep=lockstep, duration_s=20.0),
                           start_key(FLEET)))


def _leader(inbox: Inbox, state: RobotState, key: str | None = None) -> int:
    """Feed ``state`` to ``on_leader``; how many rejections it added."""
    before = inbox.rejected
    inbox.on_leader(_sample(state, state_key(FLEET, "leader") if key is None else key))
    return inbox.rejected - before


@pytest.mark.parametrize(
    "command",
    [_command(robot_id="other"), _command(leader="follower"), _command(l_m=0.19),
     _command(duration_s=0.0, l_m=3.0), _command(duration_s=601.0)],
    ids=["addressed to another robot", "making the robot lead itself",
         "below the minimum separation", "a step no scenario scheduled",
         "longer than an operator may ask"],
)
def test_a_command_the_robot_must_not_follow_is_rejected(command: FormationCommand) -> None:
    inbox = _inbox()
    inbox.on_command(_sample(command, command_key(FLEET, "follower")))
    assert inbox.rejected == 1
    assert list(inbox.waiting_commands()) == []


@pytest.mark.parametrize(
    "key", [f"formation/{FLEET}/robot/*/command", f"formation/{FLEET}/robot/other/command",
            f"formation/{FLEET}/robot/follower/state"],
    ids=["a pattern", "another robot's command key", "a state key"])
def test_a_command_counts_only_on_the_robot_s_own_command_key(key: str) -> None:
    inbox = _inbox()
    inbox.on_command(_sample(_command(), key))
    assert inbox.rejected == 1
    assert list(inbox.waiting_commands()) == []


def test_a_step_the_scenario_scheduled_is_taken_and_only_as_scheduled() -> None:
    inbox = Inbox("follower", MIN_SEPARATION_M, LinkImpairment(0.0, 0.0, 0.0,
                  np.random.default_rng(0)), scheduled=frozenset({(1.0, 0.0, 0.4, 1.5)}))
    step = _command(duration_s=0.0)  # start_s 1.0, l_m 0.4, phi_rad 1.5: as scheduled
    inbox.on_command(_sample(step, command_key(FLEET, "follower")))
    inbox.on_command(_sample(_command(duration_s=0.0, l_m=0.5),
                             command_key(FLEET, "follower")))
    assert inbox.rejected == 1
    assert list(inbox.waiting_commands()) == [step]


def test_valid_commands_wait_in_arrival_order_until_taken() -> None:
    inbox = _inbox()
    commands = [_command(seq=0, l_m=MIN_SEPARATION_M), _command(seq=1, l_m=None),
                _command(seq=2, leader="leader")]
    for c in commands:
        inbox.on_command(_sample(c, command_key(FLEET, "follower")))
    assert inbox.rejected == 0
    assert list(inbox.waiting_commands()) == commands
    assert list(inbox.waiting_commands()) == []


@pytest.mark.parametrize(
    ("state", "key"),
    [
        (_state(robot_id="other"), state_key(FLEET, "leader")),
        (_state(), command_key(FLEET, "leader")),
        (_state(), "somewhere/else"),
        (_state(stamp_ns=time.time_ns() + 3600 * FUTURE_TOLERANCE_NS), state_key(FLEET, "leader")),
    ],
    ids=["another robot's state on the leader's key", "a state on a command key",
         "a key of no fleet", "stamped in the future"],
)
def test_a_leader_state_that_is_not_what_its_key_promises_is_rejected(
    state: RobotState, key: str
) -> None:
    inbox = _inbox()
    assert _leader(inbox, state, key) == 1
    # Keys are parsed once and remembered: the second time is judged the same.
    assert _leader(inbox, state, key) == 1
    assert inbox.newest("leader") is None and inbox.newest("other") is None


def test_more_keys_than_the_robot_remembers_are_each_still_judged() -> None:
    inbox = _inbox()
    for k in range(100):
        assert _leader(inbox, _state(robot_id=f"r{k}", seq=0), state_key(FLEET, f"r{k}")) == 0
        assert _leader(inbox, _state(robot_id="leader"), state_key(FLEET, f"r{k}")) == 1
    assert inbox.newest("r99") is not None


def test_a_real_time_leader_state_ahead_of_the_fleet_clock_is_rejected() -> None:
    inbox = _inbox()
    _start(inbox, lockstep=False)
    assert _leader(inbox, _state(sim_time_s=30.0)) == 1
    assert _leader(inbox, _state(sim_time_s=0.0)) == 0


def test_a_lockstep_leader_state_may_be_ahead_of_the_wall_clock_and_is_kept_by_seq() -> None:
    inbox = _inbox()
    _start(inbox, lockstep=True)
    for seq in range(3):
        assert _leader(inbox, _state(seq=seq, sim_time_s=30.0 + seq)) == 0
    assert inbox.newest("leader") is None  # lockstep takes states by seq only
    taken = inbox.take_leader_state("leader", 1, 0.0)
    assert taken is not None and taken.seq == 1
    assert inbox.take_leader_state("leader", 0, 0.0) is None  # older ones went with it
    assert inbox.take_leader_state("leader", 2, 0.0) is not None


def test_before_the_start_a_leader_state_is_kept_for_either_runtime() -> None:
    inbox = _inbox()
    assert _leader(inbox, _state(seq=4)) == 0
    assert inbox.newest("leader") == inbox.by_seq[("leader", 4)]
    inbox.forget_lockstep()
    assert inbox.by_seq == {}
    assert inbox.newest("leader") is not None


def test_an_older_leader_state_arriving_late_does_not_replace_a_newer_one() -> None:
    inbox = _inbox()
    _start(inbox, lockstep=False)
    _leader(inbox, _state(seq=2, sim_time_s=0.04))
    _leader(inbox, _state(seq=1, sim_time_s=0.02))
    newest = inbox.newest("leader")
    assert newest is not None and newest.seq == 2


def test_an_impaired_link_holds_a_leader_state_back_until_its_release() -> None:
    inbox = _inbox(delay_ms=50.0)
    _start(inbox, lockstep=False)
    before = time.time_ns()
    _leader(inbox, _state())
    after = time.time_ns()
    assert inbox.leader_at("leader", before) == (None, 0)
    state, received_ns = inbox.leader_at("leader", after + 60_000_000)
    assert state is not None
    assert before + 50_000_000 <= received_ns <= after + 50_000_000


def test_a_lossy_link_drops_leader_states_and_counts_them() -> None:
    inbox = _inbox(loss=1.0)
    _start(inbox, lockstep=False)
    for seq in range(5):
        assert _leader(inbox, _state(seq=seq)) == 0
    assert inbox.dropped == 5
    assert inbox.leader_at("leader", time.time_ns() + 10**10) == (None, 0)


def test_ticks_are_queued_in_lockstep_and_rejected_in_real_time() -> None:
    lockstep, realtime = _inbox(), _inbox()
    _start(lockstep, lockstep=True)
    _start(realtime, lockstep=False)
    for inbox in (lockstep, realtime):
        inbox.on_tick(_sample(TickMessage(seq=0, stamp_ns=1, tick=0), tick_key(FLEET)))
    assert lockstep.next_tick(0.0) == 0 and lockstep.rejected == 0
    assert realtime.next_tick(0.0) is None and realtime.rejected == 1


def test_only_the_first_start_message_counts() -> None:
    inbox = _inbox()
    _start(inbox, lockstep=True)
    _start(inbox, lockstep=False)
    assert inbox.started.is_set()
    assert inbox.start is not None and inbox.start.lockstep


def test_a_flood_of_garbage_on_the_leaders_key_does_not_push_out_its_valid_state() -> None:
    inbox = _inbox()
    _start(inbox, lockstep=False)
    _leader(inbox, _state(seq=3, sim_time_s=0.06))
    for garbage in (b"", b"not json", b"{}", b'{"seq": 9}') * 1000:
        inbox.on_leader(cast(Any, StandInSample(garbage, state_key(FLEET, "leader"))))
    newest = inbox.newest("leader")
    assert newest is not None and newest.seq == 3
    assert inbox.rejected == 4000


@pytest.mark.parametrize("offset_s", [-2.0, -0.15, 0.15, 2.0])
def test_a_leader_whose_clock_is_off_by_seconds_is_taken_and_its_offset_learnt(
    offset_s: float,
) -> None:
    inbox = _inbox()
    # The run started 5 s ago: every leader's own clock, however off, is past its start.
    inbox.on_start(_sample(StartMessage(seq=0, stamp_ns=1, start_ns=time.time_ns() - 5 * 10**9,
                                        lockstep=False, duration_s=20.0), start_key(FLEET)))
    offset_ns = round(offset_s * 1e9)
    for seq in range(3):
        stamp = time.time_ns() + offset_ns
        assert _leader(inbox, _state(seq=seq, sim_time_s=0.02 * seq, stamp_ns=stamp)) == 0
    newest = inbox.newest("leader")
    assert newest is not None and newest.seq == 2
    assert abs(inbox.clock_offset_ns("leader") - offset_ns) < 50_000_000  # less its delivery


def test_once_its_offset_is_known_a_stamp_beyond_it_is_from_the_future() -> None:
    inbox = _inbox()
    _start(inbox, lockstep=False)
    assert _leader(inbox, _state(seq=0, stamp_ns=time.time_ns() + 2 * 10**9)) == 0
    assert _leader(inbox, _state(seq=1, stamp_ns=time.time_ns() + 4 * 10**9)) == 1


def test_a_leader_restarted_afresh_replaces_a_stale_state_whatever_its_seq() -> None:
    timeout_ns = 100_000_000
    inbox = Inbox("follower", MIN_SEPARATION_M, LinkImpairment(
        0.0, 0.0, 0.0, np.random.default_rng(0)), timeout_ns)
    _start(inbox, lockstep=False)
    _leader(inbox, _state(seq=50, sim_time_s=1.0))
    _leader(inbox, _state(seq=0, sim_time_s=0.0))
    newest = inbox.newest("leader")
    assert newest is not None and newest.seq == 50  # the one in use is fresh: kept
    with inbox.changed:
        inbox.received_ns["leader"] -= 2 * timeout_ns  # ... until it is stale
    _leader(inbox, _state(seq=1, sim_time_s=0.02))
    newest = inbox.newest("leader")
    assert newest is not None and newest.seq == 1
