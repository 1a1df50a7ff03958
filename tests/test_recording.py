"""MCAP recordings: written by the contract, read back with the official reader."""

from __future__ import annotations

import errno
import io
import json
from pathlib import Path
from typing import IO, cast

import jsonschema
import pytest
from hypothesis import given
from hypothesis import strategies as st
from mcap.reader import make_reader

from bus.keys import scenario_key, state_key
from bus.messages import Pose2D, RobotState, Twist2D, WheelSpeeds, decode, stamp_encoded_state
from bus.recording import LogReader, LogWriter
from bus.recording.full_disk import FullDiskFile
from bus.recording.writer import RecorderCounts
from robots.errors import LogError
from robots.scenario import Scenario
from robots.simulation import simulate
from supervisor.offline.simulation_log import write_trace


def _state(seq: int, robot_id: str = "leader") -> RobotState:
    return RobotState(
        robot_id=robot_id, seq=seq, stamp_ns=1000 * seq, sim_time_s=seq * 0.02,
        mode="leading", pose=Pose2D(x_m=0.01 * seq, y_m=0.0, theta_rad=0.0),
        twist=Twist2D(v_mps=0.05, omega_rad_s=0.0),
        wheels=WheelSpeeds(left_rad_s=5.0, right_rad_s=5.0),
    )


def _validate_all(path: Path) -> tuple[int, set[str]]:
    """Read ``path`` with the official reader; validate every message against its schema."""
    validators: dict[int, jsonschema.protocols.Validator] = {}
    topics: set[str] = set()
    count = 0
    with path.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        for schema, channel, message in reader.iter_messages():
            assert schema is not None
            assert schema.encoding == "jsonschema"
            assert channel.message_encoding == "json"
            if schema.id not in validators:
                cls = jsonschema.validators.validator_for(json.loads(schema.data))
                validators[schema.id] = cls(json.loads(schema.data))
            data = json.loads(message.data)
            validators[schema.id].validate(data)
            assert message.sequence == data["seq"]
            assert message.publish_time == data["stamp_ns"]
            topics.add(channel.topic)
            count += 1
        assert count == summary.statistics.message_count
    return count, topics


def test_a_written_log_reads_back_with_the_official_reader(tmp_path: Path) -> None:
    path = tmp_path / "log.mcap"
    with LogWriter(path) as log:
        for seq in range(5):
            log.write(state_key("f", "leader"), _state(seq), log_time_ns=2000 * seq)
    count, topics = _validate_all(path)
    assert count == 5
    assert topics == {"formation/f/robot/leader/state"}


def test_a_simulated_log_holds_every_state_and_the_scenario(tmp_path: Path) -> None:
    scenario = Scenario(duration_s=1.0)
    trace = simulate(scenario, sampled=True)
    path = tmp_path / "sim.mcap"
    written = write_trace(path, trace, scenario, "paper")
    count, topics = _validate_all(path)
    assert count == written == 2 * 51 + 1
    assert topics == {state_key("paper", "leader"), state_key("paper", "follower"),
                      scenario_key("paper")}
    reader = LogReader(path)
    messages = list(reader.messages())
    stored = reader.scenario()
    assert stored is not None and stored == ("paper", scenario)
    assert not reader.truncated
    states = [m for m in messages if m.topic.endswith("/follower/state")]
    assert [m.sequence for m in states] == list(range(51))
    assert [m.log_time_ns for m in states] == [round(k * 0.02e9) for k in range(51)]


def test_a_log_cut_short_yields_its_complete_chunks_and_says_so(tmp_path: Path) -> None:
    buffer = io.BytesIO()
    log = LogWriter(buffer, chunk_size=10**9)
    for seq in range(10):
        log.write(state_key("f", "leader"), _state(seq), log_time_ns=seq)
    log.flush()  # the first ten are now in a closed chunk
    for seq in range(10, 20):
        log.write(state_key("f", "leader"), _state(seq), log_time_ns=seq)
    log.flush()
    full = buffer.getvalue()
    path = tmp_path / "cut.mcap"
    path.write_bytes(full[: len(full) - 40])  # cut into the second chunk's end
    reader = LogReader(path)
    got = [m.sequence for m in reader.messages()]
    assert got == list(range(10)) or got == list(range(20))
    assert reader.truncated
    assert reader.problem


def test_a_file_that_is_not_mcap_is_rejected_with_its_name(tmp_path: Path) -> None:
    path = tmp_path / "notes.mcap"
    path.write_text("hello")
    with pytest.raises(LogError, match="not an MCAP file"):
        LogReader(path)
    with pytest.raises(LogError, match="no such file"):
        LogReader(tmp_path / "missing.mcap")


@given(robot_id=st.from_regex(r"^[A-Za-z0-9_][A-Za-z0-9_.-]{0,63}$", fullmatch=True),
       seq=st.integers(0, 2**63 - 1), stamp=st.integers(0, 2**63 - 1))
