"""``formation info``: what a recording holds (times, channels, scenario, robots) and whether
it is whole, like ``ros2 bag info``.

A complete file is described from its summary section, after checks that the summary is
the one this file ends with (``bus.recording.trusted_summary``: footer, summary CRC, every
chunk index pointing at a chunk) and that every chunk still matches its CRC
(``bus.recording.chunk_crcs_match``, skipped above a size budget; a mismatch means a
scan).
Anything else (no summary, a file cut short, a check that fails) is read front to back
with ``bus.recording.LogReader``, which keeps every complete chunk; the report then says
how the read ended. ``full_scan=True`` reads front to back even when a summary is there.

Several recordings of one run (a recorder per host) are described as one
(``log_set_info``): each file as above, then their channels, counts and times combined,
with each file's host and clock (its ``formation.clock`` record).
"""

from __future__ import annotations

import io
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, fields
from datetime import UTC, datetime
from pathlib import Path
from typing import IO, Literal

from mcap.data_stream import ReadDataStream
from mcap.records import Channel, Chunk, Header, Message, Schema
from pydantic import BaseModel, ConfigDict

from bus.keys import parse_key
from bus.messages import ScenarioMessage, decode
from bus.recording import (
    INVALID_METADATA_KEY,
    MCAP_READ_ERRORS,
    RECORD_PREFIX_BYTES,
    RECORDER_METADATA,
    SCENARIO_METADATA,
    LogReader,
    LogStatus,
    RecorderCounts,
    TrustedSummary,
    check_log_start,
    chunk_crcs_match,
    chunk_records,
    is_raw_channel,
    trusted_summary,
)
from bus.recording.clock import CLOCK_METADATA
from bus.recording.merge import MergeError
from robots.errors import FormationError
from robots.scenario import Scenario
from supervisor.offline.progress import ScanProgress

__all__ = [
    "WALL_CLOCK_MIN_NS",
    "ChannelInfo",
    "FileClock",
    "LogInfo",
    "LogSetInfo",
    "RobotInfo",
    "log_info",
    "log_set_info",
    "run_info",
]

WALL_CLOCK_MIN_NS = 10**18
"""Log times from 1e9 s after the Unix epoch (2001-09-09) on are wall-clock times; earlier
ones are a simulated clock whose epoch is 0 (``formation simulate``)."""

ScenarioSource = Literal["metadata", "message"]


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
    raw: bool = False
    """The raw channel (``bus.recording.raw``): messages of any topic, each in an envelope
    with the topic it came on (``invalid`` too)."""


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
    chunks_checked: bool = True
    """Every chunk was decompressed and its CRC checked (always by a scan; from the
    summary unless the chunks are larger than ``CHUNK_CHECK_BUDGET_BYTES``)."""
    skipped_bytes: int = 0
    """Bytes of damage a scan read past (every chunk after them that checks out is
    counted)."""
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
    recorder: RecorderCounts | None = None
    """What the recorder received, kept (raw or not) and dropped, from its metadata
    record; None for a file without one (cut short, or not written by a recorder)."""
    scenario_name: str | None
    scenario_source: ScenarioSource | None
    fleet: str | None
    robots: list[RobotInfo]
    notes: list[str]
    """Anything odd found on the way (a scenario that does not validate, ...)."""


class FileClock(BaseModel):
    """One file of a set: its host and clock as its ``formation.clock`` record notes them
    (empty strings for a file without one), and what it holds."""

    model_config = ConfigDict(frozen=True)

    path: str
    host: str
    hostname: str
    clock_synchronised: str
    """``yes``, ``no`` or ``unknown``, as the kernel said when the recorder started."""
    clock_max_error_us: str
    wall_ns_at_start: str
    monotonic_ns_at_start: str


class LogSetInfo(BaseModel):
    """What ``formation info`` reports about the recordings of one run (a recorder per
    host), described as one: ``files`` as each alone; the rest combined (channels of the
    same topic, schema and encoding counted as one, times spanning every file, the
    recorders' counts summed)."""

    model_config = ConfigDict(frozen=True)

    paths: list[str]
    size_bytes: int
    status: LogStatus
    """The worst of the files' (``corrupt`` over ``truncated`` over ``complete``)."""
    message_count: int
    invalid_message_count: int
    clock: Literal["wall", "simulated"] | None
    start_ns: int | None
    end_ns: int | None
    duration_s: float | None
    start_utc: str | None
    end_utc: str | None
    channels: list[ChannelInfo]
    """Combined: ``id`` is the channel's rank in topic order."""
    recorder: RecorderCounts | None
    scenario_name: str | None
    scenario_source: ScenarioSource | None
    fleet: str | None
    robots: list[RobotInfo]
    clocks: list[FileClock]
    files: list[LogInfo]
    notes: list[str]


