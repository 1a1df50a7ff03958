"""Faults with real processes: SIGKILL of each kind of process mid-run, and a hung one.

Each test starts a real fleet, waits for it to run (on messages, not time), injects the
fault, and checks what the rest did, what the launcher said and what the recording kept.
Every run is bounded and ends by itself or by Ctrl-C from the test.
"""

from __future__ import annotations

import json
import os
import signal
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
from mcap.reader import make_reader

from bus.recording import LogReader
from fleet_helpers import (
    LINE_LEADER,
    FleetWatcher,
    fleet_toml,
    follower,
    formation,
    free_endpoint,
    processes_mentioning,
    start_fleet,
)
from supervisor.offline.log_series import load_series

pytestmark = pytest.mark.fleet



class Fleet:
    """A running fleet under test: its launcher, endpoint and a watcher of its states."""

    def __init__(self, tmp: Path, write: Callable[[str, str], Path], name: str,
                 duration: float = 30.0, **extra: dict[str, Any]) -> None:
        """A chain leader -> f1 -> f2, each robot's entry with ``extra``'s keys for it
        (by robot id)."""
        text = fleet_toml(name, duration,
                          follower("f1", **extra.get("f1", {})),
                          follower("f2", "f1", l_m=0.3, phi_deg=180.0, **extra.get("f2", {})),
                          leader={**LINE_LEADER, **extra.get("leader", {})},
                          leader_timeout_s=0.3, robot={"gains": [1.5, 1.5]})
        self.name = name
        self.record = tmp / f"{name}.mcap"
        self.endpoint = free_endpoint()
        self.run = start_fleet(write(text, name), self.record, self.endpoint)
        self.watch = FleetWatcher(self.endpoint, name)
        self.watch.wait_for(lambda s: s.robot_id == "f2" and s.sim_time_s >= 1.0, 60.0)

    def pid(self, fragment: str) -> int:
        (line,) = [p for p in processes_mentioning(self.endpoint)
                   if fragment in p and "python" in p]
        return int(line.split(":", 1)[0])

    def status(self) -> dict:  # type: ignore[type-arg]
        result = formation("command", "status", "--json", "--fleet", self.name, "--connect",
                           self.endpoint, timeout_s=30)
        assert result.returncode == 0, result.stderr
        status: dict = json.loads(result.stdout)  # type: ignore[type-arg]
        return status

    def finish(self, *, interrupt: bool = False, expect: int | None = None) -> str:
        if interrupt and self.run.poll() is None:
            self.run.send_signal(signal.SIGINT)
        try:
            out, _ = self.run.communicate(timeout=120)
        finally:
            self.watch.__exit__()
        if expect is not None:
            assert self.run.returncode == expect, out
        assert not processes_mentioning(self.endpoint), "processes left behind"
        return out


def _complete(record: Path) -> None:
    with record.open("rb") as f:
        assert make_reader(f).get_summary() is not None


@pytest.fixture
def fleet(tmp_path: Path, write_scenario: Callable[[str, str], Path]
          ) -> Iterator[Callable[..., Fleet]]:
    made: list[Fleet] = []

    def make(name: str, duration: float = 30.0, **extra: dict[str, Any]) -> Fleet:
        f = Fleet(tmp_path, write_scenario, name, duration, **extra)
        made.append(f)
        return f

    yield make
    for f in made:  # a failed test still stops its fleet
        if f.run.poll() is None:
            f.run.kill()
            f.run.wait()
        for line in processes_mentioning(f.endpoint):
            os.kill(int(line.split(":", 1)[0]), signal.SIGKILL)


@pytest.mark.untimed
def test_a_killed_follower_stops_the_run_with_its_name_and_the_recording_is_finished(
    fleet: Callable[..., Fleet],
) -> None:
    f = fleet("killf")
    _, last = f.watch.wait_for(lambda s: s.robot_id == "f2")
    os.kill(f.pid("--id f2"), signal.SIGKILL)
    out = f.finish(expect=1)
    assert "robot 'f2' exited with signal SIGKILL" in out
    _complete(f.record)
    f2 = load_series(f.record).robots["f2"]
    assert f2.seq.max() >= last.seq  # everything it published before dying was recorded


