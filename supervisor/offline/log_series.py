"""A recording read into ``supervisor.offline.series`` arrays, for every analysis.

Reads any formation recording (simulated or live). Robot states are parsed with the fast
JSON parser straight into columns, along field names taken from the ``RobotState`` model
(``loaded_state_paths`` says which, ``NOT_LOADED`` which not); every message's MCAP times
and sequence go into per-topic columns. A file cut short is read up to its last complete
chunk, and the result says so. Several recordings of one run (a recorder per host) are
read as one, their messages merged by log time (``bus.recording.merge.LogSet``).
"""

from __future__ import annotations

import math
import types
from array import array
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from operator import itemgetter
from pathlib import Path
from typing import Any, Union, get_args, get_origin

import numpy as np
import pydantic_core
from pydantic import BaseModel

from bus.keys import KeyInfo, parse_key
from bus.messages import FormationCommand, RobotState, StartMessage
from bus.recording import LoggedMessage, LogReader
from bus.recording.merge import LogSet
from robots.errors import FormationError
from supervisor.offline.series import LoadedLog, RobotSeries, TopicSeries, fill_true_errors

__all__ = ["NOT_LOADED", "FieldPath", "load_series", "loaded_state_paths", "model_leaf_paths"]

FieldPath = tuple[str, ...]
"""A field of a message, as the names from the top model down to the leaf."""


def _nested_model(annotation: Any) -> type[BaseModel] | None:
    """The model a field holds (itself, or in ``Model | None``), or None for a leaf."""
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return annotation
    if get_origin(annotation) in (Union, types.UnionType):
        options = [a for a in get_args(annotation) if a is not type(None)]
        if len(options) == 1:
            return _nested_model(options[0])
    return None


def model_leaf_paths(model: type[BaseModel]) -> list[FieldPath]:
    """Every leaf field of ``model`` in declaration order, descending into fields whose
    type is a model (or a model or None)."""
    paths: list[FieldPath] = []
    for name, info in model.model_fields.items():
        nested = _nested_model(info.annotation)
        if nested is None:
            paths.append((name,))
        else:
            paths.extend((name, *leaf) for leaf in model_leaf_paths(nested))
    return paths


def _fields_of(name: str) -> tuple[str, ...]:
    """The field names of the model ``RobotState.<name>`` holds, in declaration order."""
    model = _nested_model(RobotState.model_fields[name].annotation)
    if model is None:
        raise TypeError(f"RobotState.{name}: expected a field holding a model")
    return tuple(model.model_fields)


# Where each RobotState field goes. Float columns, one row per state: sim_time_s, then
# pose, error and reference in the order their models declare (RobotSeries.pose,
# .error, .reference); error and reference may be null (NaN). Integer columns: seq,
# stamp_ns, the MCAP log time, then the leader's seq and stamp_ns (-1 when null).
# Text: mode and the leader's id ("" when null). robot_id names the series.
_POSE = _fields_of("pose")
_ERROR = _fields_of("error")
_REFERENCE = _fields_of("reference")
_LEADER_ID = "id"
_LEADER_INTS = ("seq", "stamp_ns")  # RobotSeries.leader_seq, .leader_stamp_ns
NOT_LOADED = ("twist", "wheels", "saturated", "rejected_messages")
"""RobotState fields the series do not hold (every leaf beneath them)."""


def loaded_state_paths() -> list[FieldPath]:
    """Every RobotState field the series hold, by path."""
    return [("robot_id",), ("seq",), ("stamp_ns",), ("sim_time_s",), ("mode",),
            *[("pose", n) for n in _POSE], *[("error", n) for n in _ERROR],
            *[("reference", n) for n in _REFERENCE], ("leader", _LEADER_ID),
            *[("leader", n) for n in _LEADER_INTS]]


_get_pose = itemgetter(*_POSE)
_get_error = itemgetter(*_ERROR)
_get_reference = itemgetter(*_REFERENCE)
_get_leader_ints = itemgetter(*_LEADER_INTS)
_NAN_ERROR = (math.nan,) * len(_ERROR)
_NAN_REFERENCE = (math.nan,) * len(_REFERENCE)
_NO_LEADER_INTS = (-1,) * len(_LEADER_INTS)
_FLOATS = 1 + len(_POSE) + len(_ERROR) + len(_REFERENCE)
_INTS = 3 + len(_LEADER_INTS)
_I64 = 2**63
_ROW_ERRORS = (ValueError, KeyError, TypeError, OverflowError, RecursionError)
"""What parsing a hostile state payload raises (RecursionError: nested thousands deep)."""
_PROGRESS_EVERY = 50_000


