"""``formation info`` and ``formation repair`` on whole, cut and corrupt recordings.

The expected outcome of a cut is computed from the complete file with the official mcap
reader, independently of the code under test: a cut at byte X keeps exactly the
messages of the chunks whose records end at or before X.
"""

from __future__ import annotations

import io
import json
import os
import struct
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from functools import cache
from pathlib import Path

import numpy as np
import pytest
import zstandard
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.data_stream import ReadDataStream
from mcap.reader import NonSeekingReader, make_reader
from mcap.records import MessageIndex

from bus.keys import scenario_key, state_key
from bus.messages import Pose2D, RobotState, ScenarioMessage, Twist2D, WheelSpeeds
from bus.recording import MCAP_MAGIC, RAW_TOPIC, LogWriter, check_log_start
from robots.errors import LogError
from robots.scenario import Scenario
from robots.simulation import simulate
from supervisor.offline.info_cmd import LogInfo, log_info, run_info
from supervisor.offline.repair_cmd import repair_log, run_repair
from supervisor.offline.simulation_log import write_trace

WALL_EPOCH_NS = 1_700_000_000 * 10**9  # 2023-11-14T22:13:20Z
FLEET = "f"


def _state(seq: int, robot_id: str, stamp_ns: int) -> RobotState:
    return RobotState(
        robot_id=robot_id, seq=seq, stamp_ns=stamp_ns, sim_time_s=seq * 0.02,
        mode="leading", pose=Pose2D(x_m=0.01 * seq, y_m=0.0, theta_rad=0.0),
        twist=Twist2D(v_mps=0.05, omega_rad_s=0.0),
        wheels=WheelSpeeds(left_rad_s=5.0, right_rad_s=5.0),
    )


@dataclass(frozen=True)
class _Stored:
    """A message as the official reader sees it, with everything repair must keep."""

    topic: str
    message_encoding: str
    channel_metadata: tuple[tuple[str, str], ...]
    schema_name: str
    schema_encoding: str
    schema_data: bytes
    log_time: int
    publish_time: int
    sequence: int
    data: bytes


@dataclass(frozen=True)
class _Layout:
    """A complete recording and where its records lie."""

    data: bytes
    header_end: int
    chunk_starts: list[int]
    chunk_ends: list[int]
    messages_through: list[int]
    """Messages in chunks 0..k, for each chunk k in file order."""
    messages: list[_Stored]
    metadata_ends: dict[str, int]
    summary_start: int
    footer_start: int

    def kept(self, cut: int) -> int:
        """Messages of the chunks that end at or before byte ``cut``."""
        done = [n for end, n in zip(self.chunk_ends, self.messages_through, strict=True)
                if end <= cut]
        return done[-1] if done else 0

    def metadata_kept(self, cut: int) -> set[str]:
        return {name for name, end in self.metadata_ends.items() if end <= cut}


def _read_stored(data: bytes) -> list[_Stored]:
    out = []
    for schema, channel, message in NonSeekingReader(io.BytesIO(data)).iter_messages(
        log_time_order=False
    ):
        out.append(_Stored(
            topic=channel.topic, message_encoding=channel.message_encoding,
            channel_metadata=tuple(sorted(channel.metadata.items())),
            schema_name=schema.name if schema else "",
            schema_encoding=schema.encoding if schema else "",
            schema_data=bytes(schema.data) if schema else b"",
            log_time=message.log_time, publish_time=message.publish_time,
            sequence=message.sequence, data=bytes(message.data),
        ))
    return out


def _layout(data: bytes) -> _Layout:
    reader = make_reader(io.BytesIO(data))
    summary = reader.get_summary()
    assert summary is not None
    indexes = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
    through = []
    total = 0
    for index in indexes:
        for offset in index.message_index_offsets.values():
            stream = ReadDataStream(io.BytesIO(data[offset + 9:]))
            total += len(MessageIndex.read(stream).records)
        through.append(total)
    (summary_start,) = struct.unpack_from("<Q", data, len(data) - 8 - 20)
    (header_length,) = struct.unpack_from("<Q", data, 9)
    messages = _read_stored(data)
    assert total == len(messages)
    return _Layout(
        data=data, header_end=8 + 9 + header_length,
        chunk_starts=[c.chunk_start_offset for c in indexes],
        chunk_ends=[c.chunk_start_offset + c.chunk_length for c in indexes],
        messages_through=through, messages=messages,
        metadata_ends={m.name: m.offset + m.length for m in summary.metadata_indexes},
        summary_start=summary_start, footer_start=len(data) - 8 - 29,
    )


