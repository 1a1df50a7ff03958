"""MCAP integrity: the start and end checks, the trusted summary, how a read ended, and
the errors a damaged file raises in the mcap readers."""

from __future__ import annotations

import io
import struct
import zlib
from collections.abc import Callable
from pathlib import Path

import pytest
import zstandard
from mcap.exceptions import EndOfFile, RecordLengthLimitExceeded
from mcap.opcode import Opcode
from mcap.reader import FOOTER_SIZE
from mcap.stream_reader import MAGIC_SIZE, CRCValidationError
from mcap.writer import CompressionType, Writer

from bus.keys import scenario_key, tick_key
from bus.messages import ScenarioMessage, TickMessage
from bus.recording import (
    MCAP_MAGIC,
    MCAP_READ_ERRORS,
    SCENARIO_METADATA,
    LogReader,
    LogWriter,
    trusted_summary,
)
from bus.recording.integrity import RECORD_PREFIX_BYTES, ends_with_magic, read_outcome
from robots.scenario import Scenario

TICKS = 40


def _log(chunk_size: int = 512) -> bytes:
    out = io.BytesIO()
    with LogWriter(out, chunk_size=chunk_size) as log:
        log.add_scenario("f", Scenario())
        log.write(scenario_key("f"), ScenarioMessage(seq=0, stamp_ns=0, fleet="f",
                                                     scenario=Scenario()), log_time_ns=1)
        for k in range(TICKS):
            log.write(tick_key("f"), TickMessage(seq=k, stamp_ns=k, tick=k), log_time_ns=10 + k)
    return out.getvalue()


def _summary_start(data: bytes | bytearray) -> int:
    start: int = struct.unpack_from("<Q", data, len(data) - MAGIC_SIZE - FOOTER_SIZE
                                    + RECORD_PREFIX_BYTES)[0]
    return start


def _with_summary_crc(data: bytearray) -> bytearray:
    """``data`` with its footer's summary CRC recomputed over the summary as it now is."""
    footer_start = len(data) - MAGIC_SIZE - FOOTER_SIZE
    crc_at = footer_start + FOOTER_SIZE - 4
    data[crc_at:crc_at + 4] = struct.pack("<I", zlib.crc32(data[_summary_start(data):crc_at]))
    return data


def test_the_magic_is_what_the_mcap_writer_puts_at_both_ends() -> None:
    out = io.BytesIO()
    writer = Writer(out)
    writer.start()
    writer.finish()
    data = out.getvalue()
    assert data[:MAGIC_SIZE] == MCAP_MAGIC == data[-MAGIC_SIZE:]


def test_a_whole_log_has_a_trusted_summary_with_every_message_and_record() -> None:
    data = _log()
    trusted = trusted_summary(io.BytesIO(data), len(data))
    assert trusted is not None
    assert trusted.statistics.message_count == TICKS + 1
    assert [m.name for m in trusted.metadata] == [SCENARIO_METADATA]
    assert len(trusted.summary.chunk_indexes) > 1


def test_a_summary_whose_crc_does_not_match_is_not_trusted() -> None:
    data = bytearray(_log())
    # A letter of a schema repeated in the summary: everything still parses.
    at = data.index(b'"properties"', _summary_start(data)) + 1
    data[at] = ord("P")
    assert trusted_summary(io.BytesIO(bytes(data)), len(data)) is None


def test_a_log_cut_anywhere_in_its_end_has_no_trusted_summary() -> None:
    data = _log()
    for cut in range(1, MAGIC_SIZE + FOOTER_SIZE + 1):
        assert trusted_summary(io.BytesIO(data[:-cut]), len(data) - cut) is None, cut


def test_a_chunk_index_that_does_not_point_at_its_chunk_is_not_trusted() -> None:
    data = bytearray(_log())
    at = _summary_start(data)
    while data[at] != Opcode.CHUNK_INDEX:
        (length,) = struct.unpack_from("<Q", data, at + 1)
        at += RECORD_PREFIX_BYTES + length
    # chunk_start_offset is the third uint64 of a chunk index's body
    field = at + RECORD_PREFIX_BYTES + 16
    (chunk_start,) = struct.unpack_from("<Q", data, field)
    data[field:field + 8] = struct.pack("<Q", chunk_start + 1)
    _with_summary_crc(data)
    assert trusted_summary(io.BytesIO(bytes(data)), len(data)) is None
    undamaged = _with_summary_crc(bytearray(_log()))
    assert trusted_summary(io.BytesIO(bytes(undamaged)), len(undamaged)) is not None


