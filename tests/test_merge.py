"""``formation merge`` and reading several recordings as one run, on synthetic MCAP files
read back with the official reader."""

from __future__ import annotations

import json
from collections.abc import Iterable
from pathlib import Path

import pytest
from mcap.reader import make_reader
from mcap.writer import Writer

from bus.keys import scenario_key, state_key, tick_key
from bus.messages import Pose2D, RobotState, ScenarioMessage, TickMessage, Twist2D, WheelSpeeds
from bus.recording import LogWriter
from bus.recording import merge as merge_module
from bus.recording.clock import CLOCK_METADATA, clock_metadata
from bus.recording.merge import LogSet, MergeError
from bus.recording.replay import ReplayPlan
from robots.errors import LogError
from robots.scenario import Scenario
from robots.simulation import simulate
from supervisor.cli import EXIT_BAD_INPUT, main
from supervisor.offline.info_cmd import log_set_info
from supervisor.offline.merge_cmd import merge_logs
from supervisor.offline.replay_cmd import ReceivedMessages
from supervisor.offline.simulation_log import write_trace

FLEET = "f"
T0_NS = 1_700_000_000 * 10**9


def _state(robot_id: str, seq: int) -> RobotState:
    return RobotState(
        robot_id=robot_id, seq=seq, stamp_ns=T0_NS + seq, sim_time_s=seq * 0.02,
        mode="leading", pose=Pose2D(x_m=0.01 * seq, y_m=0.0, theta_rad=0.0),
        twist=Twist2D(v_mps=0.05, omega_rad_s=0.0),
        wheels=WheelSpeeds(left_rad_s=5.0, right_rad_s=5.0))


def _recording(path: Path, host: str, entries: Iterable[tuple[str, int, int]]) -> Path:
    """A recording of ``host`` holding, in file order, (robot or 'tick', seq, log time)."""
    with LogWriter(path) as w:
        w.add_metadata(CLOCK_METADATA, clock_metadata(host))
        for who, seq, log_time_ns in entries:
            if who == "tick":
                w.write(tick_key(FLEET), TickMessage(seq=seq, stamp_ns=T0_NS, tick=seq),
                        log_time_ns=log_time_ns)
            else:
                w.write(state_key(FLEET, who), _state(who, seq), log_time_ns=log_time_ns)
    return path


def _read(path: Path) -> list[tuple[str, int, int]]:
    """(topic, sequence, log time) of every message in file order, by the official reader."""
    with path.open("rb") as f:
        return [(channel.topic, message.sequence, message.log_time)
                for _, channel, message in make_reader(f).iter_messages(log_time_order=False)]


@pytest.fixture
def two_hosts(tmp_path: Path) -> tuple[Path, Path]:
    a = _recording(tmp_path / "run.a.mcap", "a", [
        ("tick", 0, T0_NS + 10), ("leader", 0, T0_NS + 20), ("tick", 1, T0_NS + 40),
        ("leader", 1, T0_NS + 50)])
    b = _recording(tmp_path / "run.b.mcap", "b", [
        ("f1", 0, T0_NS + 20), ("f1", 1, T0_NS + 45)])
    return a, b


def test_a_merge_holds_every_message_in_log_time_order_ties_in_the_order_of_the_inputs(
    tmp_path: Path, two_hosts: tuple[Path, Path],
) -> None:
    out = tmp_path / "merged.mcap"
    merge_logs(list(two_hosts), out)
    assert _read(out) == [
        (tick_key(FLEET), 0, T0_NS + 10), (state_key(FLEET, "leader"), 0, T0_NS + 20),
        (state_key(FLEET, "f1"), 0, T0_NS + 20), (tick_key(FLEET), 1, T0_NS + 40),
        (state_key(FLEET, "f1"), 1, T0_NS + 45), (state_key(FLEET, "leader"), 1, T0_NS + 50)]