@cache
def _flushed_log() -> _Layout:
    """Chunks closed only by flush(): two robots' states, raw invalid bytes in two of
    them, the scenario as metadata and as a message; wall-clock log times."""
    buffer = io.BytesIO()
    log = LogWriter(buffer, chunk_size=10**9)
    scenario = Scenario(name="flushed")
    log.add_scenario(FLEET, scenario)
    log.write(scenario_key(FLEET),
              ScenarioMessage(seq=0, stamp_ns=WALL_EPOCH_NS, fleet=FLEET, scenario=scenario),
              log_time_ns=WALL_EPOCH_NS)
    written_at_flush: list[int] = []
    size_at_flush: list[int] = []
    seq = 0
    for batch in range(6):
        for _ in range(7):
            t = WALL_EPOCH_NS + seq * 20_000_000
            log.write(state_key(FLEET, "leader"), _state(seq, "leader", t), log_time_ns=t + 1)
            log.write(state_key(FLEET, "follower"), _state(seq, "follower", t),
                      log_time_ns=t + 2)
            seq += 1
        if batch in (2, 4):
            log.write_unparsed(state_key(FLEET, "follower"), b"\xffnot json",
                               log_time_ns=WALL_EPOCH_NS + seq * 20_000_000)
        log.flush()
        written_at_flush.append(log.message_count)
        size_at_flush.append(buffer.tell())
    log.close()
    layout = _layout(buffer.getvalue())
    # The oracle agrees with the writer's own bookkeeping: one chunk per flush.
    assert layout.messages_through == written_at_flush
    assert all(end <= size for end, size in zip(layout.chunk_ends, size_at_flush, strict=True))
    assert all(start >= size for start, size in
               zip(layout.chunk_starts[1:], size_at_flush[:-1], strict=True))
    return layout


@cache
def _tiny_chunk_log() -> _Layout:
    """chunk_size=1 closes a chunk after every message: twelve chunks of one message."""
    buffer = io.BytesIO()
    log = LogWriter(buffer, chunk_size=1)
    for seq in range(12):
        robot = "leader" if seq % 2 == 0 else "follower"
        log.write(state_key(FLEET, robot), _state(seq, robot, seq * 1000), log_time_ns=seq * 1000)
    log.flush()
    log.close()
    layout = _layout(buffer.getvalue())
    assert layout.messages_through == list(range(1, 13))
    return layout


@cache
def _simulated_log() -> _Layout:
    scenario = Scenario(duration_s=1.0)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "sim.mcap"
        write_trace(path, simulate(scenario, sampled=True), scenario, "paper")
        return _layout(path.read_bytes())


LOGS: dict[str, Callable[[], _Layout]] = {
    "flushed": _flushed_log, "tiny chunks": _tiny_chunk_log, "simulated": _simulated_log,
}

CUTS: dict[str, Callable[[_Layout], int]] = {
    "inside the header": lambda lay: lay.header_end - 3,
    "just after the header": lambda lay: lay.header_end,
    "inside the first chunk": lambda lay: (lay.chunk_starts[0] + lay.chunk_ends[0]) // 2,
    "one byte short of the first chunk": lambda lay: lay.chunk_ends[0] - 1,
    "at the end of the first chunk": lambda lay: lay.chunk_ends[0],
    "in the middle of the last chunk":
        lambda lay: (lay.chunk_starts[-1] + lay.chunk_ends[-1]) // 2,
    "at the end of the last chunk": lambda lay: lay.chunk_ends[-1],
    "just before the data end": lambda lay: lay.summary_start - 13,
    "inside the summary": lambda lay: (lay.summary_start + lay.footer_start) // 2,
    "just before the footer": lambda lay: lay.footer_start,
    "inside the closing magic": lambda lay: len(lay.data) - 3,
}


def _at_fraction(fraction: float) -> Callable[[_Layout], int]:
    """A cut after the magic, ``fraction`` of the way through the rest of the file."""
    return lambda lay: 8 + int(fraction * (len(lay.data) - 9))


