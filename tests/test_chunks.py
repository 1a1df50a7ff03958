"""``bus.recording.chunks``: a chunk is inflated only within a bound set by its compressed
size, whatever its record or its frame header says, and its records read as mcap's."""

from __future__ import annotations

import io
import time
import tracemalloc
import zlib

import lz4.frame  # type: ignore[import-untyped]
import pytest
import zstandard
from mcap.records import Chunk
from mcap.stream_reader import CRCValidationError, StreamReader, breakup_chunk
from mcap.writer import CompressionType, Writer

from bus.recording.chunks import (
    MAX_INFLATION,
    SMALL_CHUNK_BYTES,
    ChunkDamageError,
    InflateError,
    chunk_records,
    inflate_chunk,
    inflate_limit,
)

GIB = 2**30


def _zeros_zstd(n: int) -> bytes:
    """``n`` zero bytes, zstd-compressed a MiB at a time (never ``n`` bytes in memory)."""
    compressor = zstandard.ZstdCompressor(level=3).compressobj()
    block = bytes(2**20)
    parts = [compressor.compress(block[: min(len(block), n - k)])
             for k in range(0, n, len(block))]
    return b"".join(parts) + compressor.flush()


@pytest.fixture(scope="module")
def gib_of_zeros() -> bytes:
    return _zeros_zstd(GIB)


def _chunk(data: bytes, stated: int, compression: str = "zstd", crc: int = 0) -> Chunk:
    return Chunk(compression=compression, data=data, message_start_time=0, message_end_time=0,
                 uncompressed_crc=crc, uncompressed_size=stated)


def _peak_bytes(action: object) -> tuple[int, float]:
    """Peak Python memory and CPU seconds taken by ``action()`` (expected to raise): CPU
    time, which a loaded machine does not stretch (the pure tests run at niceness 19)."""
    tracemalloc.start()
    t0 = time.process_time()
    try:
        with pytest.raises(InflateError):
            action()  # type: ignore[operator]
    finally:
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
    return peak, time.process_time() - t0


def test_the_bound_is_the_inflation_ratio_of_the_compressed_bytes_with_a_floor() -> None:
    assert inflate_limit(10) == SMALL_CHUNK_BYTES
    assert inflate_limit(100_000) == MAX_INFLATION * 100_000


def test_a_33_kb_chunk_stating_a_gib_is_refused_before_anything_is_inflated(
    gib_of_zeros: bytes,
) -> None:
    assert len(gib_of_zeros) < 64_000  # the bomb: a GiB in tens of KB
    peak, seconds = _peak_bytes(lambda: inflate_chunk(_chunk(gib_of_zeros, GIB)))
    assert peak < 1_000_000 and seconds < 0.5, (peak, seconds)


def test_a_chunk_stating_256_kib_that_inflates_to_a_gib_stops_one_byte_past_it(
    gib_of_zeros: bytes,
) -> None:
    peak, seconds = _peak_bytes(lambda: inflate_chunk(_chunk(gib_of_zeros, 256 * 1024)))
    # The output grows to 256 KiB + 1 in pieces of at most a MiB (and bytearray slack).
    assert peak < 8 * 2**20 and seconds < 1.0, (peak, seconds)


def test_an_lz4_chunk_that_inflates_past_its_stated_size_is_refused() -> None:
    data = lz4.frame.compress(bytes(8 * 2**20))
    with pytest.raises(InflateError, match="inflates to more than the 1,000 bytes"):
        inflate_chunk(_chunk(data, 1000, "lz4"))


@pytest.mark.parametrize("compression", ["zstd", "lz4", ""])
def test_a_chunk_that_inflates_to_fewer_bytes_than_stated_is_damage(compression: str) -> None:
    raw = b"x" * 1000
    data = {"zstd": zstandard.compress, "lz4": lz4.frame.compress, "": bytes}[compression](raw)
    with pytest.raises(ChunkDamageError, match="its record states 1,001"):
        inflate_chunk(_chunk(data, 1001, compression))


def test_a_chunk_whose_crc_does_not_match_raises_mcaps_crc_error() -> None:
    raw = b""
    with pytest.raises(CRCValidationError):
        chunk_records(_chunk(zstandard.compress(raw), 0, crc=zlib.crc32(b"other")))


def test_a_record_that_runs_past_the_chunk_is_damage() -> None:
    raw = b"\x05" + (10**6).to_bytes(8, "little") + bytes(30)
    with pytest.raises(ChunkDamageError, match="does not fit"):
        chunk_records(_chunk(zstandard.compress(raw), len(raw)))


def test_the_records_of_a_written_chunk_are_those_mcap_reads() -> None:
    buffer = io.BytesIO()
    writer = Writer(buffer, compression=CompressionType.ZSTD)
    writer.start()
    schema = writer.register_schema("s", "jsonschema", b"{}")
    channel = writer.register_channel("a/b", "json", schema)
    for i in range(500):
        writer.add_message(channel, log_time=i, publish_time=i, sequence=i, data=b'{"i":%d}' % i)
    writer.finish()
    buffer.seek(0)
    chunks = [r for r in StreamReader(buffer, emit_chunks=True).records if isinstance(r, Chunk)]
    assert chunks
    for chunk in chunks:
        assert chunk_records(chunk) == breakup_chunk(chunk, validate_crc=True)
