"""A log served to Foxglove: its channels, and the playback bar driving it (seek, play,
pause, the end), through a real WebSocket client speaking the app's protocol; and what it
refuses as ``formation replay`` to zenoh does (a zstd bomb, a wildcard or empty-segment
topic, republishing onto a fleet that runs)."""

from __future__ import annotations

import re
import signal
import socket
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh
from hostile_logs import write_bomb, write_odd_channels

from bus.foxglove import FRAME_TRANSFORM, SCENE_UPDATE, scene_topic, transform_topic
from bus.keys import alive_key, state_key
from bus.messages import RobotState, decode
from bus.recording import LogReader
from bus.session import client_config
from fleet_helpers import formation, free_endpoint, wait_alive
from foxglove_client import FoxgloveClient
from robots.scenario import Scenario
from robots.simulation import simulate
from supervisor.cli import main
from supervisor.offline.playback import Playback
from supervisor.offline.simulation_log import write_trace

FLEET = "paper"
STATES = [state_key(FLEET, r) for r in ("leader", "follower")]
TICK_NS = 20_000_000
PAUSED, ENDED = 1, 3


@pytest.fixture(scope="module")
def log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 4 s simulated paper run: states every 20 ms from log time 0."""
    path = tmp_path_factory.mktemp("playback") / "sim.mcap"
    scenario = Scenario(duration_s=4.0)
    write_trace(path, simulate(scenario), scenario, FLEET)
    return path


@pytest.fixture
def served(log: Path) -> Iterator[tuple[Playback, FoxgloveClient, list[tuple[str, bytes]]]]:
    """The log served in this process, what it republished, and a connected client."""
    published: list[tuple[str, bytes]] = []
    playback = Playback.of_log(log, "127.0.0.1:0", publish=lambda k, d: published.append((k, d)))
    try:
        with FoxgloveClient(playback.url) as client:
            yield playback, client, published
    finally:
        playback.stop()


def _states(log: Path) -> list[tuple[int, RobotState]]:
    return [(m.log_time_ns, decode(RobotState, m.data)) for m in LogReader(log).messages()
            if m.topic in STATES]


@pytest.mark.fleet
def test_a_playback_advertises_every_log_topic_as_recorded_with_its_time_range(
    log: Path, served: tuple[Playback, FoxgloveClient, list[tuple[str, bytes]]],
) -> None:
    playback, client, _ = served
    reader = LogReader(log)
    times = [m.log_time_ns for m in reader.messages()]
    for topic in STATES:
        client.channel_id(topic)
    info = client.server_info
    assert info is not None and {"playbackControl", "time"} <= set(info["capabilities"])
    assert (info["dataStartTime"], info["dataEndTime"]) == (
        {"sec": 0, "nsec": 0}, {"sec": 4, "nsec": 0})
    assert playback.range_ns == (times[0], times[-1])
    with client.changed:
        by_topic = {ch["topic"]: ch for ch in client.channels.values()}
    for channel in reader.channels.values():
        schema = reader.schemas[channel.schema_id]
        ch = by_topic[channel.topic]
        assert (ch["encoding"], ch["schemaName"], ch["schemaEncoding"]) == (
            "json", schema.name, "jsonschema")
        assert ch["schema"].encode() == bytes(schema.data)
    assert by_topic[transform_topic(FLEET)]["schemaName"] == FRAME_TRANSFORM
    assert by_topic[scene_topic(FLEET)]["schemaName"] == SCENE_UPDATE


@pytest.mark.fleet
def test_a_seek_lands_on_the_instant_and_shows_the_fleet_as_it_was_then(
    log: Path, served: tuple[Playback, FoxgloveClient, list[tuple[str, bytes]]],
) -> None:
    _, client, published = served
    client.subscribe(*STATES, transform_topic(FLEET), scene_topic(FLEET))
    seek_ns = 1_234_567_890  # between two ticks: the newest states are those of 1.22 s
    reply = client.control(play=False, seek_ns=seek_ns)
    assert (reply.status, reply.current_ns, reply.did_seek) == (PAUSED, seek_ns, True)
    client.wait_for(lambda: len(client.received(transform_topic(FLEET))) >= 2, 10.0,
                    "the fleet at the instant")
    recorded = {(s.robot_id, t): s for t, s in _states(log)}
    at_ns = seek_ns // TICK_NS * TICK_NS
    for topic in STATES:
        [shown] = client.received(topic)
        assert shown.log_time_ns == at_ns
        assert decode(RobotState, shown.data) == recorded[(topic.split("/")[-2], at_ns)]
    for tf in client.received(transform_topic(FLEET)):
        state = recorded[(tf.json()["child_frame_id"], tf.log_time_ns)]
        assert tf.log_time_ns == at_ns
        assert tf.json()["translation"] == {"x": state.pose.x_m, "y": state.pose.y_m, "z": 0.0}
    follower_scene = next(m.json() for m in client.received(scene_topic(FLEET))
                          if m.json()["entities"][0]["id"] == "follower")
    trail = next(e for e in follower_scene["entities"] if e["id"] == "follower/trail")
    first = trail["lines"][0]["points"][0]
    start = recorded[("follower", 0)].pose
    assert (first["x"], first["y"]) == (start.x_m, start.y_m), "the trail reaches back to 0 s"
    assert published == [], "what a seek shows is not republished"


@pytest.mark.fleet
def test_play_goes_on_from_the_instant_in_order_and_pause_stops_the_messages(
    log: Path, served: tuple[Playback, FoxgloveClient, list[tuple[str, bytes]]],
) -> None:
    _, client, published = served
    follower = STATES[1]
    client.subscribe(follower)
    seek_ns = 1_000_000_000
    client.control(play=False, seek_ns=seek_ns)
    client.wait_for(lambda: client.received(follower), 10.0, "the state at the instant")
    playing = client.control(play=True, speed=2.0)
    assert (playing.status, playing.current_ns, playing.speed) == (0, seek_ns, 2.0)
    client.wait_for(lambda: client.received(follower)[-1].log_time_ns >= seek_ns + 500_000_000,
                    20.0, "half a second of log time")
    paused = client.control(play=False)
    assert paused.status == PAUSED and paused.current_ns >= seek_ns + 500_000_000
    times = [m.log_time_ns for m in client.received(follower)]
    assert times[0] == seek_ns
    assert times == list(range(seek_ns, times[-1] + 1, TICK_NS)), "every state, in order"
    assert times[-1] <= paused.current_ns
    with client.changed:
        assert not client.changed.wait_for(
            lambda: client.messages[-1].log_time_ns > paused.current_ns, timeout=1.0), \
            "a message after the pause"
    sent = [k for k, _ in published]
    assert follower in sent and len(sent) >= 2 * 25


@pytest.mark.fleet
def test_playing_to_the_end_says_ended_and_play_starts_over(
    served: tuple[Playback, FoxgloveClient, list[tuple[str, bytes]]],
) -> None:
    playback, client, _ = served
    end_ns = playback.range_ns[1]
    client.control(play=True, speed=4.0, seek_ns=end_ns - 200_000_000)
    ended = client.wait_for(lambda: next((p for p in client.playback if p.status == ENDED),
                                         None), 10.0, "the end")
    assert ended.current_ns == end_ns
    again = client.control(play=True)
    assert (again.status, again.current_ns, again.did_seek) == (0, playback.range_ns[0], True)


_LOG_LINE = re.compile(r"^\d{4}-\d\d-\d\d \S+ \S+ (DEBUG|INFO|WARNING|ERROR) ")
"""A line of a process's log (``supervisor.cli._configure_logging``), not one said to a user."""


