"""Linux network namespaces as machines for fleet tests: hosts joined through a hub, one
host's link cut and restored, processes started inside them, a probe's lines read back.

Every host is a namespace with one veth, ``eth0``, at ``10.250.0.<n>/24``; the other end
of each is a port of a bridge in the hub namespace, so every host reaches every other
one and nothing outside these namespaces reaches any of them. A cut is made on one
host's link only: the others keep talking. Namespaces are named ``fmns<pid>-<host>``
after the test process that made them, so a later run deletes those of a test process
that died (SIGKILL) before its cleanup. Needs root (``ip netns add``): ``skip_unless_netns``
skips a test elsewhere.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Literal

import pytest

from bus.messages import RobotState, decode

__all__ = [
    "LIFETIME_S",
    "CutHow",
    "Event",
    "Network",
    "Probe",
    "Processes",
    "network",
    "skip_unless_netns",
]

LIFETIME_S = 120
"""Every process is started under ``timeout``, so none outlives a test run that died."""
REPO = Path(__file__).resolve().parent.parent
PREFIX = "fmns"
SUBNET = "10.250.0"
"""Hosts are ``.1``, ``.2``, ... of this /24, which exists only inside the namespaces."""
BRIDGE = "br0"

CutHow = Literal["link-down", "blackhole"]


def _run(*argv: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(argv, capture_output=True, text=True, timeout=10.0, check=False)


def _checked(*argv: str) -> None:
    done = _run(*argv)
    if done.returncode != 0:
        raise RuntimeError(f"{' '.join(argv)}: {done.stderr.strip()}")


class Network:
    """Namespaces for ``hosts`` (names of letters and digits, in order) and a hub
    namespace whose bridge joins them; ``create`` builds them, ``delete`` removes them
    and kills what still runs inside."""

    def __init__(self, tag: str, hosts: list[str]) -> None:
        self.hub = f"{PREFIX}{tag}-hub"
        self.hosts = {h: f"{PREFIX}{tag}-{h}" for h in hosts}
        self._port = {h: f"p{i}" for i, h in enumerate(hosts)}
        self._ip = {h: f"{SUBNET}.{i + 1}" for i, h in enumerate(hosts)}
        self.created: list[str] = []

    @property
    def namespaces(self) -> list[str]:
        return [self.hub, *self.hosts.values()]

    def ip(self, host: str) -> str:
        """The address of ``host`` as every other host reaches it."""
        return self._ip[host]

    def create(self) -> None:
        for ns in self.namespaces:
            _checked("ip", "netns", "add", ns)
            self.created.append(ns)
            _checked("ip", "-n", ns, "link", "set", "lo", "up")
        _checked("ip", "-n", self.hub, "link", "add", BRIDGE, "type", "bridge")
        _checked("ip", "-n", self.hub, "link", "set", BRIDGE, "up")
        for host, ns in self.hosts.items():
            port = self._port[host]
            _checked("ip", "-n", self.hub, "link", "add", port, "type", "veth",
                     "peer", "name", "eth0", "netns", ns)
            _checked("ip", "-n", self.hub, "link", "set", port, "master", BRIDGE)
            _checked("ip", "-n", self.hub, "link", "set", port, "up")
            _checked("ip", "-n", ns, "addr", "add", f"{self._ip[host]}/24", "dev", "eth0")
            _checked("ip", "-n", ns, "link", "set", "eth0", "up")

    def _ends(self, host: str) -> list[tuple[str, str]]:
        return [(self.hub, self._port[host]), (self.hosts[host], "eth0")]

    def cut(self, host: str, how: CutHow) -> None:
        """Cut ``host`` off from every other host. ``link-down``: the hub's end goes down
        (both ends lose carrier). ``blackhole``: both ends stay up but drop every packet
        they send (a pfifo queue of length 0 never takes a packet), as when a cable breaks
        beyond a switch."""
        if how == "link-down":
            _checked("ip", "-n", self.hub, "link", "set", self._port[host], "down")
            return
        for ns, dev in self._ends(host):
            _checked("ip", "netns", "exec", ns, "tc", "qdisc", "replace", "dev", dev,
                     "root", "pfifo", "limit", "0")

    def restore(self, host: str, how: CutHow) -> None:
        if how == "link-down":
            _checked("ip", "-n", self.hub, "link", "set", self._port[host], "up")
            return
        for ns, dev in self._ends(host):
            _checked("ip", "netns", "exec", ns, "tc", "qdisc", "del", "dev", dev, "root")

    def pids(self) -> list[int]:
        return _pids_in(self.created)

    def pids_in(self, host: str) -> list[int]:
        """The processes running in ``host``'s namespace."""
        return _pids_in([self.hosts[host]])

    def delete(self) -> None:
        _delete_namespaces(self.created)
        self.created.clear()


