"""Real-time fleets of 10, 25, 50 and 100 robots at 50 Hz (``formation run``): CPU, late
ticks, start-up time and convergence.

Run: ``python -m benchmarks.bench_realtime [--robots 10,25,50,100] [--duration-s 10]``.

Each case writes ``benchmarks.fleets.wedge_fleet_toml(n, duration, path="line")`` to a
temporary file and runs the real launcher on a free loopback port.

* CPU: every process of the run (launcher, router, recorder, supervisor, robots) is
  sampled from /proc while it runs; the figure is the CPU used between 1 s after the
  start instant and 0.5 s before the end, per second of (real = sim) time, also as a
  share of the machine's cores. The whole run's CPU, start-up and shutdown included, is
  ``getrusage(RUSAGE_CHILDREN)`` around it (the launcher waits for all its children).
* Late ticks: the deadline of a robot's tick k is ``StartMessage.start_ns + (k + phase)
  * period``, its phase from ``robots.fleet.tick_phases``; a state is late when its
  ``stamp_ns`` is more than a quarter period after its deadline.
* Start-up: what the launcher prints as ``all N robots alive after X s``.
* Converged: every follower's final position error (``supervisor.offline.analysis``) < 5 mm;
  beside it the same count for the ideal run, ``simulate(scenario, sampled=True)`` in this
  process, since a deep wedge can fail to converge by itself.
* Own CPU: what this script's /proc sampling cost, so it can be told apart.
* Platform floor: before the fleets, this process alone wakes at 50 Hz deadlines the way a
  robot does (``threading.Event.wait`` to the deadline) for ``--floor-s``; its late share
  is what the machine gives a bare loop with nothing else running.

The baseline, measured in the same run just before each fleet, is ``benchmarks.raw_fleet``:
as many plain zenoh processes through the same kind of router, with the same topology,
rate, phases and payload size, plus one subscriber to everything; ``x raw`` is the
fleet's robot CPU per robot over raw's, and raw's own late share stands beside the fleet's.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import resource
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from benchmarks.common import (
    ROLES,
    CpuSamples,
    free_endpoint,
    paced_ticks,
    robot_counts,
    run_formation,
    script_main,
    target_line,
)
from benchmarks.fleets import wedge_fleet, wedge_fleet_toml
from benchmarks.raw_fleet import RawFleet, run_raw_fleet
from bus.keys import parse_key
from bus.messages import StartMessage, decode, make_state
from bus.recording import LogReader
from robots.decision import decide
from robots.fleet import build_fleet, tick_phases
from robots.scenario import tick_count
from robots.simulation import simulate
from supervisor.offline.analysis import analyze_series
from supervisor.offline.log_series import load_series

__all__ = ["fleet_case", "late_share", "main", "state_bytes"]

RATE_HZ = 50.0
"""Control rate of ``wedge_fleet`` (the scenario default)."""
LATE_FRACTION = 0.25
"""A state is late when stamped more than this share of a period after its deadline."""
CONVERGED_M = 0.005
_ROW = re.compile(r"^r\d+ ")
"""A row of the launcher's per-follower summary table."""
PATH = "line"
"""The wedge's leader drives straight; the ideal run's count of converged followers is
printed beside the fleet's, since a deep wedge does not converge in 10 s even there."""
SETTLE_S = 1.0
"""CPU is measured from this long after the start instant ..."""
END_MARGIN_S = 0.5
"""... to this long before the end of the run."""


@dataclass(frozen=True)
class _Case:
    robots: int
    alive_after_s: float | None
    cpu_cores: float
    """CPU seconds per second of the run, all processes, start-up excluded."""
    by_role: dict[str, float]
    """The same, per role."""
    total_cpu_s: float
    """Whole run, start-up and shutdown included (getrusage)."""
    states: int
    expected_states: int
    late: int
    lateness_ms: tuple[float, float, float]
    """p50, p99 and max of stamp - deadline."""
    worst_final_error_m: float
    converged: int
    """Followers whose final position error is below ``CONVERGED_M``."""
    ideal_worst_final_error_m: float
    ideal_converged: int
    own_cpu: float
    """This script's CPU seconds per second of the run (the sampling)."""
    summary: str
    """The launcher's output when the recording is short of states, else empty."""