def test_a_state_stamped_after_encoding_decodes_as_the_stamped_state(
    robot_id: str, seq: int, stamp: int,
) -> None:
    state = _state(0, robot_id).model_copy(update={"seq": seq, "stamp_ns": 0})
    data = stamp_encoded_state(state.model_dump_json().encode(), stamp)
    assert decode(RobotState, data) == state.model_copy(update={"stamp_ns": stamp})


def test_stamping_refuses_what_is_not_an_unstamped_state() -> None:
    with pytest.raises(ValueError, match="unstamped"):
        stamp_encoded_state(_state(3).model_dump_json().encode(), 5)
    with pytest.raises(ValueError, match="out of range"):
        stamp_encoded_state(_state(0).model_dump_json().encode(), -1)


def test_a_simulated_log_s_states_are_the_bytes_the_model_itself_writes(tmp_path: Path) -> None:
    scenario = Scenario.model_validate({"duration_s": 1.0})
    out = tmp_path / "sim.mcap"
    write_trace(out, simulate(scenario), scenario, "paper")
    states = [m for m in LogReader(out).messages() if m.topic.endswith("/state")]
    assert len(states) == 2 * 51
    for m in states:
        state = RobotState.model_validate_json(m.data)
        assert m.data == state.model_dump_json().encode()
        assert (m.sequence, m.publish_time_ns) == (state.seq, state.stamp_ns)


def test_the_recorders_counts_are_stored_in_the_file_and_read_back_from_its_summary(
    tmp_path: Path,
) -> None:
    path = tmp_path / "counts.mcap"
    counts = RecorderCounts(received=10, written=7, invalid=2, dropped=3, dropped_bytes=300)
    with LogWriter(path) as w:
        w.write(state_key("f", "leader"), _state(0), log_time_ns=1)
        w.add_recorder_counts(counts)
    assert LogReader(path).recorder_counts() == counts
    reader = LogReader(path)
    list(reader.messages())
    assert reader.recorder_counts() == counts  # also from the metadata read on the way


def test_a_file_without_recorder_counts_has_none(tmp_path: Path) -> None:
    path = tmp_path / "none.mcap"
    with LogWriter(path) as w:
        w.write(state_key("f", "leader"), _state(0), log_time_ns=1)
    assert LogReader(path).recorder_counts() is None
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes()[:-40])
    assert LogReader(cut).recorder_counts() is None


def test_recorder_counts_that_do_not_parse_read_as_zero() -> None:
    counts = RecorderCounts.from_metadata({"received": "12", "dropped": "x", "written": "-4"})
    assert counts == RecorderCounts(received=12, written=0, invalid=0, dropped=0,
                                    dropped_bytes=0)


def test_a_full_disk_refuses_the_write_that_crosses_its_budget_and_every_one_after(
    tmp_path: Path,
) -> None:
    path = tmp_path / "full.bin"
    with FullDiskFile(path, 10) as f:
        assert f.write(b"12345") == 5
        with pytest.raises(OSError, match="No space left") as exc:
            f.write(b"123456")
        assert exc.value.errno == errno.ENOSPC
        with pytest.raises(OSError):
            f.write(b"1")
        with pytest.raises(OSError):
            f.flush()
    assert path.read_bytes() == b"12345"


def test_a_writer_abandoned_on_a_full_disk_leaves_its_flushed_chunks_readable(
    tmp_path: Path,
) -> None:
    path = tmp_path / "full.mcap"
    written = 0
    with FullDiskFile(path, 20_000) as f:
        writer = LogWriter(cast(IO[bytes], f))
        with pytest.raises(OSError):
            for seq in range(100_000):
                writer.write(state_key("f", "leader"), _state(seq), log_time_ns=seq)
                written += 1
                if seq % 20 == 0:
                    writer.flush()
        writer.abandon()
        writer.abandon()  # idempotent
    reader = LogReader(path)
    seqs = [m.sequence for m in reader.messages()]
    assert reader.truncated
    assert seqs == list(range(len(seqs)))
    assert written - 21 <= len(seqs) <= written  # at most the chunk being flushed is lost


def test_a_log_of_many_chunks_has_every_chunk_in_its_summary_index(tmp_path: Path) -> None:
    # The writer packs its chunk indexes instead of keeping them as objects (and spills
    # them to a temporary file): the summary must read back the same as mcap's own.
    path = tmp_path / "chunks.mcap"
    with LogWriter(path) as w:
        for seq in range(2000):
            w.write(state_key("f", f"r{seq % 3}"), _state(seq, f"r{seq % 3}"), log_time_ns=seq)
            if seq % 5 == 4:
                w.flush()  # 400 chunks: more than the in-memory spool holds
    with path.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and len(summary.chunk_indexes) == 400
        starts = [c.message_start_time for c in summary.chunk_indexes]
        assert starts == list(range(0, 2000, 5))
        assert all(len(c.message_index_offsets) == 3 for c in summary.chunk_indexes)
        assert [m.log_time for _, _, m in reader.iter_messages(log_time_order=True)] == list(
            range(2000))
