"""Lockstep ticks per second of a whole fleet (``formation run --lockstep``), beside the
one-process sampled simulation of the same ticks.

Run: ``python -m benchmarks.bench_lockstep [--robots 2,10,50] [--ticks 500]``.

Each case writes ``benchmarks.fleets.wedge_fleet_toml(n, ticks / 50 Hz)`` to a temporary
file and runs the real launcher on a free loopback port. The rate is taken from the
recording: (ticks - 1) over the log-time span from the last state of tick 0 to the last
of the final tick (the clock hands ticks out in batches, so its tick messages do not
count ticks), so start-up is excluded; start-up is reported apart (launch to tick 0
done). The baseline is
``robots.simulation.simulate(scenario, sampled=True)`` in this process, the computation
lockstep must reproduce (best of 3). Targets (issue 7): 2 robots >= 1000 ticks/s, 50 robots >= 50.

The process helpers (``run_formation``, ``CpuSamples``, ...) are in ``benchmarks.common``.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from benchmarks.common import (
    CLOCK_TICK_S,
    ROLES,
    CpuSamples,
    free_endpoint,
    robot_counts,
    run_formation,
    script_main,
    target_line,
)
from benchmarks.fleets import wedge_fleet, wedge_fleet_toml
from bus.keys import parse_key
from bus.recording import LogReader
from robots.simulation import simulate

__all__ = ["main"]

ROOT = Path(__file__).resolve().parents[1]
RATE_HZ = 50.0
"""Control rate of ``wedge_fleet`` (the scenario default)."""
TARGETS = {2: 1000.0, 50: 50.0}
SIM_REPEATS = 3
"""The in-process baseline is the best of this many runs."""


@dataclass(frozen=True)
class _Case:
    robots: int
    ticks: int
    ticks_per_s: float
    startup_s: float
    alive_after_s: float | None
    states: int
    sim_ticks_per_s: float
    cpu_ms_per_tick: dict[str, float]
    """CPU of each role's processes per tick, while ticking."""


def _lockstep_case(robots: int, ticks: int, tmp: Path, timeout_s: float) -> _Case:
    duration_s = ticks / RATE_HZ
    scenario_path = tmp / f"wedge{robots}.toml"
    scenario_path.write_text(wedge_fleet_toml(robots, duration_s))
    record = tmp / f"wedge{robots}.mcap"
    cpu = CpuSamples()
    result = run_formation(
        [str(scenario_path), "--lockstep", "--record", str(record), "--quiet"],
        endpoint=free_endpoint(), log=tmp / f"wedge{robots}.out", timeout_s=timeout_s,
        poll=cpu, poll_s=0.1,
    )
    if result.returncode != 0:
        raise RuntimeError(f"{robots} robots: formation run exited {result.returncode}:\n"
                           f"{result.output[-3000:]}")
    # The clock hands out ticks in batches (one tick message for several ticks), so the
    # ticks are counted from the states: tick k is done when the last state of seq k came.
    done_ns: dict[int, int] = {}
    states = 0
    for msg in LogReader(record).messages():
        info = parse_key(msg.topic)
        if info is None or info.kind != "state":
            continue
        states += 1
        seq = json.loads(msg.data)["seq"]
        done_ns[seq] = max(done_ns.get(seq, 0), msg.log_time_ns)
    if len(done_ns) < 2:
        raise RuntimeError(f"{robots} robots: {len(done_ns)} ticks recorded")
    first_ns, last_ns = done_ns[min(done_ns)], done_ns[max(done_ns)]
    span_s = (last_ns - first_ns) / 1e9
    wall_s, by_role = cpu.window(first_ns, last_ns)
    ticks_in_window = wall_s / span_s * (len(done_ns) - 1) if span_s > 0 else 0.0
    cpu_ms = {role: 1000 * c / ticks_in_window for role, c in by_role.items()
              if ticks_in_window > 0}
    scenario = wedge_fleet(robots, duration_s)
    sim_s = float("inf")
    for _ in range(SIM_REPEATS):
        t0 = time.perf_counter()
        simulate(scenario, sampled=True)
        sim_s = min(sim_s, time.perf_counter() - t0)
    return _Case(
        robots=robots, ticks=len(done_ns), ticks_per_s=(len(done_ns) - 1) / span_s,
        startup_s=(first_ns - result.launched_ns) / 1e9,
        alive_after_s=result.alive_after_s, states=states,
        sim_ticks_per_s=(scenario.tick_count() + 1) / sim_s, cpu_ms_per_tick=cpu_ms,
    )


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--robots", type=robot_counts, default=[2, 10, 50],
                        help="fleet sizes, comma-separated (default 2,10,50)")
    parser.add_argument("--ticks", type=int, default=500,
                        help="control ticks per run (default 500 = 10 s of sim time)")
    parser.add_argument("--timeout-s", type=float, default=150.0,
                        help="longest a single run may take before it is stopped (default 150)")
    args = parser.parse_args()
    if args.ticks < 2:
        parser.error("--ticks: expected at least 2")
    print(f"machine: {os.cpu_count()} cores; {args.ticks} ticks per run "
          f"({args.ticks / RATE_HZ:g} s of sim time at {RATE_HZ:g} Hz)")
    print(f"{'robots':>6} {'ticks':>6} {'lockstep/s':>11} {'ms/tick':>8} {'simulate/s':>11} "
          f"{'lockstep/sim':>12} {'startup s':>10} {'alive s':>8} {'states':>7}  target")
    cases: list[_Case] = []
    with tempfile.TemporaryDirectory(prefix="bench-lockstep-") as tmp:
        for n in args.robots:
            try:
                c = _lockstep_case(n, args.ticks, Path(tmp), args.timeout_s)
            except RuntimeError as exc:
                print(f"{n:>6} FAILED: {exc}", flush=True)
                continue
            cases.append(c)
            target = TARGETS.get(n)
            verdict = "" if target is None else (
                f">= {target:g}/s: {'meets' if c.ticks_per_s >= target else 'misses'}")
            alive = "?" if c.alive_after_s is None else f"{c.alive_after_s:.2f}"
            print(f"{n:>6} {c.ticks:>6} {c.ticks_per_s:>11.1f} {1000 / c.ticks_per_s:>8.2f} "
                  f"{c.sim_ticks_per_s:>11.0f} {c.ticks_per_s / c.sim_ticks_per_s:>12.4f} "
                  f"{c.startup_s:>10.2f} {alive:>8} {c.states:>7}  {verdict}", flush=True)
            target_line("lockstep", robots=n, ticks_s=c.ticks_per_s,
                        simulate_ticks_s=c.sim_ticks_per_s, alive_s=c.alive_after_s)
    print("CPU ms per tick while ticking (sampled from /proc every 0.1 s; "
          f"{CLOCK_TICK_S * 1000:g} ms resolution):")
    print(f"{'robots':>6} " + " ".join(f"{r:>10}" for r in (*ROLES, "total")) + "  per robot")
    for c in cases:
        total = sum(c.cpu_ms_per_tick.values())
        print(f"{c.robots:>6} " + " ".join(f"{c.cpu_ms_per_tick.get(r, 0.0):>10.2f}"
                                           for r in ROLES)
              + f" {total:>10.2f}  {c.cpu_ms_per_tick.get('robot', 0.0) / c.robots:>9.3f}")
    return 0


if __name__ == "__main__":
    script_main(main)