for _i, _fraction in enumerate(np.random.default_rng(20240617).uniform(0.0, 1.0, 6)):
    CUTS[f"random {_i}"] = _at_fraction(float(_fraction))


def _write(tmp_path: Path, data: bytes, name: str = "log.mcap") -> Path:
    path = tmp_path / name
    path.write_bytes(data)
    return path


def _stored_counts(messages: list[_Stored]) -> dict[tuple[str, str], int]:
    counts: dict[tuple[str, str], int] = {}
    for m in messages:
        key = (m.topic, m.schema_name)
        counts[key] = counts.get(key, 0) + 1
    return counts


def _info_counts(info: LogInfo) -> dict[tuple[str, str], int]:
    return {(c.topic, c.schema_name): c.message_count for c in info.channels if c.message_count}


def _assert_repaired(path: Path, expected: list[_Stored], metadata: set[str]) -> None:
    """``path`` reads with the official reader, summary and all, holding ``expected``."""
    with path.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        assert summary.statistics.message_count == len(expected)
        assert {m.name for m in reader.iter_metadata()} == metadata
    assert _read_stored(path.read_bytes()) == expected


# --- complete files -----------------------------------------------------------------

@pytest.mark.parametrize("log", LOGS)
def test_a_complete_log_is_described_from_its_summary_as_a_full_scan_describes_it(
    tmp_path: Path, log: str
) -> None:
    layout = LOGS[log]()
    path = _write(tmp_path, layout.data)
    fast = log_info(path)
    slow = log_info(path, full_scan=True)
    assert fast.read_from == "summary" and slow.read_from == "scan"
    assert fast.model_dump(exclude={"read_from"}) == slow.model_dump(exclude={"read_from"})
    assert fast.status == "complete" and fast.problem is None
    assert fast.message_count == len(layout.messages)
    assert _info_counts(fast) == _stored_counts(layout.messages)


def test_a_simulated_log_reports_times_in_seconds_and_its_robots_with_their_leaders(
    tmp_path: Path,
) -> None:
    info = log_info(_write(tmp_path, _simulated_log().data))
    assert info.clock == "simulated"
    assert (info.start_ns, info.end_ns, info.duration_s) == (0, 10**9, 1.0)
    assert info.start_utc is None and info.end_utc is None
    assert info.message_count == 2 * 51 + 1 and info.invalid_message_count == 0
    assert (info.scenario_name, info.fleet, info.scenario_source) == ("paper", "paper", "metadata")
    assert [(r.id, r.leader) for r in info.robots] == [("leader", None), ("follower", "leader")]
    channels = {c.topic: c for c in info.channels}
    state = channels[state_key("paper", "follower")]
    assert (state.schema_name, state.message_encoding, state.message_count) == (
        "formation.RobotState", "json", 51)
    assert state.rate_msg_per_s == pytest.approx(51.0)
    assert channels[scenario_key("paper")].schema_name == "formation.ScenarioMessage"
    assert info.profile == "formation" and info.metadata == ["formation.scenario"]


def test_a_wall_clock_log_reports_utc_times_and_counts_its_invalid_messages(
    tmp_path: Path,
) -> None:
    info = log_info(_write(tmp_path, _flushed_log().data))
    assert info.clock == "wall"
    assert info.start_ns == WALL_EPOCH_NS
    assert info.start_utc == "2023-11-14T22:13:20.000000Z"
    assert info.end_utc is not None and info.end_utc.startswith("2023-11-14T22:13:20.8")
    assert info.invalid_message_count == 2
    invalid = [c for c in info.channels if c.invalid]
    assert len(invalid) == 1 and invalid[0].raw
    assert invalid[0].topic == RAW_TOPIC
    assert (invalid[0].schema_name, invalid[0].message_encoding) == ("", "application/octet-stream")
    assert invalid[0].metadata == {"formation.invalid": "true",
                                   "formation.envelope": "u32le-topic-length,topic,payload"}
    assert (info.scenario_name, info.fleet) == ("flushed", FLEET)


