"""A router killed and restarted mid-run: processes started by hand reconnect and go on,
the supervisor tells its own lost link from the robots' deaths and carries on (the
scheduled change that fell in the gap goes out late), and ``formation run`` restarts its
router under ``[router] restart``.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from fleet_helpers import (
    FleetWatcher,
    circle_chain,
    fleet_toml,
    follower,
    formation,
    free_endpoint,
    processes_mentioning,
    start_fleet,
)
from robots.scenario import load_scenario
from robots.simulation import simulate
from supervisor.offline.log_series import load_series

pytestmark = pytest.mark.fleet

OUTAGE_S = 2.0
"""How long the router stays down: the fault itself (the issue's probe used 2 s), not a
wait for anything."""

def _fleet(name: str, duration_s: float, **top: Any) -> str:
    """A leader and one follower, with ``top``'s keys (``router``, ``commands``)."""
    return fleet_toml(name, duration_s, follower("f1", l_m=0.3), leader_timeout_s=0.3,
                      robot={"gains": [1.5, 1.5]}, **top)


def _spawn(*args: str, log: Path) -> subprocess.Popen[bytes]:
    with log.open("ab") as out:
        return subprocess.Popen([sys.executable, "-m", "supervisor.cli", *args],
                                stdout=out, stderr=subprocess.STDOUT)


@pytest.fixture
def by_hand(tmp_path: Path) -> Iterator[Callable[..., subprocess.Popen[bytes]]]:
    """Start ``formation ARGS`` processes by hand; every one is stopped at the end."""
    started: list[subprocess.Popen[bytes]] = []

    def start(*args: str, name: str) -> subprocess.Popen[bytes]:
        proc = _spawn(*args, log=tmp_path / f"{name}.log")
        started.append(proc)
        return proc

    yield start
    for proc in started:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def _router_up(endpoint: str, start: Callable[..., subprocess.Popen[bytes]]
               ) -> subprocess.Popen[bytes]:
    """A router on ``endpoint``, started again until it binds (the old one's port may take
    a moment to be free after SIGKILL), bounded."""
    deadline = time.monotonic() + 30.0
    while True:
        router = start("router", "--listen", endpoint, name="router")
        try:
            router.wait(timeout=1.0)  # exits at once when it cannot listen
        except subprocess.TimeoutExpired:
            return router
        assert time.monotonic() < deadline, "the router never came back up"


def test_a_router_killed_and_restarted_ends_nothing_and_the_supervisor_goes_on(
    tmp_path: Path, write_scenario: Callable[[str, str], Path],
    by_hand: Callable[..., subprocess.Popen[bytes]],
) -> None:
    # The change is due 0.5 s after the kill at sim time 3 (it is sent 0.5 s ahead of
    # its start): it falls in the outage and must go out when the router is back.
    change = {"at_s": 4.0, "robot": "f1", "l_m": 0.4, "duration_s": 1.0}
    scenario = write_scenario(_fleet("rr", 10.0, commands=[change]), "rr")
    endpoint = free_endpoint()
    connect = ["--connect", endpoint]
    record = tmp_path / "rr.mcap"
    router = _router_up(endpoint, by_hand)
    recorder = by_hand("record", str(record), "--fleet", "rr", *connect, name="recorder")
    supervisor = by_hand("supervisor", str(scenario), *connect, "--wait-for-recorder",
                         name="supervisor")
    robots = [by_hand("robot", str(scenario), "--id", rid, *connect, name=rid)
              for rid in ("leader", "f1")]
    watch = FleetWatcher(endpoint, "rr")
    try:
        watch.wait_for(lambda s: s.robot_id == "f1" and s.sim_time_s >= 3.0, 60.0)
        router.kill()
        router.wait()
        killed = len(watch.states)
        threading.Event().wait(OUTAGE_S)
        assert supervisor.poll() is None, "the supervisor took the router's loss for the end"
        router = _router_up(endpoint, by_hand)
        # Everyone reconnects by themselves; the change sent late still takes effect.
        watch.wait_for(lambda s: s.robot_id == "f1" and s.mode == "tracking",
                       after=killed, timeout_s=30.0)
        watch.wait_for(lambda s: s.robot_id == "f1" and s.reference is not None
                       and s.reference.l_m == pytest.approx(0.4), after=killed, timeout_s=30.0)
        # Status works again: asked until answered, bounded (the supervisor's queryable
        # reaches the new router a moment after its states do).
        deadline = time.monotonic() + 20.0
        while (status := formation("command", "status", "--json", "--fleet", "rr",
                                   *connect, timeout_s=30)).returncode != 0:
            assert time.monotonic() < deadline, status.stderr
        assert all(r["alive"] for r in json.loads(status.stdout)["robots"])
        assert supervisor.wait(timeout=60) == 0  # the run went to its end
        for robot in robots:
            assert robot.wait(timeout=30) == 0
        recorder.send_signal(signal.SIGINT)
        assert recorder.wait(timeout=30) == 0
    finally:
        watch.__exit__()
    log = (tmp_path / "supervisor.log").read_text(errors="replace")
    assert "lost the router" in log
    assert "router back" in log
    # Nobody was taken for gone: not a robot, not the recorder (a token whose word of
    # return beat the supervisor's fresh liveliness query counts as back).
    assert " is gone" not in log, log
    assert "f1" in load_series(record).robots


def _logged_within(path: Path, text: str, timeout_s: float) -> tuple[str, str]:
    """The log at ``path`` and its first whole line holding ``text``, once there is one,
    read again until then (bounded)."""
    deadline = time.monotonic() + timeout_s
    while True:
        log = path.read_text(errors="replace")
        lines = [line for line in log.splitlines(keepends=True)
                 if text in line and line.endswith("\n")]
        if lines:
            return log, lines[0]
        assert time.monotonic() < deadline, f"no {text!r} in {path.name} in {timeout_s} s"
        time.sleep(0.05)  # between reads of a log another process writes


def test_a_robot_back_after_the_supervisor_still_gets_the_change_put_while_it_was_away(
    tmp_path: Path, write_scenario: Callable[[str, str], Path],
    by_hand: Callable[..., subprocess.Popen[bytes]],
) -> None:
    # f1 is stopped (SIGSTOP) across a router restart, so it reconnects only after the
    # supervisor has put it the change due then: the router had no subscriber of f1's to
    # take it. A loaded machine did the same to f1 at random (the test above, beside a
    # busy loop). Sent at sim time 5.5, the change falls well after the kill at 3.
    change = {"at_s": 6.0, "robot": "f1", "l_m": 0.4, "duration_s": 1.0}
    scenario = write_scenario(_fleet("away", 12.0, commands=[change]), "away")
    endpoint = free_endpoint()
    connect = ["--connect", endpoint]
    router = _router_up(endpoint, by_hand)
    supervisor = by_hand("supervisor", str(scenario), *connect, name="supervisor")
    leader, f1 = (by_hand("robot", str(scenario), "--id", rid, *connect, name=rid)
                  for rid in ("leader", "f1"))
    watch = FleetWatcher(endpoint, "away")
    log_path = tmp_path / "supervisor.log"
    try:
        watch.wait_for(lambda s: s.robot_id == "f1" and s.sim_time_s >= 3.0, 60.0)
        f1.send_signal(signal.SIGSTOP)
        try:
            router.kill()
            router.wait()
            threading.Event().wait(OUTAGE_S)
            router = _router_up(endpoint, by_hand)
            log, sent = _logged_within(log_path, '"robot_id":"f1"', 60.0)
            assert "router back" in log.split(sent)[0], log  # put with f1 still away
            assert json.loads(sent.split("sent ", 1)[1])["l_m"] == 0.4, sent
            stopped_at = len(watch.states)
        finally:
            f1.send_signal(signal.SIGCONT)
        watch.wait_for(lambda s: s.robot_id == "f1" and s.reference is not None
                       and s.reference.l_m == pytest.approx(0.4), after=stopped_at,
                       timeout_s=30.0)
        assert supervisor.wait(timeout=60) == 0
        assert leader.wait(timeout=30) == 0 and f1.wait(timeout=30) == 0
    finally:
        watch.__exit__()
    log = log_path.read_text(errors="replace")
    assert "sent f1 again the 1 command put since it went away" in log, log


def test_formation_run_restarts_a_killed_router_under_its_restart_rule_and_says_so(
    tmp_path: Path, write_scenario: Callable[[str, str], Path],
) -> None:
    scenario = write_scenario(_fleet("rrun", 8.0, router={"restart": "on-failure"}), "rrun")
    endpoint = free_endpoint()
    run = start_fleet(scenario, tmp_path / "rrun.mcap", endpoint)
    try:
        with FleetWatcher(endpoint, "rrun") as watch:
            watch.wait_for(lambda s: s.robot_id == "f1" and s.sim_time_s >= 2.0, 60.0)
            (line,) = [p for p in processes_mentioning(endpoint)
                       if "supervisor.cli router" in p and "python" in p]
            killed = len(watch.states)
            subprocess.run(["kill", "-KILL", line.split(":", 1)[0]], check=True)
            watch.wait_for(lambda s: s.robot_id == "f1" and s.mode == "tracking",
                           after=killed, timeout_s=30.0)
        out, _ = run.communicate(timeout=120)
    finally:
        if run.poll() is None:
            run.kill()
            run.wait()
    assert run.returncode == 0, out
    assert "router 'router' exited with signal SIGKILL" in out
    assert "restarting the router (1 of 3)" in out
    assert not processes_mentioning(endpoint)


LOCKSTEP_CHAIN = circle_chain(
    "rrls", 60.0, router={"restart": "on-failure"},
    commands=[{"at_s": 45.0, "robot": "f2", "phi_deg": 150.0, "duration_s": 2.0}])


@pytest.mark.untimed
def test_a_lockstep_run_through_a_router_restart_still_equals_the_sampled_simulation(
    tmp_path: Path, write_scenario: Callable[[str, str], Path],
) -> None:
    # Ticks and states lost with the router are sent again (the clock repeats its latest
    # tick after a second without an answer, and a robot that has done it sends its last
    # states again): the run ends 0 and every pose is still the sampled simulation's.
    scenario = write_scenario(LOCKSTEP_CHAIN, "rrls")
    endpoint = free_endpoint()
    record = tmp_path / "rrls.mcap"
    run = start_fleet(scenario, record, endpoint, "--lockstep")
    try:
        with FleetWatcher(endpoint, "rrls") as watch:
            # (Lockstep runs 150-3000 ticks a second here, by the load: the kill lands early
            # in the run, or near its end, where a robot done with its last tick still
            # stays to send its states again until the supervisor ends the run.)
            watch.wait_for(lambda s: s.robot_id == "f2" and s.sim_time_s >= 1.0, 60.0)
            (line,) = [p for p in processes_mentioning(endpoint)
                       if "supervisor.cli router" in p and "python" in p]
            subprocess.run(["kill", "-KILL", line.split(":", 1)[0]], check=True)
        out, _ = run.communicate(timeout=120)
    finally:
        if run.poll() is None:
            run.kill()
            run.wait()
    assert run.returncode == 0, out
    assert "restarting the router (1 of 3)" in out
    log = load_series(record)
    trace = simulate(load_scenario(scenario), sampled=True)
    for i, rid in enumerate(trace.robot_ids):
        series = log.robots[rid]
        seqs, first = np.unique(series.seq, return_index=True)  # a state sent again is a copy
        assert seqs.tolist() == list(range(len(trace.time_s))), rid
        assert np.abs(series.pose[first, :2] - trace.pose[:, i, :2]).max() <= 1e-9, rid
        if trace.leader_ids[i] is not None:
            np.testing.assert_allclose(series.reference[first, 0], trace.reference[:, i, 0],
                                       atol=1e-12)
    f2 = log.robots["f2"]
    assert np.degrees(f2.reference[:, 1]).min() == pytest.approx(150.0)  # the late change ran
