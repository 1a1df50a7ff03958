"""Replay: pacing (pure, with a fake clock) and a real replay recorded again."""

from __future__ import annotations

import dataclasses
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
import zenoh
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from bus.keys import alive_key
from bus.recording import LoggedMessage, LogReader
from bus.recording.replay import (
    MAX_HELD_BYTES,
    REORDER_WINDOW_NS,
    Lateness,
    ReplayError,
    ReplayPlan,
    ReplaySelection,
    ReplayStream,
    TopicFilter,
    replay,
)
from bus.session import client_config
from fleet_helpers import free_endpoint, wait_alive
from robots.errors import LogError

pytestmark = pytest.mark.fleet


def _msg(topic: str, t_ms: int) -> LoggedMessage:
    return LoggedMessage(topic, "formation.RobotState", 1, t_ms * 1_000_000, 0, 0, b"{}")


class FakeClock:
    def __init__(self) -> None:
        self.now_ns = 1_000

    def __call__(self) -> int:
        return self.now_ns

    def sleep(self, seconds: float) -> bool:
        self.now_ns += round(seconds * 1e9)
        return False


def test_a_replay_keeps_the_recorded_spacing_divided_by_the_rate() -> None:
    clock = FakeClock()
    sent: list[tuple[str, int]] = []
    plan = ReplayPlan.build([_msg("a/b", 0), _msg("a/b", 100), _msg("a/c", 300)], rate=4.0)
    late = replay(plan, lambda k, _d: sent.append((k, clock())), clock_ns=clock,
                  sleep_s=clock.sleep)
    times = [t - sent[0][1] for _, t in sent]
    assert times == [0, 25_000_000, 75_000_000]
    assert late.count == 3 and late.max_ns == 0


def test_an_unpaced_replay_sends_everything_at_once_in_log_time_order() -> None:
    clock = FakeClock()
    sent: list[str] = []
    msgs = [_msg("x/3", 30), _msg("x/1", 10), _msg("x/2", 20)]
    replay(ReplayPlan.build(msgs, rate=0.0), lambda k, _d: sent.append(k), clock_ns=clock,
           sleep_s=clock.sleep)
    assert sent == ["x/1", "x/2", "x/3"]
    assert clock.now_ns == 1_000


def _counted(messages: list[LoggedMessage], pulled: list[int]) -> Iterator[LoggedMessage]:
    for m in messages:
        pulled[0] += 1
        yield m


def test_a_stream_sends_its_first_message_having_read_only_the_reorder_window_ahead() -> None:
    step_ms = 5
    msgs = [_msg(f"formation/f/robot/r{i % 4}/state", i * step_ms) for i in range(100_000)]
    pulled = [0]
    stream = ReplayStream(_counted(msgs, pulled), ReplaySelection(rate=1.0))
    first = next(iter(stream))
    assert first is msgs[0]
    assert pulled[0] == REORDER_WINDOW_NS // (step_ms * 1_000_000) + 1


def test_a_stream_puts_messages_back_in_log_time_order_within_its_window() -> None:
    late = REORDER_WINDOW_NS // 1_000_000 + 50  # ms: further out of order than the window
    msgs = [_msg("a/1", 10), _msg("a/2", 30), _msg("a/3", 20), _msg("a/4", 40 + late),
            _msg("a/5", 40), _msg("a/6", 45 + 2 * late), _msg("a/7", 41)]
    stream = ReplayStream(msgs, ReplaySelection(rate=0.0))
    assert [m.topic for m in stream] == ["a/1", "a/3", "a/2", "a/5", "a/4", "a/7", "a/6"]
    assert stream.out_of_order == 1  # a/7 came after a/4 had gone out


