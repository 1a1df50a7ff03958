"""A fleet across three machines, each a Linux network namespace with its own router and
its own launcher (``formation run FLEET.toml --host NAME`` under ``ip netns exec``), the
routers linked by the namespaces' addresses as the scenario's ``[[hosts]]`` say, a robot
chain whose links cross them: a lockstep run equals the sampled simulation, and a
real-time run converges, rides out one host cut off and another host's router killed.

Hosts (``tests/netns.py``): ``a`` runs the supervisor, the recorder and the fleet leader;
``b`` runs f1 (the leader's follower); ``c`` runs f2 (f1's follower) and f3 (f2's). The
routers of b and c connect to a's. Needs root; skipped elsewhere.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import netns
import numpy as np
import pytest
from netns import LIFETIME_S, Event, Network, Probe, Processes

from bus.messages import FleetStatus, decode
from robots.scenario import load_scenario
from robots.simulation import simulate
from supervisor.live.launcher import SUPERVISOR_GONE_S
from supervisor.offline.log_series import load_series
from supervisor.offline.series import RobotSeries

pytestmark = pytest.mark.fleet

FLEET = "threehosts"
PORT = 7447
"""Fixed: each host is a namespace of its own, so ports never collide."""
HOSTS = ["a", "b", "c"]
PLACES = {"leader": "a", "f1": "b", "f2": "c", "f3": "c"}
PROBE = Path(__file__).resolve().parent / "netns_probe.py"
LEADER_TIMEOUT_S = 0.3
"""As in test_network_cut: generous for a loaded 2-core machine."""
LEASE_S = 3.0
"""bus.session.DEFAULT_LEASE_MS: the routers' link to a host cut off closes after it."""
LEASE_NS = round(LEASE_S * 1e9)
DURATION_S = 21.0
"""The real-time run: about 3 s to settle, a cut of about 9 s, 2 s for the router restart,
the status asked after it while the run still goes (a few seconds on a loaded machine),
and 4 s or more to close the gap the restart opened."""
RUN_END_S = 90.0
"""Bound on a launcher's end after its run's duration (startup of 3 launchers, 3 routers
and 4 robots takes about 10 s on a loaded 2-core machine; stopping, a few)."""


@pytest.fixture(scope="module")
def network() -> Iterator[Network]:
    with netns.network(HOSTS) as net:
        yield net


def _scenario(path: Path, net: Network, duration_s: float) -> Path:
    """The three hosts' fleet file at ``path``: every router on port ``PORT`` of its
    namespace, b's and c's linked to a's address; the router restarted on failure."""
    robots = {
        "leader": 'trajectory = { kind = "circle", speed_mps = 0.05, radius_m = 0.6 }',
        "f1": 'leader = "leader"\ninitial_error = { ex_m = 0.04, ey_m = -0.03, etheta_deg = 8.0 }',
        "f2": 'leader = "f1"\nl_m = 0.25\nphi_deg = 180.0',
        "f3": 'leader = "f2"\nl_m = 0.25\nphi_deg = 180.0',
    }
    to_a = f'"tcp/{net.ip("a")}:{PORT}"'
    hosts = "".join(
        f'[[hosts]]\nname = "{h}"\nlisten = "tcp/0.0.0.0:{PORT}"\n'
        f'connect = [{"" if h == "a" else to_a}]\n'
        for h in HOSTS)
    fleet = "".join(f'[[robots]]\nid = "{rid}"\nhost = "{PLACES[rid]}"\n{body}\n'
                    for rid, body in robots.items())
    path.write_text(f"""
name = "{FLEET}"
duration_s = {duration_s}
leader_timeout_s = {LEADER_TIMEOUT_S}
supervisor_host = "a"
[router]
restart = "on-failure"
{hosts}{fleet}""", encoding="utf-8")
    return path


def _launch(net: Network, procs: Processes, scenario: Path, tmp: Path, *extra: str) -> None:
    """A launcher per host, in its namespace, each writing beside ``tmp/<host>/run.mcap``."""
    for host in HOSTS:
        (tmp / host).mkdir(exist_ok=True)
        procs.formation(net.hosts[host], f"launcher-{host}", "run", str(scenario),
                        "--host", host, "--record", str(tmp / host / "run.mcap"), "--quiet",
                        *extra)


def _wait_all(procs: Processes, timeout_s: float) -> dict[str, int]:
    deadline = time.monotonic() + timeout_s
    return {h: procs.wait(f"launcher-{h}", max(0.1, deadline - time.monotonic()))
            for h in HOSTS}


