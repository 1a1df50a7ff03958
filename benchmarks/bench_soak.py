"""Memory slope of every process of a real-time fleet left running (a soak): does
anything grow in a steady state?

Run: ``python -m benchmarks.bench_soak [--robots 10] [--duration-s 600]``.

One ``formation run`` of ``benchmarks.fleets.wedge_fleet_toml(robots, duration)`` on a
free loopback port (``benchmarks.common.run_formation``). Every ``--poll-s`` each process
of the run is read from /proc (``VmRSS``); after ``--warmup-s`` (imports, first chunks,
allocator arenas filling) the slope of each process's RSS against time is fitted by least
squares and given in MB/min. Target (issue 13): every process flat within
``SLOPE_TARGET_MB_PER_MIN`` over a 10-robot, 10-minute run.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from benchmarks.common import free_endpoint, role_of, run_formation, script_main
from benchmarks.fleets import wedge_fleet_toml

__all__ = ["SLOPE_TARGET_MB_PER_MIN", "main"]

SLOPE_TARGET_MB_PER_MIN = 0.05
_MB = 2**20


def _rss_bytes(pid: int) -> int | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) * 1024
    except OSError:
        return None
    return None


def _name_of(pid: int) -> str:
    role = role_of(pid)
    if role != "robot":
        return role
    try:
        argv = Path(f"/proc/{pid}/cmdline").read_bytes().decode(errors="replace").split("\0")
    except OSError:
        return role
    return f"robot {argv[argv.index('--id') + 1]}" if "--id" in argv else role


@dataclass
class _Samples:
    """RSS samples per process (by pid), with the monotonic time of each."""

    poll_s: float
    names: dict[int, str] = field(default_factory=dict)
    times_s: dict[int, list[float]] = field(default_factory=dict)
    rss: dict[int, list[int]] = field(default_factory=dict)
    _last: float = 0.0

    def __call__(self, tree: dict[int, float]) -> None:
        now = time.monotonic()
        if now - self._last < self.poll_s:
            return
        self._last = now
        for pid in tree:
            if (rss := _rss_bytes(pid)) is None:
                continue
            if pid not in self.names:
                self.names[pid] = _name_of(pid)
            self.times_s.setdefault(pid, []).append(now)
            self.rss.setdefault(pid, []).append(rss)

    def slopes(self, warmup_s: float, run_s: float
               ) -> list[tuple[str, float, float, float, int]]:
        """Per process: name, RSS at the end of the warm-up and at the end (MB), slope
        (MB/min) and samples fitted: those from ``warmup_s`` to ``run_s`` after the
        launch, the steady state (the launcher then loads the recording for its summary,
        and every process stops)."""
        rows = []
        launched = min(times[0] for times in self.times_s.values())
        for pid, name in self.names.items():
            if name == "other":
                continue
            t = np.array(self.times_s[pid])
            r = np.array(self.rss[pid], dtype=np.float64) / _MB
            keep = (t >= launched + warmup_s) & (t <= launched + run_s)
            if keep.sum() < 3:
                continue
            slope = float(np.polyfit(t[keep] / 60.0, r[keep], 1)[0])
            rows.append((name, float(r[keep][0]), float(r[keep][-1]), slope, int(keep.sum())))
        return sorted(rows)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robots", type=int, default=10)
    parser.add_argument("--duration-s", type=float, default=600.0)
    parser.add_argument("--warmup-s", type=float, default=30.0)
    parser.add_argument("--poll-s", type=float, default=2.0)
    args = parser.parse_args()
    samples = _Samples(args.poll_s)
    with tempfile.TemporaryDirectory(prefix="bench-soak-") as tmp:
        scenario = Path(tmp) / "soak.toml"
        scenario.write_text(wedge_fleet_toml(args.robots, args.duration_s, "soak"),
                            encoding="utf-8")
        result = run_formation(
            [str(scenario), "--record", str(Path(tmp) / "soak.mcap"), "--quiet"],
            endpoint=free_endpoint(), log=Path(tmp) / "launcher.log",
            timeout_s=args.duration_s + 120.0, poll=samples, poll_s=0.5)
    rows = samples.slopes(args.warmup_s, args.duration_s)
    print(f"soak: {args.robots} robots, {args.duration_s:g} s (slopes after {args.warmup_s:g} s "
          f"of warm-up), formation run exit {result.returncode}")
    print(f"{'process':<14} {'RSS MB from':>11} {'to':>7} {'slope MB/min':>13} {'samples':>8}")
    worst = 0.0
    for name, first, last, slope, n in rows:
        worst = max(worst, abs(slope))
        print(f"{name:<14} {first:>11.1f} {last:>7.1f} {slope:>13.3f} {n:>8}")
    flat = worst <= SLOPE_TARGET_MB_PER_MIN
    print(f"worst |slope| {worst:.3f} MB/min: {'ok' if flat else 'MISSED'} "
          f"(target {SLOPE_TARGET_MB_PER_MIN} MB/min)")
    return 0 if flat and result.returncode == 0 else 1


if __name__ == "__main__":
    script_main(main)
