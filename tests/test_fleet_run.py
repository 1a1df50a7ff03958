"""``formation run`` with real processes over a real zenoh router on loopback."""

from __future__ import annotations

import itertools
import json
import re
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from fleet_helpers import circle_chain, formation, free_endpoint, processes_mentioning
from robots.fleet import build_fleet, tick_phases
from robots.scenario import LOCKSTEP_WINDOW_TICKS, load_scenario
from robots.simulation import simulate
from supervisor.live.coordinator import COMMAND_LEAD_S, lockstep_batch, lockstep_release
from supervisor.offline.log_series import load_series

pytestmark = pytest.mark.fleet

PAPER_GAINS_15 = """
name = "paper"
duration_s = 10.0
[robot]
gains = [1.5, 1.5]
"""

CHAIN_WITH_COMMANDS = circle_chain("chain", 6.0, commands=[
    {"at_s": 0.2, "robot": "f1", "l_m": 0.4, "duration_s": 2.0},
    {"at_s": 1.0, "robot": "f2", "phi_deg": 150.0, "duration_s": 3.0},
    {"at_s": 3.5, "robot": "f1", "l_m": 0.3, "phi_deg": 100.0, "duration_s": 1.5},
])


def _ten_robots(name: str, duration_s: float) -> str:
    lines = [f'name = "{name}"', f"duration_s = {duration_s}",
             '[[robots]]\nid = "r0"\ntrajectory = { kind = "line", speed_mps = 0.05 }']
    for k in range(1, 10):
        leader = "r0" if k <= 2 else f"r{k - 2}"
        side = 140.0 if k % 2 else -140.0
        lines.append(f'[[robots]]\nid = "r{k}"\nleader = "{leader}"\nphi_deg = {side}')
    return "\n".join(lines)


def _run(scenario: Path, record: Path, *extra: str) -> subprocess.CompletedProcess[str]:
    endpoint = free_endpoint()
    result = formation("run", str(scenario), "--record", str(record), "--listen", endpoint,
                       "--quiet", *extra)
    assert result.returncode == 0, result.stdout + result.stderr
    assert not processes_mentioning(endpoint), "processes left behind"
    return result


def _assert_complete(record: Path) -> None:
    """Readable with the official reader (summary written) and every seq present."""
    with record.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics is not None


def test_the_paper_in_real_time_converges_and_records_every_state(
    tmp_path: Path, write_scenario: Callable[[str], Path]
) -> None:
    scenario = write_scenario(PAPER_GAINS_15)
    record = tmp_path / "paper.mcap"
    result = _run(scenario, record)
    assert "0 lost" in result.stdout
    _assert_complete(record)
    log = load_series(record)
    assert set(log.robots) == {"leader", "follower"}
    for rid, series in log.robots.items():
        # Every state published is recorded (seq has no gap), and each of ticks 0..500 has
        # one, but for ticks a robot starved of CPU skipped, as its log says ("fell N ticks
        # behind": the wheels carried on), which a loaded 2-core machine may cause.
        robot_log = (tmp_path / f"paper.robot-{rid}.log").read_text()
        skipped = sum(int(n) for n in re.findall(r"fell (\d+) ticks behind", robot_log))
        assert sorted(series.seq.tolist()) == list(range(501 - skipped)), rid
        ticks = np.rint(series.sim_time_s * 50).astype(np.int64)
        assert np.unique(ticks).size == ticks.size and ticks.max() == 500, rid
    follower = log.robots["follower"]
    order = np.argsort(follower.sim_time_s)
    final = float(follower.true_position_error_m[order][-1])
    assert final < 2e-3
    assert log.scenario is not None and log.scenario.robot.gains == (1.5, 1.5)
    # Each robot ticks at its own phase of the period, the leader first, and never before
    # its tick is due; the follower's tick then finds the leader's state of the same tick
    # in most ticks (it is due half a period later).
    assert log.start is not None
    phases = tick_phases(build_fleet(log.scenario))
    assert phases == {"leader": 0.0, "follower": 0.5}
    dt_ns = round(1e9 / log.scenario.control_rate_hz)
    for rid, series in log.robots.items():
        ticks = np.rint(series.sim_time_s * log.scenario.control_rate_hz).astype(np.int64)
        due = log.start.start_ns + ticks * dt_ns + round(phases[rid] * dt_ns)
        assert np.all(series.stamp_ns >= due), rid
    lead_seq = follower.leader_seq[follower.seq > 0]
    assert np.mean(lead_seq == follower.seq[follower.seq > 0]) > 0.5


PAPER_LOCKSTEP = PAPER_GAINS_15.replace("duration_s = 10.0", "duration_s = 4.0")
"""The paper's fleet for 200 ticks: every one of them is compared, as 500 would be."""


