"""How long ``formation simulate`` takes: the paper scenario and a 50-robot, 60 s fleet,
continuous and sampled, split into simulation and writing the recording.

Run: ``python -m benchmarks.bench_simulate``. Prints one row per case; the baseline
is the paper scenario in the same run, since absolute times on shared machines drift.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

from benchmarks.fleets import wedge_fleet
from robots.scenario import Scenario
from robots.simulation import simulate
from supervisor.offline.simulation_log import write_trace


def _time_case(scenario: Scenario, sampled: bool, out: Path) -> tuple[float, float, int]:
    t0 = time.perf_counter()
    trace = simulate(scenario, sampled=sampled)
    t1 = time.perf_counter()
    count = write_trace(out, trace, scenario, scenario.name)
    t2 = time.perf_counter()
    return t1 - t0, t2 - t1, count


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--robots", type=int, default=50)
    parser.add_argument("--duration-s", type=float, default=60.0)
    args = parser.parse_args()
    cases = [("paper", Scenario()), (f"{args.robots} robots", wedge_fleet(args.robots,
                                                                          args.duration_s))]
    print(f"machine: {os.cpu_count()} cores")
    print(f"{'case':<14} {'mode':<10} {'robots':>6} {'sim s':>7} {'simulate s':>11} "
          f"{'write s':>8} {'messages':>9} {'x paper':>8}")
    baseline: dict[str, float] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for label, scenario in cases:
            for sampled in (False, True):
                mode = "sampled" if sampled else "continuous"
                sim_s, write_s, count = _time_case(scenario, sampled, Path(tmp) / "b.mcap")
                total = sim_s + write_s
                baseline.setdefault(mode, total)
                print(f"{label:<14} {mode:<10} {len(scenario.robots):>6} "
                      f"{scenario.duration_s:>7.1f} {sim_s:>11.3f} {write_s:>8.3f} {count:>9} "
                      f"{total / baseline[mode]:>8.1f}")


if __name__ == "__main__":
    main()