def test_a_stream_holds_no_more_than_its_byte_bound_while_it_reorders() -> None:
    big = LoggedMessage("a/b", "", 1, 0, 0, 0, bytes(MAX_HELD_BYTES // 4))
    msgs = [dataclasses.replace(big, log_time_ns=i) for i in range(10)]  # all in 10 ns
    pulled = [0]
    next(iter(ReplayStream(_counted(msgs, pulled), ReplaySelection(rate=0.0))))
    assert pulled[0] == 5


def test_a_streams_start_offset_counts_from_its_first_message_and_peek_keeps_it() -> None:
    msgs = [_msg("a/x", 0), _msg("formation/a/robot/r1/state", 500),
            _msg("a//b", 800), _msg("formation/a/robot/r1/state", 2000)]
    selection = ReplaySelection(rate=0.0, topics=["formation/**", "a/**"], start_offset_s=0.5)
    stream = ReplayStream(msgs, selection)
    assert stream.peek() is msgs[1] and stream.peek() is msgs[1]
    assert list(stream) == [msgs[1], msgs[3]]
    assert selection.skipped == {}  # "a//b" is left out by --topics, not skipped
    unfiltered = ReplaySelection(rate=0.0)
    assert [m.topic for m in ReplayStream(msgs, unfiltered)] == [
        "a/x", "formation/a/robot/r1/state", "formation/a/robot/r1/state"]
    assert set(unfiltered.skipped) == {"a//b"}


def test_lateness_percentiles_are_within_one_percent_and_the_max_exact() -> None:
    late = Lateness()
    values = [1_000 * (i + 1) for i in range(1_000)]  # 1 us .. 1 ms
    for v in values:
        late.add(v)
    other = Lateness()
    other.add(7_654_321)
    late.merge(other)
    assert late.count == 1_001 and late.max_ns == 7_654_321
    assert late.percentile_ns(50) == pytest.approx(501_000, rel=0.01)
    assert late.percentile_ns(99) == pytest.approx(991_000, rel=0.01)
    assert Lateness().percentile_ns(50) == 0.0


def test_topic_filters_start_offsets_and_fleet_remaps_select_and_rename() -> None:
    msgs = [_msg("formation/a/robot/r1/state", 0), _msg("formation/a/robot/r2/state", 500),
            _msg("formation/a/scenario", 1000), _msg("formation/a/robot/r1/state", 2000)]
    plan = ReplayPlan.build(msgs, topics=["formation/a/robot/r1/**"], start_offset_s=0.0,
                            fleet="b")
    assert [plan.key_for(m.topic) for m in plan.messages] == ["formation/b/robot/r1/state"] * 2
    later = ReplayPlan.build(msgs, start_offset_s=0.75)
    assert [m.log_time_ns for m in later.messages] == [1_000_000_000, 2_000_000_000]
    assert TopicFilter([])("anything/at/all")


@pytest.mark.parametrize("pattern", ["a/*b", "a//b", "a\ud800"],
                         ids=["bad wildcard", "empty chunk", "lone surrogate"])
def test_a_pattern_that_is_not_a_key_expression_is_a_replay_error(pattern: str) -> None:
    with pytest.raises(ReplayError, match="not a valid key expression"):
        TopicFilter([pattern])


def test_a_topic_that_is_not_a_key_expression_passes_no_filter() -> None:
    keep = TopicFilter(["**"])
    assert keep("formation/a/scenario")
    assert not keep("a//b") and not keep("a\ud800")


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [({"rate": -1.0}, "--rate"), ({"rate": float("nan")}, "--rate"),
     ({"topics": ["a//b"]}, "--topics"), ({"start_offset_s": -1.0}, "--start-offset-s")],
)
def test_bad_replay_options_are_rejected_with_the_option_named(
    kwargs: dict[str, object], match: str
) -> None:
    with pytest.raises(ReplayError, match=match):
        ReplayPlan.build([_msg("a", 0)], **kwargs)  # type: ignore[arg-type]
    with pytest.raises(ReplayError, match=match):
        ReplaySelection(**kwargs)  # type: ignore[arg-type]


def _recorded_count(path: Path) -> int:
    """Complete messages in a recording that may still be being written."""
    try:
        return sum(1 for _ in LogReader(path).messages())
    except LogError:  # not created, or its first bytes not written yet
        return 0


def _record_replay(
    src: Path, out: Path, fleet: str, expected: int, *replay_args: str
) -> subprocess.CompletedProcess[str]:
    """Start a router and a recorder of ``fleet``, replay ``src`` into it, and once the
    recorder's file holds ``expected`` messages (it flushes every 0.5 s), stop it."""
    endpoint = free_endpoint()
    procs = [subprocess.Popen([sys.executable, "-m", "supervisor.cli", "router", "--listen",
                               endpoint], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
    try:
        recorder = subprocess.Popen(
            [sys.executable, "-m", "supervisor.cli", "record", str(out), "--fleet", fleet,
             "--connect", endpoint], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        procs.append(recorder)
        with zenoh.open(client_config(endpoint)) as session:
            wait_alive(session, alive_key(fleet, "recorder", "recorder"))
        result = subprocess.run(
            [sys.executable, "-m", "supervisor.cli", "replay", str(src), "--connect", endpoint,
             *replay_args], capture_output=True, text=True, timeout=120)
        assert result.returncode == 0, result.stdout + result.stderr
        assert "lateness against the schedule" in result.stdout or "0" in replay_args
        # The recorder is stopped only once it has everything, so a message the replay lost
        # fails the comparison below instead of a stop that came too early.
        deadline = time.monotonic() + 30.0
        while (count := _recorded_count(out)) < expected and time.monotonic() < deadline:
            time.sleep(0.1)
        assert count <= expected, f"recorded {count} messages, more than the {expected} sent"
        recorder.send_signal(signal.SIGINT)
        assert recorder.wait(timeout=20) == 0
        return result
    finally:
        for p in procs:
            if p.poll() is None:
                p.terminate()
                p.wait(timeout=10)


def _messages(path: Path) -> list[tuple[str, bytes, int]]:
    with path.open("rb") as f:
        return [(c.topic, m.data, m.log_time) for _, c, m in
                make_reader(f).iter_messages(log_time_order=False)]


@pytest.fixture(scope="module")
def recorded_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A real 4 s run of the paper fleet."""
    out = tmp_path_factory.mktemp("replay") / "run.mcap"
    endpoint = free_endpoint()
    result = subprocess.run(
        [sys.executable, "-m", "supervisor.cli", "run", "--duration-s", "4", "--record",
         str(out), "--listen", endpoint, "--quiet"], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stdout
    return out


def test_a_replay_at_rate_4_recorded_again_holds_the_same_messages_in_a_quarter_of_the_time(
    recorded_run: Path, tmp_path: Path
) -> None:
    again = tmp_path / "again.mcap"
    original = _messages(recorded_run)
    _record_replay(recorded_run, again, "paper", len(original), "--rate", "4")
    replayed = _messages(again)
    assert [(t, d) for t, d, _ in replayed] == [(t, d) for t, d, _ in original]
    span = (original[-1][2] - original[0][2]) / 1e9
    replay_span = (replayed[-1][2] - replayed[0][2]) / 1e9
    assert replay_span == pytest.approx(span / 4, rel=0.10)


@pytest.mark.untimed
def test_a_filtered_replay_onto_another_fleet_holds_only_those_topics_under_the_new_name(
    recorded_run: Path, tmp_path: Path
) -> None:
    again = tmp_path / "remapped.mcap"
    original = [d for t, d, _ in _messages(recorded_run)
                if t == "formation/paper/robot/leader/state"]
    _record_replay(recorded_run, again, "ghost", len(original), "--rate", "0", "--fleet",
                   "ghost", "--topics", "formation/paper/robot/leader/**")
    replayed = _messages(again)
    assert {t for t, _, _ in replayed} == {"formation/ghost/robot/leader/state"}
    assert [d for _, d, _ in replayed] == original


@pytest.mark.untimed
def test_replay_of_a_file_cut_short_sends_its_complete_part_and_says_so(
    recorded_run: Path, tmp_path: Path, write_scenario: Callable[[str], Path]
) -> None:
    data = recorded_run.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) * 2 // 3])
    reader = LogReader(cut)
    complete = list(reader.messages())
    assert reader.truncated
    again = tmp_path / "from_cut.mcap"
    result = _record_replay(cut, again, "paper", len(complete), "--rate", "0")
    assert [(m.topic, m.data) for m in complete] == [(t, d) for t, d, _ in _messages(again)]
    assert "a file without a summary (cut short?)" in result.stderr
    assert f"was cut short ({reader.problem}); replayed its " in result.stderr


def _random_messages(path: Path, count: int, payload_bytes: int) -> None:
    """A recording of ``count`` incompressible messages of ``payload_bytes`` on one key,
    10 ms apart."""
    with path.open("wb") as f:
        writer = Writer(f, compression=CompressionType.NONE)
        writer.start()
        channel = writer.register_channel("formation/mem/robot/r1/state", "json", 0)
        for i in range(count):
            t_ns = 1_000_000_000 + i * 10_000_000
            writer.add_message(channel, log_time=t_ns, publish_time=t_ns,
                               data=os.urandom(payload_bytes), sequence=i)
        writer.finish()


def _peak_rss_mb(args: list[str], cwd: Path) -> tuple[float, str]:
    """Peak resident memory (MB) of ``formation ARGS`` (its own, from ``wait4``) and its
    stdout; it must exit 0 (killed after 120 s, then it fails)."""
    out, err = cwd / "stdout.txt", cwd / "stderr.txt"
    with out.open("w") as o, err.open("w") as e:
        proc = subprocess.Popen([sys.executable, "-m", "supervisor.cli", *args], stdout=o,
                                stderr=e)
        timer = threading.Timer(120.0, os.kill, (proc.pid, signal.SIGKILL))
        timer.start()
        try:
            _, status, usage = os.wait4(proc.pid, 0)
        finally:
            timer.cancel()
    proc.returncode = os.waitstatus_to_exitcode(status)
    assert proc.returncode == 0, out.read_text() + err.read_text()
    return usage.ru_maxrss / 1024.0, out.read_text()


@pytest.mark.untimed
def test_a_replay_streams_so_ten_times_the_recording_costs_no_more_memory(
    router: str, tmp_path: Path,
) -> None:
    # 2,000 messages of 64 KiB: 128 MiB that a replay holding the file's messages in a
    # list would hold whole. Memory does not depend on how loaded the machine is, so the
    # comparison cannot flake; the start offset leaves the same last 100 messages to send
    # from each file, so both replays put the same bytes on zenoh.
    small, large = tmp_path / "small.mcap", tmp_path / "large.mcap"
    _random_messages(small, 200, 64 * 1024)
    _random_messages(large, 2_000, 64 * 1024)
    peaks = []
    for path, offset_s in ((small, "1"), (large, "19")):
        peak, out = _peak_rss_mb(["replay", str(path), "--rate", "0", "--start-offset-s",
                                  offset_s, "--connect", router], tmp_path)
        assert "sent 100 messages in 1 pass" in out
        peaks.append(peak)
    # A list of the large file's messages alone would be 115 MiB more than the small's.
    assert peaks[1] - peaks[0] < 40.0, peaks
