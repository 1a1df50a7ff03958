"""A stranger floods the leader's state key with garbage (no ``--secure``): the follower
keeps the newest valid leader state and its formation, and the recorder's memory stays
bounded (what it cannot keep it drops and counts)."""

from __future__ import annotations

import signal
import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import zenoh

from bus.keys import state_key
from bus.recording import LogReader
from bus.session import client_config
from fleet_helpers import (
    FleetWatcher,
    fleet_toml,
    follower,
    free_endpoint,
    processes_mentioning,
    start_fleet,
)
from supervisor.offline.log_series import load_series

pytestmark = pytest.mark.fleet

FLOOD_S = 4.0
"""How long the stranger floods (bounded; the issue's probe flooded 20 s)."""
FLOOD_RATE_HZ = 20_000
"""Garbage messages a second: 400 times the leader's own rate, more than enough to push
every real state out of a 32-slot ring drained at 50 Hz (which the issue's probe saw),
yet paced so that the flood does not starve the fleet of CPU on two shared cores (an
unpaced Python publisher here puts some 70,000 a second and the leader itself then
misses its ticks)."""
GARBAGE = b"\x00garbage" * 64
"""512 bytes that no message type accepts."""
TRACKING_SHARE = 0.5
"""Share of the follower's ticks during the flood at which it tracks, at least. Each
garbage message costs it a callback, and on two cores shared with the flood, the router
and the recorder (and, here, other test runs: load averages of 8 were seen) some leader
states arrive later than the 0.3 s leader timeout and it holds for a tick or two (74 % of
its ticks tracking, the least seen, beside two other sessions' test runs); the probe of a
32-slot ring saw it hold for good, none tracking."""
ERROR_BOUND_M = 50e-3
"""The follower's largest error, at most: holding a tick or two costs millimetres (22 mm
the most seen, beside a busy core); the probe's ring cost 224 mm, and growing."""
RSS_BOUND_MB = 150.0
"""The recorder's resident memory at most: its idle ~50 MB and its queue's 32 MiB bound,
with room for the allocator (``tests/test_recorder.py`` checks the bound itself)."""

FLEET = fleet_toml("flood", 40.0, follower("f1"), leader_timeout_s=0.3,
                   robot={"gains": [1.5, 1.5]})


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
                start = time.monotonic()
                pace = threading.Event()  # never set: its wait is the pacing
                while (elapsed := time.monotonic() - start) < FLOOD_S:
                    for _ in range(200):
                        publisher.put(GARBAGE)
                    sent += 200
                    peak_mb = max(peak_mb, _rss_mb(recorder_pid))
                    pace.wait(max(0.0, sent / FLOOD_RATE_HZ - elapsed))
                publisher.undeclare()
            flood_to = len(watch.states)
            # The follower tracked its leader all through the flood.
            during = [s for s in watch.states[flood_from:flood_to] if s.robot_id == "f1"]
            assert during, "the follower published nothing during the flood"
            tracking = sum(s.mode == "tracking" for s in during)
            assert tracking >= TRACKING_SHARE * len(during), (
                f"tracking at {tracking} of {len(during)} ticks")
            watch.wait_for(lambda s: s.robot_id == "f1" and s.rejected_messages > 0,
                           after=flood_to, timeout_s=20.0)
            settled_s = during[-1].sim_time_s + 4.0
            watch.wait_for(lambda s: s.robot_id == "f1" and s.sim_time_s >= settled_s,
                           after=flood_to, timeout_s=20.0)
    finally:
        if run.poll() is None:
            run.send_signal(signal.SIGINT)
        out, _ = run.communicate(timeout=120)
    assert run.returncode == 130, out
    assert sent >= 0.8 * FLOOD_RATE_HZ * FLOOD_S
    assert peak_mb < RSS_BOUND_MB, f"the recorder grew to {peak_mb:.0f} MB"
    f1 = load_series(record).robots["f1"]
    own = ~np.isnan(f1.error[:, 0]) & (f1.sim_time_s >= 1.0)
    assert f1.true_position_error_m[own].max() < ERROR_BOUND_M
    after = own & (f1.sim_time_s >= during[-1].sim_time_s + 3.0)
    assert after.any() and f1.true_position_error_m[after].max() < 5e-3
    counts = LogReader(record).recorder_counts()
    assert counts is not None
    assert counts.written + counts.dropped == counts.received
    assert counts.invalid > 0
    assert f"the recorder kept {counts.invalid + counts.over_cap} messages on its raw" in out
