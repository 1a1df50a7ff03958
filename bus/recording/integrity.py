"""Whether an MCAP file is whole, checked without trusting it: its start (magic and
header), its end (footer, summary CRC, chunk indexes that point at chunks) and how a
front-to-back read of it ended.

The magic, opcodes and record sizes are the ``mcap`` package's own. Only the header is
parsed by hand, because the package's reader cannot say how far a file that ends inside
it got; everything after it is read with the package's records.
"""

from __future__ import annotations

import io
import struct
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Literal

import zstandard
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.reader import FOOTER_SIZE, McapReader, make_reader
from mcap.records import Chunk, Footer, Header, Metadata, Statistics
from mcap.stream_reader import MAGIC_SIZE, CRCValidationError
from mcap.summary import Summary
from mcap.writer import MCAP0_MAGIC

from bus.recording.chunks import InflateError, chunk_records, inflate_limit
from robots.errors import LogError

__all__ = [
    "CHUNK_CHECK_BUDGET_BYTES",
    "MCAP_MAGIC",
    "MCAP_READ_ERRORS",
    "RECORD_PREFIX_BYTES",
    "LogStatus",
    "TrustedSummary",
    "check_log_start",
    "chunk_crcs_match",
    "ends_with_magic",
    "read_outcome",
    "trusted_summary",
]

MCAP_MAGIC: bytes = MCAP0_MAGIC
"""The eight bytes an MCAP file starts and ends with."""
RECORD_PREFIX_BYTES = 1 + 8
"""Every record starts with its opcode (uint8) and the length of its body (uint64)."""
MCAP_READ_ERRORS: tuple[type[BaseException], ...] = (
    McapError,  # bad magic, a record longer than the file, a cut in a record, a bad footer
    CRCValidationError,  # a chunk or the data section damaged in place
    UnicodeDecodeError,  # a string field that is not UTF-8
    struct.error,  # a record cut short inside a fixed-size field
    OverflowError,  # a length too large to index with
    MemoryError,  # a chunk claiming a huge uncompressed size
    zstandard.ZstdError,  # a zstd chunk that does not decompress
    RuntimeError,  # what lz4.frame raises for an lz4 chunk that does not decompress
    KeyError,  # the summary's reader: a message on a channel the summary does not hold
    OSError,  # the file itself cannot be read on
    InflateError,  # a chunk that would inflate past its bound (``bus.recording.chunks``)
)
"""What the ``mcap`` readers (and ``bus.recording.chunks``) raise on a damaged or cut
file (found by fuzzing them): the read ends there, and what was read before stays good.
``InflateError`` is in it for the readers that go on past damage; the others refuse the
file."""

LogStatus = Literal["complete", "truncated", "corrupt"]
"""``complete``: read to its footer. ``truncated``: the file ends before its footer (a
writer that was killed). ``corrupt``: the file has its end, but the read stopped earlier
at bytes that do not parse."""

_MAX_HEADER_BYTES = 1 << 20
_CRC_BYTES = 4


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
            head = f.read(MAGIC_SIZE + RECORD_PREFIX_BYTES + _MAX_HEADER_BYTES)
    except OSError as exc:
        raise LogError(f"{path}: cannot read: {exc.strerror or exc}") from None
    if not head:
        raise LogError(f"{path}: empty file (0 bytes), not an MCAP recording")
    magic, rest = head[:MAGIC_SIZE], head[MAGIC_SIZE:]
    if magic != MCAP_MAGIC:
        if MCAP_MAGIC.startswith(magic):
            raise LogError(f"{path}: cut short inside the MCAP magic ({len(head)} bytes), "
                           "nothing to read")
        raise LogError(f"{path}: not an MCAP file (expected the MCAP magic, got {magic!r})")
    return _parse_header(path, rest)


def _parse_header(path: Path, rest: bytes) -> Header | None:
    """The header record at the start of ``rest`` (the bytes after the magic)."""

    def garbage(what: str) -> LogError:
        return LogError(f"{path}: not an MCAP file: after the magic {what}")

    if not rest:
        return None
    if rest[0] != Opcode.HEADER:
        raise garbage(f"comes opcode 0x{rest[0]:02x}, expected a header record "
                      f"(0x{Opcode.HEADER:02x})")
    if len(rest) < RECORD_PREFIX_BYTES:
        return None
    (length,) = struct.unpack_from("<Q", rest, 1)
    if not 8 <= length <= _MAX_HEADER_BYTES:
        raise garbage(f"a header record of {length} bytes, expected 8 to {_MAX_HEADER_BYTES}")
    body = rest[RECORD_PREFIX_BYTES : RECORD_PREFIX_BYTES + length]
    strings: list[str] = []
    at = 0
    for name in ("profile", "library"):  # two length-prefixed strings (uint32 + UTF-8)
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


def ends_with_magic(path: Path) -> bool:
    """Whether the file at ``path`` ends with the closing MCAP magic (after an opening one)."""
    try:
        with path.open("rb") as f:
            f.seek(0, io.SEEK_END)
            size = f.tell()
            if size < 2 * MAGIC_SIZE:
                return False
            f.seek(size - MAGIC_SIZE)
            return f.read() == MCAP_MAGIC
    except OSError:
        return False


