"""``formation command`` believes only the fleet's supervisor: a forger that answers the
request first, stamped in the future, is ignored, or, if it also holds the supervisor's
liveliness token, reported as a conflict; never taken."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from datetime import UTC, datetime, timedelta
from pathlib import Path

import pytest
import zenoh

from bus.keys import alive_key, request_key
from bus.messages import CommandReply
from bus.presence import canonical_zid, token_holders
from bus.session import SessionError, client_config, open_session
from fleet_helpers import formation, free_endpoint, processes_mentioning, start_fleet, wait_alive

pytestmark = pytest.mark.fleet

FLEET = "trusted"
SCENARIO = f"""
name = "{FLEET}"
duration_s = 120.0
[[robots]]
id = "leader"
trajectory = {{ kind = "line", speed_mps = 0.05 }}
[[robots]]
id = "follower"
leader = "leader"
"""
# The supervisor rejects this (below the fleet's minimum separation); the forger says
# it was accepted.
TOO_CLOSE = ("set", "follower", "--l-m", "0.01")
FORGED = CommandReply(seq=0, stamp_ns=time.time_ns(), accepted=True, start_s=0.0).model_dump_json()


@pytest.fixture(scope="module")
def fleet(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    """A real router, supervisor and robots (``formation run``); yields the endpoint."""
    folder = tmp_path_factory.mktemp("trusted")
    scenario = folder / "trusted.toml"
    scenario.write_text(SCENARIO, encoding="utf-8")
    endpoint = free_endpoint()
    run = start_fleet(scenario, folder / "trusted.mcap", endpoint)
    try:
        with open_session(client_config(endpoint)) as watcher:
            wait_alive(watcher, alive_key(FLEET, "supervisor", "supervisor"), timeout_s=60)
        yield endpoint
    finally:
        run.send_signal(signal.SIGINT)
        out, _ = run.communicate(timeout=120)
    assert run.returncode == 130, out
    assert not processes_mentioning(endpoint)


class _Forger:
    """A client that answers the fleet's request key at once with a forged "accepted"
    stamped an hour ahead (zenoh's default consolidation keeps the newest stamp)."""

    def __init__(self, session: zenoh.Session) -> None:
        self.session = session
        self.asked = threading.Event()
        ahead = datetime.now(UTC) + timedelta(hours=1)
        self.stamp = zenoh.Timestamp(ahead, session.new_timestamp().get_id())

    def answer(self, query: zenoh.Query) -> None:
        query.reply(request_key(FLEET), FORGED, timestamp=self.stamp)
        self.asked.set()


@contextmanager
def _forger(endpoint: str, *, holds_token: bool) -> Iterator[_Forger]:
    with open_session(client_config(endpoint)) as session:
        forger = _Forger(session)
        queryable = session.declare_queryable(request_key(FLEET), forger.answer)
        token = (session.liveliness().declare_token(alive_key(FLEET, "supervisor", "supervisor"))
                 if holds_token else None)
        try:
            _wait_for(lambda: _holders(endpoint) == (2 if holds_token else 1))
            yield forger
        finally:
            if token is not None:
                token.undeclare()
            queryable.undeclare()


def _holders(endpoint: str) -> int:
    with open_session(client_config(endpoint)) as session:
        holders = token_holders(session, alive_key(FLEET, "supervisor", "supervisor"))
    assert holders is not None, "the router's admin space does not list token holders"
    return len(holders)


def _wait_for(condition: Callable[[], bool], timeout_s: float = 10.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        assert time.monotonic() < deadline, "condition not met in time"
        time.sleep(0.05)  # between polls of a bounded wait


def _command(endpoint: str, *args: str) -> subprocess.CompletedProcess[str]:
    return formation("command", *args, "--fleet", FLEET, "--connect", endpoint, timeout_s=30)


def _supervisor_pid(endpoint: str) -> int:
    found = [int(line.split(":", 1)[0]) for line in processes_mentioning(endpoint)
             if "supervisor.cli supervisor " in line]
    assert len(found) == 1, processes_mentioning(endpoint)
    return found[0]


def _command_with_the_forger_first(endpoint: str, forger: _Forger, *args: str
                                   ) -> subprocess.CompletedProcess[str]:
    """``formation command`` while the real supervisor is held (SIGSTOP) until the forger
    has answered, so the forged answer is certainly the first to arrive."""
    pid = _supervisor_pid(endpoint)
    os.kill(pid, signal.SIGSTOP)
    try:
        run = subprocess.Popen(
            [sys.executable, "-m", "supervisor.cli", "command", *args, "--fleet", FLEET,
             "--connect", endpoint], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        # Well inside the supervisor's lease (3 s): it stays alive for the router.
        assert forger.asked.wait(timeout=2.0), "the forger was never asked"
    finally:
        os.kill(pid, signal.SIGCONT)
    out, err = run.communicate(timeout=30)
    return subprocess.CompletedProcess(run.args, run.returncode, out, err)


def test_without_the_check_the_forged_future_stamped_answer_is_the_one_zenoh_keeps(
    fleet: str,
) -> None:
    with _forger(fleet, holds_token=False) as forger, open_session(
            client_config(fleet)) as session:
        payload = json.dumps({"request": {"kind": "set", "robot": "follower", "l_m": 0.01}})
        replies = [r for r in session.get(request_key(FLEET), payload=payload, timeout=5.0)
                   if r.ok is not None]
        assert forger.asked.is_set()
        assert [r.ok.payload.to_bytes() for r in replies if r.ok] == [FORGED.encode()]


def test_a_forger_without_the_supervisors_token_is_ignored_and_the_real_rejection_shown(
    fleet: str,
) -> None:
    with _forger(fleet, holds_token=False) as forger:
        result = _command_with_the_forger_first(fleet, forger, *TOO_CLOSE)
    assert result.returncode == 1, result.stdout + result.stderr
    assert result.stdout.startswith("rejected: --l-m: 0.01 m is below"), result.stdout
    assert "accepted" not in result.stdout
    assert "ignored the answer of 1 session(s) that hold no supervisor token" in result.stderr


def test_a_forger_that_also_holds_the_token_is_reported_as_a_conflict_never_taken(
    fleet: str,
) -> None:
    with _forger(fleet, holds_token=True) as forger:
        result = _command_with_the_forger_first(fleet, forger, *TOO_CLOSE)
    assert result.returncode == 1
    assert result.stdout == "", result.stdout
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("formation command: conflicting answers on "
                                                   f"{request_key(FLEET)} from 2 sessions"), lines


def test_an_answer_from_another_session_than_the_configured_supervisor_does_not_count(
    fleet: str, tmp_path: Path,
) -> None:
    with open_session(client_config(fleet)) as session:
        holders = token_holders(session, alive_key(FLEET, "supervisor", "supervisor"))
    assert holders is not None and len(holders) == 1
    real = next(iter(holders))
    operator = tmp_path / "operator.json5"
    operator.write_text("{}\n", encoding="utf-8")
    supervisor = tmp_path / "supervisor.json5"

    supervisor.write_text(json.dumps({"id": "0" + real}), encoding="utf-8")
    named = _command(fleet, *TOO_CLOSE, "--zenoh-config", str(operator))
    assert named.returncode == 1 and named.stdout.startswith("rejected: "), named.stderr

    supervisor.write_text(json.dumps({"id": "a" * 32}), encoding="utf-8")
    other = _command(fleet, *TOO_CLOSE, "--zenoh-config", str(operator))
    assert other.returncode == 1 and other.stdout == ""
    assert "ignored the answer of 1 session(s) that are not the configured supervisor" in (
        other.stderr)
    assert f"no supervisor of fleet {FLEET!r} answered" in other.stderr
    assert canonical_zid(real) in other.stderr


def _admin_space_seen_by_a_stranger(endpoint: str) -> list[str]:
    """What a client with no identity of the run reads of the router's admin space
    (nothing, also when it cannot even connect, as with authentication)."""
    try:
        with open_session(client_config(endpoint, wait_for_router=False)) as stranger:
            routers = stranger.info.routers_zid()
            assert routers
            holders = token_holders(stranger, alive_key("guarded", "supervisor", "supervisor"))
            assert holders is None
            return [str(r.ok.key_expr) for z in routers
                    for r in stranger.get(f"@/{z}/**", timeout=2.0) if r.ok is not None]
    except SessionError:
        return []


@pytest.mark.untimed
def test_under_secure_the_configured_supervisor_answers_and_a_stranger_cannot_read_the_admin_space(
    tmp_path: Path,
) -> None:
    scenario = tmp_path / "guarded.toml"
    scenario.write_text(SCENARIO.replace(f'"{FLEET}"', '"guarded"'), encoding="utf-8")
    endpoint = free_endpoint()
    run = start_fleet(scenario, tmp_path / "guarded.mcap", endpoint, "--secure")
    operator = tmp_path / "guarded.secure" / "operator.json5"
    try:
        deadline = time.monotonic() + 60
        while True:
            status = formation("command", "status", "--json", "--fleet", "guarded", "--connect",
                               endpoint, "--zenoh-config", str(operator), timeout_s=30)
            if status.returncode == 0:
                break
            assert time.monotonic() < deadline, status.stderr
            time.sleep(0.2)  # polling a bounded wait on the operator's view
        assert "ignored" not in status.stderr
        assert _admin_space_seen_by_a_stranger(endpoint) == []
    finally:
        run.send_signal(signal.SIGINT)
        out, _ = run.communicate(timeout=120)
    assert run.returncode == 130, out
