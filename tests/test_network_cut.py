"""A network cut between machines, with real processes in Linux network namespaces: the
follower across the cut holds, and tracks again by itself when the link returns.

Three namespaces stand for three machines: the router's (with the supervisor and a probe
that prints what the router forwards), group A (the fleet leader) and group B (two
followers), joined to the router's by veth pairs on private /30 subnets that exist only
inside these namespaces. The cut is made on the router's side of A's link. Needs root
(``ip netns add``); skipped elsewhere.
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
from typing import IO

import pytest

from bus.messages import FleetStatus, RobotState, decode

pytestmark = pytest.mark.fleet

FLEET = "netcut"
PORT = 7447
"""Fixed: each run has its own namespaces, so ports never collide."""
RATE_HZ = 50.0
LEADER_TIMEOUT_S = 0.3
"""As in test_command_cmd: generous for a loaded 2-core machine."""
MARGIN_TICKS = 5
"""Holding comes within a tick of the timeout; the rest is for a loaded 2-core machine."""
LEASE_S = 3.0
"""bus.session.DEFAULT_LEASE_MS."""
LIFETIME_S = 120
"""Every process is started under ``timeout``, so none outlives a test run that died."""
REPO = Path(__file__).resolve().parent.parent
PROBE = Path(__file__).resolve().parent / "netns_probe.py"
SUBNETS = {"a": "10.250.1", "b": "10.250.2"}
"""Router side ``.1``, group side ``.2`` of a /30, inside the namespaces only."""

SCENARIO = f"""
name = "{FLEET}"
duration_s = 40.0
leader_timeout_s = {LEADER_TIMEOUT_S}
control_rate_hz = {RATE_HZ}
[[robots]]
id = "leader"
trajectory = {{ kind = "line", speed_mps = 0.05 }}
[[robots]]
id = "f1"
leader = "leader"
l_m = 0.3
phi_deg = 150.0
[[robots]]
id = "f2"
leader = "f1"
l_m = 0.3
phi_deg = 180.0
"""
GROUPS = {"leader": "a", "f1": "b", "f2": "b"}


# -- namespaces --------------------------------------------------------------------------------


def _run(*argv: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(argv, capture_output=True, text=True, timeout=10.0, check=False)


def _run_bounded(argv: list[str]) -> subprocess.CompletedProcess[str]:
    return subprocess.run(argv, capture_output=True, text=True, timeout=30.0, check=False,
                          cwd=REPO)


def _checked(*argv: str) -> None:
    done = _run(*argv)
    if done.returncode != 0:
        raise RuntimeError(f"{' '.join(argv)}: {done.stderr.strip()}")


class _Network:
    """The router's namespace and two group namespaces, each joined to the router's by a
    veth pair (``veth-a``/``veth-b`` in the router's namespace, ``veth-r`` in a group's)."""

    PREFIX = "fmcut"

    def __init__(self, tag: str) -> None:
        self.router = f"{self.PREFIX}{tag}r"
        self.groups = {g: f"{self.PREFIX}{tag}{g}" for g in SUBNETS}
        self.created: list[str] = []

    @property
    def namespaces(self) -> list[str]:
        return [self.router, *self.groups.values()]

    def router_ip(self, group: str) -> str:
        return f"{SUBNETS[group]}.1"

    def create(self) -> None:
        for ns in self.namespaces:
            _checked("ip", "netns", "add", ns)
            self.created.append(ns)
            _checked("ip", "-n", ns, "link", "set", "lo", "up")
        for group, ns in self.groups.items():
            here, there = f"veth-{group}", "veth-r"
            _checked("ip", "-n", self.router, "link", "add", here, "type", "veth",
                     "peer", "name", there, "netns", ns)
            _checked("ip", "-n", self.router, "addr", "add", f"{SUBNETS[group]}.1/30",
                     "dev", here)
            _checked("ip", "-n", ns, "addr", "add", f"{SUBNETS[group]}.2/30", "dev", there)
            _checked("ip", "-n", self.router, "link", "set", here, "up")
            _checked("ip", "-n", ns, "link", "set", there, "up")

    def cut(self, group: str, how: str) -> None:
        """``link-down``: the router's end goes down (both ends lose carrier).
        ``blackhole``: both ends stay up but drop every packet they send (a pfifo queue
        of length 0 never takes a packet), as when a cable breaks beyond a switch."""
        if how == "link-down":
            _checked("ip", "-n", self.router, "link", "set", f"veth-{group}", "down")
        else:
            for ns, dev in ((self.router, f"veth-{group}"), (self.groups[group], "veth-r")):
                _checked("ip", "netns", "exec", ns, "tc", "qdisc", "replace", "dev", dev,
                         "root", "pfifo", "limit", "0")

    def restore(self, group: str, how: str) -> None:
        if how == "link-down":
            _checked("ip", "-n", self.router, "link", "set", f"veth-{group}", "up")
        else:
            for ns, dev in ((self.router, f"veth-{group}"), (self.groups[group], "veth-r")):
                _checked("ip", "netns", "exec", ns, "tc", "qdisc", "del", "dev", dev, "root")

    def pids(self) -> list[int]:
        return _pids_in(self.created)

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
    namespaces, which removes their veths."""
    for pid in _pids_in(namespaces):
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGKILL)
    for ns in reversed(namespaces):
        _run("ip", "netns", "del", ns)