def _int(value: object) -> int:
    """An integer in [0, 2**63) from decoded JSON, or ValueError."""
    if type(value) is not int or not 0 <= value < _I64:
        raise ValueError(f"expected an integer in [0, 2**63), got {value!r}")
    return value


def _floats(values: tuple[Any, ...]) -> tuple[float, ...]:
    return tuple(map(float, values))


@dataclass(frozen=True)
class _StateRow:
    floats: tuple[float, ...]
    ints: tuple[int, ...]
    mode: str
    leader: str


def _state_row(data: bytes, robot_id: str, log_time_ns: int) -> _StateRow:
    """One state's columns; raises one of ``_ROW_ERRORS`` for a state that is not one."""
    d = pydantic_core.from_json(data)  # json.loads, ~3x faster
    if d["robot_id"] != robot_id:
        raise ValueError("a state on another robot's key")
    err, ref, lead = d.get("error"), d.get("reference"), d.get("leader")
    head = (float(d["sim_time_s"]), *_floats(_get_pose(d["pose"])))
    error = _NAN_ERROR if err is None else _floats(_get_error(err))
    reference = _NAN_REFERENCE if ref is None else _floats(_get_reference(ref))
    # One sum finds any NaN or infinity among the values that are present.
    present = head + (error if err is not None else ()) + (reference if ref is not None else ())
    if not math.isfinite(sum(present)):
        raise ValueError("non-finite number")
    leader_ints = _NO_LEADER_INTS if lead is None else tuple(map(_int, _get_leader_ints(lead)))
    return _StateRow(
        floats=head + error + reference,
        ints=(_int(d["seq"]), _int(d["stamp_ns"]), log_time_ns, *leader_ints),
        mode=str(d["mode"]),
        leader="" if lead is None else str(lead[_LEADER_ID]),
    )


@dataclass
class _StateColumns:
    """One robot's states as flat typed buffers: one ``extend`` per state, turned into
    numpy arrays without copying at the end (far cheaper than lists of lists)."""

    topic: str
    floats: array[float] = field(default_factory=lambda: array("d"))
    ints: array[int] = field(default_factory=lambda: array("q"))
    modes: list[str] = field(default_factory=list)
    leaders: list[str] = field(default_factory=list)
    leader_id: str | None = None

    def append(self, row: _StateRow) -> None:
        self.floats.extend(row.floats)
        self.ints.extend(row.ints)
        self.modes.append(row.mode)
        self.leaders.append(row.leader)
        if row.leader:
            self.leader_id = row.leader

    def series(self, robot_id: str) -> RobotSeries:
        f = np.frombuffer(self.floats, dtype=np.float64).reshape(-1, _FLOATS)
        n = np.frombuffer(self.ints, dtype=np.int64).reshape(-1, _INTS)
        pose_end = 1 + len(_POSE)
        error_end = pose_end + len(_ERROR)
        return RobotSeries(
            robot_id=robot_id,
            topic=self.topic,
            leader_id=self.leader_id,
            sim_time_s=f[:, 0].copy(),
            seq=n[:, 0].copy(),
            stamp_ns=n[:, 1].copy(),
            log_time_ns=n[:, 2].copy(),
            pose=f[:, 1:pose_end].copy(),
            error=f[:, pose_end:error_end].copy(),
            reference=f[:, error_end:].copy(),
            leader_seq=n[:, 3].copy(),
            leader_stamp_ns=n[:, 4].copy(),
            modes=self.modes,
            leaders=self.leaders,
        )


@dataclass
class _TopicColumns:
    """Every message's MCAP log time, publish time and sequence on one (topic, schema)."""

    log_time_ns: list[int] = field(default_factory=list)
    publish_time_ns: list[int] = field(default_factory=list)
    sequence: list[int] = field(default_factory=list)

    def append(self, msg: LoggedMessage) -> None:
        self.log_time_ns.append(msg.log_time_ns)
        self.publish_time_ns.append(msg.publish_time_ns)
        self.sequence.append(msg.sequence)

    def series(self, topic: str, schema_name: str) -> TopicSeries:
        return TopicSeries(topic, schema_name, np.asarray(self.log_time_ns, dtype=np.int64),
                           np.asarray(self.publish_time_ns, dtype=np.int64),
                           np.asarray(self.sequence, dtype=np.int64))


