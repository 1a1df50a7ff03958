"""The raw channel: off-contract topics and bytes that are no valid message go to one
channel with their topic kept, the recorder caps the channels it gives keys, and every
log command reads, counts, copies or replays what the raw channel holds."""

from __future__ import annotations

import io
from pathlib import Path

import pytest
from mcap.reader import make_reader

from bus.keys import scenario_key, state_key
from bus.messages import Pose2D, RobotState, ScenarioMessage, Twist2D, WheelSpeeds
from bus.recording import RAW_TOPIC, LogReader, LogWriter, RecorderCounts
from bus.recording import recorder as recorder_module
from bus.recording.raw import unwrap, wrap
from bus.recording.reader import LoggedMessage
from bus.recording.recorder import MessageSorter, RecorderStats
from robots.errors import LogError
from robots.scenario import RobotConfig, Scenario
from supervisor.offline.export_cmd import run_export
from supervisor.offline.info_cmd import log_info, run_info
from supervisor.offline.log_series import load_series
from supervisor.offline.repair_cmd import repair_log
from supervisor.offline.replay_cmd import ReceivedMessages

FLEET = "raw"
T0_NS = 1_700_000_000 * 10**9


def _state(robot_id: str, seq: int) -> bytes:
    return RobotState(
        robot_id=robot_id, seq=seq, stamp_ns=T0_NS + seq, sim_time_s=seq * 0.02,
        mode="leading", pose=Pose2D(x_m=0.0, y_m=0.0, theta_rad=0.0),
        twist=Twist2D(v_mps=0.0, omega_rad_s=0.0),
        wheels=WheelSpeeds(left_rad_s=0.0, right_rad_s=0.0),
    ).model_dump_json().encode()


@pytest.mark.parametrize(("topic", "payload"), [
    ("formation/raw/robot/a/state", b"\x00garbage"),
    ("formation/raw/x", b""),
    ("formation/raw/\udcff/odd", b"{}"),  # a lone surrogate, as a str key may hold
    ("", b"payload"),
])
def test_an_envelope_gives_back_the_topic_and_the_bytes_it_wrapped(
    topic: str, payload: bytes,
) -> None:
    assert unwrap(wrap(topic, payload)) == (topic, payload)


@pytest.mark.parametrize(("data", "says"), [
    (b"\x01\x00", "at least the 4-byte topic length"),
    (b"\xff\x00\x00\x00abc", "runs past its end"),
    (b"\x02\x00\x00\x00\xff\xfe", "not UTF-8"),
])
def test_a_damaged_envelope_is_a_one_line_log_error(data: bytes, says: str) -> None:
    with pytest.raises(LogError, match=says):
        unwrap(data)


def _raw_log(path: Path, topics: int) -> None:
    """A state channel of robot ``a``, then ``topics`` distinct off-contract topics, then
    robot ``a`` again."""
    with LogWriter(path, chunk_size=4096) as log:
        log.write_raw(state_key(FLEET, "a"), RobotState, _state("a", 0),
                      log_time_ns=T0_NS, publish_time_ns=T0_NS, sequence=0)
        for i in range(topics):
            log.write_unparsed(f"formation/{FLEET}/stranger/{i}", b"junk %d" % i,
                               log_time_ns=T0_NS + 1 + i)
        log.write_raw(state_key(FLEET, "a"), RobotState, _state("a", 1),
                      log_time_ns=T0_NS + topics + 1, publish_time_ns=T0_NS, sequence=1)
        log.add_recorder_counts(RecorderCounts(received=topics + 5, written=topics + 2,
                                               invalid=topics, dropped=3, dropped_bytes=30))


def test_a_thousand_off_contract_topics_take_one_channel_and_keep_their_topics(
    tmp_path: Path,
) -> None:
    path = tmp_path / "raw.mcap"
    _raw_log(path, 1000)
    with path.open("rb") as f:  # the official reader
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics is not None
    assert sorted(c.topic for c in summary.channels.values()) == [
        RAW_TOPIC, state_key(FLEET, "a")]
    assert summary.statistics.message_count == 1002
    reader = LogReader(path)
    raw = [m for m in reader.messages() if m.raw]
    assert [m.received() for m in raw] == [
        (f"formation/{FLEET}/stranger/{i}", b"junk %d" % i) for i in range(1000)]
    assert all(m.topic == RAW_TOPIC and m.schema_name == "" for m in raw)


def test_info_shows_the_raw_channel_and_the_recorders_counts(
    tmp_path: Path, capsys: pytest.CaptureFixture[str],
) -> None:
    path = tmp_path / "raw.mcap"
    _raw_log(path, 50)
    for full_scan in (False, True):
        info = log_info(path, full_scan=full_scan)
        (raw,) = [c for c in info.channels if c.raw]
        assert (raw.topic, raw.message_count, raw.invalid) == (RAW_TOPIC, 50, True)
        assert info.invalid_message_count == 50
        assert info.recorder == RecorderCounts(received=55, written=52, invalid=50, dropped=3,
                                               dropped_bytes=30)
    run_info(path)
    text = capsys.readouterr().out
    assert "(kept raw, each with its topic)" in text
    assert "received 55, wrote 52 (50 invalid or off the contract, kept raw), dropped 3" in text


