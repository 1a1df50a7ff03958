"""``formation info``: what a recording holds (times, channels, scenario, robots) and whether
it is whole, like ``ros2 bag info``.

A complete file is described from its summary section, after checks that the summary is
the one this file ends with (footer, summary CRC, every chunk index pointing at a chunk).
Anything else (no summary, a file cut short, a check that fails) is read front to back
with ``bus.recording.LogReader``, which keeps every complete chunk; the report then says
how the read ended. ``full_scan=True`` reads front to back even when a summary is there.
"""

from __future__ import annotations

import json
import struct
import sys
import zlib
from collections.abc import Mapping
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import IO, Literal

from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.records import Channel, Header, Schema
from pydantic import BaseModel, ConfigDict

from bus.keys import parse_key
from bus.messages import ScenarioMessage, decode
from bus.recording import SCENARIO_METADATA, LoggedMessage, LogReader
from robots.errors import FormationError, LogError
from robots.scenario import Scenario
from supervisor.offline.progress import Progress

__all__ = [
    "INVALID_METADATA_KEY",
    "MCAP_MAGIC",
    "WALL_CLOCK_MIN_NS",
    "ChannelInfo",
    "ChannelResolver",
    "LogInfo",
    "LogStatus",
    "RobotInfo",
    "ScanProgress",
    "check_log_start",
    "log_info",
    "read_status",
    "run_info",
]

MCAP_MAGIC = b"\x89MCAP0\r\n"
WALL_CLOCK_MIN_NS = 10**18
"""Log times from 1e9 s after the Unix epoch (2001-09-09) on are wall-clock times; earlier
ones are a simulated clock whose epoch is 0 (``formation simulate``)."""
INVALID_METADATA_KEY = "formation.invalid"
"""Channel metadata key marking bytes kept raw because they were not a valid message."""

LogStatus = Literal["complete", "truncated", "corrupt"]
"""``complete``: read to its footer. ``truncated``: the file ends before its footer (a
writer that was killed). ``corrupt``: the file has its end, but the read stopped earlier
at bytes that do not parse."""

ScenarioSource = Literal["metadata", "message"]

_MAX_HEADER_BYTES = 1 << 20
_FOOTER_BYTES = 1 + 8 + 8 + 8 + 4  # opcode, length, summary_start, summary_offset_start, crc
_FOOTER_LENGTH = 8 + 8 + 4
_PROGRESS_EVERY = 1000


class ChannelInfo(BaseModel):
    """One channel and how many of its messages the file holds."""

    model_config = ConfigDict(frozen=True)

    id: int
    topic: str
    schema_name: str
    """Empty for a channel without a schema."""
    message_encoding: str
    metadata: dict[str, str]
    message_count: int
    rate_msg_per_s: float | None
    """``message_count`` over the log's duration; None for a log shorter than a nanosecond."""
    invalid: bool
    """Bytes kept raw because they were not a valid message (no schema, marked in metadata)."""


class RobotInfo(BaseModel):
    """A robot of the scenario and the robot it follows (None for a robot with no leader,
    or when the log holds no scenario and robots come from the state topics)."""

    model_config = ConfigDict(frozen=True)

    id: str
    leader: str | None


class LogInfo(BaseModel):
    """Everything ``formation info`` reports about one recording.

    Counts and times are of the messages that could be read: all of them for a complete
    file, those of the complete chunks for a file cut short or corrupt.
    """

    model_config = ConfigDict(frozen=True)

    path: str
    size_bytes: int
    profile: str | None
    """From the file's header; None when the file ends inside it."""
    library: str | None
    status: LogStatus
    problem: str | None
    """What stopped the read, for a file that is not complete."""
    read_from: Literal["summary", "scan"]
    message_count: int
    invalid_message_count: int
    clock: Literal["wall", "simulated"] | None
    """None for a log with no messages."""
    start_ns: int | None
    """Earliest log time, ns since the clock's epoch."""
    end_ns: int | None
    duration_s: float | None
    start_utc: str | None
    """ISO 8601 UTC of ``start_ns`` for a wall-clock log, else None."""
    end_utc: str | None
    channels: list[ChannelInfo]
    metadata: list[str]
    """Names of the metadata records."""
    scenario_name: str | None
    scenario_source: ScenarioSource | None
    fleet: str | None
    robots: list[RobotInfo]
    notes: list[str]
    """Anything odd found on the way (a scenario that does not validate, ...)."""