@pytest.mark.fleet
def test_replay_with_foxglove_serves_the_log_until_interrupted(log: Path) -> None:
    port = int(free_endpoint().rsplit(":", 1)[1])
    replay = subprocess.Popen(
        [sys.executable, "-m", "supervisor.cli", "replay", str(log), "--foxglove",
         f"127.0.0.1:{port}", "--serve-only"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        assert replay.stdout is not None
        # The two lines it says to a person; log lines (the replay logs at INFO) between.
        said: list[str] = []
        while len(said) < 2 and (line := replay.stdout.readline()):
            if not _LOG_LINE.match(line):
                said.append(line)
        assert said[0].startswith("serving ") and "served only" in said[0], said
        assert said[1].startswith(f"foxglove: open ws://127.0.0.1:{port} in Foxglove"), said
        with FoxgloveClient(f"ws://127.0.0.1:{port}") as client:
            client.subscribe(STATES[0])
            reply = client.control(play=False, seek_ns=2_000_000_000)
            assert reply.current_ns == 2_000_000_000
            client.wait_for(lambda: client.received(STATES[0]), 10.0, "the leader at 2 s")
    finally:
        replay.send_signal(signal.SIGINT)
        out, _ = replay.communicate(timeout=30)
    assert replay.returncode == 0, out


@pytest.mark.fleet
def test_replay_to_foxglove_with_a_bad_option_address_or_port_is_one_line_and_exit_2(
    log: Path,
) -> None:
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        for args, says in [
            (["--foxglove", f"127.0.0.1:{port}"], "in use"),
            (["--foxglove", "no-port"], "expected HOST:PORT"),
            (["--foxglove", "127.0.0.1:0", "--rate", "2"], "the playback bar sets the speed"),
            (["--serve-only"], "it goes with --foxglove"),
        ]:
            result = formation("replay", str(log), *args, "--connect", free_endpoint(),
                               timeout_s=60)
            lines = result.stderr.strip().splitlines()
            assert result.returncode == 2, result
            assert len(lines) == 1 and lines[0].startswith("formation replay: ") \
                and says in lines[0], result.stderr



def test_replay_to_foxglove_refuses_a_zstd_bomb_in_one_line_before_serving(
    tmp_path: Path, capsys: pytest.CaptureFixture[str],
) -> None:
    bomb = tmp_path / "bomb.mcap"
    write_bomb(bomb)  # a GiB of zeros in one chunk of ~33 KB
    code = main(["replay", str(bomb), "--foxglove", "127.0.0.1:0", "--serve-only"])
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert code == 2
    assert len(lines) == 1 and lines[0].startswith("formation replay: "), captured.err
    assert "states 1,073,741,855 bytes" in lines[0] and "formation repair" in lines[0]
    assert "serving" not in captured.out


@pytest.mark.fleet
@pytest.mark.parametrize(("odd", "topic"), [("wildcard", "formation/*/robot/*/command"),
                                            ("empty-segment", "a//b")])
def test_a_topic_that_is_no_concrete_key_is_neither_served_nor_republished_but_warned_of(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], odd: str, topic: str,
) -> None:
    log = tmp_path / f"{odd}.mcap"
    write_odd_channels(log, odd, states=50)
    published: list[str] = []
    playback = Playback.of_log(log, "127.0.0.1:0", publish=lambda k, _d: published.append(k))
    try:
        warning = capsys.readouterr().err.strip().splitlines()
        assert len(warning) == 1, warning
        assert warning[0].startswith(f"warning: skipped 50 messages on topic {topic!r}: ")
        assert warning[0].endswith("not a concrete key")
        with FoxgloveClient(playback.url) as client:
            client.channel_id(state_key("f", "leader"))  # the good channel is served
            client.control(play=True, speed=100.0)
            client.wait_for(lambda: len(published) == 50, 20.0, "every good state played")
            with client.changed:
                advertised = {ch["topic"] for ch in client.channels.values()}
    finally:
        playback.stop()
    assert set(published) == {state_key("f", "leader")}
    assert topic not in advertised


@pytest.mark.fleet
def test_replay_to_foxglove_refuses_to_republish_onto_a_fleet_that_runs(
    log: Path, router: str,
) -> None:
    with zenoh.open(client_config(router)) as session:
        token = session.liveliness().declare_token(alive_key(FLEET, "supervisor", "supervisor"))
        wait_alive(session, alive_key(FLEET, "supervisor", "supervisor"))
        result = formation("replay", str(log), "--foxglove", "127.0.0.1:0", "--connect", router,
                           timeout_s=60)
        token.undeclare()
    # The SDK logs its server's start and stop at INFO; the replay says one line of its own.
    said = [line for line in result.stderr.splitlines() if not _LOG_LINE.match(line)]
    assert result.returncode == 1, result
    assert len(said) == 1 and said[0].startswith(
        f"formation replay: refused: fleet {FLEET!r} (supervisor alive) is running on this "
        "router"), result.stderr
