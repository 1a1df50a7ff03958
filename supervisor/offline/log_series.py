"""A recording read into per-robot and per-topic numpy arrays, for every analysis.

Reads any formation recording (simulated or live). Robot states are decoded with the
standard JSON parser into columns; every message's MCAP times and sequence go into
per-topic columns. A file cut short is read up to its last complete chunk, and the
result says so.
"""

from __future__ import annotations

import math
from array import array
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pydantic_core
from numpy.typing import NDArray

from bus.keys import KeyInfo, parse_key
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
_NAN3 = (math.nan,) * 3
_NAN4 = (math.nan,) * 4
_FLOATS = 11  # sim_time, pose (3), error (3), reference (4)
_INTS = 5  # seq, stamp_ns, log_time_ns, leader seq, leader stamp_ns


def _int(value: object) -> int:
    """An integer in [0, 2**63) from decoded JSON, or ValueError."""
    if type(value) is not int or not 0 <= value < _I64:
        raise ValueError(f"expected an integer in [0, 2**63), got {value!r}")
    return value


@dataclass
class _Columns:
    """One robot's states as flat typed buffers: one ``extend`` per state, turned into
    numpy arrays without copying at the end (far cheaper than lists of lists)."""

    topic: str
    floats: array[float] = field(default_factory=lambda: array("d"))
    ints: array[int] = field(default_factory=lambda: array("q"))
    modes: list[str] = field(default_factory=list)
    leaders: list[str] = field(default_factory=list)
    leader_id: str | None = None


def load_series(
    path: str | Path, progress: Callable[[int], None] | None = None
) -> LoadedLog:
    """Read every robot state of the recording at ``path`` into per-robot arrays."""
    reader = LogReader(path)
    robots_cols: dict[str, _Columns] = {}
    raw: dict[tuple[str, str], tuple[list[int], list[int], list[int]]] = {}
    keys: dict[str, KeyInfo | None] = {}
    commands: list[FormationCommand] = []
    start: StartMessage | None = None
    count = invalid = 0
    isfinite = math.isfinite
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
        if msg.topic in keys:
            info = keys[msg.topic]
        else:
            info = keys[msg.topic] = parse_key(msg.topic)
        if info is not None and info.kind in ("command", "start"):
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
            d = pydantic_core.from_json(msg.data)  # json.loads, ~3x faster
            if d["robot_id"] != info.name:
                raise ValueError("a state on another robot's key")
            pose = d["pose"]
            err = d.get("error")
            ref = d.get("reference")
            lead = d.get("leader")
            values = (
                float(d["sim_time_s"]), float(pose["x_m"]), float(pose["y_m"]),
                float(pose["theta_rad"]),
                *(_NAN3 if err is None else (float(err["ex_m"]), float(err["ey_m"]),
                                             float(err["etheta_rad"]))),
                *(_NAN4 if ref is None else (float(ref["l_m"]), float(ref["phi_rad"]),
                                             float(ref["dl_mps"]), float(ref["dphi_rad_s"]))),
            )
            # One sum finds any NaN or infinity among the values that are present.
            present = values[:4] + (values[4:7] if err is not None else ()) + (
                values[7:] if ref is not None else ())
            if not isfinite(sum(present)):
                raise ValueError("non-finite number")
            ints = (_int(d["seq"]), _int(d["stamp_ns"]), msg.log_time_ns,
                    -1 if lead is None else _int(lead["seq"]),
                    -1 if lead is None else _int(lead["stamp_ns"]))
            mode = str(d["mode"])
            leader = "" if lead is None else str(lead["id"])
        except (ValueError, KeyError, TypeError, OverflowError, RecursionError):
            invalid += 1
            continue
        cols = robots_cols.get(info.name)
        if cols is None:
            cols = robots_cols[info.name] = _Columns(msg.topic)
        cols.floats.extend(values)
        cols.ints.extend(ints)
        cols.modes.append(mode)
        cols.leaders.append(leader)
        if leader:
            cols.leader_id = leader
    robots = {}
    for rid, cols in robots_cols.items():
        f = np.frombuffer(cols.floats, dtype=np.float64).reshape(-1, _FLOATS)
        n = np.frombuffer(cols.ints, dtype=np.int64).reshape(-1, _INTS)
        robots[rid] = RobotSeries(
            robot_id=rid,
            topic=cols.topic,
            leader_id=cols.leader_id,
            sim_time_s=f[:, 0].copy(),
            seq=n[:, 0].copy(),
            stamp_ns=n[:, 1].copy(),
            log_time_ns=n[:, 2].copy(),
            pose=f[:, 1:4].copy(),
            error=f[:, 4:7].copy(),
            reference=f[:, 7:11].copy(),
            leader_seq=n[:, 3].copy(),
            leader_stamp_ns=n[:, 4].copy(),
            modes=cols.modes,
            leaders=cols.leaders,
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
