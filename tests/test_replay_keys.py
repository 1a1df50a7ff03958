"""Replay republishes only concrete keys: a recorded topic with a wildcard or an empty
segment is skipped with a warning, and ``--fleet`` remaps only a fleet's own keys.

The recordings are crafted in the test with the official ``mcap`` writer.
"""

from __future__ import annotations

import subprocess
import sys
import threading
from collections.abc import Callable
from contextlib import ExitStack
from pathlib import Path

import pytest
import zenoh
from mcap.writer import Writer

from bus.keys import concrete_key_problem, state_key
from bus.recording import LogReader
from bus.recording.replay import MAX_SKIP_WARNINGS, ReplayPlan, ReplaySelection, ReplayStream
from bus.session import client_config
from fleet_helpers import free_endpoint
from supervisor.offline.replay_cmd import _foretold
from supervisor.offline.republish import MAX_REFUSED_KEYS, Sender

HOSTILE = ["formation/*/robot/*/command", "formation/**", "formation/a/robot/$*/command",
           "formation/a/robot/r$*/command", "a//b", "formation/a/robot/r1/", "/formation/a"]
"""Recorded topics that are no concrete key."""
UNKNOWN = "formation/a/robot/r1/secret"
"""A formation topic that is none of a fleet's keys: kept as it is, never remapped."""
GOOD = [state_key("a", "r1"), "formation/a/scenario", "elsewhere/key"]


def _craft(path: Path, topics: list[str], per_topic: int = 2) -> None:
    """An MCAP file with ``per_topic`` raw JSON messages on each topic, in this order."""
    with path.open("wb") as f:
        writer = Writer(f)
        writer.start()
        t_ns = 1_000_000_000
        for topic in topics:
            channel = writer.register_channel(topic=topic, message_encoding="json", schema_id=0)
            for i in range(per_topic):
                writer.add_message(channel, log_time=t_ns, publish_time=t_ns,
                                   data=f'{{"topic": "{topic}", "i": {i}}}'.encode(),
                                   sequence=i)
                t_ns += 1_000_000
        writer.finish()


@pytest.mark.parametrize("key", [*HOSTILE, ""])
def test_a_wildcard_or_an_empty_segment_is_no_concrete_key(key: str) -> None:
    assert concrete_key_problem(key) is not None


@pytest.mark.parametrize("key", [*GOOD, UNKNOWN, "formation/a.b/robot/x-1/state"])
def test_every_plain_key_is_concrete(key: str) -> None:
    assert concrete_key_problem(key) is None


def test_a_crafted_file_replays_only_its_concrete_keys_and_warns_of_each_other(
    tmp_path: Path,
) -> None:
    path = tmp_path / "crafted.mcap"
    _craft(path, [*HOSTILE, UNKNOWN, *GOOD])
    plan = ReplayPlan.build(LogReader(path).messages(), rate=0.0)
    assert [m.topic for m in plan.messages] == [t for t in [UNKNOWN, *GOOD] for _ in range(2)]
    assert set(plan.skipped) == set(HOSTILE)
    assert all(n == 2 for _, n in plan.skipped.values())
    warnings = plan.warnings()
    assert len(warnings) == len(HOSTILE)
    assert all(w.startswith("warning: skipped 2 messages on topic ") for w in warnings)
    assert any("'formation/**'" in w and "wildcard" in w for w in warnings)
    assert any("'a//b'" in w and "empty segment" in w for w in warnings)


def test_with_fleet_only_a_fleets_own_keys_are_remapped(tmp_path: Path) -> None:
    path = tmp_path / "crafted.mcap"
    _craft(path, [*HOSTILE, UNKNOWN, *GOOD])
    plan = ReplayPlan.build(LogReader(path).messages(), rate=0.0, fleet="b")
    assert [plan.key_for(m.topic) for m in plan.messages] == [
        k for k in [state_key("b", "r1"), "formation/b/scenario", "elsewhere/key"]
        for _ in range(2)]
    assert set(plan.skipped) == {*HOSTILE, UNKNOWN}
    assert "not remapped onto fleet 'b'" in plan.skipped[UNKNOWN][0]


def test_thousands_of_bad_topics_make_a_bounded_number_of_warning_lines(
    tmp_path: Path,
) -> None:
    path = tmp_path / "many.mcap"
    _craft(path, [f"formation/f{i}/**" for i in range(2000)], per_topic=1)
    plan = ReplayPlan.build(LogReader(path).messages(), rate=0.0)
    assert plan.messages == []
    warnings = plan.warnings()
    assert len(warnings) == MAX_SKIP_WARNINGS + 1
    assert warnings[-1] == (f"warning: skipped {2000 - MAX_SKIP_WARNINGS} messages on "
                            f"{2000 - MAX_SKIP_WARNINGS} more topics that are no key to "
                            "publish on")