@pytest.mark.untimed
def test_a_lockstep_run_across_three_namespaces_equals_the_sampled_simulation(
    network: Network, tmp_path: Path,
) -> None:
    scenario = _scenario(tmp_path / "fleet.toml", network, 2.0)
    procs = Processes(tmp_path)
    try:
        _launch(network, procs, scenario, tmp_path, "--lockstep")
        codes = _wait_all(procs, RUN_END_S)
    finally:
        procs.stop()
    assert codes == {"a": 0, "b": 0, "c": 0}, procs.logs()
    out_a = procs.log("launcher-a")
    assert "all 4 robots alive" in out_a
    for host in ("b", "c"):
        assert f"host '{host}': its robots are done" in procs.log(f"launcher-{host}")
    log = load_series(tmp_path / "a" / "run.mcap")
    trace = simulate(load_scenario(scenario), sampled=True)
    assert sorted(log.robots) == sorted(trace.robot_ids)
    for i, rid in enumerate(trace.robot_ids):
        series = log.robots[rid]
        # A tick answered late is asked again (RELIABILITY.md): copies under the same seq.
        seqs, first = np.unique(series.seq, return_index=True)
        assert seqs.tolist() == list(range(len(trace.time_s))), rid  # no gap
        assert np.abs(series.pose[first, :2] - trace.pose[:, i, :2]).max() <= 1e-9, rid
    assert network.pids() == []


def _router_pid(net: Network, host: str) -> int:
    """The router process that ``host``'s launcher started in its namespace."""
    for pid in net.pids_in(host):
        try:
            argv = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if argv[3:5] == [b"supervisor.cli", b"router"]:  # python -u -m supervisor.cli router
            return pid
    raise AssertionError(f"no router process in host {host}'s namespace")


def _log_line(procs: Processes, name: str, pattern: str, timeout_s: float) -> str:
    """The first line of ``name``'s log that matches ``pattern``, waited for (bounded)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if (m := re.search(pattern, procs.log(name))) is not None:
            return m.group(0)
        procs.check_running()
        time.sleep(0.1)  # between reads of a log file, in a bounded wait
    raise AssertionError(f"{name} never logged {pattern!r} within {timeout_s} s:\n"
                         f"{procs.log(name)[-3000:]}")


def _lost_in_status(net: Network) -> dict[str, int]:
    """``formation command status --json`` on host a: each robot's ``lost_states``."""
    done = subprocess.run(
        ["ip", "netns", "exec", net.hosts["a"], sys.executable, "-m", "supervisor.cli",
         "command", "status", "--json", "--fleet", FLEET, "--connect",
         f"tcp/127.0.0.1:{PORT}"], capture_output=True, text=True, timeout=30.0, check=False)
    assert done.returncode == 0, done.stdout + done.stderr
    status = decode(FleetStatus, done.stdout.encode())
    return {r.robot_id: r.lost_states for r in status.robots}


def _tracking_after(robot: str, since_ns: int) -> Callable[[Event], bool]:
    """``robot`` tracking on a leader state its leader stamped after ``since_ns`` (one
    clock: the namespaces share this machine's)."""
    return lambda e: (e.state is not None and e.state.robot_id == robot
                      and e.state.mode == "tracking" and e.state.leader is not None
                      and e.state.leader.stamp_ns > since_ns)


def _stamped_after(robot: str, since_ns: int) -> Callable[[Event], bool]:
    return lambda e: (e.state is not None and e.state.robot_id == robot
                      and e.state.stamp_ns > since_ns)


