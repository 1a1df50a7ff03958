"""``formation command`` against a live real-time fleet: set, shape, validation. (What
status says of a killed or hung robot: tests/test_faults.py.)"""

from __future__ import annotations

import json
import math
import signal
import subprocess
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zenoh

from bus.keys import replies_key, request_key
from bus.messages import RobotState
from bus.recording import LogReader
from bus.session import client_config
from fleet_helpers import (
    FleetWatcher,
    fleet_toml,
    follower,
    formation,
    free_endpoint,
    processes_mentioning,
    start_fleet,
)
from robots.controller import relative_position
from robots.reference import Blend
from supervisor.cli import main
from supervisor.live.shapes import shape_slots
from supervisor.offline.log_series import load_series

pytestmark = pytest.mark.fleet

def _fleet(write_scenario: Callable[[str, str], Path], name: str, duration_s: float
           ) -> tuple[Path, str]:
    """A leader with f1 and f3 on either side behind it, f2 behind f1; its endpoint."""
    text = fleet_toml(
        name, duration_s,
        follower("f1", l_m=0.3, phi_deg=150.0), follower("f2", "f1", l_m=0.3, phi_deg=180.0),
        follower("f3", l_m=0.3, phi_deg=-150.0),
        # Generous for a loaded 2-core CI machine; the health test measures against it.
        leader_timeout_s=0.3, on_failure="continue", robot={"gains": [1.5, 1.5]})
    return write_scenario(text, name), free_endpoint()


def _command(endpoint: str, fleet: str, *args: str) -> subprocess.CompletedProcess[str]:
    return formation("command", *args, "--fleet", fleet, "--connect", endpoint, timeout_s=30)


def _finish(run: subprocess.Popen[str], endpoint: str, *, interrupt: bool = False) -> str:
    """Wait for the launcher to end the run, or end it early with Ctrl-C (which finishes
    the recording as well); no process of the run may be left."""
    if interrupt:
        run.send_signal(signal.SIGINT)
    out, _ = run.communicate(timeout=120)
    assert run.returncode == (130 if interrupt else 0), out
    assert not processes_mentioning(endpoint), "processes left behind"
    return out


def _sorted(series_time: np.ndarray, *arrays: np.ndarray) -> list[np.ndarray]:
    order = np.argsort(series_time, kind="stable")
    return [series_time[order], *(a[order] for a in arrays)]


BAD_REQUESTS = [
    (["set", "ghost", "--l-m", "0.4"], "no such robot"),
    (["set", "leader", "--l-m", "0.4"], "has no leader"),
    (["set", "f1", "--l-m", "0.05"], "min_separation_m"),
    (["set", "f1", "--leader", "f2"], "cycle"),
    (["set", "f1", "--leader", "nobody"], "no such robot"),
    (["set", "f1", "--phi-deg", "-60", "--duration-s", "0.2"], "rad/s at the wheels"),
    (["shape", "line", "--spacing-m", "0.01"], "min_separation_m"),
]
"""Requests the fleet rejects (exit 1, ``rejected: <reason>`` on stdout)."""
BAD_INPUT = [
    (["set", "f1", "--l-m", "nan"], "--l-m", "finite"),
    (["set", "f1", "--phi-deg", "inf"], "--phi-deg", "finite"),
    (["set", "f1", "--l-m", "0.4", "--duration-s", "-2"], "--duration-s", "more than 0"),
    (["set", "f1", "--l-m", "0.4", "--duration-s", "1e9"], "--duration-s", "at most"),
    (["set", "f1"], "--l-m", "nothing to change"),
]
"""Requests wrong whatever the fleet (exit 2, one line on stderr naming the flag); they
never reach the supervisor."""
MALFORMED = [b"\x00\xffgarbage", b'{"request": {"kind": "set", "robot": 7}}',
             b'{"request": {"kind": "set", "robot": "f1", "l_m": "far"}}', b"[]"]
"""Request payloads that are not requests: answered ``malformed request``."""


def _reply(result: subprocess.CompletedProcess[str]) -> dict[str, Any]:
    """The reply of ``command ... --json`` that the fleet accepted."""
    assert result.returncode == 0, result.stdout + result.stderr
    reply: dict[str, Any] = json.loads(result.stdout[: result.stdout.rindex("}") + 1])
    assert reply["accepted"] is True, reply
    return reply


def _reached(robot_id: str, sim_time_s: float) -> Callable[[RobotState], bool]:
    return lambda s: s.robot_id == robot_id and s.sim_time_s >= sim_time_s


def _in_process(capsys: pytest.CaptureFixture[str], endpoint: str, fleet: str, *args: str
                ) -> tuple[int, str, str]:
    """``formation command ARGS`` run in this process (no interpreter to start for each of
    a dozen requests; test_cli_processes covers the command as a process): its exit code,
    stdout and stderr."""
    capsys.readouterr()
    try:
        code = main(["command", *args, "--fleet", fleet, "--connect", endpoint])
    except SystemExit as exc:  # argparse's usage errors
        code = exc.code if isinstance(exc.code, int) else 1
    out, err = capsys.readouterr()
    return code, out, err