@dataclass
class _Contents:
    """What was read, before it is described: channels by id and their message counts."""

    header: Header | None
    status: LogStatus
    problem: str | None
    read_from: Literal["summary", "scan"]
    chunks_checked: bool
    chunk_damage: bool
    skipped_bytes: int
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
    return _info_and_metadata(path, full_scan=full_scan, progress=progress)[0]


def _info_and_metadata(path: Path, *, full_scan: bool, progress: bool
                       ) -> tuple[LogInfo, dict[str, dict[str, str]]]:
    header = check_log_start(path)
    size = path.stat().st_size
    contents = None if full_scan else _from_summary(path, size, header)
    if contents is None or contents.chunk_damage:
        scanned = _from_scan(path, header, progress=progress)
        if contents is not None:
            scanned.notes.append("a chunk does not match its CRC although the summary is "
                                 "whole: the file was read front to back")
        contents = scanned
    return _describe(path, size, contents), contents.metadata


def _from_summary(path: Path, size: int, header: Header | None) -> _Contents | None:
    """The contents as the summary section states them, or None unless the file is whole
    and its summary belongs to it (``bus.recording.trusted_summary``)."""
    if header is None:
        return None
    try:
        with path.open("rb") as f:
            trusted = trusted_summary(f, size)
            if trusted is None:
                return None
            contents = _summary_contents(trusted, header, f)
            crcs = chunk_crcs_match(trusted, f)
            contents.chunks_checked = crcs is not None
            contents.chunk_damage = crcs is False
            return contents
    except MCAP_READ_ERRORS:  # a scenario message that does not read: read the whole file
        return None


def _summary_contents(trusted: TrustedSummary, header: Header, f: IO[bytes]) -> _Contents:
    summary, stats = trusted.summary, trusted.statistics
    counts = {cid: int(n) for cid, n in stats.channel_message_counts.items()}
    metadata = {m.name: dict(m.metadata) for m in trusted.metadata}
    scenario_data = None
    if SCENARIO_METADATA not in metadata:
        scenario_data = _first_scenario_message(trusted, f, counts)
    has_messages = stats.message_count > 0
    return _Contents(
        header=header, status="complete", problem=None, read_from="summary",
        chunks_checked=False, chunk_damage=False, skipped_bytes=0,
        schemas=dict(summary.schemas), channels=dict(summary.channels), counts=counts,
        start_ns=stats.message_start_time if has_messages else None,
        end_ns=stats.message_end_time if has_messages else None,
        metadata=metadata, scenario_data=scenario_data,
    )


def _first_scenario_message(
    trusted: TrustedSummary, f: IO[bytes], counts: dict[int, int]
) -> bytes | None:
    """The first message of the first scenario channel that has messages, found by the
    chunk indexes (each chunk inflated within its bound, ``bus.recording.chunks``)."""
    for cid, channel in sorted(trusted.summary.channels.items()):
        if counts.get(cid) and _is_scenario_topic(channel.topic):
            return _first_message_on(trusted, f, cid)
    return None


def _first_message_on(trusted: TrustedSummary, f: IO[bytes], channel_id: int) -> bytes | None:
    indexes = sorted(trusted.summary.chunk_indexes, key=lambda i: i.chunk_start_offset)
    for index in indexes:
        if index.message_index_offsets and channel_id not in index.message_index_offsets:
            continue
        f.seek(index.chunk_start_offset + RECORD_PREFIX_BYTES)
        body = f.read(index.chunk_length - RECORD_PREFIX_BYTES)
        for record in chunk_records(Chunk.read(ReadDataStream(io.BytesIO(body)))):
            if isinstance(record, Message) and record.channel_id == channel_id:
                return bytes(record.data)
    return None


def _from_scan(path: Path, header: Header | None, *, progress: bool) -> _Contents:
    reader = LogReader(path, skip_damage=True)
    counts: dict[int, int] = {}
    start_ns: int | None = None
    end_ns: int | None = None
    scenario_data: bytes | None = None
    with ScanProgress(f"reading {path}", reader, enabled=progress) as bar:
        for message in reader.messages():
            cid = message.channel_id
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
    status, problem = reader.status()
    return _Contents(
        header=header, status=status, problem=problem, read_from="scan",
        chunks_checked=True, chunk_damage=bool(reader.damage),
        skipped_bytes=sum(d.size for d in reader.damage),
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
            raw=is_raw_channel(channel.metadata),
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
        chunks_checked=contents.chunks_checked, skipped_bytes=contents.skipped_bytes,
        message_count=sum(c.message_count for c in channels),
        invalid_message_count=sum(c.message_count for c in channels if c.invalid),
        clock=clock, start_ns=start, end_ns=end, duration_s=duration_s,
        start_utc=_utc(start) if wall and start is not None else None,
        end_utc=_utc(end) if wall and end is not None else None,
        channels=channels, metadata=sorted(contents.metadata),
        recorder=(RecorderCounts.from_metadata(contents.metadata[RECORDER_METADATA])
                  if RECORDER_METADATA in contents.metadata else None),
        scenario_name=scenario[1].name if scenario else None,
        scenario_source=scenario[2] if scenario else None,
        fleet=fleet, robots=robots, notes=contents.notes,
    )


