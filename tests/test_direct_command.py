"""A command put straight on a robot's key by a stranger (no ``--secure``: anyone on the
router may put there) is judged by the robot against the supervisor's limits: the ones
that would not have passed are refused, logged and counted (a switch of leader when it
is due), a scheduled step still applies, and a change an operator could have asked for
is taken."""

from __future__ import annotations

import json
import signal
import time
from collections.abc import Callable
from pathlib import Path

import pytest
import zenoh

from bus.keys import command_key
from bus.messages import FormationCommand, RobotState
from bus.session import client_config
from fleet_helpers import FleetWatcher, fleet_toml, follower, formation, free_endpoint, start_fleet

pytestmark = pytest.mark.fleet

SCENARIO = fleet_toml(
    "direct", 60.0, follower("follower"), follower("tail", "follower"),
    commands=[{"at_s": 0.5, "robot": "follower", "l_m": 0.35, "duration_s": 0.0}])
"""The follower starts at l* = 0.3 m; its one scheduled change is a step to 0.35 m. The
tail follows it."""


def _command(start_s: float, duration_s: float, l_m: float, robot_id: str = "follower",
             leader: str | None = None) -> bytes:
    return FormationCommand(seq=0, stamp_ns=time.time_ns(), robot_id=robot_id,
                            start_s=start_s, duration_s=duration_s, l_m=l_m,
                            leader=leader).model_dump_json().encode()


@pytest.mark.untimed
def test_a_direct_command_beyond_the_limits_is_refused_and_counted_and_one_within_taken(
    tmp_path: Path, write_scenario: Callable[[str, str], Path]
) -> None:
    record = tmp_path / "direct.mcap"
    endpoint = free_endpoint()
    run = start_fleet(write_scenario(SCENARIO, "direct"), record, endpoint)
    try:
        with FleetWatcher(endpoint, "direct") as watch:
            def stepped(s: RobotState) -> bool:
                return (s.robot_id == "follower" and s.reference is not None
                        and s.reference.l_m == 0.35)

            _, state = watch.wait_for(stepped, 60.0)
            assert state.rejected_messages == 0  # the scheduled step was taken
            n = len(watch.states)
            soon_s = state.sim_time_s + 0.5
            with zenoh.open(client_config(endpoint)) as stranger:
                for payload in (_command(soon_s, 0.0, 3.0),  # the red team's: 3 m in 0 s
                                _command(soon_s, 0.1, 3.0),  # 3 m in 0.1 s: ~5000 rad/s
                                _command(soon_s, 1.0, 0.4)):  # what an operator may ask
                    stranger.put(command_key("direct", "follower"), payload,
                                 congestion_control=zenoh.CongestionControl.BLOCK)
                # A switch of leader blended over 10 ms: judged when it is due.
                stranger.put(command_key("direct", "tail"),
                             _command(soon_s, 0.01, 0.3, "tail", leader="leader"),
                             congestion_control=zenoh.CongestionControl.BLOCK)

            def taken(s: RobotState) -> bool:
                return (s.robot_id == "follower" and s.reference is not None
                        and s.reference.l_m > 0.36)

            i, state = watch.wait_for(taken, 20.0, after=n)
            _, state = watch.wait_for(
                lambda s: s.robot_id == "follower" and s.rejected_messages >= 2, 20.0, after=i)
            assert state.rejected_messages == 2
            _, state = watch.wait_for(
                lambda s: s.robot_id == "follower" and s.sim_time_s >= soon_s + 1.0, 30.0)
            followed = [s.reference.l_m for s in watch.states
                        if s.robot_id == "follower" and s.reference is not None]
            assert max(followed) == pytest.approx(0.4)  # never 3 m
            _, tail = watch.wait_for(
                lambda s: s.robot_id == "tail" and s.rejected_messages >= 1, 20.0, after=n)
            _, tail = watch.wait_for(
                lambda s: s.robot_id == "tail" and s.sim_time_s >= soon_s + 0.5, 20.0)
            assert tail.rejected_messages == 1
            assert tail.leader is not None and tail.leader.id == "follower"
        result = formation("command", "status", "--json", "--fleet", "direct", "--connect",
                           endpoint, timeout_s=30)
        robots = {r["robot_id"]: r for r in json.loads(result.stdout)["robots"]}
        assert robots["follower"]["rejected_messages"] == 2
        assert robots["leader"]["rejected_messages"] == 0
        assert (robots["tail"]["leader"], robots["tail"]["rejected_messages"]) == ("follower", 1)
    finally:
        run.send_signal(signal.SIGINT)
        out, _ = run.communicate(timeout=120)
    assert run.returncode == 130, out
    log = (tmp_path / "direct.robot-follower.log").read_text(encoding="utf-8")
    assert "rejected command (1 so far): duration_s: 0 s; expected more than 0" in log
    assert "rejected command (2 so far): the change needs about " in log
    assert "rad/s at the wheels, above 100% of the 100 rad/s limit" in log
    tail_log = (tmp_path / "direct.robot-tail.log").read_text(encoding="utf-8")
    assert ("rejected command (1 so far): the switch to leader 'leader': the change needs"
            in tail_log)
    assert "now following" not in tail_log