def fleet_case(robots: int, duration_s: float, tmp: Path, timeout_s: float) -> _Case:
    scenario = wedge_fleet(robots, duration_s, path=PATH)
    scenario_path = tmp / f"wedge{robots}.toml"
    scenario_path.write_text(wedge_fleet_toml(robots, duration_s, path=PATH))
    record = tmp / f"wedge{robots}.mcap"
    cpu = CpuSamples()
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    own_before = resource.getrusage(resource.RUSAGE_SELF)
    result = run_formation(
        [str(scenario_path), "--record", str(record), "--quiet"],
        endpoint=free_endpoint(), log=tmp / f"wedge{robots}.out", timeout_s=timeout_s,
        poll=cpu, poll_s=0.25,
    )
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    own_after = resource.getrusage(resource.RUSAGE_SELF)
    if result.returncode != 0:
        said = [line for line in result.output.splitlines() if not _ROW.match(line)]
        raise RuntimeError(f"{robots} robots: formation run exited {result.returncode}; "
                           "apart from the summary rows it said:\n" + "\n".join(said[-40:]))
    start: StartMessage | None = None
    period_ns = round(1e9 / RATE_HZ)
    offset_ns = {rid: round(phase * period_ns)
                 for rid, phase in tick_phases(build_fleet(scenario)).items()}
    stamps: list[tuple[int, int]] = []
    for msg in LogReader(record).messages():
        info = parse_key(msg.topic)
        if info is None:
            continue
        if info.kind == "start":
            start = decode(StartMessage, msg.data)
        elif info.kind == "state":
            # publish_time is the state's stamp_ns (the recording contract); the tick
            # number comes from its sim time (seq need not equal it after a restart).
            tick = round(float(json.loads(msg.data)["sim_time_s"]) * RATE_HZ)
            stamps.append((msg.publish_time_ns - offset_ns[info.name or ""], tick))
    if start is None:
        raise RuntimeError(f"{robots} robots: no StartMessage in the recording")
    lateness_ns = [stamp - (start.start_ns + k * period_ns) for stamp, k in stamps]
    late = sum(1 for x in lateness_ns if x > LATE_FRACTION * period_ns)
    lat_ms = np.asarray(lateness_ns, dtype=np.float64) / 1e6
    wall_s, by_role = cpu.window(start.start_ns + round(SETTLE_S * 1e9),
                                 start.start_ns + round((duration_s - END_MARGIN_S) * 1e9))
    report = analyze_series(record, load_series(record))
    finals = [f.final_error_m for f in report.followers]
    ideal = simulate(scenario, sampled=True).error[-1]
    ideal_finals = np.hypot(ideal[:, 0], ideal[:, 1])
    ideal_finals = ideal_finals[~np.isnan(ideal_finals)]
    ticks = tick_count(duration_s, RATE_HZ)
    return _Case(
        robots=robots, alive_after_s=result.alive_after_s,
        cpu_cores=sum(by_role.values()) / wall_s if wall_s > 0 else float("nan"),
        by_role={r: c / wall_s for r, c in by_role.items()} if wall_s > 0 else {},
        total_cpu_s=(after.ru_utime + after.ru_stime) - (before.ru_utime + before.ru_stime),
        states=len(stamps), expected_states=robots * (ticks + 1), late=late,
        lateness_ms=(float(np.percentile(lat_ms, 50)), float(np.percentile(lat_ms, 99)),
                     float(lat_ms.max())),
        worst_final_error_m=max(finals, default=0.0),
        converged=sum(1 for e in finals if e < CONVERGED_M),
        ideal_worst_final_error_m=float(ideal_finals.max(initial=0.0)),
        ideal_converged=int(np.sum(ideal_finals < CONVERGED_M)),
        own_cpu=((own_after.ru_utime + own_after.ru_stime)
                 - (own_before.ru_utime + own_before.ru_stime)) / result.elapsed_s,
        summary="" if len(stamps) >= robots * (ticks + 1) else "\n".join(
            line for line in result.output.splitlines() if not _ROW.match(line)),
    )


def late_share(c: _Case) -> float:
    """Ticks late or missing (a starved robot skips ahead), over the ticks of a full run."""
    return (c.late + max(0, c.expected_states - c.states)) / max(1, c.expected_states)


def state_bytes() -> int:
    """The size of a tracking follower's state message (what raw zenoh puts instead)."""
    specs = build_fleet(wedge_fleet(3, 1.0))
    leader, follower = specs["r0"], specs["r1"]
    assert follower.reference is not None
    lead_state = make_state("r0", 1, time.time_ns(), 0.0, tuple(leader.initial_pose.tolist()),
                            decide(leader, (0.0, 0.0, 0.0), 0.0, reference=None, leader=None,
                                   predict=True))
    decision = decide(follower, tuple(follower.initial_pose.tolist()), 0.0,
                      reference=follower.reference, leader=lead_state.leader_sample(),
                      predict=True)
    state = make_state("r1", 123456, time.time_ns(), 12.34, follower.initial_pose.tolist(),
                       decision)
    return len(state.model_dump_json().encode())



