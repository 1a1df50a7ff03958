"""Writing a formation recording: one channel per key of the fleet's contract, JSON
messages with jsonschema schemas generated from the pydantic models, one raw channel for
everything else (``bus.recording.raw``), zstd chunks, the scenario as metadata."""

from __future__ import annotations

import contextlib
import json
import tempfile
from collections.abc import Iterator
from dataclasses import asdict, dataclass, fields
from datetime import UTC, datetime
from pathlib import Path
from types import TracebackType
from typing import IO

from mcap.data_stream import RecordBuilder
from mcap.records import ChunkIndex
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import CompressionType, Writer
from pydantic import BaseModel

from bus.messages import schema_name
from bus.recording.raw import (
    INVALID_METADATA_KEY,
    RAW_ENCODING,
    RAW_ENVELOPE,
    RAW_ENVELOPE_KEY,
    RAW_TOPIC,
    wrap,
)
from robots.scenario import Scenario

__all__ = [
    "INVALID_METADATA_KEY", "PROFILE", "RAW_ENCODING", "RECORDER_METADATA", "SCENARIO_METADATA",
    "LogWriter", "RecorderCounts", "default_log_path"]

PROFILE = "formation"
"""The MCAP profile of every formation recording."""
SCENARIO_METADATA = "formation.scenario"
"""Name of the metadata record that holds the run's fleet and scenario."""
RECORDER_METADATA = "formation.recorder"
"""Name of the metadata record, written as the recorder finishes its file, that counts
what it received, wrote and dropped (``RecorderCounts``)."""


@dataclass(frozen=True)
class RecorderCounts:
    """What a recorder did with what reached it: messages received, written (``invalid``
    and ``over_cap`` of them on the raw channel) and dropped because its queue was full,
    with their bytes.

    ``invalid`` are bytes that are no valid message of their key's kind, or that came on
    a key outside the fleet's contract; ``over_cap`` are valid messages on a contract key
    that came after ``MAX_CONTRACT_CHANNELS`` keys already had a channel. A file written
    before ``over_cap`` was counted reads it as 0."""

    received: int
    written: int
    invalid: int
    dropped: int
    dropped_bytes: int
    over_cap: int = 0

    def as_metadata(self) -> dict[str, str]:
        return {k: str(v) for k, v in asdict(self).items()}

    @classmethod
    def from_metadata(cls, meta: dict[str, str]) -> RecorderCounts:
        """The counts of a metadata record (a missing or bad count reads as 0)."""
        def count(name: str) -> int:
            try:
                return max(0, int(meta.get(name, "0")))
            except ValueError:
                return 0

        return cls(**{f.name: count(f.name) for f in fields(cls)})


def default_log_path(fleet: str, kind: str = "") -> Path:
    """``logs/<fleet>[-kind]-<UTC timestamp>.mcap`` under the current directory."""
    stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%SZ")
    return Path("logs") / f"{fleet}{'-' + kind if kind else ''}-{stamp}.mcap"


_CHUNK_INDEX_SPOOL_BYTES = 32 * 1024
"""Encoded chunk indexes kept in memory before they spill to a temporary file."""


class _PackedChunkIndexes:
    """The chunk indexes a writer keeps for its summary, as their encoded records (about
    200 bytes a chunk) in a spool that spills to an unnamed temporary file past
    ``_CHUNK_INDEX_SPOOL_BYTES``, instead of one ``ChunkIndex`` object and dict each
    (about 1.5 KB): a recorder that flushes twice a second writes 120 chunks a minute for
    as long as it runs, and held as objects they were its memory's steady growth.

    It stands in for the list ``mcap.writer.Writer`` keeps them in, which it only appends
    to and, in ``finish``, iterates to ``write`` each into the summary."""

    def __init__(self) -> None:
        self._spool = tempfile.SpooledTemporaryFile(  # noqa: SIM115 - closed in close()
            max_size=_CHUNK_INDEX_SPOOL_BYTES)
        self._count = 0

    def append(self, index: ChunkIndex) -> None:
        builder = RecordBuilder()
        index.write(builder)
        self._spool.write(builder.end())
        self._count += 1

    def close(self) -> None:
        self._spool.close()

    def __len__(self) -> int:
        return self._count

    def __iter__(self) -> Iterator[_PackedChunkIndexes]:
        if self._count:
            yield self  # one writer of every record at once, see ``write``

    def write(self, builder: RecordBuilder) -> None:
        self._spool.seek(0)
        builder.write(self._spool.read())