def _pids_in(namespaces: list[str]) -> list[int]:
    found: list[int] = []
    for ns in namespaces:
        found += [int(p) for p in _run("ip", "netns", "pids", ns).stdout.split()]
    return found


def _delete_namespaces(namespaces: list[str]) -> None:
    """Kill what still runs inside (only these tests' processes can), then delete the
    namespaces, which removes their veths and the bridge."""
    for pid in _pids_in(namespaces):
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGKILL)
    for ns in reversed(namespaces):
        _run("ip", "netns", "del", ns)


def delete_stale_namespaces() -> None:
    """Namespaces of earlier runs whose test process died before its cleanup."""
    pattern = re.compile(rf"^{PREFIX}(\d+)-[A-Za-z0-9]+$")
    stale = []
    for line in _run("ip", "netns", "list").stdout.splitlines():
        match = pattern.match(line.split(" ", 1)[0])
        if match and not Path(f"/proc/{match.group(1)}").exists():
            stale.append(match.group(0))
    _delete_namespaces(stale)


def skip_unless_netns() -> None:
    """Skip the calling test where network namespaces cannot be made."""
    if sys.platform != "linux" or os.geteuid() != 0:
        pytest.skip("network namespaces need root on Linux")
    if shutil.which("ip") is None or shutil.which("timeout") is None:
        pytest.skip("needs iproute2's ip and coreutils' timeout")


@contextlib.contextmanager
def network(hosts: list[str]) -> Iterator[Network]:
    """A ``Network`` of ``hosts`` for the ``with`` block, deleted after it (the test is
    skipped where namespaces cannot be built)."""
    skip_unless_netns()
    delete_stale_namespaces()
    net = Network(str(os.getpid()), hosts)
    try:
        try:
            net.create()
        except RuntimeError as exc:
            pytest.skip(f"cannot build network namespaces here (no CAP_SYS_ADMIN?): {exc}")
        yield net
    finally:
        net.delete()