def check_log_start(path: Path) -> Header | None:
    """The header record of the MCAP file at ``path``; None when the file ends inside it.

    Raises ``LogError`` naming the file when it is not the start of an MCAP file: a missing
    path, a directory, an empty file, no MCAP magic, or bytes after the magic that are not
    a header record.
    """
    if not path.exists():
        raise LogError(f"{path}: no such file")
    if not path.is_file():
        raise LogError(f"{path}: not a regular file")
    try:
        with path.open("rb") as f:
            head = f.read(len(MCAP_MAGIC) + 9 + _MAX_HEADER_BYTES)
    except OSError as exc:
        raise LogError(f"{path}: cannot read: {exc.strerror or exc}") from None
    if not head:
        raise LogError(f"{path}: empty file (0 bytes), not an MCAP recording")
    magic, rest = head[: len(MCAP_MAGIC)], head[len(MCAP_MAGIC):]
    if magic != MCAP_MAGIC:
        if MCAP_MAGIC.startswith(magic):
            raise LogError(f"{path}: cut short inside the MCAP magic ({len(head)} bytes), "
                           "nothing to read")
        raise LogError(f"{path}: not an MCAP file (expected the MCAP magic, got {magic!r})")
    return _parse_header(path, rest)


def _parse_header(path: Path, rest: bytes) -> Header | None:
    def garbage(what: str) -> LogError:
        return LogError(f"{path}: not an MCAP file: after the magic {what}")

    if not rest:
        return None
    if rest[0] != Opcode.HEADER:
        raise garbage(f"comes opcode 0x{rest[0]:02x}, expected a header record (0x01)")
    if len(rest) < 9:
        return None
    (length,) = struct.unpack_from("<Q", rest, 1)
    if not 8 <= length <= _MAX_HEADER_BYTES:
        raise garbage(f"a header record of {length} bytes, expected 8 to {_MAX_HEADER_BYTES}")
    body = rest[9 : 9 + length]
    strings: list[str] = []
    at = 0
    for name in ("profile", "library"):
        if len(body) < at + 4:
            return None
        (n,) = struct.unpack_from("<I", body, at)
        if at + 4 + n > length:
            raise garbage(f"a header whose {name} ({n} bytes) overruns the record")
        if len(body) < at + 4 + n:
            return None
        try:
            strings.append(body[at + 4 : at + 4 + n].decode("utf-8"))
        except UnicodeDecodeError:
            raise garbage(f"a header whose {name} is not UTF-8") from None
        at += 4 + n
    return Header(profile=strings[0], library=strings[1])


def read_status(path: Path, reader: LogReader) -> tuple[LogStatus, str | None]:
    """How ``reader``'s front-to-back read of ``path`` ended, and what stopped it.

    Call once ``reader.messages()`` has been consumed.
    """
    if not reader.truncated and reader.problem is None:
        return "complete", None
    detail = _plain_problem(reader.problem)
    if not _ends_with_magic(path):
        if not reader.truncated:
            return "truncated", "the file ends inside its closing magic (every record was read)"
        return "truncated", f"the file ends before its footer: {detail}"
    return "corrupt", f"unreadable data before the footer: {detail}"


def _plain_problem(problem: str | None) -> str:
    if problem is None or problem.startswith("EndOfFile") or problem.startswith(
        "error: unpack requires a buffer"
    ):
        return "the last record is cut off"
    return problem


def _ends_with_magic(path: Path) -> bool:
    try:
        with path.open("rb") as f:
            f.seek(0, 2)
            size = f.tell()
            if size < 2 * len(MCAP_MAGIC):
                return False
            f.seek(size - len(MCAP_MAGIC))
            return f.read() == MCAP_MAGIC
    except OSError:
        return False


class ChannelResolver:
    """The channel record a ``LoggedMessage`` of ``reader`` came on.

    ``LoggedMessage`` carries the topic and schema name, not the channel id; the pair
    names one channel in formation logs (raw invalid bytes share a topic with the valid
    messages but have no schema). Of several channels with the same pair, the latest
    seen wins. Call while iterating ``reader.messages()``.
    """

    def __init__(self, reader: LogReader) -> None:
        self._reader = reader
        self._cache: dict[tuple[str, str], Channel] = {}

    def __call__(self, message: LoggedMessage) -> Channel:
        key = (message.topic, message.schema_name)
        channel = self._cache.get(key)
        if channel is None:
            channel = self._find(key)
            self._cache[key] = channel
        return channel

    def _find(self, key: tuple[str, str]) -> Channel:
        for channel in reversed(list(self._reader.channels.values())):
            schema = self._reader.schemas.get(channel.schema_id)
            if (channel.topic, schema.name if schema is not None else "") == key:
                return channel
        raise LogError(f"{self._reader.path}: a message on {key[0]!r} has no channel record")


