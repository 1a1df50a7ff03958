"""Lockstep ticks per second of a whole fleet (``formation run --lockstep``), beside the
one-process sampled simulation of the same ticks.

Run: ``python -m benchmarks.bench_lockstep [--robots 2,10,50] [--ticks 500]``.

Each case writes ``benchmarks.fleets.wedge_fleet_toml(n, ticks / 50 Hz)`` to a temporary
file and runs the real launcher on a free loopback port. The rate is taken from the
recording: (ticks - 1) over the log-time span of the ``clock/tick`` messages, so start-up
is excluded; start-up is reported apart (launch to first tick). The baseline is
``robots.simulation.simulate(scenario, sampled=True)`` in this process, the computation
lockstep must reproduce (best of 3). Targets (issue 7): 2 robots >= 1000 ticks/s, 50 robots >= 50.

The process helpers here (``run_formation``, ``CpuSamples``, ...) are shared with
``bench_realtime`` and ``bench_latency``.
"""

from __future__ import annotations

import argparse
import contextlib
import ctypes
import os
import re
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from benchmarks.common import script_main
from benchmarks.fleets import wedge_fleet, wedge_fleet_toml
from bus.keys import parse_key
from bus.recording import LogReader
from robots.simulation import simulate

__all__ = [
    "ROLES",
    "CpuSamples",
    "LaunchResult",
    "die_with_parent",
    "free_endpoint",
    "kill_group",
    "main",
    "process_tree_cpu",
    "robot_counts",
    "role_of",
    "run_formation",
]

ROOT = Path(__file__).resolve().parents[1]
RATE_HZ = 50.0
"""Control rate of ``wedge_fleet`` (the scenario default)."""
STOP_GRACE_S = 10.0
"""How long the launcher gets to stop its fleet after SIGINT before everything is killed."""
TARGETS = {2: 1000.0, 50: 50.0}
SIM_REPEATS = 3
"""The in-process baseline is the best of this many runs."""
_ALIVE = re.compile(r"all (\d+) robots alive after ([0-9.]+) s")