def _delete_stale_namespaces() -> None:
    """Namespaces of earlier runs whose test process died (SIGKILL) before its cleanup."""
    pattern = re.compile(rf"^{_Network.PREFIX}(\d+)[a-z]$")
    stale = []
    for line in _run("ip", "netns", "list").stdout.splitlines():
        match = pattern.match(line.split(" ", 1)[0])
        if match and not Path(f"/proc/{match.group(1)}").exists():
            stale.append(match.group(0))
    _delete_namespaces(stale)


@pytest.fixture
def network() -> Iterator[_Network]:
    if sys.platform != "linux" or os.geteuid() != 0:
        pytest.skip("network namespaces need root on Linux")
    if shutil.which("ip") is None or shutil.which("timeout") is None:
        pytest.skip("needs iproute2's ip and coreutils' timeout")
    _delete_stale_namespaces()
    net = _Network(str(os.getpid()))
    try:
        try:
            net.create()
        except RuntimeError as exc:
            pytest.skip(f"cannot build network namespaces here (no CAP_SYS_ADMIN?): {exc}")
        yield net
    finally:
        net.delete()


# -- processes ---------------------------------------------------------------------------------


class _Processes:
    """Processes started inside namespaces, each in its own process group and under
    ``timeout``; ``stop()`` ends them all (SIGTERM, then SIGKILL)."""

    def __init__(self, log_dir: Path) -> None:
        self.log_dir = log_dir
        self.running: dict[str, subprocess.Popen[str]] = {}
        self._logs: list[IO[str]] = []

    def start(self, ns: str, name: str, *argv: str, capture: bool = False
              ) -> subprocess.Popen[str]:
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

    def check_running(self) -> None:
        """Fail at once, with its log, when a process ended before the test ended it."""
        for name, proc in self.running.items():
            if proc.poll() is not None:
                tail = (self.log_dir / f"{name}.log").read_text()[-3000:]
                raise AssertionError(f"{name} exited early ({proc.returncode}):\n{tail}")

    def formation(self, ns: str, name: str, *args: str) -> subprocess.Popen[str]:
        return self.start(ns, name, "-m", "supervisor.cli", *args)

    def stop(self) -> None:
        for proc in self.running.values():
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGTERM)
        for proc in self.running.values():
            try:
                proc.wait(timeout=10.0)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(timeout=10.0)
        for log in self._logs:
            log.close()

    def logs(self) -> str:
        return "\n".join(f"--- {p.name}\n{p.read_text()[-3000:]}"
                         for p in sorted(self.log_dir.glob("*.log")))


@dataclass(frozen=True)
class _Event:
    kind: str
    received_ns: int
    state: RobotState | None = None
    key: str = ""
    alive: bool = False