class LogWriter:
    """Writes a formation recording. Use as a context manager, or call ``close()``.

    A message goes on the channel of its topic (``write``, ``write_raw``: registered on
    first use) or, as bytes, on the one raw channel of the file (``write_unparsed``): the
    topic it came on is kept inside each message, in the envelope of
    ``bus.recording.raw`` (a uint32 length, the topic, the payload). How many topics get
    a channel is the caller's to bound (``channel_count``): the recorder sends what it
    will not give a channel to the raw channel, so a flood of distinct keys costs one
    channel, not 65,535.

    ``chunk_size`` bounds how much a crash can lose between ``flush()`` calls; the
    recorder flushes on a timer as well.
    """

    def __init__(self, output: str | Path | IO[bytes], *, chunk_size: int = 256 * 1024) -> None:
        self._own = isinstance(output, str | Path)
        self._stream: IO[bytes] = (
            open(output, "wb") if isinstance(output, str | Path) else output  # noqa: SIM115
        )
        self._writer = Writer(self._stream, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        # mcap 1.6 keeps its chunk indexes in this private list (see _PackedChunkIndexes);
        # tests/test_recording.py checks that the summary reads back the same.
        self._chunk_indexes = _PackedChunkIndexes()
        self._writer._Writer__chunk_indices = self._chunk_indexes  # type: ignore[attr-defined]
        self._writer.start(profile=PROFILE, library="formation")
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._raw_channel = 0
        self._closed = False
        self.message_count = 0
        self.invalid_count = 0

    def _schema_id(self, model: type[BaseModel]) -> int:
        name = schema_name(model)
        if name not in self._schemas:
            data = json.dumps(model.model_json_schema(), separators=(",", ":")).encode()
            self._schemas[name] = self._writer.register_schema(
                name, SchemaEncoding.JSONSchema, data)
        return self._schemas[name]

    @property
    def channel_count(self) -> int:
        """Channels of topics registered so far (the raw channel not included)."""
        return len(self._channels)

    def has_channel(self, topic: str) -> bool:
        """Whether ``topic`` has a channel of its own already."""
        return topic in self._channels

    def channel_id(self, topic: str, model: type[BaseModel]) -> int:
        """The channel for ``topic``, registered on first use with ``model``'s schema."""
        if topic not in self._channels:
            self._channels[topic] = self._writer.register_channel(
                topic, MessageEncoding.JSON, self._schema_id(model)
            )
        return self._channels[topic]

    def write_raw(
        self,
        topic: str,
        model: type[BaseModel],
        data: bytes,
        *,
        log_time_ns: int,
        publish_time_ns: int,
        sequence: int,
    ) -> None:
        """Append already-encoded JSON ``data`` (as received off the bus)."""
        self._writer.add_message(
            self.channel_id(topic, model), log_time=log_time_ns, data=data,
            publish_time=publish_time_ns, sequence=sequence & 0xFFFFFFFF,
        )
        self.message_count += 1

    def write_unparsed(self, topic: str, data: bytes, *, log_time_ns: int) -> None:
        """Keep bytes that arrived on ``topic`` (not a valid message, a key off the
        fleet's contract, or one the caller gives no channel) on the raw channel, the topic
        in each message's envelope: nothing received is lost, every schema'd channel still
        validates, and any number of topics takes one channel."""
        if not self._raw_channel:
            self._raw_channel = self._writer.register_channel(
                RAW_TOPIC, RAW_ENCODING, 0,
                {INVALID_METADATA_KEY: "true", RAW_ENVELOPE_KEY: RAW_ENVELOPE})
        self._writer.add_message(
            self._raw_channel, log_time=log_time_ns, data=wrap(topic, data),
            publish_time=log_time_ns, sequence=0,
        )
        self.invalid_count += 1
        self.message_count += 1

    def write(self, topic: str, message: BaseModel, *, log_time_ns: int) -> None:
        """Append ``message`` (which must have ``seq`` and ``stamp_ns``)."""
        self.write_raw(
            topic, type(message), message.model_dump_json().encode(),
            log_time_ns=log_time_ns,
            publish_time_ns=int(message.stamp_ns),  # type: ignore[attr-defined]
            sequence=int(message.seq),  # type: ignore[attr-defined]
        )

    def add_scenario(self, fleet: str, scenario: Scenario) -> None:
        """Store the scenario as a metadata record (readable even without the message)."""
        self._writer.add_metadata(
            SCENARIO_METADATA, {"fleet": fleet, "scenario": scenario.model_dump_json()}
        )

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        """Store a metadata record (``bus.recording.clock``'s, say)."""
        self._writer.add_metadata(name, dict(data))

    def add_recorder_counts(self, counts: RecorderCounts) -> None:
        """Store the recorder's counts as a metadata record (indexed in the summary)."""
        self._writer.add_metadata(RECORDER_METADATA, counts.as_metadata())

    def abandon(self) -> None:
        """Close the output without writing the summary, after a write error: the file
        keeps its complete chunks and reads as truncated (``formation repair`` makes it
        whole); idempotent, and never raises."""
        if self._closed:
            return
        self._closed = True
        self._chunk_indexes.close()
        if self._own:
            # The disk that refused the data refuses the rest of the buffer too.
            with contextlib.suppress(OSError, ValueError):
                self._stream.close()

    def flush(self) -> None:
        """Close the open chunk and push it to disk: everything so far survives a crash."""
        self._writer.flush()
        self._stream.flush()

    def close(self) -> None:
        """Write the summary and index; idempotent."""
        if self._closed:
            return
        self._closed = True
        try:
            self._writer.finish()
        finally:
            self._chunk_indexes.close()
        if self._own:
            self._stream.close()

    def __enter__(self) -> LogWriter:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()
