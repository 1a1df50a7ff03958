"""The lockstep runtime: a robot steps once per supervisor tick, from its leader's state of
that same tick, so a distributed run reproduces the sampled simulation exactly.

Tick ``k`` waits for the supervisor's tick message ``k`` and, for a follower, for its
leader's state ``seq == k`` (never predicted, never stale: it is of this very tick).
"""

from __future__ import annotations

import logging

from bus.messages import RobotState
from robots.node.robot import WAIT_SLICE_S, RobotNode

__all__ = ["run_lockstep"]

log = logging.getLogger("formation.robot")


def run_lockstep(node: RobotNode, ticks: int) -> int:
    """Run ticks 0 to ``ticks`` as the supervisor hands them out; returns the exit code:
    0 at the end or on shutdown, 1 for a tick out of order."""
    dt_s = node.scenario.tick_s()
    for k in range(ticks + 1):
        tick = _next_tick(node)
        if tick is None:
            return 0
        if tick != k:
            log.error("lockstep: expected tick %d, got %d", k, tick)
            return 1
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
    return 0


def _next_tick(node: RobotNode) -> int | None:
    """The next tick from the supervisor, or None on shutdown."""
    while not node.shutdown.requested:
        if (tick := node.inbox.next_tick(WAIT_SLICE_S)) is not None:
            return tick
    return None


def _leader_state(node: RobotNode, leader_id: str, seq: int) -> RobotState | None:
    """State ``seq`` of ``leader_id``, or None on shutdown."""
    while (state := node.inbox.take_leader_state(leader_id, seq, WAIT_SLICE_S)) is None:
        if node.shutdown.requested:
            return None
    return state
