"""A recording read into per-robot and per-topic numpy arrays, for every analysis.

Reads any formation recording (simulated or live). Robot states are decoded with the
standard JSON parser into columns; every message's MCAP times and sequence go into
per-topic columns. A file cut short is read up to its last complete chunk, and the
result says so.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from bus.keys import parse_key
from bus.messages import FormationCommand, StartMessage
from bus.recording import LogReader
from robots.controller import formation_error
from robots.errors import FormationError
from robots.reference import ReferenceSample
from robots.scenario import Scenario

__all__ = ["LoadedLog", "RobotSeries", "TopicSeries", "load_series"]

Array = NDArray[np.float64]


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
    leaders: list[str] = field(default_factory=list)
    """Per state, the id of the leader it followed ("" for none)."""
    true_error: Array = field(default_factory=lambda: np.empty((0, 3)))
    """``(n, 3)`` errors against the leader's *recorded* pose at the same tick (not the
    pose the controller believed, which may be stale or predicted); NaN where unknown."""

    @property
    def position_error_m(self) -> Array:
        """|(e^x, e^y)| as the controller computed it."""
        return np.hypot(self.error[:, 0], self.error[:, 1])

    @property
    def true_position_error_m(self) -> Array:
        """|(e^x, e^y)| against the leader's recorded pose at the same tick, where known,
        else the controller's own figure."""
        if self.true_error.shape != self.error.shape:
            return self.position_error_m
        true = np.hypot(self.true_error[:, 0], self.true_error[:, 1])
        return np.where(np.isnan(true), self.position_error_m, true)


@dataclass
class TopicSeries:
    """Every message of one topic: MCAP ``log_time``, ``publish_time`` and ``sequence``,
    one entry per message in file order (int64 ns / counts)."""

    topic: str
    schema_name: str
    log_time_ns: NDArray[np.int64]
    publish_time_ns: NDArray[np.int64]
    sequence: NDArray[np.int64]


@dataclass
class LoadedLog:
    """Robot series of a log, with what the reader learned about the file."""

    robots: dict[str, RobotSeries]
    topics: dict[str, TopicSeries]
    commands: list[FormationCommand]
    start: StartMessage | None
    scenario: Scenario | None
    fleet: str | None
    message_count: int
    invalid_messages: int
    truncated: bool
    problem: str | None


_I64 = 2**63


def _f(value: object) -> float:
    """A finite float from decoded JSON, or ValueError."""
    x = float(value)  # type: ignore[arg-type]
    if not math.isfinite(x):
        raise ValueError(f"non-finite number {x}")
    return x


def _i(value: object) -> int:
    """An integer in [0, 2**63) from decoded JSON, or ValueError."""
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value < _I64:
        raise ValueError(f"expected an integer in [0, 2**63), got {value!r}")
    return value


_NAN3 = [np.nan] * 3
_NAN4 = [np.nan] * 4


