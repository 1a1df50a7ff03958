"""The largest real-time fleet with under 1 % late ticks at 50 Hz, searched over the fleet
size, for ``formation run`` and for raw zenoh (``benchmarks.raw_fleet``) in the same run.

Run: ``python -m benchmarks.bench_capacity [--sizes 5,10,...] [--duration-s 8]``.

Each kind is bisected over ``--sizes`` on its own: a size passes when fewer than
``--late-percent`` of its ticks are late or missing (by ``bench_realtime``'s rule: a state
stamped more than a quarter period after its deadline; a starved robot skips ticks), and
the answer is the largest size that passed below the smallest that failed. The late share
is not monotonic on a noisy shared machine, so every probe is printed: a size that passed
above one that failed is noise, not capacity. Probes of the two kinds alternate, so load
from elsewhere falls on both.
"""

from __future__ import annotations

import argparse
import tempfile
from collections.abc import Callable
from pathlib import Path

from benchmarks.bench_realtime import (
    END_MARGIN_S,
    LATE_FRACTION,
    RATE_HZ,
    SETTLE_S,
    fleet_case,
    late_share,
    state_bytes,
)
from benchmarks.common import robot_counts, script_main, target_line
from benchmarks.raw_fleet import run_raw_fleet

__all__ = ["main"]

DEFAULT_SIZES = [5, 10, 15, 20, 25, 30, 35, 40, 50, 60]


class _Search:
    """A bisection over ``sizes`` for the largest one ``probe`` passes."""

    def __init__(self, kind: str, sizes: list[int], probe: Callable[[int], float]) -> None:
        self.kind = kind
        self.sizes = sizes
        self.probe = probe
        self.lo = -1
        """Index of the largest size known to pass (-1: none yet)."""
        self.hi = len(sizes)
        """Index of the smallest size known to fail (len: none yet)."""

    @property
    def done(self) -> bool:
        return self.hi - self.lo <= 1

    def step(self, limit: float) -> None:
        mid = (self.lo + self.hi) // 2
        n = self.sizes[mid]
        try:
            late = self.probe(n)
        except RuntimeError as exc:  # a run that fails has not managed that size
            print(f"{self.kind:<10} {n:>6}  FAILED: {' '.join(str(exc).split())[:200]}",
                  flush=True)
            late = 1.0
        passed = late < limit
        print(f"{self.kind:<10} {n:>6} {100 * late:>8.2f}  {'pass' if passed else 'fail'}",
              flush=True)
        if passed:
            self.lo = mid
        else:
            self.hi = mid

    @property
    def largest(self) -> int:
        return 0 if self.lo < 0 else self.sizes[self.lo]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sizes", type=robot_counts, default=DEFAULT_SIZES,
                        help="fleet sizes to search, comma-separated (default "
                             f"{','.join(map(str, DEFAULT_SIZES))})")
    parser.add_argument("--duration-s", type=float, default=8.0,
                        help="length of each probe run (default 8)")
    parser.add_argument("--late-percent", type=float, default=1.0,
                        help="a size passes below this share of late ticks (default 1)")
    parser.add_argument("--timeout-s", type=float, default=120.0,
                        help="longest one probe may take (default 120)")
    args = parser.parse_args()
    if args.duration_s <= SETTLE_S + END_MARGIN_S:
        parser.error(f"--duration-s: expected more than {SETTLE_S + END_MARGIN_S:g}")
    sizes = sorted(set(args.sizes))
    limit = args.late_percent / 100
    payload = state_bytes()
    print(f"{args.duration_s:g} s probes at {RATE_HZ:g} Hz; a size passes below "
          f"{args.late_percent:g} % late or missing ticks; sizes {sizes}")
    print(f"{'kind':<10} {'robots':>6} {'late %':>8}  verdict")
    with tempfile.TemporaryDirectory(prefix="bench-capacity-") as tmp:
        def formation(n: int) -> float:
            return late_share(fleet_case(n, args.duration_s, Path(tmp), args.timeout_s))

        def raw(n: int) -> float:
            r = run_raw_fleet(n, args.duration_s, rate_hz=RATE_HZ, size=payload,
                              late_fraction=LATE_FRACTION, settle_s=SETTLE_S,
                              end_margin_s=END_MARGIN_S)
            return r.late / max(1, r.ticks)

        searches = [_Search("raw zenoh", sizes, raw), _Search("formation", sizes, formation)]
        while not all(s.done for s in searches):
            for s in searches:
                if not s.done:
                    s.step(limit)
    raw_n, formation_n = searches[0].largest, searches[1].largest
    print(f"largest fleet with < {args.late_percent:g} % late: formation {formation_n}, "
          f"raw zenoh {raw_n}"
          + (f" ({formation_n / raw_n:.2f} x raw)" if raw_n else ""))
    target_line("largest", robots=formation_n, raw=raw_n)
    return 0


if __name__ == "__main__":
    script_main(main)