class _Loader:
    """What ``load_series`` gathers, one message at a time."""

    def __init__(self, progress: Callable[[int], None] | None) -> None:
        self.robots: dict[str, _StateColumns] = {}
        self.topics: dict[tuple[str, str], _TopicColumns] = {}
        self.commands: list[FormationCommand] = []
        self.start: StartMessage | None = None
        self.count = 0
        self.invalid = 0
        self.raw = 0
        self._keys: dict[str, KeyInfo | None] = {}
        self._progress = progress

    def add(self, msg: LoggedMessage) -> None:
        self.count += 1
        if self._progress is not None and self.count % _PROGRESS_EVERY == 0:
            self._progress(self.count)
        if not (msg.log_time_ns < _I64 and msg.publish_time_ns < _I64):
            self.invalid += 1  # valid MCAP (uint64) but past any clock this project writes
            return
        if msg.raw:  # the raw channel: bytes of any topic, not one message kind
            self.invalid += 1
            self.raw += 1
            return
        columns = self.topics.get((msg.topic, msg.schema_name))
        if columns is None:
            columns = self.topics[(msg.topic, msg.schema_name)] = _TopicColumns()
        columns.append(msg)
        if not msg.schema_name:  # bytes the recorder kept raw because they did not validate
            self.invalid += 1
            return
        info = self._key(msg.topic)
        if info is None:
            return
        if info.kind in ("command", "start"):
            self._add_control(msg)
        elif info.kind == "state" and info.name is not None:
            self._add_state(msg, info.name)

    def _key(self, topic: str) -> KeyInfo | None:
        if topic in self._keys:
            return self._keys[topic]
        info = self._keys[topic] = parse_key(topic)
        return info

    def _add_control(self, msg: LoggedMessage) -> None:
        try:
            decoded = msg.decoded()
        except FormationError:
            self.invalid += 1
            return
        if isinstance(decoded, FormationCommand):
            self.commands.append(decoded)
        elif isinstance(decoded, StartMessage) and self.start is None:
            self.start = decoded

    def _add_state(self, msg: LoggedMessage, robot_id: str) -> None:
        try:
            row = _state_row(msg.data, robot_id, msg.log_time_ns)
        except _ROW_ERRORS:
            self.invalid += 1
            return
        columns = self.robots.get(robot_id)
        if columns is None:
            columns = self.robots[robot_id] = _StateColumns(msg.topic)
        columns.append(row)


def load_series(
    path: str | Path | Sequence[str | Path], progress: Callable[[int], None] | None = None
) -> LoadedLog:
    """Read every robot state of the recording at ``path`` (or of the recordings of one
    run, merged by log time) into per-robot arrays.

    ``progress(count)`` is called every 50,000 messages read.
    """
    reader: LogReader | LogSet
    if isinstance(path, str | Path):
        reader = LogReader(path)
    elif len(path) == 1:
        reader = LogReader(path[0])
    else:
        reader = LogSet(path)
    loader = _Loader(progress)
    # Columns go by topic and schema: a set's messages need not be given its channel ids.
    messages = (reader.messages() if isinstance(reader, LogReader)
                else (m for _, m in reader.merged()))
    for msg in messages:
        loader.add(msg)
    reader.check_not_refused()
    robots = {rid: columns.series(rid) for rid, columns in loader.robots.items()}
    stored = reader.scenario()
    if stored is not None:
        fill_true_errors(robots, stored[1])
    return LoadedLog(
        robots=robots,
        topics={topic: columns.series(topic, schema)
                for (topic, schema), columns in loader.topics.items() if schema},
        commands=loader.commands,
        start=loader.start,
        scenario=None if stored is None else stored[1],
        fleet=None if stored is None else stored[0],
        message_count=loader.count,
        invalid_messages=loader.invalid,
        raw_messages=loader.raw,
        truncated=reader.truncated,
        problem=reader.problem,
    )
