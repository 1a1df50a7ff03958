"""A stranger floods the leader's state key with garbage (no ``--secure``): the follower
keeps the newest valid leader state and its formation, and the recorder's memory stays
bounded (what it cannot keep it drops and counts)."""

from __future__ import annotations

import signal
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import zenoh

from bus.keys import state_key
from bus.recording import LogReader
from bus.session import client_config
from fleet_helpers import FleetWatcher, free_endpoint, processes_mentioning, start_fleet
from supervisor.offline.log_series import load_series

pytestmark = pytest.mark.fleet

FLOOD_S = 6.0
"""How long the stranger floods (bounded; the issue's probe flooded 20 s)."""
GARBAGE = b"\x00garbage" * 512
"""4 KiB that no message type accepts."""
RSS_BOUND_MB = 150.0
"""The recorder's resident memory at most: its idle ~50 MB and its queue's 32 MiB bound,
with room for the allocator; without the bound the probe saw it swell past 135 MB on a
smaller flood and stay there."""

FLEET = """
name = "flood"
duration_s = 40.0
leader_timeout_s = 0.3
[robot]
gains = [1.5, 1.5]
[[robots]]
id = "leader"
trajectory = { kind = "line", speed_mps = 0.05 }
[[robots]]
id = "f1"
leader = "leader"
"""


def _rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    raise AssertionError(f"no VmRSS for {pid}")


def test_a_garbage_flood_on_the_leaders_key_keeps_the_formation_and_the_recorder_bounded(
    tmp_path: Path, write_scenario: Callable[[str, str], Path],
) -> None:
    record = tmp_path / "flood.mcap"
    endpoint = free_endpoint()
    run = start_fleet(write_scenario(FLEET, "flood"), record, endpoint)
    sent = 0
    peak_mb = 0.0
    try:
        with FleetWatcher(endpoint, "flood") as watch:
            watch.wait_for(lambda s: s.robot_id == "f1" and s.sim_time_s >= 2.0, 60.0)
            (line,) = [p for p in processes_mentioning(endpoint)
                       if "supervisor.cli record" in p and "python" in p]
            recorder_pid = int(line.split(":", 1)[0])
            flood_from = len(watch.states)
            with zenoh.open(client_config(endpoint)) as stranger:
                key = state_key("flood", "leader")
                publisher = stranger.declare_publisher(key)
                end = time.monotonic() + FLOOD_S
                while time.monotonic() < end:
                    for _ in range(1000):
                        publisher.put(GARBAGE)
                    sent += 1000
                    peak_mb = max(peak_mb, _rss_mb(recorder_pid))
                publisher.undeclare()
            flood_to = len(watch.states)
            # The follower tracked its leader all through the flood.
            during = [s for s in watch.states[flood_from:flood_to] if s.robot_id == "f1"]
            assert during, "the follower published nothing during the flood"
            assert sum(s.mode == "tracking" for s in during) >= 0.9 * len(during)
            watch.wait_for(lambda s: s.robot_id == "f1" and s.rejected_messages > 0,
                           after=flood_to, timeout_s=20.0)
    finally:
        if run.poll() is None:
            run.send_signal(signal.SIGINT)
        out, _ = run.communicate(timeout=120)
    assert run.returncode == 130, out
    assert sent > 10_000
    assert peak_mb < RSS_BOUND_MB, f"the recorder grew to {peak_mb:.0f} MB"
    f1 = load_series(record).robots["f1"]
    own = ~np.isnan(f1.error[:, 0]) & (f1.sim_time_s >= 1.0)
    assert f1.true_position_error_m[own].max() < 5e-3
    counts = LogReader(record).recorder_counts()
    assert counts is not None
    assert counts.written + counts.dropped == counts.received
    assert counts.invalid > 0