def test_a_real_time_run_rides_out_a_host_cut_off_and_another_hosts_router_killed(
    network: Network, tmp_path: Path,
) -> None:
    scenario = _scenario(tmp_path / "fleet.toml", network, DURATION_S)
    procs = Processes(tmp_path)
    probe: Probe | None = None
    try:
        _launch(network, procs, scenario, tmp_path)
        # A probe on host c, a client of c's router: it sees c's own robots even when c
        # is cut off, and the whole fleet otherwise.
        probe = Probe(procs.start(network.hosts["c"], "probe", str(PROBE), "--connect",
                                  f"tcp/127.0.0.1:{PORT}", "--fleet", FLEET, "--max-s",
                                  str(LIFETIME_S), capture=True), procs.check_running)
        # Bounds: startup of three launchers takes about 10 s here under load; holding
        # comes within the leader timeout (0.3 s) and a few ticks; the routers' link
        # closes a lease after the cut and links again within a second of the restore
        # (they retry at least once a second); a router restarts in a second or two.
        i, _ = probe.wait_for(lambda e: (e.state is not None and e.state.robot_id == "f3"
                                         and e.state.sim_time_s >= 2.0), "f3 at 2 s", 60.0)

        # -- host c cut off, past the lease, then restored --------------------------------
        i, before = probe.wait_for(probe.state_of("f1"), "an f1 state", 5.0, after=i)
        assert before.state is not None
        network.cut("c", "blackhole")
        cut_ns = time.time_ns()
        i_held, _ = probe.wait_for(probe.state_of("f2", "holding"), "f2 holding", 5.0, after=i)
        # Once the routers' link has closed, c's launcher says it is cut off, not that
        # the supervisor is gone (the 5 s rule would stop c's robots).
        _log_line(procs, "launcher-c", r"host 'c' is cut off[^\n]*", LEASE_S + 15.0)
        # Longer than a supervisor that is really gone is given (SUPERVISOR_GONE_S):
        # c's launcher must not stop its host meanwhile.
        seen_ns = time.time_ns()
        probe.wait_for(lambda e: (probe.state_of("f3")(e) and e.state is not None
                                  and e.state.stamp_ns > seen_ns + round(
                                      (SUPERVISOR_GONE_S + 0.5) * 1e9)),
                       "f3 still running on host c", SUPERVISOR_GONE_S + 10.0, after=i_held)
        assert "stopping this host" not in procs.log("launcher-c")
        f2_cut, f3_cut = probe.states("f2", i_held), probe.states("f3", i_held)
        network.restore("c", "blackhole")
        restore_ns = time.time_ns()
        i_back, _ = probe.wait_for(_tracking_after("f2", restore_ns), "f2 tracking again",
                                   30.0, after=i_held)
        _log_line(procs, "launcher-c", r"host 'c' rejoined[^\n]*", 30.0)

        # -- host b's router killed, restarted by b's launcher ----------------------------
        os.kill(_router_pid(network, "b"), signal.SIGKILL)
        kill_ns = time.time_ns()
        _log_line(procs, "launcher-b", r"restarting the router of host 'b' \(1 of 3\)", 10.0)
        # A state f1 stamped after the router was dead came through its restarted router.
        after_kill_ns = kill_ns + round(0.2e9)
        i, _ = probe.wait_for(_stamped_after("f1", after_kill_ns),
                              "f1 through the restarted router", 30.0, after=i_back)
        probe.wait_for(_tracking_after("f2", after_kill_ns), "f2 tracking after the restart",
                       30.0, after=i)
        # The supervisor's status counts each robot's states it never received.
        lost = _lost_in_status(network)
        codes = _wait_all(procs, RUN_END_S)
    except AssertionError:
        procs.stop()
        print(procs.logs())
        if probe is not None:
            probe.dump(tmp_path / "events.jsonl")
        raise
    finally:
        procs.stop()
    assert codes == {"a": 0, "b": 0, "c": 0}, procs.logs()
    out_a = procs.log("launcher-a")
    log = load_series(tmp_path / "a" / "run.mcap")
    robots = log.robots
    for rid in robots:
        # Every state a robot published (its log counts them; a robot starved of CPU may
        # skip ticks, but not seq numbers) from the first to the last, but for the gaps.
        robot_log = (tmp_path / PLACES[rid] / f"run.robot-{rid}.log").read_text()
        (published,) = re.findall(r"(\d+) states published", robot_log)
        assert robots[rid].seq.min() == 0 and robots[rid].seq.max() == int(published) - 1
    # The leader's host was never cut off: the recorder beside it holds all its states.
    assert _gaps(robots["leader"]) == []
    # c's robots lost states while c was cut off, and only then (a state sent just
    # before the cut may be lost with the link; the routers link again within seconds).
    for rid in ("f2", "f3"):
        gaps = _gaps(robots[rid])
        assert gaps and all(cut_ns - LEASE_NS <= before and after <= restore_ns + 2 * LEASE_NS
                            for _, before, after in gaps), (rid, gaps, cut_ns, restore_ns)
    # b's robot lost states only while its router was down...
    gaps = _gaps(robots["f1"])
    assert gaps and all(kill_ns - LEASE_NS <= before and after <= kill_ns + 3 * LEASE_NS
                        for _, before, after in gaps), (gaps, kill_ns)
    # ...and tracked all through c's cut (a loaded machine may stall a state past the
    # leader timeout now and then: most, not all).
    f1 = robots["f1"]
    during_cut = [f1.modes[j] for j in np.flatnonzero(
        (f1.stamp_ns > cut_ns) & (f1.stamp_ns < restore_ns))]
    assert during_cut.count("tracking") >= 0.9 * len(during_cut) > 0
    # On c, cut off: f2 held (its leader f1 out of reach), f3 followed it all the same.
    assert {st.mode for st in f2_cut} == {"holding"}
    assert [st.mode for st in f3_cut].count("tracking") >= 0.9 * len(f3_cut) > 0
    # Everyone is back in formation by the end.
    for rid in ("f1", "f2", "f3"):
        assert robots[rid].modes[-1] == "tracking", rid
        assert float(np.hypot(*robots[rid].true_error[-1, :2])) < 0.01, rid
    lost_in_all = sum(n for rid in robots for n, _, _ in _gaps(robots[rid]))
    assert f"{lost_in_all:,} lost (gaps in seq)" in out_a, out_a
    # What status said mid-run: the leader lost nothing, every other robot its gap.
    assert lost["leader"] == 0 and all(lost[r] > 0 for r in ("f1", "f2", "f3")), lost
    print(f"\ncut {(restore_ns - cut_ns) / 1e9:.1f} s; lost: " + ", ".join(
        f"{rid} {sum(n for n, _, _ in _gaps(robots[rid]))}" for rid in robots))


def _gaps(series: RobotSeries) -> list[tuple[int, int, int]]:
    """Each gap in a robot's recorded ``seq``: (states missing, the stamps of the states
    either side)."""
    seqs, first = np.unique(series.seq, return_index=True)
    stamps = series.stamp_ns[first]
    return [(int(seqs[k + 1] - seqs[k] - 1), int(stamps[k]), int(stamps[k + 1]))
            for k in np.flatnonzero(np.diff(seqs) > 1)]
