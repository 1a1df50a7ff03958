"""Pieces every benchmark script shares: free ports, the real launcher run from outside
(``run_formation``), CPU samples of a process tree from /proc, the robot's pacing, the
robot-count argument and the script entry point."""

from __future__ import annotations

import argparse
import contextlib
import ctypes
import json
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import NoReturn

__all__ = [
    "CLOCK_TICK_S",
    "ROLES",
    "CpuSamples",
    "LaunchResult",
    "die_with_parent",
    "free_endpoint",
    "kill_group",
    "paced_ticks",
    "process_tree_cpu",
    "robot_counts",
    "role_of",
    "run_formation",
    "script_main",
    "target_line",
]

ROOT = Path(__file__).resolve().parents[1]
STOP_GRACE_S = 10.0
"""How long the launcher gets to stop its fleet after SIGINT before everything is killed."""
_ALIVE = re.compile(r"all (\d+) robots alive after ([0-9.]+) s")


def paced_ticks(first_ns: int, period_ns: int, ticks: int) -> Iterator[tuple[int, int, int]]:
    """Tick k = 0 .. ticks-1 due at ``first_ns + k * period_ns``, paced the way a robot
    paces its ticks (``threading.Event.wait`` to the deadline); yields ``(k, due_ns,
    woke_ns)`` once the tick is due, ``woke_ns`` being the instant the wait ended."""
    pause = threading.Event()
    k = 0
    while k < ticks:
        due_ns = first_ns + k * period_ns
        now = time.time_ns()
        if now < due_ns:
            pause.wait((due_ns - now) / 1e9)
            continue
        yield k, due_ns, now
        k += 1


def script_main(main: Callable[[], int]) -> NoReturn:
    """Run a benchmark's ``main`` as a script: SIGTERM raises KeyboardInterrupt like SIGINT,
    so its ``finally`` blocks stop the processes it started, then it exits 130."""
    signal.signal(signal.SIGTERM, signal.default_int_handler)
    try:
        sys.exit(main())
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        sys.exit(130)


def free_endpoint() -> str:
    """A loopback TCP endpoint on a port that was free a moment ago."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


CLOCK_TICK_S = 1.0 / os.sysconf("SC_CLK_TCK")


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
        table[int(entry)] = (int(fields[1]), (int(fields[11]) + int(fields[12])) * CLOCK_TICK_S)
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


TARGET_PREFIX = "issue18 "
"""Lines a benchmark prints for ``run_all``'s table of issue 18's targets."""


def target_line(key: str, **figures: float | int | None) -> None:
    """Print one figure of issue 18's targets table, with its same-run baseline, as a line
    ``run_all`` collects: ``issue18 <key> <JSON of the figures>``."""
    print(TARGET_PREFIX + key + " " + json.dumps(figures), flush=True)
