"""A robot takes each command once: the supervisor puts again, once its router is back,
the commands it put in the second before it found the router gone (a put in that moment
may have gone nowhere, or may have arrived), and a robot that already took one must not
take it twice (``robots.node.robot.RobotNode.apply_commands``)."""

from __future__ import annotations

import math
from collections.abc import Iterator

import pytest

from bus.keys import command_key
from bus.messages import FormationCommand
from fleet_helpers import StandInSample, isolated_robot_node
from robots.node.robot import COMMANDS_REMEMBERED, RobotNode

pytestmark = [pytest.mark.fleet, pytest.mark.untimed]

FLEET = "dedupe"




@pytest.fixture
def node() -> Iterator[RobotNode]:
    with isolated_robot_node("follower", FLEET) as robot:
        yield robot


def _put(node: RobotNode, cmd: FormationCommand) -> None:
    node.inbox.on_command(StandInSample(cmd.model_dump_json().encode(),  # type: ignore[arg-type]
                                  command_key(FLEET, "follower")))
    node.apply_commands(0.0)


def _command(seq: int, stamp_ns: int, l_m: float, start_s: float = 1.0) -> FormationCommand:
    return FormationCommand(seq=seq, stamp_ns=stamp_ns, robot_id="follower",
                            start_s=start_s, duration_s=2.0, l_m=l_m)


def test_a_command_put_twice_is_taken_once_and_the_next_one_still_taken(
    node: RobotNode,
) -> None:
    assert node.reference is not None
    before = node.reference.changes
    first = _command(0, 1_000, 0.4)
    _put(node, first)
    assert node.reference.changes == (*before, first_change := node.reference.changes[-1])
    assert first_change.l_m == 0.4
    _put(node, first)  # sent again after a router's loss
    assert node.reference.changes == (*before, first_change)
    _put(node, _command(1, 2_000, 0.5, start_s=4.0))
    assert [c.l_m for c in node.reference.changes[len(before):]] == [0.4, 0.5]
    assert node.inbox.rejected == 0


def test_a_restarted_supervisor_s_command_of_the_same_seq_is_a_new_one(node: RobotNode) -> None:
    """A supervisor started again numbers its commands from 0 again: the stamp tells its
    command 0 from the old one's."""
    assert node.reference is not None
    _put(node, _command(0, 1_000, 0.4))
    _put(node, _command(0, 9_000, 0.5, start_s=4.0))
    assert [c.l_m for c in node.reference.changes[-2:]] == [0.4, 0.5]


def test_a_command_refused_at_the_wheels_and_sent_again_is_refused_and_counted_once(
    node: RobotNode,
) -> None:
    assert node.reference is not None
    before = node.reference.changes
    # Half a turn of the bearing in a tenth of a second: far past the wheels' limit.
    too_fast = FormationCommand(seq=0, stamp_ns=1_000, robot_id="follower", start_s=1.0,
                                duration_s=0.1, phi_rad=math.pi / 2)
    _put(node, too_fast)
    assert node.inbox.rejected == 1
    _put(node, too_fast)
    assert node.inbox.rejected == 1
    assert node.reference.changes == before


def test_the_memory_of_commands_taken_is_bounded(node: RobotNode) -> None:
    """Only the last ``COMMANDS_REMEMBERED`` are remembered, so a run's long stream of
    commands costs no more; a resend covers one second's commands, far fewer. The oldest,
    forgotten, would be taken again."""
    assert node.reference is not None
    commands = [_command(seq, 1_000 + seq, 0.4 + 0.001 * (seq % 2), start_s=1.0 + 0.01 * seq)
                for seq in range(COMMANDS_REMEMBERED + 1)]
    for cmd in commands:
        _put(node, cmd)
    taken = len(node.reference.changes)
    _put(node, commands[-1])
    assert len(node.reference.changes) == taken
    _put(node, commands[0])
    assert len(node.reference.changes) == taken + 1