def test_the_same_topic_schema_and_encoding_in_two_files_is_one_channel_and_one_schema(
    tmp_path: Path,
) -> None:
    a = _recording(tmp_path / "a.mcap", "a", [("leader", 0, T0_NS), ("tick", 0, T0_NS + 1)])
    b = _recording(tmp_path / "b.mcap", "b", [("leader", 1, T0_NS + 2), ("tick", 1, T0_NS + 3)])
    out = tmp_path / "merged.mcap"
    _, counts = merge_logs([a, b], out)
    with out.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    assert sorted(c.topic for c in summary.channels.values()) == [
        tick_key(FLEET), state_key(FLEET, "leader")]
    assert sorted(s.name for s in summary.schemas.values()) == [
        "formation.RobotState", "formation.TickMessage"]
    assert (counts.messages, counts.channels, counts.schemas) == (4, 2, 2)


def _with_schema(path: Path, schema_data: bytes, encoding: str = "json") -> Path:
    with path.open("wb") as f:
        w = Writer(f)
        w.start(profile="formation")
        schema = w.register_schema("formation.RobotState", "jsonschema", schema_data)
        channel = w.register_channel(state_key(FLEET, "leader"), encoding, schema)
        w.add_message(channel, log_time=T0_NS, data=b"{}", publish_time=T0_NS)
        w.finish()
    return path


@pytest.mark.parametrize(("data", "encoding", "said"), [
    (b'{"type": "object"}', "json", "schema 'formation.RobotState' with other data"),
    (None, "cbor", "message encoding 'cbor' against 'json'"),
])
def test_the_same_topic_with_another_schema_or_encoding_is_refused_naming_both_files(
    tmp_path: Path, data: bytes | None, encoding: str, said: str,
) -> None:
    a = _recording(tmp_path / "a.mcap", "a", [("leader", 0, T0_NS)])
    with a.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    ours = next(iter(s.data for s in summary.schemas.values()))
    b = _with_schema(tmp_path / "b.mcap", ours if data is None else data, encoding)
    out = tmp_path / "merged.mcap"
    with pytest.raises(MergeError) as caught:
        merge_logs([a, b], out)
    text = str(caught.value)
    assert said in text and str(a) in text and str(b) in text
    assert f"topic {state_key(FLEET, 'leader')!r}" in text
    assert not out.exists()
    assert list(tmp_path.glob(".merged.mcap.*")) == []  # no half-written output


