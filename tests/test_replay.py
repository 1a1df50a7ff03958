"""Replay: pacing (pure, with a fake clock) and a real replay recorded again."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import pytest
import zenoh
from mcap.reader import make_reader

from bus.keys import alive_key
from bus.recording import LoggedMessage, LogReader
from bus.recording.replay import ReplayError, ReplayPlan, TopicFilter, replay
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
    assert late == [0, 0, 0]


def test_an_unpaced_replay_sends_everything_at_once_in_log_time_order() -> None:
    clock = FakeClock()
    sent: list[str] = []
    msgs = [_msg("x/3", 30), _msg("x/1", 10), _msg("x/2", 20)]
    replay(ReplayPlan.build(msgs, rate=0.0), lambda k, _d: sent.append(k), clock_ns=clock,
           sleep_s=clock.sleep)
    assert sent == ["x/1", "x/2", "x/3"]
    assert clock.now_ns == 1_000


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


def _recorded_count(path: Path) -> int:
    """Complete messages in a recording that may still be being written."""
    try:
        return sum(1 for _ in LogReader(path).messages())
    except LogError:  # not created, or its first bytes not written yet
        return 0


def _record_replay(
    src: Path, out: Path, fleet: str, expected: int, *replay_args: str
) -> None:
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
    _record_replay(cut, again, "paper", len(complete), "--rate", "0")
    assert [(m.topic, m.data) for m in complete] == [(t, d) for t, d, _ in _messages(again)]