class Processes:
    """Processes started inside namespaces, each in its own process group and under
    ``timeout``, with its output in ``<log_dir>/<name>.log``; ``stop()`` ends them all
    (SIGTERM, then SIGKILL)."""

    def __init__(self, log_dir: Path) -> None:
        self.log_dir = log_dir
        self.running: dict[str, subprocess.Popen[str]] = {}
        self._logs: list[IO[str]] = []

    def start(self, ns: str, name: str, *argv: str, capture: bool = False
              ) -> subprocess.Popen[str]:
        """``python ARGV`` in ``ns``; ``capture``: its stdout is a pipe, not the log."""
        log = (self.log_dir / f"{name}.log").open("w", encoding="utf-8")
        self._logs.append(log)
        proc = subprocess.Popen(
            ["ip", "netns", "exec", ns, "timeout", "-k", "5", str(LIFETIME_S),
             sys.executable, *argv],
            stdout=subprocess.PIPE if capture else log, stderr=log, text=True, cwd=REPO,
            start_new_session=True,
        )
        self.running[name] = proc
        return proc

    def formation(self, ns: str, name: str, *args: str) -> subprocess.Popen[str]:
        return self.start(ns, name, "-m", "supervisor.cli", *args)

    def check_running(self) -> None:
        """Fail at once, with its log, when a process ended before the test ended it."""
        for name, proc in self.running.items():
            if proc.poll() is not None:
                raise AssertionError(f"{name} exited early ({proc.returncode}):\n"
                                     f"{self.log(name)[-3000:]}")

    def log(self, name: str) -> str:
        return (self.log_dir / f"{name}.log").read_text(encoding="utf-8", errors="replace")

    def wait(self, name: str, timeout_s: float) -> int:
        """Wait for ``name`` to end by itself (bounded); its exit code."""
        return self.running[name].wait(timeout=timeout_s)

    def stop(self) -> None:
        for proc in self.running.values():
            if proc.poll() is None:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(proc.pid, signal.SIGTERM)
        for proc in self.running.values():
            try:
                proc.wait(timeout=10.0)
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(timeout=10.0)
        for log in self._logs:
            log.close()

    def logs(self) -> str:
        return "\n".join(f"--- {p.name}\n{p.read_text()[-3000:]}"
                         for p in sorted(self.log_dir.glob("*.log")))


@dataclass(frozen=True)
class Event:
    """One line of ``tests/netns_probe.py``: a robot state, or a liveliness change."""

    kind: str
    received_ns: int
    state: RobotState | None = None
    key: str = ""
    alive: bool = False


class Probe:
    """Reads the probe's JSON lines into ``events``, so a test waits on a message
    (bounded) instead of sleeping; ``check`` is called while waiting and may fail the
    wait (e.g. when one of the test's processes has ended)."""

    def __init__(self, proc: subprocess.Popen[str], check: Callable[[], None]) -> None:
        self.events: list[Event] = []
        self._check = check
        self.changed = threading.Condition()
        assert proc.stdout is not None
        self._thread = threading.Thread(target=self._read, args=(proc.stdout,), daemon=True)
        self._thread.start()

    def _read(self, stream: IO[str]) -> None:
        with stream:
            for line in stream:
                raw = json.loads(line)
                state = None
                if raw["kind"] == "state":
                    state = decode(RobotState, json.dumps(raw["state"]).encode())
                event = Event(raw["kind"], raw["received_ns"], state, raw.get("key", ""),
                              raw.get("alive", False))
                with self.changed:
                    self.events.append(event)
                    self.changed.notify_all()

    def wait_for(self, predicate: Callable[[Event], bool], what: str, timeout_s: float,
                 after: int = 0) -> tuple[int, Event]:
        """The first event from index ``after`` on that satisfies ``predicate``; fails
        after ``timeout_s``, or as soon as ``check`` fails."""
        deadline = time.monotonic() + timeout_s
        with self.changed:
            i = after
            while True:
                while i < len(self.events):
                    if predicate(self.events[i]):
                        return i, self.events[i]
                    i += 1
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    raise AssertionError(f"no {what} within {timeout_s} s")
                self.changed.wait(min(remaining, 0.5))
                self._check()

    def dump(self, path: Path) -> None:
        with self.changed, path.open("w", encoding="utf-8") as out:
            for e in self.events:
                state = None if e.state is None else e.state.model_dump()
                out.write(json.dumps({"kind": e.kind, "received_ns": e.received_ns,
                                      "key": e.key, "alive": e.alive, "state": state}) + "\n")

    @staticmethod
    def state_of(robot: str, mode: str | None = None, min_seq: int = -1
                 ) -> Callable[[Event], bool]:
        def match(e: Event) -> bool:
            return (e.state is not None and e.state.robot_id == robot and e.state.seq > min_seq
                    and (mode is None or e.state.mode == mode))
        return match

    def states(self, robot: str, start: int = 0, stop: int | None = None) -> list[RobotState]:
        with self.changed:
            chosen = self.events[start:stop]
        return [e.state for e in chosen if e.state is not None and e.state.robot_id == robot]