def free_endpoint() -> str:
    """A loopback TCP endpoint on a port that was free a moment ago."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


_CLOCK_TICK_S = 1.0 / os.sysconf("SC_CLK_TCK")


def _proc_table() -> dict[int, tuple[int, float]]:
    """pid -> (parent pid, CPU seconds used so far: user + system) of every process."""
    table: dict[int, tuple[int, float]] = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            stat = Path(f"/proc/{entry}/stat").read_text()
        except OSError:
            continue
        fields = stat.rpartition(")")[2].split()
        table[int(entry)] = (int(fields[1]), (int(fields[11]) + int(fields[12])) * _CLOCK_TICK_S)
    return table


def process_tree_cpu(pid: int) -> dict[int, float]:
    """CPU seconds so far of ``pid`` and every live process below it, from /proc."""
    table = _proc_table()
    tree = {pid: table[pid][1]} if pid in table else {}
    frontier = [pid]
    while frontier:
        p = frontier.pop()
        for child, (parent, cpu_s) in table.items():
            if parent == p:
                tree[child] = cpu_s
                frontier.append(child)
    return tree


def role_of(pid: int) -> str:
    """``launcher``, ``router``, ``recorder``, ``supervisor`` or ``robot`` for a process of
    a ``formation run``, from its command line (``other`` if it is none of them)."""
    try:
        argv = Path(f"/proc/{pid}/cmdline").read_bytes().decode(errors="replace").split("\0")
    except OSError:
        return "other"
    if "supervisor.cli" not in argv:
        return "other"
    verb = argv[argv.index("supervisor.cli") + 1] if argv[-1] != "supervisor.cli" else ""
    return {"run": "launcher", "record": "recorder"}.get(verb, verb or "other")


ROLES = ("robot", "supervisor", "recorder", "router", "launcher")


@dataclass
class CpuSamples:
    """Time-stamped CPU snapshots of a run's processes: pass it as ``run_formation``'s
    ``poll``, then ask for the CPU used between two wall-clock instants."""

    times_ns: list[int] = field(default_factory=list)
    snapshots: list[dict[int, float]] = field(default_factory=list)
    roles: dict[int, str] = field(default_factory=dict)
    root: int | None = None

    def __call__(self, tree: dict[int, float]) -> None:
        self.times_ns.append(time.time_ns())
        self.snapshots.append(tree)
        if self.root is None:
            self.root = next(iter(tree), None)
        for pid in tree:
            # A child seen between fork and exec still has the launcher's command line.
            if self.roles.get(pid) in (None, "other") or (
                    pid != self.root and self.roles[pid] == "launcher"):
                self.roles[pid] = role_of(pid)

    def window(self, start_ns: int, end_ns: int) -> tuple[float, dict[str, float]]:
        """(wall seconds, CPU seconds by role) between the first snapshot at or after
        ``start_ns`` and the last at or before ``end_ns`` (Unix ns)."""
        inside = [i for i, t in enumerate(self.times_ns) if start_ns <= t <= end_ns]
        if len(inside) < 2:
            return 0.0, {}
        first, last = self.snapshots[inside[0]], self.snapshots[inside[-1]]
        by_role: dict[str, float] = {}
        for pid, cpu_s in last.items():
            role = self.roles.get(pid, "other")
            by_role[role] = by_role.get(role, 0.0) + cpu_s - first.get(pid, 0.0)
        return (self.times_ns[inside[-1]] - self.times_ns[inside[0]]) / 1e9, by_role

    def robots(self) -> int:
        return sum(1 for r in self.roles.values() if r == "robot")


@dataclass(frozen=True)
class LaunchResult:
    """How one ``formation run`` went, as seen from outside."""

    returncode: int
    launched_ns: int
    """Wall clock (Unix ns) just before the launcher was started."""
    elapsed_s: float
    output: str
    alive_after_s: float | None
    """What the launcher printed as ``all N robots alive after X s``."""


def die_with_parent() -> None:
    """In a child before exec: get SIGTERM if the benchmark itself dies (Linux)."""
    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG


def kill_group(pgid: int, sig: signal.Signals) -> None:
    """Send ``sig`` to process group ``pgid``, if it still exists."""
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(pgid, sig)


def _mentions(pid: int, text: str) -> bool:
    try:
        return text in Path(f"/proc/{pid}/cmdline").read_bytes().decode(errors="replace")
    except OSError:
        return False


def run_formation(
    args: list[str], *, endpoint: str, log: Path, timeout_s: float,
    poll: Callable[[dict[int, float]], None] | None = None, poll_s: float = 0.2,
) -> LaunchResult:
    """Run ``formation run ARGS --listen ENDPOINT`` and wait for it, at most ``timeout_s``.

    ``poll(cpu)`` is called every ``poll_s`` with ``process_tree_cpu`` of the launcher.
    On the way out, whatever happened, the launcher is stopped (SIGINT, then SIGKILL of
    its process group) and so is every descendant ever seen that still runs (each child
    of the launcher leads its own process group).
    """
    seen: set[int] = set()
    launched_ns = time.time_ns()
    t0 = time.monotonic()
    with log.open("w") as out:
        proc = subprocess.Popen(
            [sys.executable, "-m", "supervisor.cli", "run", *args, "--listen", endpoint],
            cwd=ROOT, stdin=subprocess.DEVNULL, stdout=out, stderr=subprocess.STDOUT,
            start_new_session=True, preexec_fn=die_with_parent,
        )
        try:
            deadline = t0 + timeout_s
            while True:
                tree = process_tree_cpu(proc.pid)
                seen.update(tree)
                if poll is not None:
                    poll(tree)
                try:
                    proc.wait(poll_s)
                    break
                except subprocess.TimeoutExpired:
                    if time.monotonic() > deadline:
                        print(f"formation run still going after {timeout_s:.0f} s: stopping it",
                              file=sys.stderr)
                        break
        finally:
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)
                with contextlib.suppress(subprocess.TimeoutExpired):
                    proc.wait(STOP_GRACE_S)
            kill_group(proc.pid, signal.SIGKILL)
            proc.wait()
            for pid in seen - {proc.pid}:
                if _mentions(pid, endpoint):
                    kill_group(pid, signal.SIGKILL)
    elapsed_s = time.monotonic() - t0
    output = log.read_text(errors="replace")
    alive = _ALIVE.search(output)
    return LaunchResult(proc.returncode, launched_ns, elapsed_s, output,
                        None if alive is None else float(alive.group(2)))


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
    tick_ns: list[int] = []
    states = 0
    for msg in LogReader(record).messages():
        info = parse_key(msg.topic)
        if info is None:
            continue
        if info.kind == "tick":
            tick_ns.append(msg.log_time_ns)
        elif info.kind == "state":
            states += 1
    if len(tick_ns) < 2:
        raise RuntimeError(f"{robots} robots: {len(tick_ns)} ticks recorded")
    span_s = (max(tick_ns) - min(tick_ns)) / 1e9
    wall_s, by_role = cpu.window(min(tick_ns), max(tick_ns))
    ticks_in_window = wall_s / span_s * (len(tick_ns) - 1) if span_s > 0 else 0.0
    cpu_ms = {role: 1000 * c / ticks_in_window for role, c in by_role.items()
              if ticks_in_window > 0}
    scenario = wedge_fleet(robots, duration_s)
    sim_s = float("inf")
    for _ in range(SIM_REPEATS):
        t0 = time.perf_counter()
        simulate(scenario, sampled=True)
        sim_s = min(sim_s, time.perf_counter() - t0)
    return _Case(
        robots=robots, ticks=len(tick_ns), ticks_per_s=(len(tick_ns) - 1) / span_s,
        startup_s=(min(tick_ns) - result.launched_ns) / 1e9,
        alive_after_s=result.alive_after_s, states=states,
        sim_ticks_per_s=(scenario.tick_count() + 1) / sim_s, cpu_ms_per_tick=cpu_ms,
    )


def robot_counts(text: str) -> list[int]:
    """argparse type for fleet sizes given as a comma-separated list ("2,10,50")."""
    try:
        counts = [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected comma-separated robot counts such as 2,10,50, got {text!r}") from None
    if not counts or min(counts) < 1:
        raise argparse.ArgumentTypeError(f"expected robot counts >= 1, got {text!r}")
    return counts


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
    print("CPU ms per tick while ticking (sampled from /proc every 0.1 s; "
          f"{_CLOCK_TICK_S * 1000:g} ms resolution):")
    print(f"{'robots':>6} " + " ".join(f"{r:>10}" for r in (*ROLES, "total")) + "  per robot")
    for c in cases:
        total = sum(c.cpu_ms_per_tick.values())
        print(f"{c.robots:>6} " + " ".join(f"{c.cpu_ms_per_tick.get(r, 0.0):>10.2f}"
                                           for r in ROLES)
              + f" {total:>10.2f}  {c.cpu_ms_per_tick.get('robot', 0.0) / c.robots:>9.3f}")
    return 0


if __name__ == "__main__":
    script_main(main)