class ScanProgress:
    """A progress line for a front-to-back read: seconds of log time read, against the
    scenario's duration once its metadata record has been seen."""

    def __init__(self, label: str, reader: LogReader, *, enabled: bool = True) -> None:
        self._bar = Progress(label, unit=" s") if enabled else None
        self._reader = reader
        self._count = 0
        self._first_ns: int | None = None
        self._total_s: float | None = None

    def seen(self, log_time_ns: int) -> None:
        """Count one message read, logged at ``log_time_ns``."""
        self._count += 1
        if self._first_ns is None:
            self._first_ns = log_time_ns
        if self._bar is None or self._count % _PROGRESS_EVERY:
            return
        if self._total_s is None:
            self._total_s = _scenario_duration_s(self._reader.metadata)
        done_s = max(0.0, (log_time_ns - self._first_ns) / 1e9)
        total_s = max(done_s, self._total_s or 0.0)
        self._bar.update(done_s, total_s, f"{self._count:,} messages")

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()


def _scenario_duration_s(metadata: Mapping[str, Mapping[str, str]]) -> float | None:
    meta = metadata.get(SCENARIO_METADATA)
    if meta is None:
        return None
    try:
        value = json.loads(meta.get("scenario", ""))["duration_s"]
    except (ValueError, TypeError, KeyError):
        return None
    return float(value) if isinstance(value, int | float) else None


@dataclass
class _Contents:
    """What was read, before it is described: channels by id and their message counts."""

    header: Header | None
    status: LogStatus
    problem: str | None
    read_from: Literal["summary", "scan"]
    schemas: dict[int, Schema]
    channels: dict[int, Channel]
    counts: dict[int, int]
    start_ns: int | None
    end_ns: int | None
    metadata: dict[str, dict[str, str]]
    scenario_data: bytes | None
    """The first message on a scenario topic, if any."""
    notes: list[str] = field(default_factory=list)


def log_info(path: Path, *, full_scan: bool = False, progress: bool = False) -> LogInfo:
    """Describe the recording at ``path``; raises ``LogError`` if it is not one.

    ``progress`` shows a progress line on stderr during a long front-to-back read.
    """
    header = check_log_start(path)
    size = path.stat().st_size
    contents = None if full_scan else _from_summary(path, size, header)
    if contents is None:
        contents = _from_scan(path, header, progress=progress)
    return _describe(path, size, contents)


def _from_summary(path: Path, size: int, header: Header | None) -> _Contents | None:
    """The contents as the summary section states them, or None unless the file is whole
    and its summary belongs to it."""
    if header is None:
        return None
    try:
        with path.open("rb") as f:
            return _read_summary(f, size, header)
    except Exception:  # anything off in the summary means: read the whole file instead
        return None


def _read_summary(f: IO[bytes], size: int, header: Header) -> _Contents | None:
    tail_bytes = _FOOTER_BYTES + len(MCAP_MAGIC)
    if size < len(MCAP_MAGIC) + tail_bytes:
        return None
    footer_start = size - tail_bytes
    f.seek(footer_start)
    tail = f.read(tail_bytes)
    opcode, length, summary_start, _, summary_crc = struct.unpack_from("<BQQQI", tail)
    if tail[-len(MCAP_MAGIC):] != MCAP_MAGIC or opcode != Opcode.FOOTER or length != _FOOTER_LENGTH:
        return None
    if not len(MCAP_MAGIC) < summary_start <= footer_start:
        return None
    if summary_crc != 0:
        f.seek(summary_start)
        covered = f.read(footer_start + 1 + 8 + 8 + 8 - summary_start)
        if zlib.crc32(covered) != summary_crc:
            return None
    f.seek(0)
    reader = make_reader(f)
    summary = reader.get_summary()
    if summary is None or summary.statistics is None:
        return None
    stats = summary.statistics
    for index in summary.chunk_indexes:
        if index.chunk_start_offset + index.chunk_length > summary_start:
            return None
        f.seek(index.chunk_start_offset)
        chunk_head = f.read(9)
        if len(chunk_head) < 9 or chunk_head[0] != Opcode.CHUNK:
            return None
        if struct.unpack_from("<Q", chunk_head, 1)[0] != index.chunk_length - 9:
            return None
    counts = {cid: int(n) for cid, n in stats.channel_message_counts.items()}
    if sum(counts.values()) != stats.message_count or not set(counts) <= set(summary.channels):
        return None
    records = list(reader.iter_metadata())
    if len(records) != stats.metadata_count:
        return None
    metadata = {m.name: dict(m.metadata) for m in records}
    scenario_data = None
    if SCENARIO_METADATA not in metadata:
        for cid, channel in sorted(summary.channels.items()):
            if counts.get(cid) and _is_scenario_topic(channel.topic):
                for _, _, message in reader.iter_messages(
                    topics=[channel.topic], log_time_order=False
                ):
                    scenario_data = bytes(message.data)
                    break
                break
    has_messages = stats.message_count > 0
    return _Contents(
        header=header, status="complete", problem=None, read_from="summary",
        schemas=dict(summary.schemas), channels=dict(summary.channels), counts=counts,
        start_ns=stats.message_start_time if has_messages else None,
        end_ns=stats.message_end_time if has_messages else None,
        metadata=metadata, scenario_data=scenario_data,
    )


