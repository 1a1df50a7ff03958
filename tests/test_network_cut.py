"""Network cuts between machines, with real processes in Linux network namespaces: the
follower across a cut holds, and tracks again by itself when the link returns.

Three namespaces stand for three machines (``tests/netns.py``): the router's (with the
supervisor and a probe that prints what the router forwards), group A (the fleet leader)
and group B (two followers), joined by a bridge on a private subnet that exists only
inside these namespaces. Each cut is made on A's link alone. One fleet rides out four
cuts, one after another (``CUTS``: the link down, or every packet dropped, for less than
the lease and for longer), and each cut's checks look only at the probe's events since
the previous cut ended. Needs root (``ip netns add``); skipped elsewhere.
"""

from __future__ import annotations

import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import netns
import pytest
from netns import LIFETIME_S, CutHow, Event, Network, Probe, Processes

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
RECOVERY_S = 30.0
"""For each step back after a restore (leader states, f1 tracking, the token, the
formation, a leader state a lease after the cut): each comes under 4 s after the restore
here; the rest is for a loaded 2-core machine."""
DURATION_S = 90.0
"""The run's length: the four cuts end 25 s into it here, 37 s beside another suite's run;
the rest is for a more loaded 2-core machine (every process ends after
``netns.LIFETIME_S``, 120 s, whatever happens)."""
REPO = Path(__file__).resolve().parent.parent
PROBE = Path(__file__).resolve().parent / "netns_probe.py"

SCENARIO = f"""
name = "{FLEET}"
duration_s = {DURATION_S}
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
GROUPS_IN_ORDER = ["a", "b"]

Length = Literal["within-lease", "past-lease"]
CUTS: list[tuple[CutHow, Length]] = [
    ("link-down", "within-lease"), ("blackhole", "within-lease"),
    ("link-down", "past-lease"), ("blackhole", "past-lease"),
]
"""One after another on one fleet, each once the one before has been recovered from."""


@pytest.fixture
def network() -> Iterator[Network]:
    """The router's namespace and the two groups', all on one bridge (``tests/netns.py``)."""
    with netns.network(["r", *GROUPS_IN_ORDER]) as net:
        yield net


def _alive_event(robot: str, alive: bool) -> Callable[[Event], bool]:
    return lambda e: (e.kind == "alive" and e.key.endswith(f"/robot/{robot}")
                      and e.alive == alive)


# -- the test ----------------------------------------------------------------------------------


def _start_fleet(network: Network, procs: Processes, scenario: str) -> Probe:
    """Router, probe and supervisor in the router's namespace, each robot in its group's."""
    local = f"tcp/127.0.0.1:{PORT}"
    procs.formation(network.hosts["r"], "router", "router", "--listen", f"tcp/0.0.0.0:{PORT}")
    probe = Probe(procs.start(network.hosts["r"], "probe", str(PROBE), "--connect", local,
                              "--fleet", FLEET, "--max-s", str(LIFETIME_S), capture=True),
                  procs.check_running)
    probe.wait_for(lambda e: e.kind == "ready", "probe ready", 30.0)
    procs.formation(network.hosts["r"], "supervisor", "supervisor", scenario, "--connect", local)
    for robot, group in GROUPS.items():
        procs.formation(network.hosts[group], robot, "robot", scenario, "--id", robot,
                        "--connect", f"tcp/{network.ip('r')}:{PORT}")
    return probe


class _StatusQuery:
    """``formation command status``, started at once (it takes most of a second, most of
    it the process starting), its answer read later: which robots the supervisor counts
    alive."""

    def __init__(self, network: Network) -> None:
        self._proc = subprocess.Popen(
            ["ip", "netns", "exec", network.hosts["r"], sys.executable, "-m",
             "supervisor.cli", "command", "status", "--json", "--fleet", FLEET,
             "--connect", f"tcp/127.0.0.1:{PORT}"],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO)

    def alive(self) -> dict[str, bool]:
        try:
            out, err = self._proc.communicate(timeout=30.0)
        except subprocess.TimeoutExpired:
            self._proc.kill()
            self._proc.communicate()
            raise AssertionError(
                "formation command status did not answer within 30 s") from None
        assert self._proc.returncode == 0, out + err
        status = decode(FleetStatus, out[: out.rindex("}") + 1].encode())
        return {r.robot_id: r.alive for r in status.robots}


STATUS_WITHIN_S = 10.0
"""The supervisor counts a robot gone 0.2 s after the router drops its token, and a
status query takes most of a second: 10 s is for a loaded 2-core machine."""


def _status_comes_to(network: Network, expected: dict[str, bool]) -> None:
    """Ask for the status until it counts the robots alive as ``expected`` (the probe may
    see a token go before the supervisor has counted it gone), within ``STATUS_WITHIN_S``."""
    deadline = time.monotonic() + STATUS_WITHIN_S
    while (alive := _StatusQuery(network).alive()) != expected:
        assert time.monotonic() < deadline, f"status still says {alive}, not {expected}"


@dataclass(frozen=True)
class _Cut:
    """What the probe saw around the cut: indices into ``Probe.events`` and wall times."""

    cut_ns: int
    held: int
    """Index of f1's first ``holding`` state."""
    last: RobotState
    """The leader's last state before the cut."""
    last_received_ns: int


