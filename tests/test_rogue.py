"""A rogue zenoh client floods every key of a running fleet with garbage and with
well-formed but wrong messages: nothing crashes, the formation holds, and the rejected
messages are counted in the status and in the recording."""

from __future__ import annotations

import json
import signal
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import zenoh

from bus.keys import (
    command_key,
    replies_key,
    request_key,
    resume_key,
    scenario_key,
    start_key,
    state_key,
    status_key,
    tick_key,
)
from bus.messages import (
    FormationCommand,
    Pose2D,
    RobotState,
    StartMessage,
    TickMessage,
    Twist2D,
    WheelSpeeds,
)
from bus.recording import LogReader
from bus.session import client_config
from fleet_helpers import FleetWatcher, formation, free_endpoint, processes_mentioning, start_fleet
from supervisor.offline.log_series import load_series

pytestmark = pytest.mark.fleet

FLEET = """
name = "rogue"
duration_s = 60.0
leader_timeout_s = 0.3
[robot]
gains = [1.5, 1.5]
[[robots]]
id = "leader"
trajectory = { kind = "circle", speed_mps = 0.05, radius_m = 1.0 }
[[robots]]
id = "f1"
leader = "leader"
[[robots]]
id = "f2"
leader = "f1"
"""

ROBOTS = ("leader", "f1", "f2")


def _state(robot_id: str, **changes: object) -> bytes:
    state = RobotState(
        robot_id=robot_id, seq=0, stamp_ns=time.time_ns(), sim_time_s=0.0, mode="leading",
        pose=Pose2D(x_m=3.0, y_m=-3.0, theta_rad=2.0), twist=Twist2D(v_mps=0.5, omega_rad_s=1),
        wheels=WheelSpeeds(left_rad_s=0.0, right_rad_s=0.0),
    )
    return state.model_copy(update=changes).model_dump_json().encode()


GARBAGE = [b"", b"\x00\xff\xfe", b"not json", b"[]", b"{}", b'{"seq": "x"}', b"null",
           b'{"robot_id": "f1", "seq": NaN}', b"9" * 10_000]
"""Payloads no message type accepts."""

ROUNDS = 20


def _hostile_payloads(now_ns: int) -> list[tuple[str, bytes]]:
    garbage = GARBAGE
    out: list[tuple[str, bytes]] = []
    for rid in ROBOTS:
        for g in garbage:
            out += [(state_key("rogue", rid), g), (command_key("rogue", rid), g)]
        other = next(r for r in ROBOTS if r != rid)
        out += [
            # A state on this robot's key claiming to be another robot.
            (state_key("rogue", rid), _state(other)),
            # A state from far in the future (it would win "newest" forever).
            (state_key("rogue", rid), _state(rid, sim_time_s=1e6, seq=10**6)),
            (state_key("rogue", rid), _state(rid, stamp_ns=now_ns + 10**12)),
            # Commands addressed to someone else, or making a robot lead itself, or
            # asking for a separation the robots cannot keep.
            (command_key("rogue", rid), FormationCommand(
                seq=0, stamp_ns=now_ns, robot_id=other, start_s=0.0, duration_s=1.0,
                l_m=0.9).model_dump_json().encode()),
            (command_key("rogue", rid), FormationCommand(
                seq=0, stamp_ns=now_ns, robot_id=rid, start_s=0.0, duration_s=1.0,
                leader=rid).model_dump_json().encode()),
            (command_key("rogue", rid), FormationCommand(
                seq=0, stamp_ns=now_ns, robot_id=rid, start_s=0.0, duration_s=1.0,
                l_m=0.01).model_dump_json().encode()),
            (command_key("rogue", rid), b'{"seq":0,"stamp_ns":0,"robot_id":"%s","start_s":NaN,'
             b'"duration_s":1.0,"l_m":0.5}' % rid.encode()),
        ]
    for key in (start_key("rogue"), tick_key("rogue"), scenario_key("rogue"),
                replies_key("rogue"), "formation/rogue/unknown/key"):
        out += [(key, g) for g in garbage]
    out += [
        (start_key("rogue"), StartMessage(
            seq=0, stamp_ns=now_ns, start_ns=now_ns, lockstep=True, duration_s=1.0,
        ).model_dump_json().encode()),
        (tick_key("rogue"), TickMessage(seq=0, stamp_ns=now_ns, tick=5).model_dump_json().encode()),
    ]
    return out