def test_repair_and_export_copy_the_raw_channel_with_every_envelope(
    tmp_path: Path, capsys: pytest.CaptureFixture[str],
) -> None:
    path = tmp_path / "raw.mcap"
    _raw_log(path, 20)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes()[:-200])  # no footer: repair reads it front to back
    repair_log(cut, tmp_path / "repaired.mcap")
    assert run_export(path, tmp_path / "export.mcap") == 0
    capsys.readouterr()
    want = [m.received() for m in LogReader(path).messages() if m.raw]
    for copy in ("repaired.mcap", "export.mcap"):
        got = [m.received() for m in LogReader(tmp_path / copy).messages() if m.raw]
        assert got == want, copy


def test_analyze_counts_the_raw_messages_it_skips(tmp_path: Path) -> None:
    path = tmp_path / "raw.mcap"
    _raw_log(path, 30)
    log = load_series(path)
    assert (log.raw_messages, log.invalid_messages) == (30, 30)
    assert log.robots["a"].seq.tolist() == [0, 1]


def test_replay_puts_each_raw_message_back_on_the_topic_it_came_on(tmp_path: Path) -> None:
    path = tmp_path / "raw.mcap"
    _raw_log(path, 5)
    received = ReceivedMessages(LogReader(path).messages())
    messages, damaged = list(received), received.damaged
    assert damaged == 0
    assert [(m.topic, m.data) for m in messages if m.schema_name == ""] == [
        (f"formation/{FLEET}/stranger/{i}", b"junk %d" % i) for i in range(5)]
    assert not any(m.raw for m in messages)


def test_replay_skips_and_counts_a_raw_message_whose_envelope_is_damaged() -> None:
    envelope = wrap("formation/raw/x", b"fine")
    good = LoggedMessage(RAW_TOPIC, "", 1, 1, 1, 0, envelope, raw=True)
    bad = LoggedMessage(RAW_TOPIC, "", 1, 2, 2, 0, b"\xff\xff\xff\xff" + envelope[4:],
                        raw=True)
    received = ReceivedMessages([good, bad])
    messages, damaged = list(received), received.damaged
    assert damaged == 1
    assert [(m.topic, m.data) for m in messages] == [("formation/raw/x", b"fine")]


def _sorter(buffer: io.BytesIO) -> tuple[LogWriter, MessageSorter]:
    writer = LogWriter(buffer)
    return writer, MessageSorter(writer, RecorderStats())


def test_the_recorder_gives_channels_only_to_valid_contract_messages(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setattr(recorder_module, "MAX_CONTRACT_CHANNELS", 3)
    buffer = io.BytesIO()
    writer, sorter = _sorter(buffer)
    sorter.write(state_key(FLEET, "a"), b"not json", T0_NS)  # invalid: no channel spent
    sorter.write(f"formation/{FLEET}/stranger", b"{}", T0_NS)  # off the contract
    for i in range(6):  # valid states of six robots: three get a channel, three go raw
        sorter.write(state_key(FLEET, f"s{i}"), _state(f"s{i}", i), T0_NS + i)
    sorter.write(state_key(FLEET, "s0"), _state("s0", 9), T0_NS + 9)  # has its channel
    writer.close()
    stats = sorter.stats
    assert (stats.written, stats.invalid, stats.over_cap) == (4, 2, 3)
    assert writer.channel_count == 3
    assert len(stats.per_topic) == 3  # bounded with the channels
    with io.BytesIO(buffer.getvalue()) as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    assert len(summary.channels) == 4  # three keys and the raw channel


def test_a_robot_of_the_scenario_gets_its_channel_past_the_cap(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setattr(recorder_module, "MAX_CONTRACT_CHANNELS", 2)
    writer, sorter = _sorter(io.BytesIO())
    scenario = Scenario(robots=[RobotConfig(id="leader"), RobotConfig(id="late", leader="leader")])
    sorter.write(scenario_key(FLEET), ScenarioMessage(
        seq=0, stamp_ns=T0_NS, fleet=FLEET, scenario=scenario).model_dump_json().encode(), T0_NS)
    for i in range(3):  # a stranger's made-up robots fill the cap
        sorter.write(state_key(FLEET, f"fake{i}"), _state(f"fake{i}", i), T0_NS)
    sorter.write(state_key(FLEET, "late"), _state("late", 0), T0_NS)
    writer.close()
    assert writer.has_channel(state_key(FLEET, "late"))
    assert not writer.has_channel(state_key(FLEET, "fake2"))
    assert sorter.stats.over_cap == 2