def _from_scan(path: Path, header: Header | None, *, progress: bool) -> _Contents:
    reader = LogReader(path)
    channel_of = ChannelResolver(reader)
    bar = ScanProgress(f"reading {path}", reader, enabled=progress)
    counts: dict[int, int] = {}
    start_ns: int | None = None
    end_ns: int | None = None
    scenario_data: bytes | None = None
    try:
        for message in reader.messages():
            cid = channel_of(message).id
            count = counts.get(cid)
            if count is None:
                count = 0
                if scenario_data is None and _is_scenario_topic(message.topic):
                    scenario_data = message.data
            counts[cid] = count + 1
            t = message.log_time_ns
            start_ns = t if start_ns is None else min(start_ns, t)
            end_ns = t if end_ns is None else max(end_ns, t)
            bar.seen(t)
    finally:
        bar.close()
    status, problem = read_status(path, reader)
    return _Contents(
        header=header, status=status, problem=problem, read_from="scan",
        schemas=dict(reader.schemas), channels=dict(reader.channels), counts=counts,
        start_ns=start_ns, end_ns=end_ns, metadata=dict(reader.metadata),
        scenario_data=scenario_data,
    )


def _is_scenario_topic(topic: str) -> bool:
    key = parse_key(topic)
    return key is not None and key.kind == "scenario"


def _scenario_of(contents: _Contents) -> tuple[str, Scenario, ScenarioSource] | None:
    meta = contents.metadata.get(SCENARIO_METADATA)
    if meta is not None:
        try:
            return meta["fleet"], Scenario.model_validate_json(meta["scenario"]), "metadata"
        except (KeyError, ValueError) as exc:
            first = str(exc).splitlines()[0]
            contents.notes.append(f"the {SCENARIO_METADATA} metadata does not validate: {first}")
    if contents.scenario_data is not None:
        try:
            message = decode(ScenarioMessage, contents.scenario_data)
        except FormationError as exc:
            contents.notes.append(f"the scenario message does not validate: {exc}")
        else:
            return message.fleet, message.scenario, "message"
    return None


def _describe(path: Path, size: int, contents: _Contents) -> LogInfo:
    start, end = contents.start_ns, contents.end_ns
    duration_s = None if start is None or end is None else (end - start) / 1e9
    clock: Literal["wall", "simulated"] | None = None
    if start is not None:
        clock = "wall" if start >= WALL_CLOCK_MIN_NS else "simulated"
    channels = []
    for cid, channel in contents.channels.items():
        schema = contents.schemas.get(channel.schema_id) if channel.schema_id else None
        count = contents.counts.get(cid, 0)
        channels.append(ChannelInfo(
            id=cid, topic=channel.topic, schema_name=schema.name if schema else "",
            message_encoding=channel.message_encoding, metadata=dict(channel.metadata),
            message_count=count,
            rate_msg_per_s=count / duration_s if duration_s else None,
            invalid=channel.schema_id == 0
            and channel.metadata.get(INVALID_METADATA_KEY) == "true",
        ))
    channels.sort(key=lambda c: (c.topic, c.id))
    scenario = _scenario_of(contents)
    if scenario is not None:
        fleet: str | None = scenario[0]
        robots = [RobotInfo(id=r.id, leader=r.leader) for r in scenario[1].robots]
    else:
        keys = [parse_key(c.topic) for c in channels if c.message_count]
        fleets = sorted({k.fleet for k in keys if k is not None})
        fleet = fleets[0] if len(fleets) == 1 else None
        robots = [RobotInfo(id=name, leader=None) for name in sorted(
            {k.name for k in keys if k is not None and k.kind == "state" and k.name}
        )]
        if channels:
            contents.notes.append("no scenario in the log: robots are those with state "
                                  "messages, their leaders unknown")
    header = contents.header
    wall = clock == "wall"
    return LogInfo(
        path=str(path), size_bytes=size,
        profile=header.profile if header else None,
        library=header.library if header else None,
        status=contents.status, problem=contents.problem, read_from=contents.read_from,
        message_count=sum(c.message_count for c in channels),
        invalid_message_count=sum(c.message_count for c in channels if c.invalid),
        clock=clock, start_ns=start, end_ns=end, duration_s=duration_s,
        start_utc=_utc(start) if wall and start is not None else None,
        end_utc=_utc(end) if wall and end is not None else None,
        channels=channels, metadata=sorted(contents.metadata),
        scenario_name=scenario[1].name if scenario else None,
        scenario_source=scenario[2] if scenario else None,
        fleet=fleet, robots=robots, notes=contents.notes,
    )


