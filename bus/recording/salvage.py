"""Reading an MCAP file past its damage: every top-level record that checks out, and the
byte ranges that do not.

The file is walked record by record by its own length prefixes (opcode, uint64 length).
A chunk whose CRC fails, that does not decompress, or that would inflate past its bound
(``bus.recording.chunks``) is skipped by its length; a record
prefix that is not one (an unknown opcode, a length past the end of the file) starts a
search for the next chunk that checks out: the byte ``0x06`` followed by a chunk whose
fields agree with its length, whose data decompresses to its stated size and matches its
CRC. Outside chunks, after damage, nothing but such a chunk is trusted.

A first pass with ``decode_chunks=False`` is nearly free (chunks are jumped over by their
length, checked by shape only): it finds the schemas and channels of the summary section,
which a damaged chunk may have been the only other place to declare.
"""

from __future__ import annotations

import io
import mmap
import struct
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    Channel,
    Chunk,
    Footer,
    McapRecord,
    Message,
    Metadata,
    Schema,
)
from mcap.stream_reader import MAGIC_SIZE

from bus.recording.chunks import chunk_records
from bus.recording.integrity import MCAP_MAGIC, MCAP_READ_ERRORS, RECORD_PREFIX_BYTES

__all__ = ["Damage", "salvage_records"]

_KNOWN_OPCODES = frozenset(int(op) for op in Opcode)
_COMPRESSIONS = (b"", b"lz4", b"zstd")
_CHUNK_FIXED_BYTES = 8 + 8 + 8 + 4  # start time, end time, uncompressed size, CRC


@dataclass(frozen=True)
class Damage:
    """Bytes ``[start, end)`` of the file that were skipped, and why."""

    start: int
    end: int
    reason: str

    @property
    def size(self) -> int:
        return self.end - self.start


def _reason(exc: BaseException) -> str:
    text = str(exc).strip()
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def _parse(opcode: int, body: bytes, decode_chunks: bool = True) -> list[McapRecord]:
    """The records one top-level record holds (a chunk: the records inside, CRC checked,
    or none unless ``decode_chunks``); [] for records a reader of messages does not need.
    Raises one of MCAP_READ_ERRORS."""
    stream = ReadDataStream(io.BytesIO(body))
    if opcode == Opcode.CHUNK:
        if not decode_chunks:
            return []
        return chunk_records(Chunk.read(stream), validate_crc=True)
    if opcode == Opcode.SCHEMA:
        return [Schema.read(stream)]
    if opcode == Opcode.CHANNEL:
        return [Channel.read(stream)]
    if opcode == Opcode.MESSAGE:
        return [Message.read(stream, len(body))]
    if opcode == Opcode.METADATA:
        return [Metadata.read(stream)]
    if opcode == Opcode.ATTACHMENT:
        return [Attachment.read(stream)]
    if opcode == Opcode.FOOTER:
        return [Footer.read(stream)]
    return []


def _looks_like_chunk(data: mmap.mmap, at: int, size: int) -> bool:
    """Whether the bytes at ``at`` have a chunk's shape: opcode, a length inside the
    file, a known compression, and a records length that fills the record exactly."""
    if at + RECORD_PREFIX_BYTES + _CHUNK_FIXED_BYTES + 4 > size or data[at] != Opcode.CHUNK:
        return False
    (length,) = struct.unpack_from("<Q", data, at + 1)
    if at + RECORD_PREFIX_BYTES + length > size:
        return False
    head = at + RECORD_PREFIX_BYTES + _CHUNK_FIXED_BYTES
    (n,) = struct.unpack_from("<I", data, head)
    if n > 4 or head + 4 + n + 8 > size:
        return False
    if bytes(data[head + 4 : head + 4 + n]) not in _COMPRESSIONS:
        return False
    (records_length,) = struct.unpack_from("<Q", data, head + 4 + n)
    return bool(records_length == length - (_CHUNK_FIXED_BYTES + 4 + n + 8))


def _next_chunk(data: mmap.mmap, start: int, size: int, decode_chunks: bool
                ) -> tuple[int, list[McapRecord]] | None:
    """The first chunk at or after ``start`` that checks out, with its records (by shape
    only, and no records, unless ``decode_chunks``)."""
    at = data.find(b"\x06", start)
    while at != -1:
        if _looks_like_chunk(data, at, size):
            (length,) = struct.unpack_from("<Q", data, at + 1)
            body = data[at + RECORD_PREFIX_BYTES : at + RECORD_PREFIX_BYTES + length]
            try:
                return at, _parse(Opcode.CHUNK, body, decode_chunks)
            except MCAP_READ_ERRORS:
                pass
        at = data.find(b"\x06", at + 1)
    return None


def _walk(data: mmap.mmap, size: int, decode_chunks: bool) -> Iterator[McapRecord | Damage]:
    pos = MAGIC_SIZE
    while pos < size:
        if pos + MAGIC_SIZE == size and data[pos:size] == MCAP_MAGIC:
            return  # the closing magic
        problem: str
        if pos + RECORD_PREFIX_BYTES > size:
            problem = "EndOfFile: the file ends inside a record's opcode and length"
            skip_from = size
        else:
            opcode = data[pos]
            (length,) = struct.unpack_from("<Q", data, pos + 1)
            end = pos + RECORD_PREFIX_BYTES + length
            if opcode not in _KNOWN_OPCODES:
                problem = f"opcode 0x{opcode:02x} at byte {pos:,} is not an MCAP record"
                skip_from = pos + 1
            elif end > size:
                problem = (f"EndOfFile: a record of {length:,} bytes at byte {pos:,} runs past "
                           f"the end of the file ({size:,} bytes)")
                skip_from = pos + 1
            else:
                try:
                    records = _parse(opcode, data[pos + RECORD_PREFIX_BYTES : end],
                                     decode_chunks)
                except MCAP_READ_ERRORS as exc:
                    problem = _reason(exc)
                    skip_from = end if opcode == Opcode.CHUNK else pos + 1
                else:
                    yield from records
                    if any(isinstance(r, Footer) for r in records):
                        if data[end:size] != MCAP_MAGIC:
                            yield Damage(end, size, "the file ends inside its closing magic")
                        return
                    pos = end
                    continue
        found = _next_chunk(data, skip_from, size, decode_chunks) if skip_from < size else None
        if found is None:
            yield Damage(pos, size, problem)
            return
        yield Damage(pos, found[0], problem)
        yield from found[1]
        (length,) = struct.unpack_from("<Q", data, found[0] + 1)
        pos = found[0] + RECORD_PREFIX_BYTES + length


def salvage_records(path: Path, *, decode_chunks: bool = True
                    ) -> Iterator[McapRecord | Damage]:
    """Every record of the MCAP file at ``path`` that checks out, in file order (the
    records inside each good chunk, not the chunk; none of a chunk's unless
    ``decode_chunks``), with a ``Damage`` for each range skipped; ends at the footer or
    the end of the file. ``path`` starts with the magic."""
    with path.open("rb") as f:
        size = path.stat().st_size
        if size <= MAGIC_SIZE:
            return
        with mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as data:
            yield from _walk(data, size, decode_chunks)
