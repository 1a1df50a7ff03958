"""Resident memory of each robot process of a real-time fleet (``formation run``), beside
a bare Python process holding a zenoh client session.

Run: ``python -m benchmarks.bench_memory [--robots 5,20] [--duration-s 10]``.

Each case writes ``benchmarks.fleets.wedge_fleet_toml(n, duration)`` to a temporary file
and runs the real launcher on a free loopback port (``benchmarks.common.run_formation``).
While it runs, every ``--poll-s`` each process of the run is read from /proc: ``VmRSS``
of ``status`` and ``Pss``, ``Private_Clean + Private_Dirty`` (USS: what the process
alone holds) of ``smaps_rollup``; a process's figure is its peak over the run. PSS
charges each shared page to the processes sharing it, so it falls as the fleet grows;
RSS charges it to every one. For one robot, ``smaps`` is also grouped by mapping at its
peak, to show where the memory is.

Baseline, measured in the same run through a router of ours: processes that only wait
on stdin after (a) nothing (the bare interpreter), (b) ``import zenoh`` and opening a
client session (PLATFORM-NOTES: about 24 MB idle), (c) importing what a robot process
imports (``supervisor.cli``, ``robots.node.process``) and (d) both. Ratios are robot over (b).
Target (issue 7): under 60 MB resident per robot process.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import select
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

from benchmarks.common import (
    die_with_parent,
    free_endpoint,
    kill_group,
    robot_counts,
    role_of,
    run_formation,
    script_main,
    target_line,
)
from benchmarks.fleets import wedge_fleet_toml

__all__ = ["main"]

ROOT = Path(__file__).resolve().parents[1]
TARGET_MB = 60.0
READY_TIMEOUT_S = 20.0
BASELINE_SETTLE_S = 1.0
"""A baseline process is sampled for this long after it says ``ready``."""
STOP_GRACE_S = 5.0
TOP_MAPPINGS = 8
_MB = 2**20

_BARE = "import sys\nprint('ready', flush=True)\nsys.stdin.readline()\n"
_SESSION = """import sys, json, zenoh
config = zenoh.Config()
for key, value in {"mode": "client", "connect/endpoints": [sys.argv[1]],
                   "scouting/multicast/enabled": False}.items():
    config.insert_json5(key, json.dumps(value))
with zenoh.open(config) as session:
    print("ready", flush=True)
    sys.stdin.readline()
"""
_IMPORTS = """import sys
import supervisor.cli, robots.node.process, robots.scenario
print("ready", flush=True)
sys.stdin.readline()
"""
_IMPORTS_SESSION = """import sys
import supervisor.cli, robots.node.process, robots.scenario
from bus.session import client_config, open_session
with open_session(client_config(sys.argv[1])) as session:
    print("ready", flush=True)
    sys.stdin.readline()
"""
BASELINES = (
    ("bare python", _BARE),
    ("import zenoh + client session", _SESSION),
    ("robot's imports, no session", _IMPORTS),
    ("robot's imports + client session", _IMPORTS_SESSION),
)
BASELINE = "import zenoh + client session"


# -- reading /proc -------------------------------------------------------------------------


@dataclass(frozen=True)
class Memory:
    """One process's memory at one instant, bytes."""

    rss_b: int
    pss_b: int
    uss_b: int

    def peak(self, other: Memory | None) -> Memory:
        if other is None:
            return self
        return Memory(max(self.rss_b, other.rss_b), max(self.pss_b, other.pss_b),
                      max(self.uss_b, other.uss_b))


def _kb_fields(text: str) -> dict[str, int]:
    out: dict[str, int] = {}
    for line in text.splitlines():
        name, _, rest = line.partition(":")
        parts = rest.split()
        if len(parts) == 2 and parts[1] == "kB":
            out[name] = int(parts[0]) * 1024
    return out


def memory_of(pid: int) -> Memory | None:
    """VmRSS, PSS and USS of ``pid`` now, or None once it is gone."""
    try:
        status = _kb_fields(Path(f"/proc/{pid}/status").read_text())
        rollup = _kb_fields(Path(f"/proc/{pid}/smaps_rollup").read_text())
    except OSError:
        return None
    if "VmRSS" not in status or "Pss" not in rollup:
        return None  # a zombie, or a kernel thread
    return Memory(status["VmRSS"], rollup["Pss"],
                  rollup.get("Private_Clean", 0) + rollup.get("Private_Dirty", 0))


