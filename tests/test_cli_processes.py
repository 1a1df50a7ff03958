"""The command line as real processes: a pipe closed by its reader, a wait for a router
that never comes, finding the fleet on a router, ``--json`` replies, and a replay refused
onto a running fleet.

A stand-in supervisor (a liveliness token and a queryable in this test's own session)
answers ``formation command``, so no fleet has to run.
"""

from __future__ import annotations

import contextlib
import json
import queue
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh

from bus.keys import alive_key, request_key, status_key
from bus.messages import CommandReply, FleetStatus, RobotStatus
from bus.session import client_config
from fleet_helpers import formation, free_endpoint, wait_alive
from supervisor.cli import main

pytestmark = pytest.mark.fleet


@pytest.fixture(scope="module")
def sim_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("cli") / "paper.mcap"
    assert main(["simulate", "--out", str(path), "--duration-s", "2"]) == 0
    return path


@pytest.fixture
def router() -> Iterator[str]:
    endpoint = free_endpoint()
    proc = subprocess.Popen([sys.executable, "-m", "supervisor.cli", "router", "--listen",
                             endpoint], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        with zenoh.open(client_config(endpoint)) as session:
            assert session.info.routers_zid()
        yield endpoint
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=10)
        assert proc.stderr is not None
        proc.stderr.close()


class _StandIn:
    """A fleet's supervisor as far as ``formation command`` can tell: its liveliness
    token, its status and its answer to every request."""

    def __init__(self, session: zenoh.Session, fleet: str, stack: contextlib.ExitStack
                 ) -> None:
        self.fleet = fleet
        stack.enter_context(session.liveliness().declare_token(
            alive_key(fleet, "supervisor", "supervisor")))
        stack.enter_context(session.declare_queryable(status_key(fleet), self._status))
        stack.enter_context(session.declare_queryable(request_key(fleet), self._request))

    def _status(self, query: zenoh.Query) -> None:
        status = FleetStatus(seq=0, stamp_ns=1, fleet=self.fleet, started=True, lockstep=False,
                             sim_time_s=1.5, robots=[RobotStatus(robot_id="f1", alive=True)])
        query.reply(query.key_expr, status.model_dump_json())

    def _request(self, query: zenoh.Query) -> None:
        reply = CommandReply(seq=0, stamp_ns=1, accepted=True, start_s=2.0)
        query.reply(query.key_expr, reply.model_dump_json())


