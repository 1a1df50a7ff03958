"""``formation repair``: a valid MCAP file from everything readable in a recording that was
cut short or is corrupt.

The source is read front to back with ``bus.recording.LogReader``; every complete message
is copied with its channel (topic, message encoding, metadata) and schema, then the
metadata records, and the new file gets its summary and indexes. A source that reads to
its footer without a problem is copied byte for byte. The output is written next to its
final path and renamed into place, so a failed repair leaves no half-written file.
"""

from __future__ import annotations

import contextlib
import os
import secrets
import shutil
from pathlib import Path
from typing import IO

from mcap.records import Header
from mcap.writer import CompressionType, Writer
from pydantic import BaseModel, ConfigDict

from bus.recording import LogReader
from robots.errors import LogError
from supervisor.offline.info_cmd import (
    ChannelResolver,
    LogStatus,
    ScanProgress,
    check_log_start,
    read_status,
)

__all__ = ["RepairResult", "repair_log", "run_repair"]

_CHUNK_BYTES = 256 * 1024
_LIBRARY = "formation repair"


class RepairResult(BaseModel):
    """What ``repair_log`` read and wrote."""

    model_config = ConfigDict(frozen=True)

    source: str
    output: str
    source_status: LogStatus
    problem: str | None
    """What stopped the read of the source; None for a complete source."""
    copied_verbatim: bool
    """The source was complete and was copied byte for byte."""
    message_count: int
    channel_count: int
    schema_count: int
    metadata_count: int


class _Copier:
    """Copies records of one LogReader into a Writer, registering each schema and channel
    once, under the output's own ids."""

    def __init__(self, reader: LogReader, out: IO[bytes], header: Header | None) -> None:
        self._reader = reader
        self._writer = Writer(out, chunk_size=_CHUNK_BYTES, compression=CompressionType.ZSTD)
        self._writer.start(profile=header.profile if header else "", library=_LIBRARY)
        self._schema_ids: dict[int, int] = {}
        self._channel_ids: dict[int, int] = {}
        self.message_count = 0
        self.metadata_count = 0

    def copy(self, progress: ScanProgress) -> None:
        channel_of = ChannelResolver(self._reader)
        for message in self._reader.messages():
            self._writer.add_message(
                self._channel_id(channel_of(message).id), log_time=message.log_time_ns,
                data=message.data, publish_time=message.publish_time_ns,
                sequence=message.sequence,
            )
            self.message_count += 1
            progress.seen(message.log_time_ns)
        for schema_id in self._reader.schemas:
            self._schema_id(schema_id)
        for channel_id in self._reader.channels:
            self._channel_id(channel_id)
        for name, data in self._reader.metadata.items():
            self._writer.add_metadata(name, dict(data))
            self.metadata_count += 1
        self._writer.finish()

    @property
    def schema_count(self) -> int:
        return len(self._schema_ids)

    @property
    def channel_count(self) -> int:
        return len(self._channel_ids)

    def _schema_id(self, source_id: int) -> int:
        schema = self._reader.schemas.get(source_id) if source_id else None
        if schema is None:
            return 0
        if source_id not in self._schema_ids:
            self._schema_ids[source_id] = self._writer.register_schema(
                schema.name, schema.encoding, bytes(schema.data)
            )
        return self._schema_ids[source_id]

    def _channel_id(self, source_id: int) -> int:
        out_id = self._channel_ids.get(source_id)
        if out_id is None:
            channel = self._reader.channels[source_id]
            out_id = self._writer.register_channel(
                channel.topic, channel.message_encoding, self._schema_id(channel.schema_id),
                dict(channel.metadata),
            )
            self._channel_ids[source_id] = out_id
        return out_id


def _check_output(src: Path, dst: Path) -> None:
    if dst.exists() or dst.is_symlink():
        if dst.is_dir():
            raise LogError(f"{dst}: is a directory, expected the path of the repaired file")
        if dst.resolve() == src.resolve() or (dst.exists() and os.path.samefile(dst, src)):
            raise LogError(f"{dst}: is the input {src}; write the repaired log to another path")


def repair_log(src: Path, dst: Path, *, progress: bool = False) -> RepairResult:
    """Write to ``dst`` a valid MCAP file of every complete message of ``src`` (with its
    channel and schema) and its metadata records; a complete ``src`` is copied as is.

    Raises ``LogError`` if ``src`` is not an MCAP recording, if ``dst`` is ``src``, or if
    ``dst`` cannot be written. ``progress`` shows a progress line on stderr.
    """
    header = check_log_start(src)
    _check_output(src, dst)
    reader = LogReader(src)
    bar = ScanProgress(f"repairing {src}", reader, enabled=progress)
    part = dst.with_name(f".{dst.name}.{secrets.token_hex(4)}.part")
    created = False
    try:
        dst.parent.mkdir(parents=True, exist_ok=True)
        with part.open("xb") as out:
            created = True
            copier = _Copier(reader, out, header)
            copier.copy(bar)
        status, problem = read_status(src, reader)
        if status == "complete":
            shutil.copyfile(src, part)
        os.replace(part, dst)
        created = False
    except OSError as exc:
        raise LogError(f"{dst}: cannot write the repaired log: {exc.strerror or exc}") from None
    finally:
        bar.close()
        if created:
            with contextlib.suppress(OSError):
                part.unlink()
    return RepairResult(
        source=str(src), output=str(dst), source_status=status, problem=problem,
        copied_verbatim=status == "complete", message_count=copier.message_count,
        channel_count=copier.channel_count, schema_count=copier.schema_count,
        metadata_count=copier.metadata_count,
    )


def _count(n: int, noun: str) -> str:
    return f"{n:,} {noun}{'' if n == 1 else 's'}"


def run_repair(src: Path, dst: Path) -> int:
    """Repair ``src`` into ``dst`` and say what was recovered and what stopped the read."""
    result = repair_log(src, dst, progress=True)
    counts = (f"{_count(result.message_count, 'message')} on "
              f"{_count(result.channel_count, 'channel')}, "
              f"{_count(result.metadata_count, 'metadata record')}")
    if result.copied_verbatim:
        print(f"{src}: complete, copied to {dst} ({counts})")
        return 0
    print(f"{src}: {result.source_status}: {result.problem}")
    print(f"recovered {counts} into {dst}")
    if result.message_count == 0:
        print(f"warning: no complete message could be read from {src}")
    return 0
