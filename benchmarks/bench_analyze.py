"""How long ``formation analyze`` takes on a recording of a million robot states, beside
the official MCAP reader and ``json.loads`` of the same messages.

Run: ``python -m benchmarks.bench_analyze [--robots 10] [--ticks 100000] [--profile]``.

A synthetic live-style recording is written first with ``bus.recording.LogWriter``
(timed apart, not against the target): ``--robots`` robots of ``wedge_fleet`` (a leader
on a circle, V-shaped chains of followers behind it) at 50 Hz for ``--ticks`` ticks,
tick after tick, each state the JSON of a ``RobotState.model_dump()``-shaped dict with
every field filled (followers carry leader, reference and error), ``log_time`` a fraction
of a millisecond after ``stamp_ns``; the scenario goes in as metadata and message, with
a StartMessage, as ``formation run`` records them.

Then, on that file:

* ``formation analyze FILE --json OUT`` as a subprocess: wall time and peak RSS. This is
  the figure of the target (issue 7): under 20 s for one million messages (for a log
  of another size, the time of ``analyze`` on a 6-message log, the start-up, plus the
  rest scaled linearly).
* In this process, the steps of it: ``LogReader.messages()`` alone (read), the same plus
  ``pydantic_core.from_json`` of every state (parse, as load_series does),
  ``supervisor.offline.log_series.load_series`` (read, parse and columns) and
  ``supervisor.offline.analysis.analyze_series`` (reduce).
* Baseline: ``mcap.reader.make_reader(f).iter_messages()`` over every message without
  decoding, then the same plus ``json.loads`` of each payload. Ratios are over the
  latter.

With ``--profile``, or when analyze misses the target, ``load_series`` is run again with
the garbage collector off (what it costs) and under cProfile, and the functions taking
the most time are printed. The cost per message grows with the log (the collector
rescans every live row), so figures scaled up from a small log are optimistic.
"""

from __future__ import annotations

import argparse
import contextlib
import cProfile
import gc
import io
import json
import math
import os
import pstats
import signal
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pydantic_core
from mcap.reader import make_reader

from benchmarks.common import die_with_parent, kill_group, script_main
from benchmarks.fleets import wedge_fleet
from bus.keys import scenario_key, start_key, state_key
from bus.messages import RobotState, ScenarioMessage, StartMessage, decode
from bus.recording import LogReader, LogWriter
from robots.scenario import Scenario
from supervisor.offline.analysis import analyze_series
from supervisor.offline.log_series import load_series

__all__ = ["main"]

ROOT = Path(__file__).resolve().parents[1]
FLEET = "bench"
TARGET_S = 20.0
TARGET_MESSAGES = 1_000_000
EPOCH_NS = 1_765_000_000_000_000_000
"""Wall time of sim t = 0 in the synthetic log (Unix ns)."""
SEED = 7
PROFILE_LINES = 18
WARMUP_MESSAGES = 20_000
"""Messages read once, untimed, before the in-process timings."""


# -- the synthetic recording --------------------------------------------------------------


def _tracks(scenario: Scenario, ticks: int, rng: np.random.Generator
            ) -> dict[str, dict[str, np.ndarray]]:
    """Plausible per-tick values of every robot: ``pose`` ``(ticks, 3)`` world frame
    ``[x_m, y_m, theta_rad]``, ``twist`` ``(ticks, 2)``, ``wheels`` ``(ticks, 2)`` and, for
    followers, ``error`` ``(ticks, 3)`` decaying from a few cm with sensor-like noise."""
    rate_hz = scenario.control_rate_hz
    t = np.arange(ticks) / rate_hz
    out: dict[str, dict[str, np.ndarray]] = {}
    radius_m, speed_mps = 2.0, 0.05
    omega = speed_mps / radius_m
    for r in scenario.robots:
        if r.leader is None:
            theta = omega * t
            pose = np.stack([radius_m * np.sin(theta), radius_m * (1 - np.cos(theta)),
                             np.remainder(theta + np.pi, 2 * np.pi) - np.pi], axis=1)
            error = np.full((ticks, 3), np.nan)
        else:
            lead = out[r.leader]["pose"]
            phi, l_m = np.deg2rad(r.phi_deg), r.l_m
            decay = np.exp(-t / 4.0)[:, None]
            error = decay * np.array([0.02, -0.02, 0.1]) + rng.normal(0.0, 2e-4, (ticks, 3))
            bearing = lead[:, 2] + phi
            pose = np.stack([lead[:, 0] + l_m * np.cos(bearing) - error[:, 0],
                             lead[:, 1] + l_m * np.sin(bearing) - error[:, 1],
                             lead[:, 2] + error[:, 2]], axis=1)
        v = speed_mps + rng.normal(0.0, 1e-3, ticks)
        w = omega + rng.normal(0.0, 1e-2, ticks)
        out[r.id] = {
            "pose": pose, "error": error,
            "twist": np.stack([v, w], axis=1),
            "wheels": np.stack([(v - 0.05 * w) / 0.02, (v + 0.05 * w) / 0.02], axis=1),
        }
    return out