def _cut_until_holding(network: Network, probe: Probe, how: CutHow, after: int) -> _Cut:
    """Cut A's link after the leader state at index ``after`` and check f1 holds as soon
    as its leader state is too old."""
    timeout_ns = round(LEADER_TIMEOUT_S * 1e9)
    network.cut("a", how)
    cut_ns = time.time_ns()
    i_held, held = probe.wait_for(probe.state_of("f1", "holding"), "f1 holding", 5.0,
                                  after=after)
    (last_event,) = [e for e in probe.events[after:i_held]
                     if e.state is not None and e.state.robot_id == "leader"][-1:]
    assert held.state is not None and last_event.state is not None
    # Never before the timeout, and within a tick or so of it.
    age_ns = held.state.stamp_ns - last_event.received_ns
    limit_ns = timeout_ns + MARGIN_TICKS * round(1e9 / RATE_HZ)
    assert timeout_ns - 5_000_000 < age_ns <= limit_ns, age_ns
    assert held.state.stamp_ns - cut_ns <= limit_ns, held.state.stamp_ns - cut_ns
    return _Cut(cut_ns, i_held, last_event.state, last_event.received_ns)


def _check_the_leader_ran_on(probe: Probe, window: slice, last: RobotState,
                             first: RobotState) -> None:
    """Its seq continues (no restart), its sim time kept to the common clock (a robot far
    behind skips ahead, at most MAX_CATCH_UP_TICKS late) and its pose to its plan."""
    seqs = [s.seq for s in probe.states("leader", window.start, window.stop)]
    assert seqs == sorted(set(seqs))
    assert first.seq > last.seq
    start_ns = last.stamp_ns - round(last.sim_time_s * 1e9)
    assert abs(first.stamp_ns - start_ns - first.sim_time_s * 1e9) < 0.25e9
    assert first.pose.x_m == pytest.approx(0.05 * first.sim_time_s, abs=2e-3)


