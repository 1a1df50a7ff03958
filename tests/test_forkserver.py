"""The robots' fork server (``supervisor.forkserver``) and the launcher's side of it: each
robot forked is the launcher's own child with its own pid, command line, log file and
signals; a server that cannot serve leaves the launcher starting robots as before."""

from __future__ import annotations

import io
import os
import signal
import sys
import time
from pathlib import Path

import pytest

from fleet_helpers import free_endpoint
from supervisor.live.launcher import ForkServerError, _ChildPlan, _Fleet, _ForkServer

pytestmark = pytest.mark.fleet

BOUND_S = 30.0
"""Generous bound on anything a loaded 2-core machine does here (a fork, a log line)."""


def _robot_argv(robot_id: str, endpoint: str) -> list[str]:
    return [sys.executable, "-u", "-m", "supervisor.cli", "robot", "--id", robot_id,
            "--connect", endpoint]


def _wait_for_text(path: Path, text: str) -> str:
    deadline = time.monotonic() + BOUND_S
    while time.monotonic() < deadline:
        content = path.read_text(errors="replace")
        if text in content:
            return content
        time.sleep(0.05)  # between reads of a bounded wait, not a synchronisation
    raise AssertionError(f"{path} never said {text!r}:\n{path.read_text(errors='replace')}")


def test_forked_robots_are_the_launchers_children_with_their_own_pid_log_and_signals(
        tmp_path: Path) -> None:
    # Nothing listens on the endpoint: each robot waits for its router until signalled.
    endpoint = free_endpoint()
    server = _ForkServer()
    server.start()
    robots = {}
    try:
        for robot_id in ("leader", "follower"):
            log = (tmp_path / f"{robot_id}.log").open("wb")
            robots[robot_id] = (server.fork(_robot_argv(robot_id, endpoint), log), log)
        pids = {p.pid for p, _ in robots.values()}
        assert len(pids) == 2 and os.getpid() not in pids
        for robot_id, (proc, _log) in robots.items():
            stat = Path(f"/proc/{proc.pid}/stat").read_text().rpartition(")")[2].split()
            assert int(stat[1]) == os.getpid()  # the launcher's child, not the server's
            cmdline = Path(f"/proc/{proc.pid}/cmdline").read_bytes().split(b"\0")
            assert [a.decode() for a in cmdline if a] == _robot_argv(robot_id, endpoint)
            assert proc.poll() is None
        _wait_for_text(tmp_path / "leader.log", "waiting for the router at")
        _wait_for_text(tmp_path / "follower.log", "waiting for the router at")
        leader, _ = robots["leader"]
        leader.send_signal(signal.SIGTERM)
        assert leader.wait(BOUND_S) == 0
        assert leader.returncode == 0
        assert robots["follower"][0].poll() is None  # one robot's end is not another's
        # The log is the robot's own, its output there as a spawned robot writes it.
        log_text = _wait_for_text(tmp_path / "leader.log", "after SIGTERM")
        assert "while waiting for the router" in log_text
        assert "after SIGTERM" not in (tmp_path / "follower.log").read_text()
        follower, _ = robots["follower"]
        follower.kill()
        assert follower.wait(BOUND_S) == -signal.SIGKILL
    finally:
        for proc, log in robots.values():
            if proc.poll() is None:
                proc.kill()
                proc.wait(BOUND_S)
            log.close()
        server.close()


def test_a_fork_server_that_cannot_serve_is_named_and_robots_start_as_before(
        tmp_path: Path) -> None:
    out = io.StringIO()
    plan = _ChildPlan("robot", "leader", "robot-leader",
                      ["robot", "--id", "leader", "--connect", free_endpoint()])
    with _Fleet(tmp_path / "run.mcap", out, _ForkServer([sys.executable, "-c", "pass"])
                ) as fleet:
        child = fleet.spawn(plan, None)
        _wait_for_text(child.log_path, "waiting for the router at")
        assert Path(f"/proc/{child.process.pid}/cmdline").read_bytes().split(b"\0")[:5] == [
            sys.executable.encode(), b"-u", b"-m", b"supervisor.cli", b"robot"]
        child.process.send_signal(signal.SIGTERM)
        assert child.process.wait(BOUND_S) == 0
    (line,) = [x for x in out.getvalue().splitlines() if x]
    assert line.startswith("fork server failed (")
    assert "starting each robot as an interpreter of its own" in line


def test_a_fork_server_with_a_thread_running_refuses_to_fork() -> None:
    # A thread started before the server's checks, as an import might start one (numpy's
    # OpenBLAS pool does, unless OPENBLAS_NUM_THREADS=1): a fork would copy it stopped.
    server = _ForkServer([sys.executable, "-c",
                          "import threading, time, runpy;"
                          "threading.Thread(target=time.sleep, args=(5,), daemon=True).start();"
                          "runpy.run_module('supervisor.forkserver', run_name='__main__')"])
    server.start()
    try:
        with pytest.raises(ForkServerError, match=r"threads before forking \(expected 1\)"):
            server.fork(_robot_argv("leader", free_endpoint()), io.BytesIO())
    finally:
        server.close()