@pytest.mark.parametrize(("truncated", "problem", "closed", "expected"), [
    (False, None, True, ("complete", None)),
    (True, "EndOfFile: ", False,
     ("truncated", "the file ends before its footer: the last record is cut off")),
    (True, "error: unpack requires a buffer of 8 bytes", False,
     ("truncated", "the file ends before its footer: the last record is cut off")),
    (False, "InvalidMagic: not a valid MCAP file", False,
     ("truncated", "the file ends inside its closing magic (every record was read)")),
    (True, "ZstdError: Data corruption detected", True,
     ("corrupt", "unreadable data before the footer: ZstdError: Data corruption detected")),
])
def test_how_a_read_ended_follows_from_its_footer_its_problem_and_the_closing_magic(
    tmp_path: Path, truncated: bool, problem: str | None, closed: bool,
    expected: tuple[str, str | None],
) -> None:
    path = tmp_path / "log.mcap"
    data = _log()
    path.write_bytes(data if closed else data[:-3])
    assert ends_with_magic(path) == closed
    assert read_outcome(path, truncated=truncated, problem=problem) == expected


def _cut_after_the_header(data: bytes) -> bytes:
    (length,) = struct.unpack_from("<Q", data, MAGIC_SIZE + 1)
    return data[:MAGIC_SIZE + RECORD_PREFIX_BYTES + length]


def _cut_inside_a_length(data: bytes) -> bytes:
    return data[:MAGIC_SIZE + 5]


def _huge_first_record(data: bytes) -> bytes:
    return data[:MAGIC_SIZE + 1] + struct.pack("<Q", 2**40) + data[MAGIC_SIZE + 9:]


def _flip_in_first_chunk(data: bytes) -> bytes:
    damaged = bytearray(data)
    # 20 bytes into the compressed data: past the name "zstd" and the data's length
    damaged[data.index(b"zstd") + 4 + 8 + 20] ^= 0xFF
    return bytes(damaged)


def _not_utf8_topic(_data: bytes) -> bytes:
    out = io.BytesIO()
    writer = Writer(out, use_chunking=False)
    writer.start()
    writer.register_channel("formation/f/clock/tick", "json", 0)
    writer.finish()
    return out.getvalue().replace(b"formation/f/clock/tick", b"formation/f/clock/\xff\xfeck")


@pytest.mark.parametrize(("damage", "raised"), [
    (_cut_after_the_header, (EndOfFile,)),
    (_cut_inside_a_length, (struct.error,)),
    (_huge_first_record, (RecordLengthLimitExceeded,)),
    (_flip_in_first_chunk, (zstandard.ZstdError, CRCValidationError)),
    (_not_utf8_topic, (UnicodeDecodeError,)),
], ids=lambda v: getattr(v, "__name__", None))
def test_a_damaged_log_ends_the_read_with_an_error_the_reader_expects(
    tmp_path: Path, damage: Callable[[bytes], bytes], raised: tuple[type[BaseException], ...],
) -> None:
    path = tmp_path / "damaged.mcap"
    path.write_bytes(damage(_log()))
    reader = LogReader(path)
    list(reader.messages())
    assert reader.problem is not None
    assert reader.problem.split(":")[0] in {t.__name__ for t in raised}, reader.problem
    assert all(issubclass(t, MCAP_READ_ERRORS) for t in raised)


def test_a_chunk_damaged_in_place_fails_its_crc_when_it_still_decompresses(
    tmp_path: Path,
) -> None:
    out = io.BytesIO()
    writer = Writer(out, chunk_size=64, compression=CompressionType.NONE)
    writer.start()
    channel = writer.register_channel("formation/f/clock/tick", "json", 0)
    for k in range(4):
        writer.add_message(channel, log_time=k, data=b'{"tick": %d}' % k, publish_time=k)
    writer.finish()
    data = bytearray(out.getvalue())
    data[data.index(b'{"tick": 0}') + 9] ^= 0x01
    path = tmp_path / "flipped.mcap"
    path.write_bytes(bytes(data))
    reader = LogReader(path)
    list(reader.messages())
    assert reader.problem is not None and reader.problem.startswith(CRCValidationError.__name__)
    assert issubclass(CRCValidationError, MCAP_READ_ERRORS)
