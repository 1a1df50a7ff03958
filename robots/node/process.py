"""The robot process: one robot's plant and controller around a zenoh session.

It publishes its state every control tick on ``formation/<fleet>/robot/<id>/state``;
a follower subscribes to its leader's state and to its own command key. It waits for the
supervisor's start message, then runs the run's runtime: real time
(``robots.node.realtime``) or lockstep (``robots.node.lockstep``). ``formation robot``
runs ``run_robot``.
"""

from __future__ import annotations

from pathlib import Path

from bus.keys import settle_key
from bus.session import ShutdownFlag, client_config, open_session
from robots.node.lockstep import run_lockstep
from robots.node.realtime import run_realtime
from robots.node.robot import RobotNode
from robots.scenario import Scenario, tick_count

__all__ = ["run_node", "run_robot"]


def run_node(node: RobotNode) -> int:
    """Wait for the start and run the run on ``node``; returns an exit code."""
    start = node.wait_start()
    if start is None:
        return 0
    ticks = tick_count(start.duration_s, node.scenario.control_rate_hz)
    with node.publishing(lockstep=start.lockstep):
        if start.lockstep:
            return run_lockstep(node, ticks)
        return run_realtime(node, start, ticks)


def run_robot(
    scenario: Scenario, robot_id: str, *, connect: str, fleet: str,
    zenoh_config: Path | None = None,
) -> int:
    """Run robot ``robot_id`` until the run ends or SIGINT/SIGTERM; returns an exit code."""
    shutdown = ShutdownFlag()
    with (open_session(client_config(connect, extra_config=zenoh_config), shutdown,
                       settle_on=settle_key(fleet)) as session,
          RobotNode(scenario, robot_id, session, fleet, shutdown) as node):
        return run_node(node)