@pytest.mark.untimed
def test_a_reader_that_closes_the_pipe_ends_the_command_quietly(sim_log: Path) -> None:
    proc = subprocess.Popen([sys.executable, "-m", "supervisor.cli", "info", str(sim_log)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert proc.stdout is not None and proc.stderr is not None
    proc.stdout.close()  # as `head` does once it has its lines
    err = proc.stderr.read()
    assert proc.wait(timeout=60) == 141, err
    assert err == ""


@pytest.mark.untimed
def test_head_of_analyze_ends_without_a_traceback(sim_log: Path) -> None:
    result = subprocess.run(
        ["bash", "-c", f"{sys.executable} -m supervisor.cli analyze {sim_log} | head -n 1"],
        capture_output=True, text=True, timeout=120)
    assert result.returncode == 0
    assert len(result.stdout.splitlines()) == 1
    assert "Traceback" not in result.stderr and "BrokenPipe" not in result.stderr


@pytest.mark.untimed
@pytest.mark.parametrize("verb", ["record", "replay"])
def test_sigint_while_waiting_for_a_router_that_never_comes_says_so_and_exits_130(
    verb: str, sim_log: Path, tmp_path: Path
) -> None:
    endpoint = free_endpoint()  # nothing listens there
    args = {"record": ["record", str(tmp_path / "x.mcap")], "replay": ["replay", str(sim_log)]}
    proc = subprocess.Popen([sys.executable, "-m", "supervisor.cli", *args[verb], "--connect",
                             endpoint], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            text=True)
    lines: queue.Queue[str] = queue.Queue()
    try:
        assert proc.stderr is not None
        stderr = proc.stderr

        def read() -> None:
            for line in stderr:
                lines.put(line)

        threading.Thread(target=read, daemon=True).start()
        notice = ""
        while "waiting for the router at" not in notice:
            notice = lines.get(timeout=30)
        assert endpoint in notice
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=10) == 130
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


@pytest.mark.untimed
def test_command_status_without_fleet_uses_the_only_fleet_alive(router: str) -> None:
    with zenoh.open(client_config(router)) as session, contextlib.ExitStack() as stack:
        _StandIn(session, "other", stack)
        wait_alive(session, alive_key("other", "supervisor", "supervisor"))
        result = formation("command", "status", "--connect", router, timeout_s=60)
        assert result.returncode == 0, result.stderr
        assert "fleet 'other'" in result.stdout


@pytest.mark.untimed
def test_command_status_without_fleet_lists_the_fleets_when_there_are_several(
    router: str,
) -> None:
    with zenoh.open(client_config(router)) as session, contextlib.ExitStack() as stack:
        for fleet in ("other", "third"):
            _StandIn(session, fleet, stack)
        wait_alive(session, alive_key("third", "supervisor", "supervisor"))
        result = formation("command", "status", "--connect", router, timeout_s=60)
    assert result.returncode == 1
    assert result.stdout == ""
    (line,) = result.stderr.splitlines()
    assert "other, third" in line and "--fleet" in line


@pytest.mark.untimed
def test_command_status_of_a_fleet_not_there_names_the_ones_that_are(router: str) -> None:
    with zenoh.open(client_config(router)) as session, contextlib.ExitStack() as stack:
        _StandIn(session, "other", stack)
        wait_alive(session, alive_key("other", "supervisor", "supervisor"))
        result = formation("command", "status", "--fleet", "paper", "--connect", router,
                           "--timeout-s", "2", timeout_s=60)
    assert result.returncode == 1
    assert "no supervisor of fleet 'paper' answered within 2 s" in result.stderr
    assert "fleets alive there: other" in result.stderr


@pytest.mark.untimed
def test_command_set_json_prints_one_document_and_the_verdict_on_stderr(router: str) -> None:
    with zenoh.open(client_config(router)) as session, contextlib.ExitStack() as stack:
        _StandIn(session, "other", stack)
        wait_alive(session, alive_key("other", "supervisor", "supervisor"))
        result = formation("command", "set", "f1", "--l-m", "0.4", "--json", "--connect",
                           router, timeout_s=60)
    assert result.returncode == 0, result.stderr
    assert json.loads(result.stdout)["accepted"] is True  # the whole of stdout
    assert result.stderr.startswith("accepted: starts at sim time 2.00 s")


@pytest.mark.untimed
def test_replay_onto_a_running_fleet_is_refused_unless_into_live(
    router: str, sim_log: Path
) -> None:
    with zenoh.open(client_config(router)) as session, contextlib.ExitStack() as stack:
        stack.enter_context(session.liveliness().declare_token(
            alive_key("paper", "robot", "leader")))
        wait_alive(session, alive_key("paper", "robot", "leader"))
        refused = formation("replay", str(sim_log), "--rate", "0", "--connect", router,
                            timeout_s=60)
        elsewhere = formation("replay", str(sim_log), "--rate", "0", "--fleet", "ghost",
                              "--connect", router, timeout_s=60)
        t0 = time.monotonic()
        forced = formation("replay", str(sim_log), "--rate", "0", "--into-live", "--connect",
                           router, timeout_s=60)
        assert time.monotonic() - t0 < 60
    assert refused.returncode == 1
    (line,) = refused.stderr.splitlines()
    assert "refused" in line and "'paper'" in line and "--into-live" in line
    assert "robot alive" in line
    assert refused.stdout == ""
    assert elsewhere.returncode == 0, elsewhere.stderr
    assert forced.returncode == 0, forced.stderr
    assert "sent " in forced.stdout


def test_each_robot_logs_its_start_first_tick_and_end_at_info_and_no_warning(
    tmp_path: Path,
) -> None:
    record = tmp_path / "short.mcap"
    result = formation("run", "--duration-s", "1", "--record", str(record), "--listen",
                       free_endpoint(), "--quiet", timeout_s=120)
    assert result.returncode == 0, result.stdout + result.stderr
    logs = sorted(tmp_path.glob("short.*.log"))
    robot_logs = [p for p in logs if p.name.split(".")[1] not in
                  {"router", "recorder", "supervisor"}]
    assert len(robot_logs) >= 2, logs
    for path in robot_logs:
        text = path.read_text(encoding="utf-8")
        for said in ("INFO robot ", "is up", "INFO start received", "INFO first tick at sim "
                     "time 0.00 s (seq 0): mode", "INFO run over at tick"):
            assert said in text, (path.name, text)
        assert "WARNING" not in text and "Traceback" not in text, (path.name, text)
    # The supervisor too ends a normal run without a warning: robots that leave after
    # their last tick finished, they are not lost.
    supervisor_log = (tmp_path / "short.supervisor.log").read_text(encoding="utf-8")
    assert "WARNING" not in supervisor_log and "Traceback" not in supervisor_log, supervisor_log