def write_log(path: Path, robots: int, ticks: int) -> int:
    """Write the synthetic recording; returns its message count."""
    scenario = wedge_fleet(robots, ticks / 50.0, name=FLEET)
    rate_hz = scenario.control_rate_hz
    period_ns = round(1e9 / rate_hz)
    rng = np.random.default_rng(SEED)
    tracks = _tracks(scenario, ticks, rng)
    ids = [r.id for r in scenario.robots]
    leaders = [r.leader for r in scenario.robots]
    index = {rid: i for i, rid in enumerate(ids)}
    refs = [None if r.leader is None else {
        "l_m": r.l_m, "phi_rad": math.remainder(math.radians(r.phi_deg), math.tau),
        "dl_mps": 0.0, "dphi_rad_s": 0.0} for r in scenario.robots]
    topics = [state_key(FLEET, rid) for rid in ids]
    # Whole arrays to Python floats at once: far cheaper than per element.
    pose = [tracks[rid]["pose"].tolist() for rid in ids]
    twist = [tracks[rid]["twist"].tolist() for rid in ids]
    wheels = [tracks[rid]["wheels"].tolist() for rid in ids]
    error = [tracks[rid]["error"].tolist() for rid in ids]
    jitter_ns = rng.integers(20_000, 400_000, (ticks, len(ids))).tolist()
    latency_ns = rng.integers(150_000, 900_000, (ticks, len(ids))).tolist()
    count = 0
    last_log_ns = EPOCH_NS
    with LogWriter(path) as log:
        log.add_scenario(FLEET, scenario)
        log.write(scenario_key(FLEET), ScenarioMessage(seq=0, stamp_ns=EPOCH_NS - 10**9,
                                                       fleet=FLEET, scenario=scenario),
                  log_time_ns=EPOCH_NS - 10**9 + 300_000)
        log.write(start_key(FLEET), StartMessage(seq=0, stamp_ns=EPOCH_NS - 5 * 10**8,
                                                 start_ns=EPOCH_NS, lockstep=False,
                                                 duration_s=scenario.duration_s),
                  log_time_ns=EPOCH_NS - 5 * 10**8 + 300_000)
        stamps = [0] * len(ids)
        for k in range(ticks):
            t_s = k / rate_hz
            for i in range(len(ids)):
                stamps[i] = EPOCH_NS + k * period_ns + jitter_ns[k][i]
            for i, rid in enumerate(ids):
                p, tw, wh = pose[i][k], twist[i][k], wheels[i][k]
                lead = leaders[i]
                state: dict[str, Any] = {
                    "robot_id": rid, "seq": k, "stamp_ns": stamps[i], "sim_time_s": t_s,
                    "mode": "leading" if lead is None else "tracking",
                    "pose": {"x_m": p[0], "y_m": p[1], "theta_rad": p[2]},
                    "twist": {"v_mps": tw[0], "omega_rad_s": tw[1]},
                    "wheels": {"left_rad_s": wh[0], "right_rad_s": wh[1]},
                    "saturated": False, "leader": None, "reference": None, "error": None,
                    "rejected_messages": 0,
                }
                if lead is not None:
                    j = index[lead]
                    # The leader's state of the previous tick: the one a follower has.
                    lseq = max(0, k - 1)
                    state["leader"] = {"id": lead, "seq": lseq, "stamp_ns": EPOCH_NS + lseq
                                       * period_ns + jitter_ns[lseq][j]}
                    state["reference"] = refs[i]
                    e = error[i][k]
                    state["error"] = {"ex_m": e[0], "ey_m": e[1], "etheta_rad": e[2]}
                log_ns = max(last_log_ns + 1, stamps[i] + latency_ns[k][i])
                last_log_ns = log_ns
                log.write_raw(topics[i], RobotState, json.dumps(state).encode(),
                              log_time_ns=log_ns, publish_time_ns=stamps[i], sequence=k)
                count += 1
    return count + 2