def test_a_killed_follower_with_restart_on_failure_rejoins_where_it_was(
    fleet: Callable[..., Fleet],
) -> None:
    f = fleet("restartf", f2={"restart": "on-failure"})
    os.kill(f.pid("--id f2"), signal.SIGKILL)
    before = [s for s in f.watch.states if s.robot_id == "f2"][-1]
    _, back = f.watch.wait_for(lambda s: s.robot_id == "f2" and s.seq > before.seq, 30.0)
    assert back.seq == before.seq + 1
    assert abs(back.pose.x_m - before.pose.x_m) < 1e-9  # resumed from its last state
    f.watch.wait_for(lambda s: s.robot_id == "f2" and s.mode == "tracking"
                     and s.sim_time_s > back.sim_time_s + 1.0)
    out = f.finish(interrupt=True, expect=130)
    assert "restarting robot 'f2' (1 of 3)" in out
    f2 = load_series(f.record).robots["f2"]
    assert sorted(f2.seq.tolist()) == list(range(int(f2.seq.max()) + 1))  # no seq lost


def test_a_killed_fleet_leader_with_restart_sends_followers_to_holding_and_back(
    fleet: Callable[..., Fleet],
) -> None:
    """f1 holds while its leader is gone; f2, whose leader f1 still publishes, keeps
    tracking; the restarted leader carries on from its last state, and f1 tracks it."""
    f = fleet("killl", leader={"restart": "on-failure"})
    n = len(f.watch.states)
    leader = f.pid("--id leader")
    # Stopped first: a restart from the fork server can be back within the leader timeout
    # (0.18 s seen), before any follower had a reason to hold.
    stopped_ns = time.time_ns()
    os.kill(leader, signal.SIGSTOP)
    i, held = f.watch.wait_for(lambda s: s.robot_id == "f1" and s.mode == "holding", after=n)
    assert (held.stamp_ns - stopped_ns) / 1e9 < 0.3 + 0.1
    f.watch.wait_for(lambda s: s.robot_id == "f2" and s.mode == "tracking", after=i)
    last = [s for s in f.watch.states[:i] if s.robot_id == "leader"][-1]
    os.kill(leader, signal.SIGKILL)
    j, first = f.watch.wait_for(lambda s: s.robot_id == "leader" and s.seq > last.seq,
                                after=i, timeout_s=30.0)
    # Resumed (the supervisor's resume answer), not started again from its start pose.
    assert first.seq == last.seq + 1
    assert abs(first.pose.x_m - last.pose.x_m) < 0.01
    f.watch.wait_for(lambda s: s.robot_id == "f1" and s.mode == "tracking", after=j,
                     timeout_s=30.0)
    assert all(r["alive"] for r in f.status()["robots"])
    out = f.finish(interrupt=True, expect=130)
    assert "robot 'leader' exited with signal SIGKILL" in out
    assert "restarting robot 'leader'" in out
    f1 = load_series(f.record).robots["f1"]
    assert "holding" in f1.modes and f1.modes[-1] == "tracking"


@pytest.mark.untimed
def test_a_killed_supervisor_stops_the_run_cleanly_and_the_recording_is_finished(
    fleet: Callable[..., Fleet],
) -> None:
    f = fleet("killsup")
    os.kill(f.pid("supervisor.cli supervisor"), signal.SIGKILL)
    out = f.finish(expect=1)
    assert "supervisor 'supervisor' exited with signal SIGKILL" in out
    _complete(f.record)
    assert len(load_series(f.record).robots) == 3