def test_the_summary_foretells_the_skips_and_the_target_fleet_that_the_stream_finds(
    tmp_path: Path,
) -> None:
    path = tmp_path / "crafted.mcap"
    _craft(path, [*HOSTILE, UNKNOWN, *GOOD])
    told = _foretold(LogReader(path), ReplaySelection(rate=0.0, fleet="b"))
    selection = ReplaySelection(rate=0.0, fleet="b")
    sent = list(ReplayStream(LogReader(path).messages(), selection))
    assert told is not None
    assert told.skipped == selection.skipped and list(told.skipped) == [*HOSTILE, UNKNOWN]
    assert told.chosen == len(sent) == 6 and told.exact and told.exact_span is False
    assert told.total == 2 * (len(HOSTILE) + 1 + len(GOOD))
    assert told.fleets == ["b"]  # elsewhere/key is no fleet's
    # One chunk holds all 22 messages, 1 ms apart: the span told is the chunk's, at most
    # (the six sent span 5 ms).
    assert told.span_ns == 21 * 1_000_000
    assert sent[-1].log_time_ns - sent[0].log_time_ns == 5 * 1_000_000


class _RefusingSession:
    """Stands in for a zenoh session that refuses every key, as it refuses ``a//b``."""

    def __init__(self) -> None:
        self.asked = 0

    def declare_publisher(self, key: str, **_: object) -> None:
        self.asked += 1
        raise zenoh.ZError(f"refused {key!r}")

    def put(self, key: str, data: bytes, **_: object) -> None:
        self.asked += 1
        raise zenoh.ZError(f"refused {key!r}")


def test_the_keys_zenoh_refuses_are_remembered_up_to_a_bound_and_all_counted() -> None:
    """Millions of raw messages on distinct bad keys would be gigabytes of keys: the first
    ``MAX_REFUSED_KEYS`` are remembered (not asked again), the rest asked each time."""
    session = _RefusingSession()
    with ExitStack() as stack:
        send = Sender(session, stack)  # type: ignore[arg-type]
        for i in range(MAX_REFUSED_KEYS + 10):
            send(f"bad//{i}", b"x")
        asked = session.asked
        send("bad//0", b"x")  # remembered: zenoh is not asked again
        assert session.asked == asked
        send(f"bad//{MAX_REFUSED_KEYS + 5}", b"x")  # past the bound: asked again
        assert session.asked == asked + 1
    assert send.sent == 0 and send.refused == MAX_REFUSED_KEYS + 12
    assert send.skipped_line() == (f"warning: skipped {MAX_REFUSED_KEYS + 12:,} on over "
                                   f"{MAX_REFUSED_KEYS:,} keys zenoh refuses")


@pytest.mark.untimed
@pytest.mark.fleet
def test_a_replayed_wildcard_topic_reaches_no_other_fleets_subscribers(tmp_path: Path) -> None:
    path = tmp_path / "crafted.mcap"
    _craft(path, [*HOSTILE, UNKNOWN, *GOOD])
    endpoint = free_endpoint()
    router = subprocess.Popen([sys.executable, "-m", "supervisor.cli", "router", "--listen",
                               endpoint], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    heard: dict[str, list[str]] = {"other": [], "b": []}
    lock = threading.Condition()

    def listener(name: str) -> Callable[[zenoh.Sample], None]:
        def on_sample(sample: zenoh.Sample) -> None:
            with lock:
                heard[name].append(str(sample.key_expr))
                lock.notify_all()
        return on_sample

    try:
        with zenoh.open(client_config(endpoint)) as session:
            other = session.declare_subscriber("formation/other/**", listener("other"))
            target = session.declare_subscriber("formation/b/**", listener("b"))
            result = subprocess.run(
                [sys.executable, "-m", "supervisor.cli", "replay", str(path), "--rate", "0",
                 "--fleet", "b", "--connect", endpoint],
                capture_output=True, text=True, timeout=60)
            assert result.returncode == 0, result.stdout + result.stderr
            with lock:  # the replay sent the bad topics first: by now they would be here
                assert lock.wait_for(lambda: len(heard["b"]) == 4, timeout=10.0), heard
            other.undeclare()
            target.undeclare()
    finally:
        router.terminate()
        router.wait(timeout=10)
    assert heard["other"] == []
    assert heard["b"] == [state_key("b", "r1")] * 2 + ["formation/b/scenario"] * 2
    warnings = [line for line in result.stderr.splitlines() if line.startswith("warning:")]
    assert len(warnings) == len(HOSTILE) + 1, result.stderr
    assert "sent 6 messages" in result.stdout  # the two concrete fleet keys and elsewhere/key
