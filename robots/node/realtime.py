"""The real-time runtime: a robot ticks against the wall clock from the fleet's start.

Tick ``k`` is due at ``start_ns + (k + phase) * period`` (``robots.fleet.tick_phases``)
and computes sim time ``k * period``, from the newest leader state that arrived, predicted
to that time when the scenario says so, and held (not tracked) once it is stale
(``robots.rules.leader_is_fresh``: by its receipt here, and its stamp through the
leader's clock offset, never against this clock as it reads). A robot that starts after
its first tick is a restart: it resumes from its last published state and joins at the
current tick.
"""

from __future__ import annotations

import logging
import math

from bus.messages import RobotState, StartMessage
from robots.node.robot import RobotNode
from robots.rules import leader_is_fresh

__all__ = ["MAX_CATCH_UP_TICKS", "run_realtime"]

log = logging.getLogger("formation.robot")

MAX_CATCH_UP_TICKS = 10
"""A real-time robot more ticks behind than this skips ahead instead of bursting."""


def run_realtime(node: RobotNode, start: StartMessage, ticks: int) -> int:
    """Run ticks 0 to ``ticks`` of the run ``start`` describes, or until shutdown; returns
    the exit code (0)."""
    node.inbox.forget_lockstep()
    dt_s = node.scenario.tick_s()
    dt_ns = round(dt_s * 1e9)
    timeout_ns = round(node.scenario.effective_leader_timeout_s() * 1e9)
    first_ns = start.start_ns + round(node.phase * dt_ns)
    k = 0
    if node.clock.now_ns() > first_ns + dt_ns:
        node.resume()
        k = math.ceil((node.clock.now_ns() - first_ns) / dt_ns)
    while k <= ticks and not node.shutdown.requested:
        deadline_ns = first_ns + k * dt_ns
        now = node.clock.now_ns()
        if now < deadline_ns:
            node.shutdown.wait((deadline_ns - now) / 1e9)
            continue
        behind = (now - deadline_ns) // dt_ns
        if behind > MAX_CATCH_UP_TICKS and k < ticks:
            # Far behind (the process was stopped or starved): the wheels kept turning
            # with the held command; carry the plant over the gap to the current tick.
            skip = min(int(behind), ticks - k)
            node.coast(skip * dt_s)
            log.warning("fell %d ticks behind; carried on at tick %d", skip, k + skip)
            k += skip
        # A tick a little late still runs, at its own sim time.
        t_s = k * dt_s
        node.apply_commands(t_s)
        leader, fresh = _leader_now(node, now, timeout_ns)
        node.publish(t_s, leader, fresh=fresh, predict=node.scenario.predict_leader)
        if k < ticks:
            node.coast(dt_s)
        k += 1
    log.info("%s at tick %d of %d: %d states published", "stopped" if node.shutdown.requested
             else "run over", min(k, ticks), ticks, node.seq)
    return 0


def _leader_now(node: RobotNode, now_ns: int, timeout_ns: int) -> tuple[RobotState | None, bool]:
    """The leader state to use at ``now_ns`` and whether it is fresh (a robot without a
    leader has nothing to be stale)."""
    if node.leader_id is None:
        return None, True
    leader, received_ns = node.inbox.leader_at(node.leader_id, now_ns)
    fresh = leader is not None and leader_is_fresh(
        now_ns, received_ns, leader.stamp_ns, timeout_ns,
        node.inbox.clock_offset_ns(node.leader_id))
    return leader, fresh