# -- timings ----------------------------------------------------------------------------


@dataclass(frozen=True)
class _Subprocess:
    wall_s: float
    max_rss_b: int
    returncode: int
    output: str


def _run_analyze(log: Path, json_out: Path, timeout_s: float) -> _Subprocess:
    """``formation analyze LOG --json OUT`` in a subprocess: wall time and peak RSS."""
    with tempfile.TemporaryFile(mode="w+") as out:
        t0 = time.perf_counter()
        proc = subprocess.Popen(
            [sys.executable, "-m", "supervisor.cli", "analyze", str(log), "--json",
             str(json_out)], cwd=ROOT, stdin=subprocess.DEVNULL, stdout=out,
            stderr=subprocess.STDOUT, start_new_session=True, preexec_fn=die_with_parent)
        timer = threading.Timer(timeout_s, kill_group, (proc.pid, signal.SIGKILL))
        timer.start()
        try:
            # wait4 gives this child's own peak RSS; Popen.wait would not.
            _, status, usage = os.wait4(proc.pid, 0)
            wall_s = time.perf_counter() - t0
            proc.returncode = os.waitstatus_to_exitcode(status)
        finally:
            timer.cancel()
            if proc.returncode is None:
                kill_group(proc.pid, signal.SIGKILL)
                with contextlib.suppress(ChildProcessError):
                    proc.wait()
        out.seek(0)
        text = out.read()
    return _Subprocess(wall_s, usage.ru_maxrss * 1024, proc.returncode, text)


def _time(fn: Any) -> tuple[float, Any]:
    t0 = time.perf_counter()
    value = fn()
    return time.perf_counter() - t0, value


def _mcap_iter(path: Path, decode_json: bool, limit: int | None = None) -> int:
    n = 0
    with path.open("rb") as f:
        for _schema, _channel, message in make_reader(f).iter_messages(log_time_order=False):
            if decode_json:
                json.loads(message.data)
            n += 1
            if n == limit:
                break
    return n


def _log_reader(path: Path, decode_json: bool) -> int:
    n = 0
    for msg in LogReader(path).messages():
        if decode_json and msg.schema_name == "formation.RobotState":
            pydantic_core.from_json(msg.data)  # the parser load_series uses
        n += 1
    return n


