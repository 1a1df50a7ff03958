"""Half-open connections: silent sockets on the router's port do not lock the fleet's own
clients out (``bus.session.ACCEPT_PENDING``, ``ACCEPT_TIMEOUT_MS``).

With zenoh's defaults (100 connections in their handshake at once, 10 s each) 300 silent
sockets made the operator's ``status`` fail for about 13 s; here it answers at once.
"""

from __future__ import annotations

import json
import signal
import socket
import time
from collections.abc import Callable
from contextlib import ExitStack
from pathlib import Path

import pytest
import zenoh

from bus.session import ACCEPT_PENDING, ACCEPT_TIMEOUT_MS, client_config, router_config
from fleet_helpers import (
    fleet_toml,
    follower,
    formation,
    free_endpoint,
    processes_mentioning,
    start_fleet,
)

SILENT_SOCKETS = 300
STATUS_BOUND_S = 10.0
"""A fresh ``formation command status`` process, start-up included (about 1 s here)."""

FLEET = fleet_toml("besieged", 120.0, follower("follower"))


def test_the_router_keeps_more_handshakes_pending_and_for_less_time_than_zenohs_default(
) -> None:
    config = router_config("tcp/127.0.0.1:7447")
    assert json.loads(config.get_json("transport/unicast/accept_pending")) == ACCEPT_PENDING
    assert json.loads(config.get_json("transport/unicast/accept_timeout")) == ACCEPT_TIMEOUT_MS
    assert ACCEPT_PENDING > SILENT_SOCKETS and ACCEPT_TIMEOUT_MS <= 3000


def _status(endpoint: str) -> tuple[float, dict]:  # type: ignore[type-arg]
    started = time.monotonic()
    result = formation("command", "status", "--json", "--fleet", "besieged", "--connect",
                       endpoint, timeout_s=60)
    elapsed = time.monotonic() - started
    assert result.returncode == 0, result.stdout + result.stderr
    status: dict = json.loads(result.stdout)  # type: ignore[type-arg]
    return elapsed, status


@pytest.mark.fleet
def test_300_silent_sockets_leave_the_operators_status_answering(
    tmp_path: Path, write_scenario: Callable[[str, str], Path],
) -> None:
    endpoint = free_endpoint()
    host, _, port = endpoint.removeprefix("tcp/").rpartition(":")
    run = start_fleet(write_scenario(FLEET, "besieged"), tmp_path / "b.mcap", endpoint)
    try:
        with zenoh.open(client_config(endpoint)) as watcher:  # waits for the router
            assert watcher.info.routers_zid()
        deadline = time.monotonic() + 60
        while True:  # bounded: the fleet is up within seconds
            result = formation("command", "status", "--json", "--fleet", "besieged",
                               "--connect", endpoint, timeout_s=60)
            if result.returncode == 0 and json.loads(result.stdout)["started"]:
                break
            assert time.monotonic() < deadline, result.stdout + result.stderr
        before_s, _ = _status(endpoint)
        with ExitStack() as sockets:
            for _ in range(SILENT_SOCKETS):
                sockets.enter_context(socket.create_connection((host, int(port)), timeout=5))
            opened = time.monotonic()
            with zenoh.open(client_config(endpoint, wait_for_router=False)) as late:
                assert late.info.routers_zid()
            open_s = time.monotonic() - opened
            during_s, status = _status(endpoint)
        print(f"\nstatus {before_s:.2f} s before, {during_s:.2f} s with {SILENT_SOCKETS} "
              f"silent sockets open; a client opened in {1000 * open_s:.1f} ms among them")
        assert during_s < STATUS_BOUND_S
        assert open_s < 1.0
        assert {r["robot_id"] for r in status["robots"] if r["alive"]} == {"leader", "follower"}
    finally:
        run.send_signal(signal.SIGINT)
        out, _ = run.communicate(timeout=120)
    assert run.returncode == 130, out
    assert not processes_mentioning(endpoint)