def _f2_holds_while_f1_held(probe: Probe, window: slice, held: int, resumed: int
                            ) -> tuple[int, int]:
    """Check f1's own follower kept following it while f1 held (events ``held`` to
    ``resumed`` of the cut's ``window``); (holds, states) of f2.

    A loaded machine can stall f1 or the router past the timeout and make f2 hold a
    moment: such a hold must show as a gap in f1's states at the probe too, and be rare.
    """
    f2 = probe.states("f2", held, resumed)
    f1_received = {e.state.seq: e.received_ns for e in probe.events[window]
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


def _converged(e: Event) -> bool:
    return (e.state is not None and e.state.robot_id == "f1" and e.state.mode == "tracking"
            and e.state.error is not None
            and abs(e.state.error.ex_m) + abs(e.state.error.ey_m) < 0.01)


def _since(ns: int, t0_ns: int) -> str:
    return f"{(ns - t0_ns) / 1e9:.2f} s"


def _cut_and_recover(network: Network, procs: Processes, probe: Probe, how: CutHow,
                     length: Length, start: int) -> int:
    """Cut A's link (``how``, for ``length``), restore it, check the fleet rode it out and
    print what the probe saw. Looks only at the probe's events from index ``start`` on;
    returns the index after the last event it waited for, where the next cut's window
    starts."""
    leader = procs.running["leader"]
    i, _ = probe.wait_for(probe.state_of("leader"), "leader state", 5.0, after=start)
    cut = _cut_until_holding(network, probe, how, i)

    gone: Event | None = None
    i_gone = cut.held
    if length == "past-lease":
        # The router declares A's robot gone after the lease; the robot runs on.
        i_gone, gone = probe.wait_for(_alive_event("leader", False),
                                      "leader's token gone", LEASE_S + 5.0, after=cut.held)
        assert leader.poll() is None, procs.logs()
        _status_comes_to(network, {"leader": False, "f1": True, "f2": True})
    restore_ns = time.time_ns()
    network.restore("a", how)

    i_first, first = probe.wait_for(probe.state_of("leader", min_seq=cut.last.seq),
                                    "a new leader state", RECOVERY_S, after=cut.held)
    i_resumed, resumed = probe.wait_for(probe.state_of("f1", "tracking"),
                                        "f1 tracking again", RECOVERY_S, after=cut.held)
    back: Event | None = None
    i_back = i_gone
    if gone is not None:
        i_back, back = probe.wait_for(_alive_event("leader", True), "leader's token back",
                                      RECOVERY_S, after=i_gone)
    assert leader.poll() is None, procs.logs()
    assert first.state is not None and resumed.state is not None
    assert resumed.state.leader is not None
    assert resumed.state.leader.seq > cut.last.seq  # on the leader's states again
    # A lease past the cut, a short cut has still not cost the leader its session.
    j, _ = probe.wait_for(
        lambda e: (probe.state_of("leader")(e) and e.state is not None
                   and e.state.stamp_ns > cut.cut_ns + round((LEASE_S + 0.5) * 1e9)),
        "a leader state a lease after the cut", RECOVERY_S, after=i_first)
    status = _StatusQuery(network)  # asked while f1 closes its gap (past the lease)
    # The formation closes the gap it lost while f1 stood still.
    i_settled, settled = probe.wait_for(_converged, "f1 back in formation", RECOVERY_S,
                                        after=i_resumed)
    window = slice(i, max(j, i_settled, i_back) + 1)
    _check_the_leader_ran_on(probe, window, cut.last, first.state)
    lost_token = [e for e in probe.events[i:j + 1] if _alive_event("leader", False)(e)]
    assert len(lost_token) == (1 if length == "past-lease" else 0)
    f2_holds, f2_states = _f2_holds_while_f1_held(probe, window, cut.held, i_resumed)
    assert status.alive() == {"leader": True, "f1": True, "f2": True}

    assert settled.state is not None
    after = probe.states("leader", cut.held, j + 1)
    late = sum(1 for s in after if s.seq > cut.last.seq and s.stamp_ns < restore_ns)
    seen = {s.seq for s in probe.states("leader", i, j + 1)}
    lost = sum(1 for k in range(cut.last.seq, max(seen)) if k not in seen)
    held = probe.events[cut.held].state
    assert held is not None
    tokens = "" if gone is None or back is None else (
        f"token gone {_since(gone.received_ns, cut.cut_ns)} after the cut, back "
        f"{_since(back.received_ns, restore_ns)} after the restore; ")
    print(
        f"\n[{how}, {length}] f1 holding {_since(held.stamp_ns, cut.cut_ns)} after the cut"
        f" (last leader state {_since(held.stamp_ns, cut.last_received_ns)} old); cut "
        f"{_since(restore_ns, cut.cut_ns)}; {tokens}after the restore: leader states "
        f"{_since(first.received_ns, restore_ns)} ({late} sent during the cut arrived "
        f"late, {lost} lost), f1 tracking {_since(resumed.state.stamp_ns, restore_ns)} "
        f"(on a leader state {_since(resumed.state.stamp_ns, resumed.state.leader.stamp_ns)}"
        f" old), in formation {_since(settled.state.stamp_ns, restore_ns)}; f2 held "
        f"{f2_holds} of {f2_states} ticks while f1 held"
    )
    return window.stop


def test_cuts_to_the_leaders_machine_hold_the_follower_and_the_fleet_recovers_by_itself(
    network: Network, tmp_path: Path, write_scenario: Callable[[str, str], Path],
) -> None:
    scenario = str(write_scenario(SCENARIO, FLEET))
    procs = Processes(tmp_path)
    probe: Probe | None = None
    try:
        probe = _start_fleet(network, procs, scenario)
        start, _ = probe.wait_for(lambda e: (e.state is not None and e.state.robot_id == "f1"
                                             and e.state.mode == "tracking"
                                             and e.state.sim_time_s >= 1.0),
                                  "f1 tracking at 1 s", 60.0)
        for how, length in CUTS:
            try:
                start = _cut_and_recover(network, procs, probe, how, length, start)
            except AssertionError as exc:
                exc.add_note(f"in the cut [{how}, {length}]")
                raise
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