def mappings_of(pid: int) -> dict[str, tuple[int, int]]:
    """RSS and PSS bytes of ``pid`` per mapping name (file base name, ``[heap]``,
    ``[anon]`` for anonymous memory such as Python's arenas and thread stacks)."""
    try:
        text = Path(f"/proc/{pid}/smaps").read_text()
    except OSError:
        return {}
    out: dict[str, tuple[int, int]] = {}
    name = "[anon]"
    for line in text.splitlines():
        head = line.split(maxsplit=5)
        if head and "-" in head[0] and ":" not in head[0]:  # a mapping's header line
            name = Path(head[5]).name if len(head) == 6 and head[5].startswith("/") else (
                head[5] if len(head) == 6 else "[anon]")
        elif head and head[0] in ("Rss:", "Pss:"):
            rss, pss = out.get(name, (0, 0))
            value = int(head[1]) * 1024
            out[name] = (rss + value, pss) if head[0] == "Rss:" else (rss, pss + value)
    return out


@dataclass
class _Sampler:
    """``run_formation``'s ``poll``: the peak memory of every process of the run."""

    peaks: dict[int, Memory] = field(default_factory=dict)
    roles: dict[int, str] = field(default_factory=dict)
    root: int | None = None
    watched: int | None = None
    """The robot whose mappings are kept, at its highest RSS."""
    mappings: dict[str, tuple[int, int]] = field(default_factory=dict)
    watched_rss_b: int = 0
    polls: int = 0

    def __call__(self, tree: dict[int, float]) -> None:
        self.polls += 1
        if self.root is None:
            self.root = next(iter(tree), None)
        for pid in tree:
            # A child seen between fork and exec still has the launcher's command line.
            if self.roles.get(pid) in (None, "other") or (
                    pid != self.root and self.roles[pid] == "launcher"):
                self.roles[pid] = role_of(pid)
            now = memory_of(pid)
            if now is None:
                continue
            self.peaks[pid] = now.peak(self.peaks.get(pid))
            if self.roles[pid] == "robot":
                if self.watched is None:
                    self.watched = pid
                if pid == self.watched and now.rss_b > self.watched_rss_b:
                    self.watched_rss_b = now.rss_b
                    self.mappings = mappings_of(pid) or self.mappings

    def by_role(self, role: str) -> list[Memory]:
        return [m for pid, m in self.peaks.items() if self.roles.get(pid) == role]


# -- baseline processes --------------------------------------------------------------------


def _baseline(label: str, code: str, endpoint: str) -> Memory:
    """Peak memory of ``python -c code endpoint`` once it is ready, over a second."""
    proc = subprocess.Popen(
        [sys.executable, "-c", code, endpoint], cwd=ROOT, stdin=subprocess.PIPE,
        stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
        start_new_session=True, preexec_fn=die_with_parent)
    try:
        assert proc.stdout is not None and proc.stdin is not None
        readable, _, _ = select.select([proc.stdout], [], [], READY_TIMEOUT_S)
        if not readable or proc.stdout.readline().strip() != "ready":
            raise RuntimeError(f"{label}: not ready after {READY_TIMEOUT_S:.0f} s "
                               f"(exit {proc.poll()})")
        peak: Memory | None = None
        end = time.monotonic() + BASELINE_SETTLE_S
        while time.monotonic() < end:
            now = memory_of(proc.pid)
            if now is not None:
                peak = now.peak(peak)
            time.sleep(0.1)
        if peak is None:
            raise RuntimeError(f"{label}: exited before it could be measured")
        proc.stdin.close()
        with contextlib.suppress(subprocess.TimeoutExpired):
            proc.wait(STOP_GRACE_S)
        return peak
    finally:
        kill_group(proc.pid, signal.SIGKILL)
        proc.wait()
        if proc.stdout is not None:
            proc.stdout.close()


def _baselines(tmp: Path) -> dict[str, Memory]:
    endpoint = free_endpoint()
    with (tmp / "router.log").open("w") as log:
        router = subprocess.Popen(
            [sys.executable, "-m", "supervisor.cli", "router", "--listen", endpoint], cwd=ROOT,
            stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT,
            start_new_session=True, preexec_fn=die_with_parent)
    try:
        return {label: _baseline(label, code, endpoint) for label, code in BASELINES}
    finally:
        kill_group(router.pid, signal.SIGTERM)
        with contextlib.suppress(subprocess.TimeoutExpired):
            router.wait(STOP_GRACE_S)
        kill_group(router.pid, signal.SIGKILL)
        router.wait()


# -- report --------------------------------------------------------------------------------


def _mb(b: float) -> str:
    return f"{b / _MB:>7.1f}"


