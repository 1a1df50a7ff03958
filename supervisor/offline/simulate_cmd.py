"""``formation simulate``: one process, no network, the ideal run written to MCAP."""

from __future__ import annotations

import contextlib
import os
import sys
import time
from pathlib import Path

from bus.recording import default_log_path
from robots.scenario import load_scenario
from robots.simulation import simulate
from supervisor.offline.analysis import analyze_series
from supervisor.offline.log_series import load_series
from supervisor.offline.progress import Progress
from supervisor.offline.report import print_follower_table
from supervisor.offline.simulation_log import write_trace

__all__ = ["run_simulate"]


def run_simulate(
    scenario_path: Path | None,
    out: Path | None,
    *,
    sampled: bool = False,
    duration_s: float | None = None,
) -> int:
    scenario = load_scenario(scenario_path)
    fleet = scenario.name
    path = out if out is not None else default_log_path(fleet, "sim")
    path.parent.mkdir(parents=True, exist_ok=True)
    mode = "sampled" if sampled else "continuous"
    t0 = time.monotonic()
    with Progress(f"simulate {scenario.name} ({mode})", unit=" s") as bar:
        trace = simulate(
            scenario, sampled=sampled, duration_s=duration_s,
            progress=lambda t, total: bar.update(t, total),
        )
    part = path.with_name(f".{path.name}.part")
    try:
        # Written next to its place and renamed: an interrupted run leaves no half file.
        with Progress(f"writing {path}", unit=" ticks") as writing:
            count = write_trace(part, trace, scenario, fleet,
                                progress=lambda k, n: writing.update(k, n))
        os.replace(part, path)
    finally:
        with contextlib.suppress(OSError):
            part.unlink()
    elapsed = time.monotonic() - t0
    report = analyze_series(path, load_series(path))
    print(f"simulated {scenario.name!r} ({mode}, {len(trace.robot_ids)} robots, "
          f"{trace.time_s[-1]:.2f} s of sim time) in {elapsed:.2f} s")
    print_follower_table(report.followers, sys.stdout)
    print(f"{count} messages written to {path}")
    return 0