def _file_clock(path: Path, metadata: dict[str, dict[str, str]]) -> FileClock:
    clock = metadata.get(CLOCK_METADATA, {})
    return FileClock(path=str(path), **{f: clock.get(f, "") for f in FileClock.model_fields
                                       if f != "path"})


def _combined_channels(files: list[LogInfo], duration_s: float | None) -> list[ChannelInfo]:
    counts: dict[tuple[str, str, str, bool, bool], tuple[ChannelInfo, int]] = {}
    for info in files:
        for c in info.channels:
            key = (c.topic, c.schema_name, c.message_encoding, c.invalid, c.raw)
            first, n = counts.get(key, (c, 0))
            counts[key] = (first, n + c.message_count)
    return [first.model_copy(update={
                "id": rank, "message_count": n,
                "rate_msg_per_s": n / duration_s if duration_s else None})
            for rank, (_, (first, n)) in enumerate(sorted(counts.items()), start=1)]


def _summed(counts: list[RecorderCounts]) -> RecorderCounts | None:
    if not counts:
        return None
    return RecorderCounts(**{f.name: sum(getattr(c, f.name) for c in counts)
                             for f in fields(RecorderCounts)})


def log_set_info(paths: Sequence[Path], *, full_scan: bool = False,
                 progress: bool = False) -> LogSetInfo:
    """Describe the recordings of one run at ``paths`` as one; raises ``LogError`` naming
    one that is not a recording, and ``MergeError`` for the same file twice."""
    seen: dict[Path, Path] = {}
    for path in paths:
        check_log_start(path)
        real = path.resolve()
        if real in seen:
            raise MergeError(f"{path}: the same file as {seen[real]}; give each recording "
                             "once")
        seen[real] = path
    read = [_info_and_metadata(p, full_scan=full_scan, progress=progress) for p in paths]
    files = [info for info, _ in read]
    starts = [f.start_ns for f in files if f.start_ns is not None]
    ends = [f.end_ns for f in files if f.end_ns is not None]
    start, end = (min(starts), max(ends)) if starts and ends else (None, None)
    duration_s = None if start is None or end is None else (end - start) / 1e9
    clock: Literal["wall", "simulated"] | None = None
    if start is not None:
        clock = "wall" if start >= WALL_CLOCK_MIN_NS else "simulated"
    notes = [f"{f.path}: {note}" for f in files for note in f.notes]
    described = [f for f in files if f.scenario_name is not None]
    scenario = described[0] if described else None
    for other in described[1:]:
        if scenario is not None and (other.fleet, other.scenario_name) != (
                scenario.fleet, scenario.scenario_name):
            notes.append(f"{other.path} holds fleet {other.fleet!r}, scenario "
                         f"{other.scenario_name!r}, not that of {scenario.path}: not one run")
    robots = scenario.robots if scenario is not None else [
        RobotInfo(id=rid, leader=None)
        for rid in sorted({r.id for f in files for r in f.robots})]
    worst: LogStatus = "complete"
    for f in files:
        if f.status == "corrupt" or (f.status == "truncated" and worst == "complete"):
            worst = f.status
    channels = _combined_channels(files, duration_s)
    wall = clock == "wall"
    return LogSetInfo(
        paths=[str(p) for p in paths], size_bytes=sum(f.size_bytes for f in files),
        status=worst, message_count=sum(c.message_count for c in channels),
        invalid_message_count=sum(c.message_count for c in channels if c.invalid),
        clock=clock, start_ns=start, end_ns=end, duration_s=duration_s,
        start_utc=_utc(start) if wall and start is not None else None,
        end_utc=_utc(end) if wall and end is not None else None,
        channels=channels,
        recorder=_summed([f.recorder for f in files if f.recorder is not None]),
        scenario_name=scenario.scenario_name if scenario else None,
        scenario_source=scenario.scenario_source if scenario else None,
        fleet=scenario.fleet if scenario else None,
        robots=robots,
        clocks=[_file_clock(p, metadata) for p, (_, metadata) in zip(paths, read, strict=True)],
        files=files, notes=notes,
    )


def _recorder_line(counts: RecorderCounts) -> str:
    raw = f"{counts.invalid:,} invalid or off the contract"
    if counts.over_cap:
        raw += f", {counts.over_cap:,} past the channel cap"
    return (f"received {counts.received:,}, wrote {counts.written:,} ({raw}, kept raw), "
            f"dropped {counts.dropped:,} ({counts.dropped_bytes:,} B) with its queue full")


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