def test_a_file_cut_short_is_merged_as_far_as_it_goes_with_a_warning(
    tmp_path: Path, two_hosts: tuple[Path, Path], capsys: pytest.CaptureFixture[str],
) -> None:
    a, _ = two_hosts
    long = _recording(tmp_path / "run.c.mcap", "c", [("f2", n, T0_NS + 100 + n)
                                                      for n in range(2000)])
    whole = _read(long)
    cut = tmp_path / "cut.mcap"
    data = long.read_bytes()
    cut.write_bytes(data[: len(data) * 2 // 3])  # no summary, no footer
    out = tmp_path / "merged.mcap"
    assert main(["merge", str(a), str(cut), str(out)]) == 0
    err = capsys.readouterr().err
    assert f"warning: {cut} is truncated" in err
    merged = [m for m in _read(out) if m[0] == state_key(FLEET, "f2")]
    assert 0 < len(merged) < len(whole)
    assert merged == whole[: len(merged)]  # what it holds, intact and in order


def test_an_input_out_of_log_time_order_within_the_window_is_sorted_and_beyond_it_refused(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
) -> None:
    shuffled = _recording(tmp_path / "a.mcap", "a", [
        ("leader", 0, T0_NS + 30), ("leader", 1, T0_NS + 20), ("leader", 2, T0_NS + 10)])
    out = tmp_path / "merged.mcap"
    merge_logs([shuffled], out)
    assert [t for _, _, t in _read(out)] == [T0_NS + 10, T0_NS + 20, T0_NS + 30]
    monkeypatch.setattr(merge_module, "REORDER_WINDOW", 1)
    with pytest.raises(MergeError, match="not in log-time order"):
        merge_logs([shuffled], out, force=True)


def test_every_inputs_metadata_is_kept_under_its_host_and_its_attachments_too(
    tmp_path: Path, two_hosts: tuple[Path, Path],
) -> None:
    a, b = two_hosts
    with_attachment = tmp_path / "c.mcap"
    with with_attachment.open("wb") as f:
        w = Writer(f)
        w.start(profile="formation")
        w.add_attachment(create_time=1, log_time=2, name="notes.txt", media_type="text/plain",
                         data=b"the operator's notes")
        w.add_metadata(CLOCK_METADATA, {"host": "a"})  # the same host again: labelled apart
        w.finish()
    out = tmp_path / "merged.mcap"
    merge_logs([a, b, with_attachment], out)
    with out.open("rb") as f:
        reader = make_reader(f)
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        attachments = [(x.name, x.media_type, bytes(x.data)) for x in reader.iter_attachments()]
    assert metadata[f"{CLOCK_METADATA}/a#1"]["host"] == "a"
    assert metadata[f"{CLOCK_METADATA}/b"]["host"] == "b"
    assert metadata[f"{CLOCK_METADATA}/a#3"] == {"host": "a"}
    inputs = json.loads(metadata["formation.merge"]["inputs"])
    assert [i["file"] for i in inputs] == [str(a), str(b), str(with_attachment)]
    assert attachments == [("notes.txt", "text/plain", b"the operator's notes")]


def test_two_inputs_of_different_runs_are_refused(tmp_path: Path) -> None:
    paths = []
    for name in ("one", "two"):
        path = tmp_path / f"{name}.mcap"
        with LogWriter(path) as w:
            w.write(scenario_key(FLEET), ScenarioMessage(
                seq=0, stamp_ns=T0_NS, fleet=FLEET, scenario=Scenario(name=name)),
                log_time_ns=T0_NS)
            w.add_scenario(FLEET, Scenario(name=name))
        paths.append(path)
    with pytest.raises(MergeError, match="not recordings of one run"):
        merge_logs(paths, tmp_path / "merged.mcap")


@pytest.mark.parametrize(("case", "says"), [
    ("missing", "nope.mcap: no such file"),
    ("not mcap", "notes.txt: not an MCAP file"),
    ("a folder", "folder: not a regular file"),
    ("output exists", "merged.mcap: exists; give --force to replace it"),
    ("output is an input", "run.a.mcap: is the input"),
    ("output is an input, forced", "run.a.mcap: is the input"),
    ("the same file twice", "the same file as"),
])
def test_a_bad_input_or_output_is_one_line_naming_it_with_exit_2(
    tmp_path: Path, two_hosts: tuple[Path, Path], capsys: pytest.CaptureFixture[str],
    case: str, says: str,
) -> None:
    a, b = two_hosts
    out = tmp_path / "merged.mcap"
    notes = tmp_path / "notes.txt"
    notes.write_text("not MCAP\n", encoding="utf-8")
    (tmp_path / "folder").mkdir()
    cases: dict[str, list[Path | str]] = {
        "missing": [a, tmp_path / "nope.mcap", out],
        "not mcap": [a, notes, out],
        "a folder": [a, tmp_path / "folder", out],
        "output exists": [a, b, out],
        "output is an input": [a, b, a],
        "output is an input, forced": [a, b, a, "--force"],
        "the same file twice": [a, a, out],
    }
    argv = cases[case]
    if case == "output exists":
        out.write_bytes(b"keep me")
    before = a.read_bytes()
    assert main(["merge", *map(str, argv)]) == EXIT_BAD_INPUT
    err = capsys.readouterr().err
    assert says in err and len(err.strip().splitlines()) == 1
    assert a.read_bytes() == before
    if case == "output exists":
        assert out.read_bytes() == b"keep me"
        assert main(["merge", str(a), str(b), str(out), "--force"]) == 0
        assert len(_read(out)) == 6


def _split_by_host(tmp_path: Path) -> tuple[Path, Path, Path]:
    """A simulated run split as two hosts' recorders would: the follower's states on b,
    all the rest on a; and the whole run."""
    scenario = Scenario(duration_s=1.0)
    whole = tmp_path / "whole.mcap"
    write_trace(whole, simulate(scenario, sampled=True), scenario, scenario.name)
    reader_a, reader_b = (tmp_path / "run.a.mcap").open("wb"), (tmp_path / "run.b.mcap").open("wb")
    with whole.open("rb") as f, reader_a as fa, reader_b as fb:
        source = make_reader(f)
        writers = {"a": Writer(fa), "b": Writer(fb)}
        ids: dict[tuple[str, int], int] = {}
        summary = source.get_summary()
        assert summary is not None
        for w in writers.values():
            w.start(profile="formation")
        for name, w in writers.items():
            w.add_metadata(CLOCK_METADATA, {"host": name})
            for m in source.iter_metadata():
                w.add_metadata(m.name, dict(m.metadata))
        for schema, channel, message in source.iter_messages(log_time_order=False):
            host = "b" if channel.topic.endswith("/follower/state") else "a"
            w = writers[host]
            if (host, channel.id) not in ids:
                sid = 0 if schema is None else w.register_schema(schema.name, schema.encoding,
                                                                 schema.data)
                ids[(host, channel.id)] = w.register_channel(
                    channel.topic, channel.message_encoding, sid, dict(channel.metadata))
            w.add_message(ids[(host, channel.id)], log_time=message.log_time,
                          data=message.data, publish_time=message.publish_time,
                          sequence=message.sequence)
        for w in writers.values():
            w.finish()
    return tmp_path / "run.a.mcap", tmp_path / "run.b.mcap", whole


def test_analyze_of_the_set_equals_analyze_of_the_merge_and_info_counts_them_as_one(
    tmp_path: Path, capsys: pytest.CaptureFixture[str],
) -> None:
    a, b, whole = _split_by_host(tmp_path)
    merged = tmp_path / "merged.mcap"
    assert main(["merge", str(a), str(b), str(merged)]) == 0
    reports = []
    for logs in ([a, b], [merged]):
        capsys.readouterr()
        assert main(["analyze", *map(str, logs), "--json", "-"]) == 0
        report = json.loads(capsys.readouterr().out)
        report.pop("path")
        reports.append(report)
    assert reports[0] == reports[1]
    assert [f["robot_id"] for f in reports[0]["followers"]] == ["follower"]
    info = log_set_info([a, b])
    with whole.open("rb") as f:
        stats = make_reader(f).get_summary()
    assert stats is not None and stats.statistics is not None
    assert info.message_count == stats.statistics.message_count
    assert [c.host for c in info.clocks] == ["a", "b"]
    assert info.scenario_name == "paper"


def test_a_set_refuses_the_same_file_twice_and_names_a_missing_one(
    tmp_path: Path, two_hosts: tuple[Path, Path],
) -> None:
    a, _ = two_hosts
    with pytest.raises(MergeError, match="the same file as"):
        LogSet([a, a])
    with pytest.raises(LogError, match="no such file"):
        LogSet([a, tmp_path / "gone.mcap"])


def test_a_replay_of_a_set_goes_out_in_log_time_order_across_its_files(
    two_hosts: tuple[Path, Path], capsys: pytest.CaptureFixture[str],
) -> None:
    received = ReceivedMessages(LogSet(list(two_hosts)).messages())
    messages, damaged = list(received), received.damaged
    plan = ReplayPlan.build(messages, rate=0.0)
    assert damaged == 0
    assert [(m.topic, m.log_time_ns) for m in plan.messages] == [
        (tick_key(FLEET), T0_NS + 10), (state_key(FLEET, "leader"), T0_NS + 20),
        (state_key(FLEET, "f1"), T0_NS + 20), (tick_key(FLEET), T0_NS + 40),
        (state_key(FLEET, "f1"), T0_NS + 45), (state_key(FLEET, "leader"), T0_NS + 50)]
    # Foxglove's playback serves one file: a set is refused before anything starts.
    assert main(["replay", *map(str, two_hosts), "--foxglove"]) == EXIT_BAD_INPUT
    assert "--foxglove: serves one recording" in capsys.readouterr().err