def read_outcome(
    path: Path, *, truncated: bool, problem: str | None
) -> tuple[LogStatus, str | None]:
    """How a front-to-back read of ``path`` ended and what stopped it, from what the read
    saw: ``truncated`` (no footer came) and ``problem`` (what stopped it, if anything)."""
    if not truncated and problem is None:
        return "complete", None
    detail = _plain_problem(problem)
    if not ends_with_magic(path):
        if not truncated:
            return "truncated", "the file ends inside its closing magic (every record was read)"
        return "truncated", f"the file ends before its footer: {detail}"
    return "corrupt", f"unreadable data before the footer: {detail}"


def _plain_problem(problem: str | None) -> str:
    if problem is None or problem.startswith("EndOfFile") or problem.startswith(
        "error: unpack requires a buffer"
    ):
        return "the last record is cut off"
    return problem


@dataclass(frozen=True)
class TrustedSummary:
    """The summary section of a whole file, checked against the file it ends.

    ``reader`` reads the open file by the summary's indexes; ``metadata`` holds every
    metadata record the statistics count.
    """

    reader: McapReader
    summary: Summary
    statistics: Statistics
    metadata: list[Metadata]


def trusted_summary(f: IO[bytes], size: int) -> TrustedSummary | None:
    """The summary of the ``size``-byte MCAP file open as ``f``, or None unless the file
    is whole and its summary belongs to it: the footer and closing magic are in place,
    the summary CRC matches, every chunk index points at a chunk record of its length
    before the summary, and the statistics agree with the channels and metadata."""
    try:
        return _checked_summary(f, size)
    except MCAP_READ_ERRORS:
        return None


def _record_prefix(data: bytes) -> tuple[int, int]:
    stream = ReadDataStream(io.BytesIO(data))
    return stream.read1(), stream.read8()


def _checked_summary(f: IO[bytes], size: int) -> TrustedSummary | None:
    tail_bytes = FOOTER_SIZE + MAGIC_SIZE
    if size < MAGIC_SIZE + tail_bytes:
        return None
    footer_start = size - tail_bytes
    f.seek(footer_start)
    tail = f.read(tail_bytes)
    opcode, length = _record_prefix(tail)
    if (tail[-MAGIC_SIZE:] != MCAP_MAGIC or opcode != Opcode.FOOTER
            or length != FOOTER_SIZE - RECORD_PREFIX_BYTES):
        return None
    footer = Footer.read(ReadDataStream(io.BytesIO(tail[RECORD_PREFIX_BYTES:])))
    if not MAGIC_SIZE < footer.summary_start <= footer_start:
        return None
    if footer.summary_crc != 0:
        # The CRC covers the summary section and the footer up to the CRC field itself.
        f.seek(footer.summary_start)
        covered = f.read(footer_start + FOOTER_SIZE - _CRC_BYTES - footer.summary_start)
        if zlib.crc32(covered) != footer.summary_crc:
            return None
    f.seek(0)
    reader = make_reader(f)
    summary = reader.get_summary()
    if summary is None or summary.statistics is None:
        return None
    stats = summary.statistics
    for index in summary.chunk_indexes:
        if index.chunk_start_offset + index.chunk_length > footer.summary_start:
            return None
        f.seek(index.chunk_start_offset)
        head = f.read(RECORD_PREFIX_BYTES)
        if len(head) < RECORD_PREFIX_BYTES:
            return None
        opcode, length = _record_prefix(head)
        if opcode != Opcode.CHUNK or length != index.chunk_length - RECORD_PREFIX_BYTES:
            return None
    counts = stats.channel_message_counts
    if sum(counts.values()) != stats.message_count or not set(counts) <= set(summary.channels):
        return None
    metadata = list(reader.iter_metadata())
    if len(metadata) != stats.metadata_count:
        return None
    return TrustedSummary(reader, summary, stats, metadata)


CHUNK_CHECK_BUDGET_BYTES = 256 * 2**20
"""Most uncompressed chunk bytes ``chunk_crcs_match`` decompresses (about a second)."""


def chunk_crcs_match(trusted: TrustedSummary, f: IO[bytes],
                     budget_bytes: int = CHUNK_CHECK_BUDGET_BYTES) -> bool | None:
    """Whether every chunk the summary indexes decompresses (within
    ``bus.recording.chunks``' bound) and matches its CRC (chunks without one only
    decompress); None, without reading any, when they hold more than ``budget_bytes``
    uncompressed. An index that states more than its chunk may inflate to is damage."""
    indexes = trusted.summary.chunk_indexes
    if any(i.uncompressed_size > inflate_limit(i.compressed_size) for i in indexes):
        return False
    if sum(i.uncompressed_size for i in indexes) > budget_bytes:
        return None
    try:
        for index in indexes:
            f.seek(index.chunk_start_offset + RECORD_PREFIX_BYTES)
            body = f.read(index.chunk_length - RECORD_PREFIX_BYTES)
            chunk_records(Chunk.read(ReadDataStream(io.BytesIO(body))), validate_crc=True)
    except MCAP_READ_ERRORS:
        return False
    return True
