"""Helpers for tests that launch real fleets: their scenario files, free loopback ports,
process checks."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import socket
import subprocess
import sys
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from typing import Any

import zenoh

from bus.messages import RobotState
from bus.session import ShutdownFlag, client_config
from robots.node.robot import RobotNode
from robots.scenario import Scenario
from robots.scenario_toml import scenario_toml

__all__ = [
    "LINE_LEADER",
    "FleetWatcher",
    "StandInSample",
    "circle_chain",
    "credentialed_client",
    "fleet_toml",
    "follower",
    "formation",
    "free_endpoint",
    "isolated_robot_node",
    "processes_mentioning",
    "refusal",
    "start_fleet",
    "two_hosts",
    "two_hosts_chain",
    "wait_alive",
]

LINE_LEADER: Mapping[str, Any] = {"id": "leader",
                                  "trajectory": {"kind": "line", "speed_mps": 0.05}}
"""The leader most fleet tests drive: a straight line at 5 cm/s."""


def follower(robot_id: str, leader: str = "leader", **keys: Any) -> dict[str, Any]:
    """A ``[[robots]]`` entry of a follower of ``leader``, with any other keys of one."""
    return {"id": robot_id, "leader": leader, **keys}


def fleet_toml(name: str, duration_s: float, *followers: Mapping[str, Any],
               leader: Mapping[str, Any] = LINE_LEADER, **top: Any) -> str:
    """A scenario file's text: fleet ``name`` for ``duration_s``, ``leader`` and then
    ``followers`` as its robots, and ``top``'s keys and tables (``robot={...}``,
    ``network={...}``, ``router={...}``, ``commands=[...]``); checked as a scenario."""
    return scenario_toml({"name": name, "duration_s": duration_s, **top,
                          "robots": [leader, *followers]})


CIRCLE_LEADER: Mapping[str, Any] = {
    "id": "leader", "trajectory": {"kind": "circle", "speed_mps": 0.05, "radius_m": 0.6}}


def circle_chain(name: str, duration_s: float, **top: Any) -> str:
    """The lockstep tests' fleet: a chain on a circle, leader -> f1 (starting off its
    place) -> f2, with ``top``'s keys as in ``fleet_toml``."""
    return fleet_toml(
        name, duration_s,
        follower("f1", initial_error={"ex_m": 0.05, "ey_m": -0.03, "etheta_deg": 10.0}),
        follower("f2", "f1", l_m=0.25, phi_deg=180.0),
        leader=CIRCLE_LEADER, **top)


