"""Reading past damage (``bus.recording.salvage``): what ``repair`` and ``info --scan`` keep
of a file with bytes zeroed in the middle, and what they say they skipped."""

from __future__ import annotations

import io
import json
from pathlib import Path

import pytest
from mcap.reader import make_reader
from mcap.records import Message
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from bus.recording import LogReader
from bus.recording.salvage import Damage, salvage_records
from supervisor.cli import main
from supervisor.offline.info_cmd import log_info
from supervisor.offline.repair_cmd import repair_log

MESSAGES = 15_006


def _log() -> bytes:
    """A complete log of 15,006 messages on 3 channels in about 35 zstd chunks."""
    out = io.BytesIO()
    writer = Writer(out, chunk_size=24 * 1024, compression=CompressionType.ZSTD)
    writer.start(profile="formation", library="test")
    schema = writer.register_schema("formation.RobotState", "jsonschema", b"{}")
    channels = [writer.register_channel(f"formation/f/robot/r{i}/state", "json", schema)
                for i in range(3)]
    rng_state = 12345
    for k in range(MESSAGES):
        rng_state = (rng_state * 1103515245 + 12345) % 2**31  # incompressible-ish noise
        data = json.dumps({"seq": k, "noise": rng_state}).encode()
        writer.add_message(channels[k % 3], log_time=k * 1000, publish_time=k * 1000,
                           sequence=k, data=data)
    writer.finish()
    return out.getvalue()


def _messages_per_chunk(data: bytes) -> list[tuple[int, int, int]]:
    """(start, end, message count) of every chunk, in file order."""
    reader = make_reader(io.BytesIO(data))
    summary = reader.get_summary()
    assert summary is not None
    chunks = []
    for index in sorted(summary.chunk_indexes, key=lambda i: i.chunk_start_offset):
        start, end = index.chunk_start_offset, index.chunk_start_offset + index.chunk_length
        records = StreamReader(io.BytesIO(data[start:end]), skip_magic=True).records
        count = 0
        try:
            for record in records:
                count += isinstance(record, Message)
        except Exception:  # the reader asks for a footer after the one chunk it was given
            pass
        chunks.append((start, end, count))
    return chunks


DAMAGES = {
    # 2000 zero bytes over the message indexes after chunk 10 and the start of chunk 11:
    # the summary no longer checks out, so plain info scans.
    "across chunks 10 and 11": lambda chunks: chunks[11][0] - 1000,
    # 2000 zero bytes in the middle of chunk 10: the summary still checks out, and only
    # the chunk's CRC tells.
    "inside chunk 10": lambda chunks: (chunks[10][0] + chunks[10][1]) // 2 - 1000,
}


@pytest.fixture(scope="module", params=list(DAMAGES))
def damaged(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
            ) -> tuple[Path, int, int, str]:
    """The log with 2000 bytes zeroed: its path, the messages of the chunks the zeros
    touch, the damage's offset and which damage it is."""
    data = bytearray(_log())
    chunks = _messages_per_chunk(bytes(data))
    assert 30 <= len(chunks) <= 40 and sum(c[2] for c in chunks) == MESSAGES
    at = DAMAGES[request.param](chunks)
    data[at:at + 2000] = bytes(2000)
    touched = [c for c in chunks if c[0] < at + 2000 and c[1] > at]
    assert len(touched) == 1
    path = tmp_path_factory.mktemp("salvage") / "zeroed.mcap"
    path.write_bytes(bytes(data))
    return path, touched[0][2], at, request.param


def test_repair_keeps_every_chunk_before_and_after_bytes_zeroed_in_the_middle(
    damaged: tuple[Path, int, int, str], tmp_path: Path
) -> None:
    path, lost, at, _ = damaged
    result = repair_log(path, tmp_path / "repaired.mcap")
    assert result.source_status == "corrupt"
    assert result.message_count == MESSAGES - lost
    assert lost < 600  # one chunk of about 430 messages, not the 10,000 after it
    assert result.skipped and result.skipped[0].start <= at + 2000
    assert result.skipped[-1].end >= at + 2000
    again = log_info(tmp_path / "repaired.mcap")
    assert again.status == "complete" and again.message_count == MESSAGES - lost


def test_repair_says_which_bytes_it_skipped(
    damaged: tuple[Path, int, int, str], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path, lost, _, _ = damaged
    assert main(["repair", str(path), str(tmp_path / "out.mcap")]) == 0
    out = capsys.readouterr().out
    assert "skipped bytes " in out
    assert f"recovered {MESSAGES - lost:,} messages" in out


def test_plain_info_finds_the_damage_by_the_chunk_crcs_and_reports_what_a_scan_keeps(
    damaged: tuple[Path, int, int, str],
) -> None:
    path, lost, _, which = damaged
    info = log_info(path)
    assert info.status == "corrupt"
    assert info.read_from == "scan"
    assert info.message_count == MESSAGES - lost
    assert info.skipped_bytes >= 1000
    if which == "inside chunk 10":
        assert any("CRC" in note for note in info.notes)


def test_plain_info_of_a_whole_log_checked_every_chunk_crc(tmp_path: Path,
                                                           capsys: pytest.CaptureFixture[str]
                                                           ) -> None:
    path = tmp_path / "whole.mcap"
    path.write_bytes(_log())
    info = log_info(path)
    assert (info.status, info.read_from, info.chunks_checked) == ("complete", "summary", True)
    assert main(["info", str(path)]) == 0
    assert "every chunk's CRC checked" in capsys.readouterr().out


def test_the_default_reader_still_stops_at_the_first_damage(
    damaged: tuple[Path, int, int, str],
) -> None:
    path, lost, _, _ = damaged
    stopping = LogReader(path)
    salvaging = LogReader(path, skip_damage=True)
    assert len(list(stopping.messages())) < len(list(salvaging.messages())) == MESSAGES - lost
    assert salvaging.damage and not salvaging.truncated


def test_a_whole_file_salvages_to_the_same_records_without_damage(tmp_path: Path) -> None:
    path = tmp_path / "whole.mcap"
    path.write_bytes(_log())
    items = list(salvage_records(path))
    assert not any(isinstance(i, Damage) for i in items)
    assert sum(isinstance(i, Message) for i in items) == MESSAGES


@pytest.mark.parametrize("cut", [30, 10_000])
def test_a_file_cut_inside_a_record_says_what_ended_it(tmp_path: Path, cut: int) -> None:
    path = tmp_path / "cut.mcap"
    path.write_bytes(_log()[:cut])  # 30: inside the header, where mcap's EndOfFile says ""
    for reader in (LogReader(path), LogReader(path, skip_damage=True)):
        list(reader.messages())
        assert reader.truncated and reader.problem is not None
        name, _, reason = reader.problem.partition(": ")
        assert name and reason.strip(), reader.problem  # never "EndOfFile: " alone
