"""A recording read into per-robot and per-topic numpy arrays, for every analysis.

Reads any formation recording (simulated or live). Robot states are decoded with the
standard JSON parser into columns; every message's MCAP times and sequence go into
per-topic columns. A file cut short is read up to its last complete chunk, and the
result says so.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from bus.keys import parse_key
from bus.messages import FormationCommand, StartMessage
from bus.recording import LogReader
from robots.errors import FormationError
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

    @property
    def position_error_m(self) -> Array:
        return np.hypot(self.error[:, 0], self.error[:, 1])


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
    topics = {
        topic: TopicSeries(topic, schema, np.asarray(c[0], dtype=np.int64),
                           np.asarray(c[1], dtype=np.int64), np.asarray(c[2], dtype=np.int64))
        for (topic, schema), c in raw.items() if schema
    }
    stored = reader.scenario()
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
    "leader_seq", "leader_stamp_ns", "mode",
)