class _Probe:
    """Reads the probe's JSON lines into ``events``, so the test waits on a message
    (bounded) instead of sleeping."""

    def __init__(self, proc: subprocess.Popen[str], check: Callable[[], None]) -> None:
        self.events: list[_Event] = []
        self._check = check
        self.changed = threading.Condition()
        assert proc.stdout is not None
        self._thread = threading.Thread(target=self._read, args=(proc.stdout,), daemon=True)
        self._thread.start()

    def _read(self, stream: IO[str]) -> None:
        with stream:
            self._parse(stream)

    def _parse(self, stream: IO[str]) -> None:
        for line in stream:
            raw = json.loads(line)
            state = None
            if raw["kind"] == "state":
                state = decode(RobotState, json.dumps(raw["state"]).encode())
            event = _Event(raw["kind"], raw["received_ns"], state, raw.get("key", ""),
                           raw.get("alive", False))
            with self.changed:
                self.events.append(event)
                self.changed.notify_all()

    def wait_for(self, predicate: Callable[[_Event], bool], what: str, timeout_s: float,
                 after: int = 0) -> tuple[int, _Event]:
        """The first event from index ``after`` on that satisfies ``predicate``; fails
        after ``timeout_s``, or as soon as one of the test's processes has ended."""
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

    def state_of(self, robot: str, mode: str | None = None, min_seq: int = -1
                 ) -> Callable[[_Event], bool]:
        def match(e: _Event) -> bool:
            return (e.state is not None and e.state.robot_id == robot and e.state.seq > min_seq
                    and (mode is None or e.state.mode == mode))
        return match

    def states(self, robot: str, start: int = 0, stop: int | None = None) -> list[RobotState]:
        with self.changed:
            chosen = self.events[start:stop]
        return [e.state for e in chosen if e.state is not None and e.state.robot_id == robot]


def _alive_event(robot: str, alive: bool) -> Callable[[_Event], bool]:
    return lambda e: (e.kind == "alive" and e.key.endswith(f"/robot/{robot}")
                      and e.alive == alive)


# -- the test ----------------------------------------------------------------------------------


def _start_fleet(network: _Network, procs: _Processes, scenario: str) -> _Probe:
    """Router, probe and supervisor in the router's namespace, each robot in its group's."""
    local = f"tcp/127.0.0.1:{PORT}"
    procs.formation(network.router, "router", "router", "--listen", f"tcp/0.0.0.0:{PORT}")
    probe = _Probe(procs.start(network.router, "probe", str(PROBE), "--connect", local,
                               "--fleet", FLEET, "--max-s", str(LIFETIME_S), capture=True),
                   procs.check_running)
    probe.wait_for(lambda e: e.kind == "ready", "probe ready", 30.0)
    procs.formation(network.router, "supervisor", "supervisor", scenario, "--connect", local)
    for robot, group in GROUPS.items():
        procs.formation(network.groups[group], robot, "robot", scenario, "--id", robot,
                        "--connect", f"tcp/{network.router_ip(group)}:{PORT}")
    return probe


def _alive_in_status(network: _Network) -> dict[str, bool]:
    """Which robots the supervisor counts alive (``formation command status``)."""
    done = _run_bounded(
        ["ip", "netns", "exec", network.router, sys.executable, "-m", "supervisor.cli",
         "command", "status", "--json", "--fleet", FLEET, "--connect",
         f"tcp/127.0.0.1:{PORT}"])
    assert done.returncode == 0, done.stdout + done.stderr
    status = decode(FleetStatus, done.stdout[: done.stdout.rindex("}") + 1].encode())
    return {r.robot_id: r.alive for r in status.robots}


@dataclass(frozen=True)
class _Cut:
    """What the probe saw around the cut: indices into ``_Probe.events`` and wall times."""

    cut_ns: int
    held: int
    """Index of f1's first ``holding`` state."""
    last: RobotState
    """The leader's last state before the cut."""
    last_received_ns: int