def _profile(path: Path) -> str:
    profiler = cProfile.Profile()
    profiler.enable()
    load_series(path)
    profiler.disable()
    text = io.StringIO()
    stats = pstats.Stats(profiler, stream=text)
    stats.sort_stats("tottime").print_stats(PROFILE_LINES)
    lines = [line for line in text.getvalue().splitlines() if line.strip()]
    start = next((i for i, line in enumerate(lines) if "ncalls" in line), 0)
    head = next((line.strip() for line in lines if "function calls" in line), "")
    return "\n".join([head, *lines[start:]])


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--robots", type=int, default=10, help="robots (default 10)")
    parser.add_argument("--ticks", type=int, default=100_000,
                        help="control ticks per robot (default 100000: 10 x 100000 = 1M states)")
    parser.add_argument("--profile", action="store_true",
                        help="profile load_series even when analyze meets the target")
    parser.add_argument("--timeout-s", type=float, default=300.0,
                        help="longest the analyze subprocess may take (default 300)")
    args = parser.parse_args()
    if args.robots < 2 or args.ticks < 2:
        parser.error("expected --robots >= 2 and --ticks >= 2")
    print(f"machine: {os.cpu_count()} cores; {args.robots} robots x {args.ticks} ticks")
    with tempfile.TemporaryDirectory(prefix="bench-analyze-") as tmp:
        log = Path(tmp) / "million.mcap"
        write_s, messages = _time(lambda: write_log(log, args.robots, args.ticks))
        size_mb = log.stat().st_size / 1e6
        decode(RobotState, next(m.data for m in LogReader(log).messages()
                                if m.schema_name == "formation.RobotState"))
        print(f"wrote {messages} messages ({size_mb:.1f} MB) in {write_s:.1f} s "
              f"({messages / write_s:,.0f} msg/s; not part of the target)")
        scale = TARGET_MESSAGES / messages
        tiny = Path(tmp) / "tiny.mcap"
        write_log(tiny, 2, 2)
        fixed = _run_analyze(tiny, Path(tmp) / "tiny.json", args.timeout_s)
        tiny.unlink()
        run = _run_analyze(log, Path(tmp) / "report.json", args.timeout_s)
        if run.returncode != 0:
            print(f"formation analyze exited {run.returncode}:\n{run.output[-3000:]}")
            return 1
        report = json.loads((Path(tmp) / "report.json").read_text())
        _mcap_iter(log, True, WARMUP_MESSAGES)  # the first pass over a file runs slower
        base_iter_s, n_iter = _time(lambda: _mcap_iter(log, False))
        base_s, _ = _time(lambda: _mcap_iter(log, True))
        read_s, n_read = _time(lambda: _log_reader(log, False))
        parse_s, _ = _time(lambda: _log_reader(log, True))
        load_s, loaded = _time(lambda: load_series(log))
        reduce_s, _ = _time(lambda: analyze_series(log, loaded))
        if n_iter != messages or n_read != messages or report["messages"] != messages:
            print(f"message counts differ: wrote {messages}, mcap reader {n_iter}, "
                  f"LogReader {n_read}, analyze {report['messages']}")
            return 1

        def row(label: str, seconds: float, ratio: bool = True) -> None:
            x = f"{seconds / base_s:>9.2f}" if ratio else f"{'':>9}"
            print(f"{label:<46} {seconds:>8.2f} {1e6 * seconds / messages:>8.2f} "
                  f"{messages / seconds:>10,.0f} {seconds * scale:>8.2f} {x}")

        print(f"{'':<46} {'s':>8} {'us/msg':>8} {'msg/s':>10} {'s per 1M':>8} "
              f"{'x base':>9}")
        row("baseline: mcap make_reader().iter_messages()", base_iter_s)
        row("baseline: ... + json.loads of each payload", base_s)
        row("LogReader.messages() (read)", read_s)
        row("... + from_json of each state (read+parse)", parse_s)
        row("load_series (read, parse, columns)", load_s)
        row("analyze_series (reduce)", reduce_s)
        row("load_series + analyze_series, in process", load_s + reduce_s)
        row("formation analyze --json, subprocess (wall)", run.wall_s)
        print(f"{'':<46} {'':>8} {'':>8} {'':>10} "
              f"{fixed.wall_s + (run.wall_s - fixed.wall_s) * scale:>8.2f}  (start-up not scaled)")
        print(f"formation analyze: peak RSS {run.max_rss_b / 2**20:.0f} MB "
              f"({run.max_rss_b / messages:.0f} B per message); {len(report['followers'])} "
              f"followers, {len(report['topics'])} topics reported")
        print(f"split of load_series per message: read {1e6 * read_s / messages:.1f} us, "
              f"from_json {1e6 * (parse_s - read_s) / messages:.1f} us, the rest (key "
              f"parsing, rows, arrays, true errors) {1e6 * (load_s - parse_s) / messages:.1f} us")
        print(f"formation analyze of a 6-message log (start-up: interpreter, imports): "
              f"{fixed.wall_s:.2f} s; the 's per 1M' of the subprocess scales only the rest")
        per_million = fixed.wall_s + (run.wall_s - fixed.wall_s) * scale
        meets = per_million < TARGET_S
        print(f"target (issue 7): analyze of 1,000,000 messages < {TARGET_S:g} s: "
              f"{per_million:.1f} s{' (scaled)' if messages != TARGET_MESSAGES else ''}, "
              f"{'meets' if meets else 'misses'}")
        if args.profile or not meets:
            gc.collect()
            gc.disable()
            try:
                no_gc_s, _ = _time(lambda: load_series(log))
            finally:
                gc.enable()
            print(f"load_series with the cyclic garbage collector off: {no_gc_s:.2f} s "
                  f"(on: {load_s:.2f} s): the collector costs "
                  f"{1e6 * (load_s - no_gc_s) / messages:.1f} us/msg, which cProfile "
                  f"does not show")
            print("cProfile of load_series (sorted by own time; profiling slows it down):")
            print(_profile(log))
    return 0


if __name__ == "__main__":
    script_main(main)
