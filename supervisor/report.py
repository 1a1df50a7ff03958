"""Human-readable tables for the terminal."""

from __future__ import annotations

from collections.abc import Sequence
from typing import TextIO

from supervisor.analysis import FollowerReport

__all__ = ["print_follower_table"]


def print_follower_table(followers: Sequence[FollowerReport], out: TextIO) -> None:
    """One line per follower: final, max and RMS position error and settling time."""
    if not followers:
        print("no followers in this recording", file=out)
        return
    width = max(8, *(len(f.robot_id) for f in followers))
    print(f"{'follower':<{width}}  {'leader':<{width}}  {'final mm':>9}  {'max mm':>9}  "
          f"{'rms mm':>9}  {'settle s':>8}", file=out)
    for f in followers:
        settle = "never" if f.settle_time_s is None else f"{f.settle_time_s:.2f}"
        print(f"{f.robot_id:<{width}}  {f.leader_id or '-':<{width}}  "
              f"{1000 * f.final_error_m:9.3f}  {1000 * f.max_error_m:9.3f}  "
              f"{1000 * f.rms_error_m:9.3f}  {settle:>8}", file=out)