def _fleet_case(robots: int, duration_s: float, poll_s: float, tmp: Path) -> _Sampler:
    scenario = tmp / f"wedge{robots}.toml"
    scenario.write_text(wedge_fleet_toml(robots, duration_s))
    sampler = _Sampler()
    result = run_formation(
        [str(scenario), "--record", str(tmp / f"wedge{robots}.mcap"), "--quiet"],
        endpoint=free_endpoint(), log=tmp / f"wedge{robots}.out",
        timeout_s=duration_s + 60.0, poll=sampler, poll_s=poll_s)
    (tmp / f"wedge{robots}.mcap").unlink(missing_ok=True)
    if result.returncode != 0:
        raise RuntimeError(f"formation run exited {result.returncode}:\n"
                           f"{result.output[-3000:]}")
    seen = len(sampler.by_role("robot"))
    if seen != robots:
        raise RuntimeError(f"saw {seen} of {robots} robot processes")
    return sampler


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--robots", type=robot_counts, default=[5, 20],
                        help="fleet sizes, comma-separated (default 5,20)")
    parser.add_argument("--duration-s", type=float, default=10.0,
                        help="real-time run length per fleet (default 10)")
    parser.add_argument("--poll-s", type=float, default=0.5,
                        help="how often /proc is read (default 0.5)")
    args = parser.parse_args()
    if args.duration_s <= 0 or args.poll_s <= 0:
        parser.error("expected --duration-s > 0 and --poll-s > 0")
    print(f"machine: {os.cpu_count()} cores; real-time fleets of {args.duration_s:g} s, "
          f"/proc read every {args.poll_s:g} s; peaks per process, MB (2^20 B)")
    with tempfile.TemporaryDirectory(prefix="bench-memory-") as tmp:
        base = _baselines(Path(tmp))
        print(f"{'baseline process':<36} {'rss':>7} {'pss':>7} {'uss':>7}")
        for label, m in base.items():
            print(f"{label:<36} {_mb(m.rss_b)} {_mb(m.pss_b)} {_mb(m.uss_b)}")
        ref = base[BASELINE]
        cases: list[tuple[int, _Sampler]] = []
        for n in args.robots:
            try:
                cases.append((n, _fleet_case(n, args.duration_s, args.poll_s, Path(tmp))))
            except RuntimeError as exc:
                print(f"{n} robots FAILED: {exc}", flush=True)
    if not cases:
        return 1
    print(f"{'robots':>6} {'role':<10} {'procs':>5} {'rss max':>7} {'rss avg':>7} "
          f"{'pss max':>7} {'pss avg':>7} {'uss max':>7} {'rss x base':>10} "
          f"{'pss x base':>10}")
    worst_rss = worst_pss = 0
    for n, sampler in cases:
        for role in ("robot", "supervisor", "recorder", "router", "launcher"):
            ms = sampler.by_role(role)
            if not ms:
                continue
            rss = [m.rss_b for m in ms]
            pss = [m.pss_b for m in ms]
            print(f"{n:>6} {role:<10} {len(ms):>5} {_mb(max(rss))} {_mb(sum(rss) / len(rss))} "
                  f"{_mb(max(pss))} {_mb(sum(pss) / len(pss))} {_mb(max(m.uss_b for m in ms))} "
                  f"{max(rss) / ref.rss_b:>10.2f} {max(pss) / ref.pss_b:>10.2f}")
            if role == "robot":
                worst_rss, worst_pss = max(worst_rss, max(rss)), max(worst_pss, max(pss))
    n, sampler = cases[-1]
    pss = [m.pss_b for m in sampler.by_role("robot")]
    target_line("pss", robots=n, robot_mb=sum(pss) / len(pss) / _MB, raw_mb=ref.pss_b / _MB)
    print(f"where one robot's memory is ({n}-robot fleet, at its highest RSS; "
          f"top {TOP_MAPPINGS} mappings by RSS):")
    print(f"  {'mapping':<44} {'rss':>7} {'pss':>7}")
    top = sorted(sampler.mappings.items(), key=lambda kv: -kv[1][0])
    for name, (rss_b, pss_b) in top[:TOP_MAPPINGS]:
        print(f"  {name[:44]:<44} {_mb(rss_b)} {_mb(pss_b)}")
    rest = top[TOP_MAPPINGS:]
    print(f"  {f'{len(rest)} others':<44} {_mb(sum(v[0] for _, v in rest))} "
          f"{_mb(sum(v[1] for _, v in rest))}")
    print(f"target (issue 7): < {TARGET_MB:g} MB resident per robot process: peak RSS "
          f"{worst_rss / _MB:.1f} MB, {'meets' if worst_rss / _MB < TARGET_MB else 'misses'}; "
          f"peak PSS {worst_pss / _MB:.1f} MB, "
          f"{'meets' if worst_pss / _MB < TARGET_MB else 'misses'}")
    return 0


if __name__ == "__main__":
    script_main(main)