def test_a_rogue_client_on_every_key_crashes_nothing_and_the_formation_holds(
    tmp_path: Path, write_scenario: Callable[[str, str], Path]
) -> None:
    scenario = write_scenario(FLEET, "rogue")
    record = tmp_path / "rogue.mcap"
    endpoint = free_endpoint()
    run = start_fleet(scenario, record, endpoint)
    sent = garbage_sent = 0
    try:
        with FleetWatcher(endpoint, "rogue") as watch:
            watch.wait_for(lambda s: s.robot_id == "f2" and s.sim_time_s >= 2.0, 60.0)
            with zenoh.open(client_config(endpoint)) as rogue:
                for _ in range(ROUNDS):  # bounded flood
                    for key, payload in _hostile_payloads(time.time_ns()):
                        # Blocking, not dropped when the link is full (put's default), so
                        # everything sent arrives and the recording's count is exact.
                        rogue.put(key, payload, congestion_control=zenoh.CongestionControl.BLOCK)
                        sent += 1
                        garbage_sent += payload in GARBAGE
                for key in (request_key("rogue"), status_key("rogue"),
                            resume_key("rogue", "f1"), resume_key("rogue", "nobody")):
                    list(rogue.get(key, payload=b"\x00garbage", timeout=2.0))
            # Every robot keeps publishing, and keeps its formation.
            n = len(watch.states)
            for rid in ROBOTS:
                def recovered(s: RobotState, rid: str = rid) -> bool:
                    return s.robot_id == rid and s.mode != "holding" and s.rejected_messages > 0

                watch.wait_for(recovered, after=n, timeout_s=20.0)
        result = formation("command", "status", "--json", "--fleet", "rogue", "--connect",
                           endpoint, timeout_s=30)
        status = json.loads(result.stdout)
        assert all(r["alive"] for r in status["robots"])
        assert all(r["rejected_messages"] > 0 for r in status["robots"])
        assert status["supervisor_rejected"] > 0
    finally:
        run.send_signal(signal.SIGINT)
        out, _ = run.communicate(timeout=120)
    assert run.returncode == 130, out
    assert "exited with" not in out  # no process died
    assert not processes_mentioning(endpoint)
    log = load_series(record)
    for rid in ("f1", "f2"):
        s = log.robots[rid]
        # The fleet's own states (the rogue's spoofs, also recorded, carry no error).
        own = ~np.isnan(s.error[:, 0]) & (s.sim_time_s >= 1.0)
        assert s.true_position_error_m[own].max() < 5e-3, rid
        assert np.nanmax(s.reference[:, 0]) == 0.3  # no rogue command took effect
    # Well-formed spoofs on the right key are recorded as received (only --secure keeps
    # them out), but no robot acted on them: the followers above never left formation.
    spoofs = log.robots["leader"].pose[:, 0] == 3.0
    assert spoofs.any()
    # The recorder kept what did not validate, raw, and counted it.
    reader = LogReader(record)
    raw = [m for m in reader.messages() if not m.schema_name]
    assert garbage_sent > sent // 2
    # All the garbage, and each robot's command with a NaN start, every round: exactly.
    assert len(raw) == garbage_sent + ROUNDS * len(ROBOTS)
    states = [json.loads(m.data) for m in LogReader(record).messages()
              if m.topic == state_key("rogue", "f1") and m.schema_name]
    assert states[-1]["rejected_messages"] > 0
