"""Per-thread CPU and wake-ups of running processes, from /proc: where a tick's CPU goes
between Python's threads and zenoh's own (the Rust runtime's ``rx-``, ``tx-``, ``net-``,
``app-`` and ``acc-`` threads), which a Python sampling profiler does not see.

Run: ``python -m benchmarks.threads --window-s 10 PID [PID ...]`` on the robot processes of
a running fleet (or of ``benchmarks.raw_fleet``, for the baseline). Two snapshots of every
thread's ``schedstat`` (CPU time, ns) and ``status`` (voluntary context switches, each one
a sleep the thread was woken from) ``--window-s`` apart; the figures are per process and
per second, summed by kind of thread. At 50 Hz, wake-ups / 50 is threads woken per tick.
"""

from __future__ import annotations

import argparse
import os
import time
from dataclasses import dataclass
from pathlib import Path

from benchmarks.common import script_main

__all__ = ["ThreadTimes", "main", "snapshot"]

ZENOH_PREFIXES = ("rx-", "tx-", "net-", "app-", "acc-")


@dataclass(frozen=True)
class ThreadTimes:
    kind: str
    """``python`` for the interpreter's threads, else ``zenoh <prefix>``."""
    cpu_ns: int
    wakeups: int


def _kind(comm: str) -> str:
    for prefix in ZENOH_PREFIXES:
        if comm.startswith(prefix):
            return f"zenoh {prefix.rstrip('-')}"
    return comm


def snapshot(pids: list[int]) -> dict[tuple[int, int], ThreadTimes]:
    """Every thread of ``pids`` that can still be read, by (pid, tid)."""
    found: dict[tuple[int, int], ThreadTimes] = {}
    for pid in pids:
        try:
            tids = os.listdir(f"/proc/{pid}/task")
        except OSError:
            continue
        for tid in tids:
            task = Path(f"/proc/{pid}/task/{tid}")
            try:
                comm = (task / "comm").read_text().strip()
                cpu_ns = int((task / "schedstat").read_text().split()[0])
                status = (task / "status").read_text().splitlines()
            except OSError:
                continue
            wakeups = next((int(line.split()[1]) for line in status
                            if line.startswith("voluntary_ctxt_switches")), 0)
            found[(pid, int(tid))] = ThreadTimes(_kind(comm), cpu_ns, wakeups)
    return found


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("pids", type=int, nargs="+", help="processes to look at")
    parser.add_argument("--window-s", type=float, default=10.0,
                        help="time between the two snapshots (default 10)")
    args = parser.parse_args()
    if args.window_s <= 0:
        parser.error("--window-s: expected a positive number of seconds")
    before = snapshot(args.pids)
    time.sleep(args.window_s)  # the measurement window itself
    after = snapshot(args.pids)
    n = len({pid for pid, _ in after})
    if n == 0:
        parser.error("none of the processes could be read")
    by_kind: dict[str, list[float]] = {}
    for key, t in after.items():
        if key not in before:
            continue
        row = by_kind.setdefault(t.kind, [0.0, 0.0, 0.0])
        row[0] += 1
        row[1] += (t.cpu_ns - before[key].cpu_ns) / 1e6
        row[2] += t.wakeups - before[key].wakeups
    print(f"{n} processes, {args.window_s:g} s; per process per second")
    print(f"{'threads of kind':<16} {'threads':>7} {'CPU ms/s':>9} {'wake-ups/s':>10}")
    for kind, (count, cpu_ms, wakes) in sorted(by_kind.items(), key=lambda kv: -kv[1][1]):
        print(f"{kind:<16} {count / n:>7.1f} {cpu_ms / n / args.window_s:>9.2f} "
              f"{wakes / n / args.window_s:>10.1f}")
    total_ms = sum(r[1] for r in by_kind.values()) / n / args.window_s
    total_wakes = sum(r[2] for r in by_kind.values()) / n / args.window_s
    print(f"{'all':<16} {'':>7} {total_ms:>9.2f} {total_wakes:>10.1f}")
    return 0


if __name__ == "__main__":
    script_main(main)
