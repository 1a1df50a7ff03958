"""The lockstep runtime: a robot steps once per supervisor tick, from its leader's state of
that same tick, so a distributed run reproduces the sampled simulation exactly.

Tick ``k`` waits for the supervisor's word that ticks up to ``k`` may go (a tick message
``j >= k``: ticks are handed out in order, so one that was lost is covered by any later
one) and, for a follower, for its leader's state ``seq == k`` (never predicted, never
stale: it is of this very tick). A tick this robot has already done is the clock saying
it heard nothing for a while (a router restart may have lost ticks or states): the robot
sends its last states again, so a follower waiting for one of them gets it.
"""

from __future__ import annotations

import logging
import time

from bus.messages import RobotState
from bus.session import has_router
from robots.node.robot import WAIT_SLICE_S, RobotNode

__all__ = ["run_lockstep"]

log = logging.getLogger("formation.robot")


def run_lockstep(node: RobotNode, ticks: int) -> int:
    """Run ticks 0 to ``ticks`` as the supervisor hands them out; returns the exit code:
    0 at the end or on shutdown, 1 when a leader's state never came."""
    dt_s = node.scenario.tick_s()
    released = -1  # every tick up to this one may go
    for k in range(ticks + 1):
        if k > released:
            tick = _next_tick(node, k)
            if tick is None:
                return 0
            released = tick
        node.apply_commands(k * dt_s)
        leader = None
        if node.leader_id is not None:
            leader = _leader_state(node, node.leader_id, k)
            if leader is None:
                return 0 if node.shutdown.requested else 1
        node.publish(k * dt_s, leader, fresh=True, predict=False)
        if k < ticks:
            node.coast(dt_s)
    log.info("run over at tick %d: %d states published", ticks, node.seq)
    _stay_for_the_clock(node)
    return 0


LINGER_S = 60.0
"""Longest a robot done with its last tick waits for the supervisor to end the run."""


def _stay_for_the_clock(node: RobotNode) -> None:
    """Stay until the supervisor has ended the run (its token gone with the router there),
    sending the last states again whenever the clock asks: a follower may still wait for
    one of this robot's states that a router restart lost. Bounded by ``LINGER_S``; at
    once when the supervisor's token was never seen (it may not be watched)."""
    deadline = time.monotonic() + LINGER_S
    while node.inbox.supervisor_seen and not node.shutdown.requested:
        if not node.inbox.supervisor_here.is_set() and has_router(node.session):
            return
        if time.monotonic() > deadline:
            log.warning("the supervisor did not end the run within %g s of the last tick",
                        LINGER_S)
            return
        if node.inbox.next_tick(WAIT_SLICE_S) is not None:
            node.republish_recent()


def _next_tick(node: RobotNode, k: int) -> int | None:
    """The supervisor's next word that tick ``k`` may go (the tick received, ``>= k``), or
    None on shutdown; a tick already done on the way asks for the last states again."""
    while not node.shutdown.requested:
        tick = node.inbox.next_tick(WAIT_SLICE_S)
        if tick is None:
            continue
        if tick >= k:
            return tick
        node.republish_recent()
    return None


def _leader_state(node: RobotNode, leader_id: str, seq: int) -> RobotState | None:
    """State ``seq`` of ``leader_id``, or None on shutdown."""
    while (state := node.inbox.take_leader_state(leader_id, seq, WAIT_SLICE_S)) is None:
        if node.shutdown.requested:
            return None
    return state