def _cut_until_holding(network: _Network, probe: _Probe, how: str, after: int) -> _Cut:
    """Cut A's link and check f1 holds as soon as its leader state is too old."""
    timeout_ns = round(LEADER_TIMEOUT_S * 1e9)
    network.cut("a", how)
    cut_ns = time.time_ns()
    i_held, held = probe.wait_for(probe.state_of("f1", "holding"), "f1 holding", 5.0,
                                  after=after)
    (last_event,) = [e for e in probe.events[:i_held]
                     if e.state is not None and e.state.robot_id == "leader"][-1:]
    assert held.state is not None and last_event.state is not None
    # Never before the timeout, and within a tick or so of it.
    age_ns = held.state.stamp_ns - last_event.received_ns
    limit_ns = timeout_ns + MARGIN_TICKS * round(1e9 / RATE_HZ)
    assert timeout_ns - 5_000_000 < age_ns <= limit_ns, age_ns
    assert held.state.stamp_ns - cut_ns <= limit_ns, held.state.stamp_ns - cut_ns
    return _Cut(cut_ns, i_held, last_event.state, last_event.received_ns)


def _check_the_leader_ran_on(probe: _Probe, last: RobotState, first: RobotState) -> None:
    """Its seq continues (no restart), its sim time kept to the common clock (a robot far
    behind skips ahead, at most MAX_CATCH_UP_TICKS late) and its pose to its plan."""
    seqs = [s.seq for s in probe.states("leader")]
    assert seqs == sorted(set(seqs))
    assert first.seq > last.seq
    start_ns = last.stamp_ns - round(last.sim_time_s * 1e9)
    assert abs(first.stamp_ns - start_ns - first.sim_time_s * 1e9) < 0.25e9
    assert first.pose.x_m == pytest.approx(0.05 * first.sim_time_s, abs=2e-3)


def _f2_holds_while_f1_held(probe: _Probe, start: int, stop: int) -> tuple[int, int]:
    """Check f1's own follower kept following it while f1 held; (holds, states) of f2.

    A loaded machine can stall f1 or the router past the timeout and make f2 hold a
    moment: such a hold must show as a gap in f1's states at the probe too, and be rare.
    """
    f2 = probe.states("f2", start, stop)
    f1_received = {e.state.seq: e.received_ns for e in probe.events
                   if e.state is not None and e.state.robot_id == "f1"}
    tick_ns = round(1e9 / RATE_HZ)

    def f1_went_quiet(s: RobotState) -> bool:
        if s.leader is None or s.leader.seq not in f1_received:
            return False
        gap_ns = f1_received.get(s.leader.seq + 1, s.stamp_ns) - f1_received[s.leader.seq]
        return gap_ns > round(LEADER_TIMEOUT_S * 1e9) - tick_ns

    holds = [s for s in f2 if s.mode != "tracking"]
    assert [s for s in holds if not f1_went_quiet(s)] == []
    assert f2 and len(holds) <= 0.1 * len(f2), (len(holds), len(f2))
    return len(holds), len(f2)


def _converged(e: _Event) -> bool:
    return (e.state is not None and e.state.robot_id == "f1" and e.state.mode == "tracking"
            and e.state.error is not None
            and abs(e.state.error.ex_m) + abs(e.state.error.ey_m) < 0.01)


