"""Offline analysis of a formation recording: formation error figures per follower,
and what the network cost (``supervisor.offline.latency``) and what sampling and the network
cost against the ideal system (``supervisor.offline.ideal``).

Pure: it takes a ``LoadedLog`` (``supervisor.offline.log_series.load_series`` reads one).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel

from bus.keys import parse_key
from robots.scenario import Scenario
from supervisor.offline.ideal import IdealComparison, against_ideal
from supervisor.offline.latency import (
    AgeReport,
    ClockOffset,
    TopicReport,
    age_report,
    has_network,
    leader_age_clock_offset,
    topic_clock_offset,
    topic_report,
)
from supervisor.offline.series import LoadedLog, RobotSeries, TopicSeries

__all__ = [
    "SETTLE_BAND_M",
    "AnalysisReport",
    "FollowerReport",
    "LoadedLog",
    "RobotSeries",
    "analyze_series",
    "clock_offsets",
    "settle_time_s",
    "starved_followers",
]

Array = NDArray[np.float64]
SETTLE_BAND_M = 0.01


class FollowerReport(BaseModel):
    """Formation error figures of one follower (position error = |(e^x, e^y)|)."""

    robot_id: str
    leader_id: str | None
    states: int
    final_error_m: float
    max_error_m: float
    rms_error_m: float
    settle_time_s: float | None
    """First instant after which the position error stays within 1 cm; None if never."""
    final_etheta_rad: float
    leader_age: AgeReport | None = None
    against_ideal: IdealComparison | None = None


class AnalysisReport(BaseModel):
    """What ``formation analyze`` reports."""

    path: str
    fleet: str | None
    scenario_name: str | None
    messages: int
    invalid_messages: int
    truncated: bool
    problem: str | None
    followers: list[FollowerReport]
    topics: list[TopicReport] = []
    network: bool = True
    """Whether the messages crossed a network (``latency.has_network``); without one (a
    simulated log) latencies and leader ages are not figures of anything, and are left
    out: ``leader_age`` is None and the topics' latencies are 0."""
    starved: list[str] = []
    """Followers that never had a usable leader state (``starved_followers``)."""
    clock_offsets: list[ClockOffset] = []
    """Links whose two clocks disagree (``supervisor.offline.latency.ClockOffset``)."""


def settle_time_s(time_s: Array, error_m: Array, band_m: float = SETTLE_BAND_M) -> float | None:
    """First time after which ``error_m`` stays within ``band_m`` to the end, or None."""
    outside = np.flatnonzero(~(error_m <= band_m))
    if outside.size == 0:
        return float(time_s[0]) if time_s.size else None
    last = int(outside[-1])
    return None if last + 1 >= time_s.size else float(time_s[last + 1])


def starved_followers(log: LoadedLog, scenario: Scenario | None = None) -> list[str]:
    """The followers that never tracked their leader in the log: no leader state of
    theirs was ever usable (none arrived, or every one was rejected or stale). The
    followers are ``scenario``'s (or the log's own scenario's), so one that recorded
    nothing counts too; without a scenario, the log's robots that had a leader."""
    scenario = scenario if scenario is not None else log.scenario
    if scenario is not None:
        followers = [r.id for r in scenario.robots if r.leader is not None]
    else:
        followers = [rid for rid, s in log.robots.items() if s.leader_id is not None]
    return sorted(rid for rid in followers
                  if rid not in log.robots or "tracking" not in log.robots[rid].modes)


def analyze_series(
    path: str | Path, log: LoadedLog, *, ideal: bool = False
) -> AnalysisReport:
    """Every figure of a loaded log; ``ideal`` adds the comparison with a re-simulation.
    ``path`` only names the log in the report."""
    comparison = against_ideal(log) if ideal else None
    network = has_network(log.topics.values())
    followers = []
    for rid in sorted(log.robots):
        series = log.robots[rid]
        mask = ~np.isnan(series.error[:, 0])
        if series.leader_id is None or not mask.any():
            continue
        order = np.argsort(series.sim_time_s[mask], kind="stable")
        t = series.sim_time_s[mask][order]
        err = series.true_position_error_m[mask][order]
        followers.append(
            FollowerReport(
                robot_id=rid,
                leader_id=series.leader_id,
                states=int(mask.sum()),
                final_error_m=float(err[-1]),
                max_error_m=float(err.max()),
                rms_error_m=float(np.sqrt(np.mean(err**2))),
                settle_time_s=settle_time_s(t, err),
                final_etheta_rad=float(series.error[mask][order][-1, 2]),
                leader_age=age_report(series) if network else None,
                against_ideal=None if comparison is None else comparison[0].get(rid),
            )
        )
    return AnalysisReport(
        path=str(path),
        fleet=log.fleet,
        scenario_name=None if log.scenario is None else log.scenario.name,
        messages=log.message_count,
        invalid_messages=log.invalid_messages,
        truncated=log.truncated,
        problem=log.problem if log.truncated else None,
        followers=followers,
        topics=[topic_report(log.topics[t]) for t in sorted(log.topics)],
        network=network,
        starved=starved_followers(log),
        clock_offsets=clock_offsets(log),
    )


def _sender(series: TopicSeries) -> str:
    info = parse_key(series.topic)
    if info is not None and info.kind == "state" and info.name is not None:
        return f"robot {info.name}"
    return series.topic


def clock_offsets(log: LoadedLog) -> list[ClockOffset]:
    """Every link of the log whose clocks disagree: each topic's sender against the
    recorder, then each follower against its leader."""
    found = [topic_clock_offset(log.topics[t], _sender(log.topics[t]))
             for t in sorted(log.topics)]
    found += [leader_age_clock_offset(log.robots[r]) for r in sorted(log.robots)
              if log.robots[r].leader_id is not None]
    return [c for c in found if c is not None]