def test_a_log_whose_scenario_lives_only_in_its_message_still_names_it(tmp_path: Path) -> None:
    path = tmp_path / "msg.mcap"
    scenario = Scenario(name="only_message")
    with LogWriter(path) as log:
        log.write(scenario_key(FLEET),
                  ScenarioMessage(seq=0, stamp_ns=5, fleet=FLEET, scenario=scenario),
                  log_time_ns=5)
    for full_scan in (False, True):
        info = log_info(path, full_scan=full_scan)
        assert (info.scenario_name, info.scenario_source) == ("only_message", "message")


def test_a_log_without_a_scenario_lists_the_robots_of_its_state_topics(tmp_path: Path) -> None:
    info = log_info(_write(tmp_path, _tiny_chunk_log().data))
    assert info.scenario_name is None and info.scenario_source is None
    assert info.fleet == FLEET
    assert [(r.id, r.leader) for r in info.robots] == [("follower", None), ("leader", None)]
    assert any("no scenario" in note for note in info.notes)


def test_repairing_a_complete_log_copies_it_byte_for_byte(tmp_path: Path) -> None:
    layout = _flushed_log()
    src = _write(tmp_path, layout.data)
    result = repair_log(src, tmp_path / "out" / "copy.mcap")
    assert result.copied_verbatim and result.source_status == "complete"
    assert result.message_count == len(layout.messages)
    assert (tmp_path / "out" / "copy.mcap").read_bytes() == layout.data
    assert [p.name for p in (tmp_path / "out").iterdir()] == ["copy.mcap"]


# --- files cut short ----------------------------------------------------------------

@pytest.mark.parametrize("cut_at", CUTS)
@pytest.mark.parametrize("log", LOGS)
def test_a_cut_log_keeps_exactly_the_messages_of_its_complete_chunks(
    tmp_path: Path, log: str, cut_at: str
) -> None:
    layout = LOGS[log]()
    cut = CUTS[cut_at](layout)
    kept = layout.messages[: layout.kept(cut)]
    src = _write(tmp_path, layout.data[:cut])

    info = log_info(src)
    assert info.status == "truncated" and info.problem
    assert info.read_from == "scan"
    assert info.message_count == len(kept)
    assert _info_counts(info) == _stored_counts(kept)
    assert info.invalid_message_count == sum(1 for m in kept if m.schema_name == "")
    if kept:
        assert info.start_ns == min(m.log_time for m in kept)
        assert info.end_ns == max(m.log_time for m in kept)
    else:
        assert info.start_ns is None and info.clock is None

    dst = tmp_path / "repaired.mcap"
    result = repair_log(src, dst)
    assert result.message_count == len(kept) and not result.copied_verbatim
    assert result.source_status == "truncated" and result.problem == info.problem
    _assert_repaired(dst, kept, layout.metadata_kept(cut))
    again = log_info(dst)
    assert again.status == "complete" and again.read_from == "summary"
    assert again.message_count == len(kept)
    assert _info_counts(again) == _stored_counts(kept)


def test_every_cut_of_a_log_of_one_message_chunks_keeps_the_chunks_before_it(
    tmp_path: Path,
) -> None:
    layout = _tiny_chunk_log()
    path = tmp_path / "cut.mcap"
    for cut in range(layout.header_end - 4, len(layout.data), 7):
        path.write_bytes(layout.data[:cut])
        info = log_info(path)
        assert info.status == "truncated", cut
        assert info.message_count == layout.kept(cut), cut


def test_a_header_cut_short_is_a_truncated_log_with_nothing_recovered(tmp_path: Path) -> None:
    layout = _flushed_log()
    src = _write(tmp_path, layout.data[:12])
    assert check_log_start(src) is None
    info = log_info(src)
    assert (info.status, info.message_count, info.profile) == ("truncated", 0, None)
    result = repair_log(src, tmp_path / "empty.mcap")
    assert result.message_count == 0
    _assert_repaired(tmp_path / "empty.mcap", [], set())


# --- corrupt files ------------------------------------------------------------------

def _garbage(n_bytes: int, seed: int) -> bytes:
    return np.random.default_rng(seed).bytes(n_bytes)


