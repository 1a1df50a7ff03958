"""``formation run --secure``: the router admits only the run's own processes, each to its
own keys; a stranger can neither change the formation nor spoof a robot."""

from __future__ import annotations

import json
import math
import signal
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import zenoh

from bus.keys import alive_key, command_key, request_key, state_key
from bus.messages import FormationCommand, Pose2D, RobotState, Twist2D, WheelSpeeds
from bus.recording import LogReader
from bus.session import client_config
from fleet_helpers import (
    fleet_toml,
    follower,
    formation,
    free_endpoint,
    processes_mentioning,
    start_fleet,
)
from supervisor.offline.log_series import load_series

pytestmark = pytest.mark.fleet

SCENARIO = fleet_toml("guarded", 60.0, follower("follower"), robot={"gains": [1.5, 1.5]})


def _status(endpoint: str, operator: Path, *, required: bool = True
            ) -> dict | None:  # type: ignore[type-arg]
    result = formation("command", "status", "--json", "--fleet", "guarded", "--connect",
                       endpoint, "--zenoh-config", str(operator), timeout_s=30)
    if not required and result.returncode != 0:
        return None  # the supervisor is not up yet
    assert result.returncode == 0, result.stdout + result.stderr
    status: dict = json.loads(result.stdout)  # type: ignore[type-arg]
    return status


def _started(endpoint: str, operator: Path) -> bool:
    if not operator.exists():
        return False
    status = _status(endpoint, operator, required=False)
    return status is not None and bool(status["started"])


def test_a_stranger_cannot_command_the_fleet_nor_spoof_a_robot_while_it_runs_undisturbed(
    tmp_path: Path, write_scenario: Callable[[str, str], Path]
) -> None:
    scenario = write_scenario(SCENARIO, "guarded")
    record = tmp_path / "guarded.mcap"
    endpoint = free_endpoint()
    run = start_fleet(scenario, record, endpoint, "--secure")
    operator = tmp_path / "guarded.secure" / "operator.json5"
    try:
        deadline = time.monotonic() + 60
        while not _started(endpoint, operator):
            assert time.monotonic() < deadline, "the secure fleet never started"
            time.sleep(0.2)  # polling a bounded wait on the operator's view
        # The stranger passes the router's authentication (it holds the operator's
        # password), but with an id of its own it matches no access-control subject.
        operator_auth = json.loads(operator.read_text())["transport"]["auth"]
        stranger_config = client_config(endpoint, wait_for_router=False)
        stranger_config.insert_json5("id", json.dumps("bad0bad0bad0bad0bad0bad0bad0bad0"))
        stranger_config.insert_json5("transport/auth", json.dumps(operator_auth))
        received: list[bytes] = []
        with zenoh.open(stranger_config) as stranger:
            sub = stranger.declare_subscriber("formation/guarded/**",
                                              lambda s: received.append(s.payload.to_bytes()))
            token = stranger.liveliness().declare_token(alive_key("guarded", "robot", "ghost"))
            cmd = FormationCommand(seq=0, stamp_ns=time.time_ns(), robot_id="follower",
                                   start_s=0.0, duration_s=1.0, l_m=0.9, phi_rad=0.0)
            spoof = RobotState(
                robot_id="leader", seq=10**6, stamp_ns=time.time_ns(), sim_time_s=1e6,
                mode="leading", pose=Pose2D(x_m=5.0, y_m=5.0, theta_rad=1.0),
                twist=Twist2D(v_mps=0.0, omega_rad_s=0.0),
                wheels=WheelSpeeds(left_rad_s=0.0, right_rad_s=0.0),
            )
            for _ in range(20):
                stranger.put(command_key("guarded", "follower"), cmd.model_dump_json())
                stranger.put(state_key("guarded", "leader"), spoof.model_dump_json())
            request = json.dumps({"request": {"kind": "set", "robot": "follower", "l_m": 0.9}})
            replies = list(stranger.get(request_key("guarded"), payload=request, timeout=2.0))
            assert [r for r in replies if r.ok is not None] == []
            status = _status(endpoint, operator)
            assert status is not None
            token.undeclare()
            sub.undeclare()
        # The stranger heard nothing of the fleet (only its own puts, which zenoh delivers
        # locally), and is not counted as one of its robots.
        own = {cmd.model_dump_json().encode(), spoof.model_dump_json().encode()}
        assert received and set(received) <= own
        assert {r["robot_id"] for r in status["robots"]} == {"leader", "follower"}
        # The operator, who holds the run's identity, is answered.
        ok = formation("command", "set", "follower", "--phi-deg", "130", "--duration-s", "3",
                       "--fleet", "guarded", "--connect", endpoint, "--zenoh-config",
                       str(operator), timeout_s=30)
        assert ok.returncode == 0 and ok.stdout.startswith("accepted"), ok.stdout + ok.stderr

        def follower_phi_deg() -> float:
            status = _status(endpoint, operator)
            assert status is not None
            ref = next(r for r in status["robots"] if r["robot_id"] == "follower")["reference"]
            return math.degrees(ref["phi_rad"])

        deadline = time.monotonic() + 30
        while abs(follower_phi_deg() - 130.0) > 1e-6:
            assert time.monotonic() < deadline, "the operator's change never completed"
            time.sleep(0.2)  # polling a bounded wait on the operator's view
    finally:
        run.send_signal(signal.SIGINT)
        out, _ = run.communicate(timeout=120)
    assert run.returncode == 130, out
    assert not processes_mentioning(endpoint)
    log = load_series(record)
    follower, leader = log.robots["follower"], log.robots["leader"]
    # No spoofed state reached anyone: the leader's recorded path is its own straight line.
    assert leader.pose[:, 1].max() < 1e-9 and leader.sim_time_s.max() < 100
    assert np.all(np.diff(leader.pose[np.argsort(leader.seq), 0]) >= 0)
    # The stranger's l* of 0.9 never took effect; the operator's phi* change did.
    assert np.nanmax(follower.reference[:, 0]) == 0.3
    assert math.degrees(follower.reference[np.argmax(follower.seq), 1]) == pytest.approx(130.0)
    order = np.argsort(follower.sim_time_s)
    assert follower.true_position_error_m[order][follower.sim_time_s[order] >= 1.0].max() < 5e-3
    assert all(m.topic.startswith("formation/guarded/") for m in LogReader(record).messages())
