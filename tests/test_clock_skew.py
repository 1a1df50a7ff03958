"""Robots whose clocks are off (by ``robots.node.clock``'s test-only offset): followers
150 ms ahead, 2 s ahead and 2 s behind still track, the run succeeds, and ``analyze``
names each skewed link with the offset it estimates. A follower that never gets a usable
leader state is named in the summary and in ``analyze``, and fails the run."""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pytest

from fleet_helpers import formation, free_endpoint, processes_mentioning
from robots.node.clock import TEST_CLOCK_OFFSETS_ENV
from supervisor.offline.log_series import load_series

pytestmark = pytest.mark.fleet

SKEWED = """
name = "{name}"
duration_s = {duration}
leader_timeout_s = 0.3
[robot]
gains = [1.5, 1.5]
[network]
loss = {loss}
[[robots]]
id = "leader"
trajectory = {{ kind = "line", speed_mps = 0.05 }}
[[robots]]
id = "ahead"
leader = "leader"
phi_deg = 150.0
[[robots]]
id = "farahead"
leader = "leader"
phi_deg = 180.0
[[robots]]
id = "behind"
leader = "leader"
phi_deg = -150.0
"""
OFFSETS = {"ahead": 0.15, "farahead": 2.0, "behind": -2.0}


def _run(scenario: Path, record: Path) -> subprocess.CompletedProcess[str]:
    endpoint = free_endpoint()
    env = os.environ | {TEST_CLOCK_OFFSETS_ENV: ",".join(f"{r}:{s}" for r, s in OFFSETS.items())}
    try:
        return subprocess.run(
            [sys.executable, "-m", "supervisor.cli", "run", str(scenario), "--record",
             str(record), "--listen", endpoint, "--quiet"],
            capture_output=True, text=True, timeout=180, env=env)
    finally:
        assert not processes_mentioning(endpoint), "processes left behind"


def test_followers_with_skewed_clocks_track_and_analyze_names_each_offset(
    tmp_path: Path, write_scenario: Callable[[str, str], Path],
) -> None:
    record = tmp_path / "skew.mcap"
    scenario = SKEWED.format(name="skew", duration=8.0, loss=0.0)
    result = _run(write_scenario(scenario, "skew"), record)
    assert result.returncode == 0, result.stdout + result.stderr
    log = load_series(record)
    for rid in OFFSETS:
        s = log.robots[rid]
        # A follower ahead starts ticking before its leader does and settles from there;
        # one 2 s behind ends 2 s after it (holding, with nothing more to follow).
        late = (s.sim_time_s >= 5.0) & (s.sim_time_s <= 5.5)
        assert all(m == "tracking" for m, keep in zip(s.modes, late, strict=True) if keep), rid
        assert s.true_position_error_m[late].max() < 5e-3, rid
    analyzed = formation("analyze", str(record))
    assert analyzed.returncode == 0, analyzed.stderr
    warnings = [line for line in analyzed.stderr.splitlines() if "clock offset on" in line]
    for rid, offset_s in OFFSETS.items():
        (line,) = [w for w in warnings if f"robot {rid} -> recorder" in w]
        ahead = "ahead of" if offset_s > 0 else "behind"
        assert f"robot {rid}'s clock is about" in line and ahead in line, line
        estimated_ms = float(line.split("about ")[1].split(" ms")[0])
        # The estimate takes the fastest delivery as none: it is off by at most that.
        assert abs(estimated_ms - abs(offset_s) * 1000) < 20, line
    assert not [w for w in warnings if "robot leader -> recorder" in w]


def test_a_follower_that_never_gets_a_usable_leader_state_is_named_and_fails_the_run(
    tmp_path: Path, write_scenario: Callable[[str, str], Path],
) -> None:
    record = tmp_path / "starved.mcap"
    # Every leader state lost on the way: no follower ever has one to track (2 s show
    # that as well as 8 would).
    scenario = SKEWED.format(name="starved", duration=2.0, loss=1.0)
    result = _run(write_scenario(scenario, "starved"), record)
    assert result.returncode == 1, result.stdout + result.stderr
    for rid in OFFSETS:
        assert f"follower {rid} never had a usable leader state" in result.stdout
    assert f"recording: {record}" in result.stdout
    analyzed = formation("analyze", str(record))
    for rid in OFFSETS:
        assert f"follower {rid} never had a usable leader state" in analyzed.stderr