def load_series(
    path: str | Path, progress: Callable[[int], None] | None = None
) -> LoadedLog:
    """Read every robot state of the recording at ``path`` into per-robot arrays."""
    reader = LogReader(path)
    rows: dict[str, dict[str, list[object]]] = {}
    meta: dict[str, tuple[str, str | None]] = {}
    raw: dict[tuple[str, str], tuple[list[int], list[int], list[int]]] = {}
    commands: list[FormationCommand] = []
    start: StartMessage | None = None
    count = invalid = 0
    for msg in reader.messages():
        count += 1
        if progress is not None and count % 50_000 == 0:
            progress(count)
        if not (msg.log_time_ns < _I64 and msg.publish_time_ns < _I64):
            invalid += 1  # valid MCAP (uint64) but past any clock this project writes
            continue
        cols3 = raw.get((msg.topic, msg.schema_name))
        if cols3 is None:
            cols3 = raw[(msg.topic, msg.schema_name)] = ([], [], [])
        cols3[0].append(msg.log_time_ns)
        cols3[1].append(msg.publish_time_ns)
        cols3[2].append(msg.sequence)
        if not msg.schema_name:  # bytes the recorder kept raw because they did not validate
            invalid += 1
            continue
        info = parse_key(msg.topic)
        if info is not None and info.kind in ("command", "start") and msg.schema_name:
            try:
                decoded = msg.decoded()
            except FormationError:
                invalid += 1
                continue
            if isinstance(decoded, FormationCommand):
                commands.append(decoded)
            elif isinstance(decoded, StartMessage) and start is None:
                start = decoded
            continue
        if info is None or info.kind != "state" or info.name is None:
            continue
        try:
            d = json.loads(msg.data)
            if d["robot_id"] != info.name:
                raise ValueError("a state on another robot's key")
            pose = d["pose"]
            err = d.get("error")
            ref = d.get("reference")
            lead = d.get("leader")
            row = (
                _f(d["sim_time_s"]), _i(d["seq"]), _i(d["stamp_ns"]), msg.log_time_ns,
                [_f(pose["x_m"]), _f(pose["y_m"]), _f(pose["theta_rad"])],
                _NAN3 if err is None else [_f(err["ex_m"]), _f(err["ey_m"]),
                                           _f(err["etheta_rad"])],
                _NAN4 if ref is None else [_f(ref["l_m"]), _f(ref["phi_rad"]),
                                           _f(ref["dl_mps"]), _f(ref["dphi_rad_s"])],
                -1 if lead is None else _i(lead["seq"]),
                -1 if lead is None else _i(lead["stamp_ns"]),
                str(d["mode"]),
                "" if lead is None else str(lead["id"]),
            )
        except (ValueError, KeyError, TypeError, OverflowError, RecursionError):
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
            leaders=[str(m) for m in cols["leader"]],
        )
    stored = reader.scenario()
    if stored is not None:
        _add_true_errors(robots, stored[1])
    topics = {
        topic: TopicSeries(topic, schema, np.asarray(c[0], dtype=np.int64),
                           np.asarray(c[1], dtype=np.int64), np.asarray(c[2], dtype=np.int64))
        for (topic, schema), c in raw.items() if schema
    }
    return LoadedLog(
        robots=robots,
        topics=topics,
        commands=commands,
        start=start,
        scenario=None if stored is None else stored[1],
        fleet=None if stored is None else stored[0],
        message_count=count,
        invalid_messages=invalid,
        truncated=reader.truncated,
        problem=reader.problem,
    )


_COLUMNS = (
    "sim_time_s", "seq", "stamp_ns", "log_time_ns", "pose", "error", "reference",
    "leader_seq", "leader_stamp_ns", "mode", "leader",
)


def _add_true_errors(robots: dict[str, RobotSeries], scenario: Scenario) -> None:
    """Fill each follower's ``true_error`` from its leader's state of the same tick."""
    rate = scenario.control_rate_hz
    ids = {r.id for r in scenario.robots}
    for series in robots.values():
        series.true_error = np.full_like(series.error, np.nan)
        if series.leader_id is None or series.robot_id not in ids:
            continue
        d = scenario.robot_by_id(series.robot_id).physical(scenario.robot).lookahead_m
        ticks = np.rint(series.sim_time_s * rate).astype(np.int64)
        leaders = np.array(series.leaders)
        for leader_id in set(series.leaders) - {""}:
            lead = robots.get(leader_id)
            if lead is None or lead.sim_time_s.size == 0:
                continue
            lead_ticks = np.rint(lead.sim_time_s * rate).astype(np.int64)
            order = np.argsort(lead_ticks, kind="stable")
            sorted_ticks = lead_ticks[order]
            mine = np.flatnonzero(leaders == leader_id)
            pos = np.clip(np.searchsorted(sorted_ticks, ticks[mine]), 0, sorted_ticks.size - 1)
            found = sorted_ticks[pos] == ticks[mine]
            rows, match = mine[found], order[pos[found]]
            if rows.size == 0:
                continue
            ref = series.reference[rows]
            reference = ReferenceSample(ref[:, 0], ref[:, 1], ref[:, 2], ref[:, 3])
            err = formation_error(series.pose[rows], lead.pose[match], reference, d)
            series.true_error[rows] = np.stack([err.ex_m, err.ey_m, err.etheta_rad], axis=-1)