def _all_but_chunk(layout: _Layout, k: int) -> list[_Stored]:
    """The messages of every chunk but chunk ``k``, in file order."""
    through = layout.messages_through
    return layout.messages[: through[k - 1]] + layout.messages[through[k]:]


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_garbage_inserted_into_a_chunk_loses_that_chunk_only(
    tmp_path: Path, seed: int
) -> None:
    layout = _flushed_log()
    k = 2
    at = (layout.chunk_starts[k] + layout.chunk_ends[k]) // 2
    src = _write(tmp_path, layout.data[:at] + _garbage(37, seed) + layout.data[at:])
    kept = _all_but_chunk(layout, k)
    assert len(kept) < len(layout.messages)
    info = log_info(src)
    assert info.status == "corrupt" and info.problem
    assert info.message_count == len(kept)
    result = repair_log(src, tmp_path / "repaired.mcap")
    assert result.source_status == "corrupt" and result.message_count == len(kept)
    _assert_repaired(tmp_path / "repaired.mcap", kept, set(layout.metadata_ends))


def test_garbage_between_two_chunks_keeps_the_chunks_before_and_after_it(
    tmp_path: Path,
) -> None:
    layout = _flushed_log()
    k = 3
    at = layout.chunk_starts[k + 1]
    src = _write(tmp_path, layout.data[:at] + _garbage(100, 9) + layout.data[at:])
    kept = layout.messages
    info = log_info(src)
    assert info.status == "corrupt"
    assert info.message_count == len(kept)
    result = repair_log(src, tmp_path / "repaired.mcap")
    _assert_repaired(tmp_path / "repaired.mcap", kept, set(layout.metadata_ends))
    assert result.message_count == len(kept)


