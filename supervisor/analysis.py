"""Offline analysis of a formation recording: per-follower formation error figures.

Reads robot states from any recording (simulated or live), groups them per robot and
reduces them with numpy. A file cut short is analysed up to its last complete chunk,
and the report says so.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel

from bus.keys import parse_key
from bus.recording import LogReader
from robots.scenario import Scenario

__all__ = [
    "SETTLE_BAND_M",
    "AnalysisReport",
    "FollowerReport",
    "RobotSeries",
    "analyze_series",
    "load_series",
]

Array = NDArray[np.float64]
SETTLE_BAND_M = 0.01


@dataclass
class RobotSeries:
    """One robot's recorded states, in receipt order; arrays have one row per state.

    ``pose`` ``(n, 3)`` = ``[x_m, y_m, theta_rad]``; ``error`` ``(n, 3)`` =
    ``[ex_m, ey_m, etheta_rad]`` (NaN rows for states without a leader);
    ``reference`` ``(n, 4)`` = ``[l_m, phi_rad, dl_mps, dphi_rad_s]``.
    """

    robot_id: str
    topic: str
    leader_id: str | None = None
    sim_time_s: Array = field(default_factory=lambda: np.empty(0))
    seq: NDArray[np.int64] = field(default_factory=lambda: np.empty(0, dtype=np.int64))
    stamp_ns: NDArray[np.int64] = field(default_factory=lambda: np.empty(0, dtype=np.int64))
    log_time_ns: NDArray[np.int64] = field(default_factory=lambda: np.empty(0, dtype=np.int64))
    pose: Array = field(default_factory=lambda: np.empty((0, 3)))
    error: Array = field(default_factory=lambda: np.empty((0, 3)))
    reference: Array = field(default_factory=lambda: np.empty((0, 4)))
    leader_seq: NDArray[np.int64] = field(default_factory=lambda: np.empty(0, dtype=np.int64))
    leader_stamp_ns: NDArray[np.int64] = field(
        default_factory=lambda: np.empty(0, dtype=np.int64)
    )
    modes: list[str] = field(default_factory=list)

    @property
    def position_error_m(self) -> Array:
        return np.hypot(self.error[:, 0], self.error[:, 1])


@dataclass
class LoadedLog:
    """Robot series of a log, with what the reader learned about the file."""

    robots: dict[str, RobotSeries]
    scenario: Scenario | None
    fleet: str | None
    message_count: int
    invalid_messages: int
    truncated: bool
    problem: str | None


_NAN3 = [np.nan] * 3
_NAN4 = [np.nan] * 4


def load_series(
    path: str | Path, progress: Callable[[int], None] | None = None
) -> LoadedLog:
    """Read every robot state of the recording at ``path`` into per-robot arrays."""
    reader = LogReader(path)
    rows: dict[str, dict[str, list[object]]] = {}
    meta: dict[str, tuple[str, str | None]] = {}
    count = invalid = 0
    for msg in reader.messages():
        count += 1
        if progress is not None and count % 50_000 == 0:
            progress(count)
        info = parse_key(msg.topic)
        if info is None or info.kind != "state" or info.name is None:
            continue
        try:
            d = json.loads(msg.data)
            pose = d["pose"]
            err = d.get("error")
            ref = d.get("reference")
            lead = d.get("leader")
            row = (
                float(d["sim_time_s"]), int(d["seq"]), int(d["stamp_ns"]), msg.log_time_ns,
                [float(pose["x_m"]), float(pose["y_m"]), float(pose["theta_rad"])],
                _NAN3 if err is None else [float(err["ex_m"]), float(err["ey_m"]),
                                           float(err["etheta_rad"])],
                _NAN4 if ref is None else [float(ref["l_m"]), float(ref["phi_rad"]),
                                           float(ref["dl_mps"]), float(ref["dphi_rad_s"])],
                -1 if lead is None else int(lead["seq"]),
                -1 if lead is None else int(lead["stamp_ns"]),
                str(d["mode"]),
            )
        except (ValueError, KeyError, TypeError):
            invalid += 1
            continue
        cols = rows.setdefault(info.name, {k: [] for k in _COLUMNS})
        for key, value in zip(_COLUMNS, row, strict=True):
            cols[key].append(value)
        if lead is not None or info.name not in meta:
            meta[info.name] = (msg.topic, None if lead is None else str(lead["id"]))
    robots = {}
    for rid, cols in rows.items():
        topic, leader = meta[rid]
        robots[rid] = RobotSeries(
            robot_id=rid,
            topic=topic,
            leader_id=leader,
            sim_time_s=np.asarray(cols["sim_time_s"], dtype=np.float64),
            seq=np.asarray(cols["seq"], dtype=np.int64),
            stamp_ns=np.asarray(cols["stamp_ns"], dtype=np.int64),
            log_time_ns=np.asarray(cols["log_time_ns"], dtype=np.int64),
            pose=np.asarray(cols["pose"], dtype=np.float64).reshape(-1, 3),
            error=np.asarray(cols["error"], dtype=np.float64).reshape(-1, 3),
            reference=np.asarray(cols["reference"], dtype=np.float64).reshape(-1, 4),
            leader_seq=np.asarray(cols["leader_seq"], dtype=np.int64),
            leader_stamp_ns=np.asarray(cols["leader_stamp_ns"], dtype=np.int64),
            modes=[str(m) for m in cols["mode"]],
        )
    stored = reader.scenario()
    return LoadedLog(
        robots=robots,
        scenario=None if stored is None else stored[1],
        fleet=None if stored is None else stored[0],
        message_count=count,
        invalid_messages=invalid,
        truncated=reader.truncated,
        problem=reader.problem,
    )


_COLUMNS = (
    "sim_time_s", "seq", "stamp_ns", "log_time_ns", "pose", "error", "reference",
    "leader_seq", "leader_stamp_ns", "mode",
)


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


def settle_time_s(time_s: Array, error_m: Array, band_m: float = SETTLE_BAND_M) -> float | None:
    """First time after which ``error_m`` stays within ``band_m`` to the end, or None."""
    outside = np.flatnonzero(~(error_m <= band_m))
    if outside.size == 0:
        return float(time_s[0]) if time_s.size else None
    last = int(outside[-1])
    return None if last + 1 >= time_s.size else float(time_s[last + 1])


def analyze_series(path: str | Path, log: LoadedLog) -> AnalysisReport:
    """Per-follower error figures of a loaded log."""
    followers = []
    for rid in sorted(log.robots):
        series = log.robots[rid]
        mask = ~np.isnan(series.error[:, 0])
        if series.leader_id is None or not mask.any():
            continue
        order = np.argsort(series.sim_time_s[mask], kind="stable")
        t = series.sim_time_s[mask][order]
        err = series.position_error_m[mask][order]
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
    )