def test_a_killed_recorder_loses_at_most_its_flush_interval(
    fleet: Callable[..., Fleet], tmp_path: Path,
) -> None:
    f = fleet("killrec")
    f.watch.wait_for(lambda s: s.sim_time_s >= 3.0)
    os.kill(f.pid("supervisor.cli record"), signal.SIGKILL)
    killed_ns = time.time_ns()
    out = f.finish(expect=1)
    assert "recorder 'recorder' exited with signal SIGKILL" in out
    reader = LogReader(f.record)
    messages = list(reader.messages())
    assert reader.truncated
    newest_ns = max(m.log_time_ns for m in messages)
    assert (killed_ns - newest_ns) / 1e9 <= 0.5 + 0.3  # flush interval plus scheduling slack
    # Everything received up to the last flush is there, without a gap.
    for rid in ("leader", "f1", "f2"):
        seqs = sorted(m.sequence for m in messages if m.topic.endswith(f"/{rid}/state"))
        assert seqs == list(range(seqs[0], seqs[-1] + 1))
    repaired = tmp_path / "repaired.mcap"
    assert formation("repair", str(f.record), str(repaired)).returncode == 0
    _complete(repaired)


@pytest.mark.untimed
def test_a_killed_router_stops_the_run_and_the_recorder_still_finishes_its_file(
    fleet: Callable[..., Fleet],
) -> None:
    f = fleet("killrouter")
    _, last = f.watch.wait_for(lambda s: s.robot_id == "leader")
    os.kill(f.pid("supervisor.cli router"), signal.SIGKILL)
    out = f.finish(expect=1)
    assert "router 'router' exited with signal SIGKILL" in out
    _complete(f.record)
    assert load_series(f.record).robots["leader"].seq.max() >= last.seq


@pytest.mark.untimed
def test_a_router_that_cannot_start_ends_the_run_at_once_with_its_own_error(
    tmp_path: Path,
) -> None:
    """A TLS listener whose key file is missing: the router exits; the launcher, still
    waiting to reach it, says so with the router's log instead of waiting for ever."""
    config = tmp_path / "tls.json5"
    config.write_text(json.dumps({"transport": {"link": {"tls": {
        "listen_certificate": str(tmp_path / "missing.pem"),
        "listen_private_key": str(tmp_path / "missing.key")}}}}), encoding="utf-8")
    endpoint = free_endpoint("tls")
    result = formation("run", "--duration-s", "2", "--listen", endpoint, "--zenoh-config",
                       str(config), "--record", str(tmp_path / "never.mcap"), "--quiet",
                       timeout_s=60)
    assert result.returncode == 1, result.stdout + result.stderr
    assert "router 'router' exited with status 2" in result.stdout
    assert "Invalid TLS private key file" in result.stdout  # the router's own words
    assert not processes_mentioning(endpoint)


def test_a_hung_follower_is_declared_gone_within_the_lease_and_comes_back_on_sigcont(
    fleet: Callable[..., Fleet],
) -> None:
    f = fleet("hung")
    pid = f.pid("--id f1")
    n = len(f.watch.states)
    stopped_ns = time.time_ns()
    os.kill(pid, signal.SIGSTOP)
    try:
        # Its follower holds within the leader timeout ...
        i, held = f.watch.wait_for(lambda s: s.robot_id == "f2" and s.mode == "holding",
                                   after=n)
        assert (held.stamp_ns - stopped_ns) / 1e9 < 0.3 + 0.1
        # ... and the supervisor declares it gone once the 3 s transport lease runs out.
        deadline = time.monotonic() + 10.0
        while next(r for r in f.status()["robots"] if r["robot_id"] == "f1")["alive"]:
            assert time.monotonic() < deadline, "a hung robot was never declared gone"
            time.sleep(0.2)  # polling a bounded wait on the supervisor's view
        gone_after_s = (time.time_ns() - stopped_ns) / 1e9
        assert gone_after_s < 3.0 + 2.0
    finally:
        os.kill(pid, signal.SIGCONT)
    j, _ = f.watch.wait_for(lambda s: s.robot_id == "f1", after=i)
    f.watch.wait_for(lambda s: s.robot_id == "f2" and s.mode == "tracking", after=j)
    deadline = time.monotonic() + 15.0
    while not next(r for r in f.status()["robots"] if r["robot_id"] == "f1")["alive"]:
        assert time.monotonic() < deadline, "the robot never came back after SIGCONT"
        time.sleep(0.2)
    f.finish(interrupt=True, expect=130)