def _silently_corrupted(layout: _Layout, k: int) -> bytes:
    """``layout.data`` with one byte of chunk ``k``'s zstd data changed so that it still
    decompresses, to different bytes: only the chunk's CRC can tell."""
    head = 9 + 8 + 8 + 8 + 4 + 4 + 4 + 8  # opcode, length, times, size, crc, "zstd", length
    start, end = layout.chunk_starts[k] + head, layout.chunk_ends[k]
    original = zstandard.ZstdDecompressor().decompress(layout.data[start:end])
    for at in range(start + (end - start) // 2, end):
        changed = bytearray(layout.data)
        changed[at] ^= 0x20
        try:
            out = zstandard.ZstdDecompressor().decompress(bytes(changed[start:end]))
        except zstandard.ZstdError:
            continue
        if len(out) == len(original) and out != original:
            return bytes(changed)
    raise AssertionError("no silent corruption found")


def test_a_chunk_altered_in_place_is_not_recovered_but_the_others_are(tmp_path: Path) -> None:
    layout = _flushed_log()
    k = 2
    src = _write(tmp_path, _silently_corrupted(layout, k))
    info = log_info(src, full_scan=True)
    assert info.status == "corrupt"
    assert info.message_count == len(_all_but_chunk(layout, k))


# --- bad input ----------------------------------------------------------------------

BAD_FILES: dict[str, tuple[bytes | None, str]] = {
    "missing": (None, "no such file"),
    "empty": (b"", "empty file"),
    "text": (b"hello, world\n", "not an MCAP file"),
    "part of the magic": (MCAP_MAGIC[:5], "inside the MCAP magic"),
    "garbage after the magic": (MCAP_MAGIC + b"garbage!" * 8, "not an MCAP file"),
    "a header of absurd length":
        (MCAP_MAGIC + b"\x01" + struct.pack("<Q", 2**40) + b"x" * 40, "not an MCAP file"),
    "a header whose profile overruns it":
        (MCAP_MAGIC + b"\x01" + struct.pack("<QI", 12, 4000) + b"abc", "overruns"),
    "a header that is not UTF-8":
        (MCAP_MAGIC + b"\x01" + struct.pack("<QI", 10, 2) + b"\xff\xfe" + b"\0" * 4,
         "not UTF-8"),
}


@pytest.mark.parametrize("command", ["info", "repair"])
@pytest.mark.parametrize("case", BAD_FILES)
def test_bad_input_is_a_one_line_log_error_naming_the_file(
    tmp_path: Path, case: str, command: str
) -> None:
    content, expected = BAD_FILES[case]
    path = tmp_path / "bad.mcap"
    if content is not None:
        path.write_bytes(content)
    with pytest.raises(LogError) as caught:
        if command == "info":
            run_info(path)
        else:
            run_repair(path, tmp_path / "out.mcap")
    message = str(caught.value)
    assert expected in message and str(path) in message and "\n" not in message
    assert not (tmp_path / "out.mcap").exists()


def test_a_directory_is_not_a_log(tmp_path: Path) -> None:
    with pytest.raises(LogError, match="not a regular file"):
        log_info(tmp_path)


@pytest.mark.parametrize("alias", ["same path", "symlink", "hard link"])
def test_repair_refuses_to_overwrite_its_input(tmp_path: Path, alias: str) -> None:
    data = _flushed_log().data
    src = _write(tmp_path, data[: len(data) // 2])
    dst = src
    if alias == "symlink":
        dst = tmp_path / "link.mcap"
        dst.symlink_to(src)
    elif alias == "hard link":
        dst = tmp_path / "hard.mcap"
        os.link(src, dst)
    with pytest.raises(LogError, match="is the input"):
        repair_log(src, dst)
    assert src.read_bytes() == data[: len(data) // 2]


def test_repair_into_a_place_it_cannot_write_is_a_log_error(tmp_path: Path) -> None:
    src = _write(tmp_path, _flushed_log().data)
    blocker = _write(tmp_path, b"a file", "blocker")
    with pytest.raises(LogError, match="cannot write"):
        repair_log(src, blocker / "out.mcap")
    with pytest.raises(LogError, match="is a directory"):
        repair_log(src, tmp_path)


# --- the commands' output -----------------------------------------------------------

def test_info_prints_a_table_or_json_for_scripts(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    layout = _flushed_log()
    src = _write(tmp_path, layout.data[: layout.chunk_ends[2] + 5])
    assert run_info(src) == 0
    text = capsys.readouterr().out
    assert "truncated" in text and f"{layout.messages_through[2]} complete messages" in text
    assert state_key(FLEET, "follower") in text and "follows leader" in text
    assert "kept raw as invalid" in text
    assert run_info(src, as_json=True) == 0
    info = LogInfo.model_validate(json.loads(capsys.readouterr().out))
    assert info == log_info(src)


def test_repair_says_what_it_recovered_and_what_stopped_the_read(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    layout = _flushed_log()
    src = _write(tmp_path, layout.data[: layout.chunk_ends[1] + 3])
    assert run_repair(src, tmp_path / "fixed.mcap") == 0
    out = capsys.readouterr().out
    assert "truncated" in out and "ends before its footer" in out
    assert f"recovered {layout.messages_through[1]} messages" in out


# --- anything at all ----------------------------------------------------------------

def _only_log_errors(data: bytes) -> None:
    """info and repair of ``data`` either succeed or raise LogError."""
    with tempfile.TemporaryDirectory() as tmp:
        src = Path(tmp) / "in.mcap"
        src.write_bytes(data)
        try:
            log_info(src)
            info = log_info(src, full_scan=True)
        except LogError:
            info = None
        try:
            result = repair_log(src, Path(tmp) / "out.mcap")
        except LogError:
            assert info is None
            return
        assert info is not None and result.message_count == info.message_count
        assert result.source_status == info.status
        _assert_repaired_file_reads(Path(tmp) / "out.mcap", result.message_count)


def _assert_repaired_file_reads(path: Path, count: int) -> None:
    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics is not None
    assert summary.statistics.message_count == count


_HEADER = _flushed_log().data[: _flushed_log().header_end]
_FUZZ = settings(max_examples=150, deadline=None,
                 suppress_health_check=[HealthCheck.too_slow])


@_FUZZ
@given(data=st.binary(max_size=400), prefix=st.sampled_from([b"", MCAP_MAGIC, _HEADER]))
def test_random_bytes_give_a_log_error_or_a_report_never_anything_else(
    data: bytes, prefix: bytes
) -> None:
    _only_log_errors(prefix + data)


@_FUZZ
@given(
    cut=st.integers(0, 10**6), at=st.integers(0, 10**6), garbage=st.binary(max_size=64),
    overwrite=st.booleans(),
)
def test_a_mangled_log_gives_a_log_error_or_a_report_never_anything_else(
    cut: int, at: int, garbage: bytes, overwrite: bool
) -> None:
    data = _flushed_log().data
    at %= len(data) + 1
    tail = data[at + len(garbage):] if overwrite else data[at:]
    mangled = data[:at] + garbage + tail
    _only_log_errors(mangled[: cut % (len(mangled) + 1)])
