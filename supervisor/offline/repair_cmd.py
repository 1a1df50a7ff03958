"""``formation repair``: a valid MCAP file from everything readable in a recording that was
cut short or is corrupt.

The source is read front to back with ``bus.recording.LogReader`` going on past damage
(``skip_damage``: every chunk that checks out, before and after a damaged one); every
complete message is copied (``bus.recording.LogCopier``) with its channel (topic, message encoding,
metadata) and schema, then the metadata records, and the new file gets its summary and
indexes. A source that reads to its footer without a problem is copied byte for byte.
The output is written next to its final path and renamed into place, so a failed repair
leaves no half-written file.
"""

from __future__ import annotations

import contextlib
import os
import secrets
import shutil
from pathlib import Path

from mcap.writer import CompressionType, Writer
from pydantic import BaseModel, ConfigDict

from bus.recording import LogCopier, LogReader, LogStatus, check_log_start
from bus.recording.salvage import Damage
from robots.errors import LogError
from supervisor.offline.progress import ScanProgress

__all__ = ["RepairResult", "repair_log", "run_repair"]

_CHUNK_BYTES = 256 * 1024
_LIBRARY = "formation repair"


class RepairResult(BaseModel):
    """What ``repair_log`` read and wrote."""

    model_config = ConfigDict(frozen=True)

    class Skipped(BaseModel):
        """Bytes ``[start, end)`` of the source that were skipped, and why."""

        model_config = ConfigDict(frozen=True)

        start: int
        end: int
        reason: str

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
    skipped: list[Skipped] = []
    """The damaged byte ranges of the source, in file order (the cut end of a file
    written to its last moment included)."""


def _skipped(damage: list[Damage]) -> list[RepairResult.Skipped]:
    return [RepairResult.Skipped(start=d.start, end=d.end, reason=d.reason) for d in damage]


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
    reader = LogReader(src, skip_damage=True)
    part = dst.with_name(f".{dst.name}.{secrets.token_hex(4)}.part")
    created = False
    try:
        dst.parent.mkdir(parents=True, exist_ok=True)
        with (ScanProgress(f"repairing {src}", reader, enabled=progress) as bar,
              part.open("xb") as out):
            created = True
            writer = Writer(out, chunk_size=_CHUNK_BYTES, compression=CompressionType.ZSTD)
            writer.start(profile=header.profile if header else "", library=_LIBRARY)
            copier = LogCopier(reader, writer)
            for message in reader.messages():
                copier.copy_message(message)
                bar.seen(message.log_time_ns)
            copier.copy_rest()
            writer.finish()
        status, problem = reader.status()
        if status == "complete":
            shutil.copyfile(src, part)
        os.replace(part, dst)
        created = False
    except OSError as exc:
        raise LogError(f"{dst}: cannot write the repaired log: {exc.strerror or exc}") from None
    finally:
        if created:
            with contextlib.suppress(OSError):
                part.unlink()
    return RepairResult(
        source=str(src), output=str(dst), source_status=status, problem=problem,
        copied_verbatim=status == "complete", message_count=copier.message_count,
        channel_count=copier.channel_count, schema_count=copier.schema_count,
        metadata_count=copier.metadata_count, skipped=_skipped(reader.damage),
    )


def _count(n: int, noun: str) -> str:
    return f"{n:,} {noun}{'' if n == 1 else 's'}"


def _bytes(n: int) -> str:
    return _count(n, "byte")


def run_repair(src: Path, dst: Path) -> int:
    """Repair ``src`` into ``dst`` and say what was recovered and what was skipped."""
    result = repair_log(src, dst, progress=True)
    counts = (f"{_count(result.message_count, 'message')} on "
              f"{_count(result.channel_count, 'channel')}, "
              f"{_count(result.metadata_count, 'metadata record')}")
    if result.copied_verbatim:
        print(f"{src}: complete, copied to {dst} ({counts})")
        return 0
    print(f"{src}: {result.source_status}: {result.problem}")
    for skip in result.skipped:
        print(f"skipped bytes {skip.start:,} to {skip.end:,} ({_bytes(skip.end - skip.start)}): "
              f"{skip.reason}")
    print(f"recovered {counts} into {dst}")
    if result.message_count == 0:
        print(f"warning: no complete message could be read from {src}")
    return 0