def _send_every_invalid_request(capsys: pytest.CaptureFixture[str], endpoint: str,
                                fleet: str) -> None:
    """Each of ``BAD_REQUESTS`` rejected with its reason, each of ``BAD_INPUT`` refused
    before it is sent, and four malformed payloads answered as such."""
    for args, reason in BAD_REQUESTS:
        code, out, err = _in_process(capsys, endpoint, fleet, *args)
        assert code == 1, (args, out, err)
        assert out.startswith("rejected: "), out
        assert reason in out, (args, out)
        assert "request." not in out  # flags, not the request's fields
    for args, flag, reason in BAD_INPUT:
        code, out, err = _in_process(capsys, endpoint, fleet, *args)
        assert code == 2, (args, out, err)
        (line,) = err.splitlines()
        assert flag in line and reason in line, (args, line)
        assert out == ""
    with zenoh.open(client_config(endpoint)) as session:
        for payload in MALFORMED:
            replies = [r.ok for r in session.get(request_key(fleet), payload=payload,
                                                 timeout=5.0)]
            (answer,) = [json.loads(r.payload.to_bytes()) for r in replies if r]
            assert answer["accepted"] is False
            assert answer["reason"].startswith("malformed request")
    assert _in_process(capsys, endpoint, fleet, "set", "f1", "--l-m", "abc")[0] == 2  # usage


def test_invalid_requests_change_nothing_then_a_set_follows_its_blend_and_a_shape_each_slot(
    tmp_path: Path, write_scenario: Callable[[str, str], Path],
    capsys: pytest.CaptureFixture[str],
) -> None:
    """One fleet, three phases: every invalid request rejected with its reason while the
    formation holds; a live set followed along its blend from the replied start, to the
    millimetre; a shape that brings every follower to its slot."""
    scenario, endpoint = _fleet(write_scenario, "live", 120.0)
    record = tmp_path / "live.mcap"
    run = start_fleet(scenario, record, endpoint)
    try:
        with FleetWatcher(endpoint, "live") as watch:
            watch.wait_for(lambda s: s.robot_id == "f1" and s.sim_time_s >= 1.0)
            _send_every_invalid_request(capsys, endpoint, "live")
            set_s = _reply(_command(endpoint, "live", "set", "f1", "--l-m", "0.4",
                                    "--phi-deg", "130", "--duration-s", "3", "--json"))["start_s"]
            watch.wait_for(lambda s: s.robot_id == "f1" and s.sim_time_s >= set_s + 3.5,
                           timeout_s=30.0)
            shape_s = _reply(_command(endpoint, "live", "shape", "wedge", "--spacing-m", "0.35",
                                      "--duration-s", "4", "--json"))["start_s"]
            # 4 s of blend (from f1's new place, 3 s can ask 91 % of the wheels' limit of
            # f3: over the 90 % allowed), then 3 s for the last millimetres (e^-4.5)
            for rid in ("leader", "f1", "f2", "f3"):
                watch.wait_for(_reached(rid, shape_s + 7.0), timeout_s=30.0)
    finally:
        out = _finish(run, endpoint, interrupt=True)
    assert "0 lost" in out
    log = load_series(record)
    for rid in ("f1", "f2", "f3"):
        s = log.robots[rid]
        t, err, ref = _sorted(s.sim_time_s, s.true_position_error_m, s.reference)
        # Started in formation (bar the first tick, before any leader state arrived): the
        # invalid requests, all sent after 1 s, never disturbed it.
        before = (t >= 1.0) & (t < set_s)
        assert err[before].max() < 1e-3, rid
        assert np.ptp(ref[(t >= 0.1) & (t < set_s), 0]) == 0.0  # no reference changed
    # The set: the reference is the blend from the replied start, tracked to millimetres.
    f1 = log.robots["f1"]
    t, ref, err = _sorted(f1.sim_time_s, f1.reference, f1.true_position_error_m)
    blend_l = Blend(0.3, 0.1, set_s, 3.0)
    blend_phi = Blend(math.radians(150.0), math.radians(-20.0), set_s, 3.0)
    settled = (t >= 0.1) & (t < shape_s)  # after the first tick, before the shape
    np.testing.assert_allclose(ref[settled, 0], [blend_l.sample(x)[0] for x in t[settled]],
                               atol=1e-12)
    np.testing.assert_allclose(ref[settled, 1], [blend_phi.sample(x)[0] for x in t[settled]],
                               atol=1e-12)
    during = (t >= set_s) & (t <= set_s + 3.0)
    assert during.sum() >= 140
    assert err[during].max() < 5e-3
    # The shape: every follower in its slot at the end (the last tick all robots had when
    # Ctrl-C stopped them, which need not be the same last tick).
    end_s = min(float(s.sim_time_s.max()) for s in log.robots.values())
    assert end_s >= shape_s + 7.0
    at_end = {rid: int(np.flatnonzero(np.isclose(s.sim_time_s, end_s, atol=1e-9))[0])
              for rid, s in log.robots.items()}
    for slot in shape_slots("wedge", 0.35, "leader", ["f1", "f2", "f3"]):
        follower, leader = log.robots[slot.robot_id], log.robots[slot.leader]
        assert follower.leader_id is not None
        pose_f = follower.pose[at_end[slot.robot_id]]
        pose_l = leader.pose[at_end[slot.leader]]
        rel = relative_position(pose_f, pose_l, 0.04)
        want = slot.l_m * np.array([math.cos(slot.phi_rad), math.sin(slot.phi_rad)])
        assert np.abs(rel - want).max() < 5e-3, slot
    # Every request's reply and the commands are in the recording.
    topics = [m.topic for m in LogReader(record).messages()]
    assert topics.count(replies_key("live")) == len(BAD_REQUESTS) + len(MALFORMED) + 2
    assert "formation/live/robot/f1/command" in topics