def free_endpoint(protocol: str = "tcp") -> str:
    """A loopback endpoint (``tcp/`` or ``tls/``) on a TCP port that was free a moment ago."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    return f"{protocol}/127.0.0.1:{port}"


def formation(*args: str, timeout_s: float = 120.0, cwd: Path | None = None
              ) -> subprocess.CompletedProcess[str]:
    """Run ``formation ARGS`` as a real process and wait for it (bounded)."""
    return subprocess.run(
        [sys.executable, "-m", "supervisor.cli", *args],
        capture_output=True, text=True, timeout=timeout_s, cwd=cwd,
    )


def start_fleet(scenario: Path, record: Path, endpoint: str, *extra: str
                ) -> subprocess.Popen[str]:
    """``formation run`` in the background; the caller must wait for it or kill it."""
    return subprocess.Popen(
        [sys.executable, "-m", "supervisor.cli", "run", str(scenario), "--record", str(record),
         "--listen", endpoint, "--quiet", *extra],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )


def wait_alive(session: object, key: str, timeout_s: float = 30.0) -> None:
    """Wait (bounded by ``timeout_s``) until a liveliness token matching ``key`` exists."""
    import time

    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        replies = session.liveliness().get(key, timeout=1.0)  # type: ignore[attr-defined]
        if any(r.ok is not None for r in replies):
            return
        time.sleep(0.05)  # between polls of a bounded wait, not a synchronisation
    raise AssertionError(f"{key} never became alive within {timeout_s} s")


def processes_mentioning(text: str) -> list[str]:
    """Command lines of live processes (other than this one) that contain ``text``."""
    found = []
    for pid in os.listdir("/proc"):
        if not pid.isdigit() or int(pid) == os.getpid():
            continue
        try:
            raw = Path(f"/proc/{pid}/cmdline").read_bytes()
            state = Path(f"/proc/{pid}/stat").read_text().split(")")[-1].split()[0]
        except OSError:
            continue
        cmdline = raw.replace(b"\0", b" ").decode(errors="replace")
        if text in cmdline and state != "Z":
            found.append(f"{pid}: {cmdline}")
    return found


class FleetWatcher:
    """A zenoh client in the test process that collects a fleet's robot states, so a test
    can wait for a message (bounded) instead of sleeping. Use as a context manager."""

    def __init__(self, endpoint: str, fleet: str) -> None:
        import threading

        import zenoh

        from bus.keys import state_pattern
        from bus.session import client_config

        self._session = zenoh.open(client_config(endpoint))
        self.states: list[RobotState] = []
        self.changed = threading.Condition()
        self._sub = self._session.declare_subscriber(state_pattern(fleet), self._on_state)

    def _on_state(self, sample: object) -> None:
        from bus.keys import parse_key
        from bus.messages import MessageError, RobotState, decode

        try:
            state = decode(RobotState, sample.payload.to_bytes())  # type: ignore[attr-defined]
        except MessageError:
            return  # tests that flood the fleet with garbage watch only real states
        key = parse_key(str(sample.key_expr))  # type: ignore[attr-defined]
        if key is None or key.name != state.robot_id:
            return
        with self.changed:
            self.states.append(state)
            self.changed.notify_all()

    def wait_for(self, predicate: Callable[[RobotState], bool], timeout_s: float = 30.0,
                 after: int = 0) -> tuple[int, RobotState]:
        """The first state (index, state) from index ``after`` on that satisfies
        ``predicate``; fails the test after ``timeout_s``."""
        import time

        deadline = time.monotonic() + timeout_s
        with self.changed:
            i = after
            while True:
                while i < len(self.states):
                    if predicate(self.states[i]):
                        return i, self.states[i]
                    i += 1
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    raise AssertionError(f"no matching state within {timeout_s} s")
                self.changed.wait(remaining)

    def __enter__(self) -> FleetWatcher:
        return self

    def __exit__(self, *exc: object) -> None:
        self._sub.undeclare()
        self._session.close()


def two_hosts(a: str, b: str) -> list[dict[str, Any]]:
    """``[[hosts]]`` of a fleet on hosts a and b, their routers listening at ``a`` and
    ``b``, host b's linked to host a's."""
    return [{"name": "a", "listen": a}, {"name": "b", "listen": b, "connect": [a]}]


def two_hosts_chain(a: str, b: str, duration_s: float = 2.0, **top: Any) -> str:
    """Fleet ``hosts`` on two hosts (``two_hosts``): a chain on a circle, leader (a) ->
    f1 (b, starting off its place) -> f2 (a), with ``top``'s keys as in ``fleet_toml``."""
    return fleet_toml(
        "hosts", duration_s,
        follower("f1", host="b", initial_error={"ex_m": 0.05, "ey_m": -0.03,
                                                 "etheta_deg": 10.0}),
        follower("f2", "f1", l_m=0.25),
        leader=CIRCLE_LEADER, hosts=two_hosts(a, b), **top)


def credentialed_client(endpoint: str, config: Path | None = None, *, zid: str | None = None,
                        user: str | None = None, password: str | None = None,
                        wait: bool = True) -> zenoh.Config:
    """A client config for ``endpoint``: ``config`` merged in (a ``--secure`` folder's),
    and an id and user/password of the caller's own choosing, for tests of who gets in."""
    cfg = client_config(endpoint, extra_config=config, wait_for_router=wait)
    if zid is not None:
        cfg.insert_json5("id", json.dumps(zid))
    if user is not None:
        cfg.insert_json5("transport/auth/usrpwd", json.dumps({"user": user,
                                                              "password": password}))
    return cfg


def refusal(cfg: zenoh.Config) -> str | None:
    """Why a client with ``cfg`` cannot connect; None when it is connected."""
    try:
        session = zenoh.open(cfg)
    except zenoh.ZError as exc:
        return str(exc)
    with session:
        return None if session.info.routers_zid() else "no router"


@contextlib.contextmanager
def isolated_robot_node(robot_id: str, fleet: str) -> Iterator[RobotNode]:
    """The paper scenario's ``robot_id`` as a ``RobotNode`` on an isolated peer session (no
    endpoints, no scouting): its callbacks and its tick's steps called by the test.
    ShutdownFlag installs signal handlers; the previous ones are restored."""
    config = zenoh.Config()
    for key, value in {"mode": "peer", "scouting/multicast/enabled": False,
                       "scouting/gossip/enabled": False, "listen/endpoints": [],
                       "connect/endpoints": []}.items():
        config.insert_json5(key, json.dumps(value))
    handlers = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    session = zenoh.open(config)
    try:
        with RobotNode(Scenario(), robot_id, session, fleet, ShutdownFlag()) as node:
            yield node
    finally:
        session.close()
        for sig, handler in handlers.items():
            signal.signal(sig, handler)


class _StandInPayload:
    def __init__(self, data: bytes) -> None:
        self._data = data

    def to_bytes(self) -> bytes:
        return self._data


class StandInSample:
    """What a zenoh callback reads of a sample, ``payload.to_bytes()`` and ``key_expr``,
    for unit tests that feed a robot's callbacks without a session."""

    def __init__(self, data: bytes, key: str) -> None:
        self.payload = _StandInPayload(data)
        self.key_expr = key