@pytest.mark.parametrize("length", ["within-lease", "past-lease"])
@pytest.mark.parametrize("how", ["link-down", "blackhole"])
def test_a_cut_to_the_leaders_machine_holds_the_follower_and_the_fleet_recovers_by_itself(
    how: str, length: str, network: _Network, tmp_path: Path,
    write_scenario: Callable[[str, str], Path],
) -> None:
    scenario = str(write_scenario(SCENARIO, FLEET))
    procs = _Processes(tmp_path)
    probe: _Probe | None = None
    try:
        probe = _start_fleet(network, procs, scenario)
        leader = procs.running["leader"]
        i, _ = probe.wait_for(lambda e: (e.state is not None and e.state.robot_id == "f1"
                                         and e.state.mode == "tracking"
                                         and e.state.sim_time_s >= 1.0),
                              "f1 tracking at 1 s", 60.0)
        i, _ = probe.wait_for(probe.state_of("leader"), "leader state", 5.0, after=i)
        cut = _cut_until_holding(network, probe, how, i)

        gone: _Event | None = None
        if length == "past-lease":
            # The router declares A's robot gone after the lease; the robot runs on.
            i_gone, gone = probe.wait_for(_alive_event("leader", False),
                                          "leader's token gone", LEASE_S + 5.0, after=cut.held)
            assert leader.poll() is None, procs.logs()
            assert _alive_in_status(network) == {"leader": False, "f1": True, "f2": True}
        restore_ns = time.time_ns()
        network.restore("a", how)

        i_first, first = probe.wait_for(probe.state_of("leader", min_seq=cut.last.seq),
                                        "a new leader state", 30.0, after=cut.held)
        i_resumed, resumed = probe.wait_for(probe.state_of("f1", "tracking"),
                                            "f1 tracking again", 30.0, after=cut.held)
        back: _Event | None = None
        if gone is not None:
            _, back = probe.wait_for(_alive_event("leader", True), "leader's token back",
                                     30.0, after=i_gone)
        assert leader.poll() is None, procs.logs()
        assert first.state is not None and resumed.state is not None
        assert resumed.state.leader is not None
        assert resumed.state.leader.seq > cut.last.seq  # on the leader's states again
        _check_the_leader_ran_on(probe, cut.last, first.state)
        # The formation closes the gap it lost while f1 stood still.
        _, settled = probe.wait_for(_converged, "f1 back in formation", 30.0, after=i_resumed)
        # A lease past the cut, a short cut has still not cost the leader its session.
        j, _ = probe.wait_for(
            lambda e: (probe.state_of("leader")(e) and e.state is not None
                       and e.state.stamp_ns > cut.cut_ns + round((LEASE_S + 0.5) * 1e9)),
            "a leader state a lease after the cut", 30.0, after=i_first)
        lost_token = [e for e in probe.events[i:j + 1] if _alive_event("leader", False)(e)]
        assert len(lost_token) == (1 if length == "past-lease" else 0)
        f2_holds, f2_states = _f2_holds_while_f1_held(probe, cut.held, i_resumed)
        assert _alive_in_status(network) == {"leader": True, "f1": True, "f2": True}

        assert settled.state is not None
        after = probe.states("leader", cut.held, j + 1)
        late = sum(1 for s in after if s.seq > cut.last.seq and s.stamp_ns < restore_ns)
        seen = {s.seq for s in probe.states("leader", i, j + 1)}
        lost = sum(1 for k in range(cut.last.seq, max(seen)) if k not in seen)
        held = probe.events[cut.held].state
        assert held is not None

        def since(ns: int, t0_ns: int) -> str:
            return f"{(ns - t0_ns) / 1e9:.2f} s"

        tokens = "" if gone is None or back is None else (
            f"token gone {since(gone.received_ns, cut.cut_ns)} after the cut, back "
            f"{since(back.received_ns, restore_ns)} after the restore; ")
        print(
            f"\n[{how}, {length}] f1 holding {since(held.stamp_ns, cut.cut_ns)} after the cut"
            f" (last leader state {since(held.stamp_ns, cut.last_received_ns)} old); cut "
            f"{since(restore_ns, cut.cut_ns)}; {tokens}after the restore: leader states "
            f"{since(first.received_ns, restore_ns)} ({late} sent during the cut arrived "
            f"late, {lost} lost), f1 tracking {since(resumed.state.stamp_ns, restore_ns)} "
            f"(on a leader state {since(resumed.state.stamp_ns, resumed.state.leader.stamp_ns)}"
            f" old), in formation {since(settled.state.stamp_ns, restore_ns)}; f2 held "
            f"{f2_holds} of {f2_states} ticks while f1 held"
        )
    except AssertionError:
        procs.stop()
        print(procs.logs())
        if probe is not None:
            probe.dump(tmp_path / "events.jsonl")
            print(f"probe events in {tmp_path / 'events.jsonl'}")
        raise
    finally:
        procs.stop()
    for name, proc in procs.running.items():
        assert proc.returncode is not None, name
    assert network.pids() == []