def _utc(ns: int) -> str:
    seconds, rest_ns = divmod(ns, 10**9)
    moment = datetime.fromtimestamp(seconds, UTC).replace(microsecond=rest_ns // 1000)
    return moment.isoformat(timespec="microseconds").replace("+00:00", "Z")


def _size(size_bytes: int) -> str:
    if size_bytes < 1024:
        return f"{size_bytes} B"
    value, unit = size_bytes / 1024.0, "KiB"
    for bigger in ("MiB", "GiB"):
        if value < 1024.0:
            break
        value, unit = value / 1024.0, bigger
    return f"{value:.1f} {unit} ({size_bytes:,} B)"


def _time(ns: int | None, utc: str | None) -> str:
    if ns is None:
        return "-"
    if utc is not None:
        return f"{utc} ({ns / 1e9:.6f} s since the Unix epoch)"
    return f"{ns / 1e9:.6f} s (simulated clock)"


def _print_text(info: LogInfo, out: IO[str]) -> None:
    def line(label: str, value: object) -> None:
        print(f"{label + ':':<15}{value}", file=out)

    line("Path", info.path)
    line("Size", _size(info.size_bytes))
    if info.status == "complete":
        how = "from its summary" if info.read_from == "summary" else "read front to back"
        line("Status", f"complete ({how})")
    else:
        line("Status", f"{info.status}: {info.problem}")
        line("Recovered", f"{info.message_count:,} complete messages")
    line("Duration", "-" if info.duration_s is None else f"{info.duration_s:.6f} s")
    line("Start", _time(info.start_ns, info.start_utc))
    line("End", _time(info.end_ns, info.end_utc))
    line("Messages", f"{info.message_count:,} ({info.invalid_message_count:,} kept raw as invalid)")
    if info.scenario_name is not None:
        line("Scenario", f"{info.scenario_name} (fleet {info.fleet}, from its "
                         f"{info.scenario_source})")
    else:
        line("Scenario", f"none found (fleet {info.fleet or 'unknown'})")
    line("Robots", len(info.robots))
    width = max((len(r.id) for r in info.robots), default=0)
    for robot in info.robots:
        role = f"follows {robot.leader}" if robot.leader else "no leader"
        if info.scenario_source is None:
            role = "leader unknown"
        print(f"  {robot.id:<{width}}  {role}", file=out)
    line("Metadata", ", ".join(info.metadata) or "none")
    line("Channels", len(info.channels))
    if info.channels:
        tw = max(len(c.topic) for c in info.channels)
        sw = max(len(c.schema_name or "-") for c in info.channels)
        ew = max(len(c.message_encoding) for c in info.channels)
        for c in info.channels:
            rate = "-" if c.rate_msg_per_s is None else f"{c.rate_msg_per_s:.2f}"
            flag = "  (invalid, kept raw)" if c.invalid else ""
            print(f"  {c.topic:<{tw}}  {c.schema_name or '-':<{sw}}  {c.message_encoding:<{ew}}"
                  f"  {c.message_count:>9,} msgs  {rate:>9} msg/s{flag}", file=out)
    for note in info.notes:
        print(f"note: {note}", file=out)


def run_info(path: Path, *, as_json: bool = False, full_scan: bool = False) -> int:
    """Print what the recording at ``path`` holds; ``as_json`` prints the ``LogInfo`` as
    JSON instead. A file cut short is reported, not an error (exit status 0)."""
    info = log_info(path, full_scan=full_scan, progress=True)
    if as_json:
        print(info.model_dump_json(indent=2))
    else:
        _print_text(info, sys.stdout)
    return 0
