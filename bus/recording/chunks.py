"""A chunk's records, inflated within a bound set by the bytes the chunk occupies.

The ``mcap`` package inflates a chunk to the size its record states, in one call: a
zstd chunk of 33 KB stating (or, with a frame header that says so, expanding to) a GiB
costs a GiB of memory before anything is checked. Here the stated size is checked
first, against ``MAX_INFLATION`` times the compressed bytes the file holds for the
chunk, and the data is then streamed out of the decompressor in bounded pieces: it
must come to exactly the stated size, and the inflation stops one byte past it.
"""

from __future__ import annotations

import io
import zlib

import lz4.frame  # type: ignore[import-untyped]
import zstandard
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, McapRecord, Message, Schema
from mcap.stream_reader import CRCValidationError

from robots.errors import LogError

__all__ = ["MAX_INFLATION", "SMALL_CHUNK_BYTES", "ChunkDamageError", "InflateError",
           "chunk_records", "inflate_chunk", "inflate_limit"]

MAX_INFLATION = 100
"""Most bytes a chunk may inflate to per compressed byte. The project's chunks of JSON
states inflate 7-35 times; zstd can reach 32,000 (a GiB of zeros in 33 KB)."""
SMALL_CHUNK_BYTES = 2**20
"""A chunk may always inflate to this many bytes (one writer's whole chunk), however few
compressed bytes it has."""
_PIECE_BYTES = 2**20
"""What one read from the decompressor returns at most."""
_MESSAGE_HEAD = 2 + 4 + 8 + 8
"""A message record's fields before its data: channel id, sequence, log and publish time."""


class InflateError(LogError):
    """A chunk that would inflate past the bound: its stated uncompressed size is beyond
    ``inflate_limit``, or its data inflates to more than it states. Not damage a reader
    reads past by chance: a file made to exhaust it."""


class ChunkDamageError(McapError):
    """A chunk that inflates to fewer bytes than it states, or holds a record that does
    not fit in it: damage, like a CRC that does not match."""


def inflate_limit(compressed_bytes: int) -> int:
    """The most bytes a chunk of ``compressed_bytes`` in the file may inflate to."""
    return max(SMALL_CHUNK_BYTES, MAX_INFLATION * compressed_bytes)


def inflate_chunk(chunk: Chunk) -> bytes:
    """The records bytes of ``chunk``, inflated without trusting its header.

    Raises ``InflateError`` when the stated size is more than ``inflate_limit`` of the
    chunk's compressed bytes, or when the data inflates to more than stated;
    ``ChunkDamageError`` when it inflates to fewer; ``zstandard.ZstdError`` /
    ``RuntimeError`` (lz4) for data that does not decompress, ``ChunkDamageError`` for
    an unknown compression."""
    stated = chunk.uncompressed_size
    packed = len(chunk.data)
    limit = inflate_limit(packed)
    if stated > limit:
        raise InflateError(
            f"a {chunk.compression or 'plain'} chunk states {stated:,} bytes uncompressed "
            f"from {packed:,} bytes in the file, more than the {limit:,} it may inflate to "
            f"({MAX_INFLATION} times its size, at least {SMALL_CHUNK_BYTES:,})")
    if chunk.compression == "":
        data = bytes(chunk.data)
    elif chunk.compression == "zstd":
        data = _inflate_zstd(chunk.data, stated + 1)
    elif chunk.compression == "lz4":
        data = _inflate_lz4(chunk.data, stated + 1)
    else:
        raise ChunkDamageError(f"a chunk compressed with {chunk.compression!r}; expected "
                               "zstd, lz4 or none")
    if len(data) > stated:
        raise InflateError(
            f"a {chunk.compression} chunk of {packed:,} bytes inflates to more than the "
            f"{stated:,} bytes its record states (stopped one byte past them)")
    if len(data) < stated:
        raise ChunkDamageError(
            f"a {chunk.compression or 'plain'} chunk of {packed:,} bytes inflates to "
            f"{len(data):,} bytes; its record states {stated:,}")
    return data


def _inflate_zstd(data: bytes, most: int) -> bytes:
    out = bytearray()
    reader = zstandard.ZstdDecompressor().stream_reader(data, read_across_frames=True)
    with reader:
        while len(out) < most:
            piece = reader.read(min(_PIECE_BYTES, most - len(out)))
            if not piece:
                break
            out += piece
    return bytes(out)


def _inflate_lz4(data: bytes, most: int) -> bytes:
    out = bytearray()
    decompressor = lz4.frame.LZ4FrameDecompressor()
    rest: bytes = data
    while len(out) < most:
        piece = decompressor.decompress(rest, max_length=min(_PIECE_BYTES, most - len(out)))
        rest = b""
        out += piece
        if decompressor.eof or (not piece and decompressor.needs_input):
            break
    return bytes(out)


def chunk_records(chunk: Chunk, *, validate_crc: bool = True) -> list[McapRecord]:
    """The schema, channel and message records inside ``chunk`` (others are skipped),
    inflated by ``inflate_chunk`` (and raising what it raises); with ``validate_crc`` a
    chunk whose uncompressed CRC (when it has one) does not match raises ``mcap``'s
    ``CRCValidationError``, and a record that does not fit ``ChunkDamageError``."""
    data = inflate_chunk(chunk)
    if validate_crc and chunk.uncompressed_crc != 0:
        crc = zlib.crc32(data)
        if crc != chunk.uncompressed_crc:
            raise CRCValidationError(expected=chunk.uncompressed_crc, actual=crc, record=chunk)
    stream = ReadDataStream(io.BytesIO(data))
    records: list[McapRecord] = []
    while stream.count < len(data):
        opcode = stream.read1()
        length = stream.read8()
        start = stream.count
        if start + length > len(data) or (opcode == Opcode.MESSAGE and length < _MESSAGE_HEAD):
            raise ChunkDamageError(f"a record of {length:,} bytes at byte {start - 9:,} of a "
                               f"chunk's {len(data):,} does not fit in it")
        if opcode == Opcode.CHANNEL:
            records.append(Channel.read(stream))
        elif opcode == Opcode.MESSAGE:
            records.append(Message.read(stream, length))
        elif opcode == Opcode.SCHEMA:
            records.append(Schema.read(stream))
        padding = length - (stream.count - start)
        if padding > 0:
            stream.read(padding)
    return records