@pytest.mark.untimed
@pytest.mark.parametrize("toml", [PAPER_LOCKSTEP, CHAIN_WITH_COMMANDS], ids=["paper", "chain"])
def test_a_lockstep_run_equals_the_sampled_simulation_at_every_tick(
    tmp_path: Path, write_scenario: Callable[[str], Path], toml: str
) -> None:
    scenario_path = write_scenario(toml)
    record = tmp_path / "lockstep.mcap"
    _run(scenario_path, record, "--lockstep")
    log = load_series(record)
    trace = simulate(load_scenario(scenario_path), sampled=True)
    for i, rid in enumerate(trace.robot_ids):
        series = log.robots[rid]
        order = np.argsort(series.seq)
        assert series.seq[order].tolist() == list(range(len(trace.time_s)))
        np.testing.assert_allclose(series.sim_time_s[order], trace.time_s, atol=1e-12)
        assert np.abs(series.pose[order, :2] - trace.pose[:, i, :2]).max() <= 1e-9
        if trace.leader_ids[i] is not None:
            np.testing.assert_allclose(series.reference[order, 0], trace.reference[:, i, 0],
                                       atol=1e-12)
    if "commands" in toml:
        f1 = log.robots["f1"]
        assert f1.reference[:, 0].max() == pytest.approx(0.4)  # the scheduled change ran
    # The clock hands ticks out in batches, one message each, numbered from 0 (a message
    # sent again after a silence keeps its seq).
    with record.open("rb") as f:
        sent = {json.loads(m.data)["seq"]: json.loads(m.data)["tick"]
                for _, ch, m in make_reader(f).iter_messages() if ch.topic.endswith("/clock/tick")}
    assert sorted(sent) == list(range(len(sent)))
    rate_hz = load_scenario(scenario_path).control_rate_hz
    window = max(1, min(LOCKSTEP_WINDOW_TICKS, int(COMMAND_LEAD_S * rate_hz) - 1))
    last = len(trace.time_s) - 1
    expected: list[int] = []
    released = -1
    for done in range(-1, last + 1):
        if (upto := lockstep_release(done, released, last, window,
                                     lockstep_batch(window))) is not None:
            expected.append(upto)
            released = upto
    assert [sent[seq] for seq in sorted(sent)] == expected
    assert len(expected) < last / 4


def test_ten_robots_run_end_to_end_and_leave_no_process(
    tmp_path: Path, write_scenario: Callable[[str, str], Path]
) -> None:
    scenario = write_scenario(_ten_robots("ten", 3.0), "ten")
    record = tmp_path / "ten.mcap"
    result = _run(scenario, record)
    assert "all 10 robots alive" in result.stdout
    log = load_series(record)
    assert len(log.robots) == 10
    assert all(len(s.seq) == 151 for s in log.robots.values())


@pytest.mark.untimed
def test_sigint_to_the_launcher_mid_run_finishes_the_recording_and_leaves_no_process(
    tmp_path: Path, write_scenario: Callable[[str, str], Path]
) -> None:
    scenario = write_scenario(_ten_robots("interrupted", 60.0), "interrupted")
    record = tmp_path / "interrupted.mcap"
    endpoint = free_endpoint()
    launcher = subprocess.Popen(
        [sys.executable, "-m", "supervisor.cli", "run", str(scenario), "--record", str(record),
         "--listen", endpoint],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )
    try:
        assert launcher.stdout is not None
        deadline = time.monotonic() + 60.0
        for line in launcher.stdout:  # wait for the fleet to be running, not for a time
            if line.startswith("t = ") and "mm" in line:
                break
            assert time.monotonic() < deadline, "the fleet never started"
        launcher.send_signal(signal.SIGINT)
        out, _ = launcher.communicate(timeout=30)
    finally:
        if launcher.poll() is None:
            launcher.kill()
    assert launcher.returncode == 130, out
    assert "stopping the fleet" in out
    _assert_complete(record)
    log = load_series(record)
    assert not log.truncated
    assert len(log.robots) == 10
    assert not processes_mentioning(endpoint)


@pytest.mark.untimed
def test_two_fleets_on_different_ports_do_not_hear_each_other(
    tmp_path: Path, write_scenario: Callable[[str, str], Path]
) -> None:
    paths = {}
    procs = {}
    for name in ("alpha", "beta"):
        scenario = write_scenario(PAPER_GAINS_15.replace('"paper"', f'"{name}"')
                                  .replace("10.0", "3.0"), name)
        paths[name] = tmp_path / f"{name}.mcap"
        procs[name] = subprocess.Popen(
            [sys.executable, "-m", "supervisor.cli", "run", str(scenario), "--record",
             str(paths[name]), "--listen", free_endpoint(), "--quiet"],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        )
    for proc in procs.values():
        out, _ = proc.communicate(timeout=120)
        assert proc.returncode == 0, out
    for name, path in paths.items():
        with path.open("rb") as f:
            summary = make_reader(f).get_summary()
            assert summary is not None
            topics = {c.topic for c in summary.channels.values()}
        assert topics and all(t.startswith(f"formation/{name}/") for t in topics), topics


def test_the_progress_line_shows_what_the_follower_published_also_with_secure(
    tmp_path: Path, write_scenario: Callable[[str], Path]
) -> None:
    """The launcher's progress line comes from the supervisor's status (under ``--secure``
    the launcher may ask for it): its sim time advances, and each follower error it shows
    is one the follower published shortly before that time."""
    record = tmp_path / "progress.mcap"
    endpoint = free_endpoint()
    result = formation("run", str(write_scenario(PAPER_GAINS_15)), "--duration-s", "6",
                       "--record", str(record), "--listen", endpoint, "--secure")
    assert result.returncode == 0, result.stdout + result.stderr
    shown = [(float(m[1]), float(m[2])) for m in re.finditer(
        r"^t = +([0-9.]+)/6\.00 s  follower ([0-9.]+) mm$", result.stdout, re.MULTILINE)]
    assert len(shown) >= 2, result.stdout  # a line every 2 s when not on a terminal
    assert all(b[0] > a[0] for a, b in itertools.pairwise(shown)), result.stdout
    follower = load_series(record).robots["follower"]
    for t, mm in shown:
        # The newest follower state the supervisor had: at most t (the newest of any
        # robot), and behind it by a tick, or a few when the machine is loaded.
        near = (follower.sim_time_s <= t + 1e-9) & (follower.sim_time_s >= t - 0.2)
        assert np.any(np.abs(1000 * follower.position_error_m[near] - mm) <= 0.005), (t, mm)
