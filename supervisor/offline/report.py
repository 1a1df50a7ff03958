"""Human-readable tables for the terminal."""

from __future__ import annotations

from collections.abc import Sequence
from typing import TextIO

from supervisor.offline.analysis import AnalysisReport, FollowerReport
from supervisor.offline.latency import TopicReport

__all__ = ["NO_NETWORK", "print_follower_table", "print_network_tables", "print_warnings"]


def print_warnings(report: AnalysisReport, out: TextIO) -> None:
    """One ``warning:`` line per follower that never had a usable leader state (the
    follower table leaves it out: it has no error to show) and per link whose clocks
    disagree, with the offset estimated."""
    for rid in report.starved:
        print(f"warning: follower {rid} never had a usable leader state (none arrived, or "
              f"every one was rejected or stale); it is not in the table", file=out)
    for offset in report.clock_offsets:
        print(f"warning: {offset.line()}", file=out)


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


NO_NETWORK = ("no network in this log (a simulation: every message is stamped when it is "
              "received), so no latency or age figures")


def print_network_tables(
    topics: Sequence[TopicReport], followers: Sequence[FollowerReport], out: TextIO,
    *, network: bool = True,
) -> None:
    """Per topic: count, rate, lost and latency; per follower: age of the leader state used
    and, if computed, the difference from the ideal run. Without a ``network`` the topic
    table has no latency columns and a line says why."""
    if topics and not network:
        width = max(5, *(len(t.topic) for t in topics))
        print(f"\n{'topic':<{width}}  {'count':>7}  {'rate Hz':>8}  {'lost':>5}", file=out)
        for t in topics:
            rate = "-" if t.rate_hz is None else f"{t.rate_hz:.1f}"
            print(f"{t.topic:<{width}}  {t.count:>7}  {rate:>8}  {t.lost:>5}", file=out)
        print(NO_NETWORK, file=out)
    elif topics:
        width = max(5, *(len(t.topic) for t in topics))
        print(f"\n{'topic':<{width}}  {'count':>7}  {'rate Hz':>8}  {'lost':>5}  "
              f"{'lat p50 ms':>10}  {'p90':>7}  {'p99':>7}  {'max':>7}", file=out)
        for t in topics:
            rate = "-" if t.rate_hz is None else f"{t.rate_hz:.1f}"
            print(f"{t.topic:<{width}}  {t.count:>7}  {rate:>8}  {t.lost:>5}  "
                  f"{t.latency_ms_p50:>10.3f}  {t.latency_ms_p90:>7.3f}  "
                  f"{t.latency_ms_p99:>7.3f}  {t.latency_ms_max:>7.3f}", file=out)
    aged = [f for f in followers if f.leader_age is not None or f.against_ideal is not None]
    if not aged:
        return
    width = max(8, *(len(f.robot_id) for f in aged))
    print(f"\n{'follower':<{width}}  {'age p50 ms':>10}  {'age p99 ms':>10}  "
          f"{'err/age mm/ms':>13}  {'vs ideal rms mm':>15}  {'max mm':>8}", file=out)
    for f in aged:
        a, i = f.leader_age, f.against_ideal
        slope = "-" if a is None or a.error_slope_m_per_s is None else (
            f"{a.error_slope_m_per_s:.4f}")
        print(f"{f.robot_id:<{width}}  "
              f"{'-' if a is None else f'{a.age_ms_p50:.2f}':>10}  "
              f"{'-' if a is None else f'{a.age_ms_p99:.2f}':>10}  {slope:>13}  "
              f"{'-' if i is None else f'{1000 * i.rms_difference_m:.3f}':>15}  "
              f"{'-' if i is None else f'{1000 * i.max_difference_m:.3f}':>8}", file=out)
    notes = {f.against_ideal.note for f in aged if f.against_ideal and f.against_ideal.note}
    for note in sorted(notes):
        print(f"note: {note}", file=out)