def _print_run(info: LogInfo | LogSetInfo, line: Callable[[str, object], None],
               out: IO[str]) -> None:
    """The lines a recording and a set of them share: its times, messages, scenario and
    robots."""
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


def _print_text(info: LogInfo, out: IO[str]) -> None:
    def line(label: str, value: object) -> None:
        print(f"{label + ':':<15}{value}", file=out)

    line("Path", info.path)
    line("Size", _size(info.size_bytes))
    if info.status == "complete":
        how = "read front to back"
        if info.read_from == "summary":
            how = ("from its summary, every chunk's CRC checked" if info.chunks_checked
                   else "from its summary; chunks too large to check here: --scan reads "
                        "every one")
        line("Status", f"complete ({how})")
    else:
        line("Status", f"{info.status}: {info.problem}")
        skipped = (f", {info.skipped_bytes:,} damaged bytes skipped"
                   if info.skipped_bytes and info.status == "corrupt" else "")
        line("Recovered", f"{info.message_count:,} complete messages{skipped} "
                          "(formation repair writes them to a valid file)")
    _print_run(info, line, out)
    if info.recorder is not None:
        line("Recorder", _recorder_line(info.recorder))
    line("Metadata", ", ".join(info.metadata) or "none")
    line("Channels", len(info.channels))
    if info.channels:
        tw = max(len(c.topic) for c in info.channels)
        sw = max(len(c.schema_name or "-") for c in info.channels)
        ew = max(len(c.message_encoding) for c in info.channels)
        for c in info.channels:
            rate = "-" if c.rate_msg_per_s is None else f"{c.rate_msg_per_s:.2f}"
            flag = ("  (kept raw, each with its topic)" if c.raw
                    else "  (invalid, kept raw)" if c.invalid else "")
            print(f"  {c.topic:<{tw}}  {c.schema_name or '-':<{sw}}  {c.message_encoding:<{ew}}"
                  f"  {c.message_count:>9,} msgs  {rate:>9} msg/s{flag}", file=out)
    for note in info.notes:
        print(f"note: {note}", file=out)


def _print_set_text(info: LogSetInfo, out: IO[str]) -> None:
    def line(label: str, value: object) -> None:
        print(f"{label + ':':<15}{value}", file=out)

    line("Files", f"{len(info.files)} recordings of one run, {_size(info.size_bytes)}")
    width = max(len(k.host or "-") for k in info.clocks)
    for f, k in zip(info.files, info.clocks, strict=True):
        status = f.status if f.status == "complete" else f"{f.status}: {f.problem}"
        clock = (f"host {k.host or '-':<{width}}  {k.hostname or '?'}, clock synchronised "
                 f"{k.clock_synchronised or '?'}"
                 + (f" (max error {int(k.clock_max_error_us) / 1e6:g} s)"
                    if k.clock_max_error_us.lstrip("-").isdigit() else ""))
        print(f"  {f.path}  {f.message_count:,} msgs  {status}  {clock}", file=out)
    line("Status", info.status)
    _print_run(info, line, out)
    if info.recorder is not None:
        line("Recorders", _recorder_line(info.recorder) + " (summed)")
    line("Channels", len(info.channels))
    if info.channels:
        tw = max(len(c.topic) for c in info.channels)
        sw = max(len(c.schema_name or "-") for c in info.channels)
        for c in info.channels:
            rate = "-" if c.rate_msg_per_s is None else f"{c.rate_msg_per_s:.2f}"
            print(f"  {c.topic:<{tw}}  {c.schema_name or '-':<{sw}}  {c.message_encoding}"
                  f"  {c.message_count:>9,} msgs  {rate:>9} msg/s", file=out)
    print("note: log times are each recorder's wall clock: across hosts they compare only "
          "as far as the clocks are synchronised", file=out)
    for note in info.notes:
        print(f"note: {note}", file=out)


def run_info(path: Path | Sequence[Path], *, as_json: bool = False,
             full_scan: bool = False) -> int:
    """Print what the recording at ``path`` holds (several: the recordings of one run,
    as one); ``as_json`` prints the ``LogInfo`` (``LogSetInfo``) as JSON instead. A file
    cut short is reported, not an error (exit status 0)."""
    if not isinstance(path, Path):
        set_info = log_set_info(path, full_scan=full_scan, progress=True)
        if as_json:
            print(set_info.model_dump_json(indent=2))
        else:
            _print_set_text(set_info, sys.stdout)
        return 0
    info = log_info(path, full_scan=full_scan, progress=True)
    if as_json:
        print(info.model_dump_json(indent=2))
    else:
        _print_text(info, sys.stdout)
    return 0