def _bare_loop_lateness_ns(duration_s: float) -> list[int]:
    """Wake-up lateness of a loop paced like a robot's, with no work and no bus."""
    period_ns = round(1e9 / RATE_HZ)
    ticks = paced_ticks(time.time_ns() + period_ns, period_ns,
                        max(1, int(duration_s * RATE_HZ)))
    return [woke_ns - due_ns for _, due_ns, woke_ns in ticks]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--robots", type=robot_counts, default=[10, 25, 50, 100],
                        help="fleet sizes, comma-separated (default 10,25,50,100)")
    parser.add_argument("--duration-s", type=float, default=10.0,
                        help="length of each run (default 10)")
    parser.add_argument("--floor-s", type=float, default=5.0,
                        help="length of the bare-loop platform floor (default 5; 0 = skip)")
    parser.add_argument("--timeout-s", type=float, default=120.0,
                        help="longest a single run may take before it is stopped (default 120)")
    args = parser.parse_args()
    if args.duration_s <= SETTLE_S + END_MARGIN_S:
        parser.error(f"--duration-s: expected more than {SETTLE_S + END_MARGIN_S:g}")
    cores = os.cpu_count() or 1
    period_ms = 1000 / RATE_HZ
    print(f"machine: {cores} cores; {args.duration_s:g} s runs at {RATE_HZ:g} Hz; late = "
          f"stamped > {LATE_FRACTION * period_ms:g} ms after the tick's deadline; CPU from "
          f"{SETTLE_S:g} s after the start to {END_MARGIN_S:g} s before the end")
    if args.floor_s > 0:
        floor_ms = np.asarray(_bare_loop_lateness_ns(args.floor_s), dtype=np.float64) / 1e6
        floor_late = float(np.mean(floor_ms > LATE_FRACTION * period_ms))
        print(f"platform floor, a bare 50 Hz loop alone for {args.floor_s:g} s: "
              f"{100 * floor_late:.2f} % late; lateness p50/p99/max "
              f"{np.percentile(floor_ms, 50):.2f}/{np.percentile(floor_ms, 99):.2f}/"
              f"{floor_ms.max():.1f} ms")
    print(f"{'robots':>6} {'alive s':>8} {'CPU s/s':>8} {'% cores':>8} {'ms/s/robot':>10} "
          f"{'raw':>6} {'x raw':>6} {'run CPU s':>9} {'states':>11} {'late %':>7} {'raw %':>6} "
          f"{'lateness p50/p99/max ms':>24} {'own CPU':>7}  converged < 5 mm: live | ideal "
          "(worst final error)")
    cases: list[_Case] = []
    payload_bytes = state_bytes()
    with tempfile.TemporaryDirectory(prefix="bench-realtime-") as tmp:
        for n in args.robots:
            try:
                raw: RawFleet = run_raw_fleet(
                    n, args.duration_s, rate_hz=RATE_HZ, size=payload_bytes,
                    late_fraction=LATE_FRACTION, settle_s=SETTLE_S, end_margin_s=END_MARGIN_S)
                c = fleet_case(n, args.duration_s, Path(tmp), args.timeout_s)
            except RuntimeError as exc:
                print(f"{n:>6} FAILED: {exc}", flush=True)
                continue
            cases.append(c)
            per_robot = 1000 * c.by_role.get("robot", 0.0) / n
            raw_per_robot = 1000 * raw.robot_cpu_s_per_s / n
            alive = "?" if c.alive_after_s is None else f"{c.alive_after_s:.2f}"
            p50, p99, worst = c.lateness_ms
            print(f"{n:>6} {alive:>8} {c.cpu_cores:>8.2f} {100 * c.cpu_cores / cores:>8.0f} "
                  f"{per_robot:>10.1f} {raw_per_robot:>6.1f} {per_robot / raw_per_robot:>6.2f} "
                  f"{c.total_cpu_s:>9.1f} {f'{c.states}/{c.expected_states}':>11} "
                  f"{100 * c.late / max(1, c.states):>7.2f} {100 * raw.late / raw.ticks:>6.2f} "
                  f"{f'{p50:.2f}/{p99:.2f}/{worst:.1f}':>24} {c.own_cpu:>7.3f}  "
                  f"{c.converged}/{n - 1} ({1000 * c.worst_final_error_m:.1f} mm) | "
                  f"{c.ideal_converged}/{n - 1} ({1000 * c.ideal_worst_final_error_m:.1f} mm)",
                  flush=True)
            target_line("cpu", robots=n, robot_ms_s=per_robot, raw_ms_s=raw_per_robot)
            target_line("late", robots=n, late=late_share(c), raw=raw.late / raw.ticks)
            target_line("alive", robots=n, robot_s=c.alive_after_s, raw_s=raw.ready_s)
            if c.summary:
                print("  states missing; the launcher said:\n  | "
                      + c.summary.replace("\n", "\n  | "), flush=True)
    print("CPU s per s by role (start-up excluded):")
    print(f"{'robots':>6} " + " ".join(f"{r:>10}" for r in ROLES)
          + f" {'per robot':>10}")
    for c in cases:
        print(f"{c.robots:>6} " + " ".join(f"{c.by_role.get(r, 0.0):>10.3f}" for r in ROLES)
              + f" {c.by_role.get('robot', 0.0) / c.robots:>10.4f}")
    return 0


if __name__ == "__main__":
    script_main(main)
