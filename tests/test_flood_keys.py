"""A stranger on the router (no ``--secure``) puts 70,000 distinct keys under the fleet's
prefix: the recorder process keeps running and recording, its file stays within the
channel cap (not one channel a key: MCAP has 65,535), and its counts say what happened."""

from __future__ import annotations

import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import zenoh
from mcap.reader import make_reader

from bus.keys import alive_key, state_key
from bus.messages import Pose2D, RobotState, Twist2D, WheelSpeeds
from bus.recording import MCAP_READ_ERRORS, RAW_TOPIC, LogReader
from bus.recording.recorder import MAX_CONTRACT_CHANNELS
from bus.session import client_config
from fleet_helpers import wait_alive
from robots.errors import LogError

pytestmark = pytest.mark.fleet

FLEET = "keys"
DISTINCT_KEYS = 70_000
"""More than the 65,535 channels an MCAP file can hold (the issue's probe: 65,531)."""
TIMEOUT_S = 30.0
RSS_BOUND_MB = 150.0
"""The recorder's resident memory at most (its idle ~50 MB, its queue's 32 MiB bound)."""


_NOT_YET: tuple[type[BaseException], ...] = (LogError, *MCAP_READ_ERRORS)
"""What reading the recorder's file may raise before its first flush (an empty file)."""


def _state(robot_id: str, seq: int) -> bytes:
    return RobotState(
        robot_id=robot_id, seq=seq, stamp_ns=time.time_ns(), sim_time_s=seq * 0.02,
        mode="leading", pose=Pose2D(x_m=0.0, y_m=0.0, theta_rad=0.0),
        twist=Twist2D(v_mps=0.0, omega_rad_s=0.0),
        wheels=WheelSpeeds(left_rad_s=0.0, right_rad_s=0.0),
    ).model_dump_json().encode()


def _rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    raise AssertionError(f"no VmRSS for {pid}")


def _recorded_seqs(path: Path, topic: str) -> list[int]:
    """Sequences on ``topic`` in the complete chunks written so far."""
    try:
        return [m.sequence for m in LogReader(path).messages() if m.topic == topic]
    except _NOT_YET:
        return []


def _wait_recorded(path: Path, topic: str, seq: int) -> None:
    """Until the recorder's file holds ``seq`` on ``topic`` (it flushes twice a second)."""
    deadline = time.monotonic() + TIMEOUT_S
    pause = threading.Event()
    while seq not in _recorded_seqs(path, topic):
        assert time.monotonic() < deadline, f"{topic} seq {seq} never reached {path}"
        pause.wait(0.2)


@pytest.mark.untimed
def test_a_flood_of_distinct_keys_cannot_exhaust_the_recorders_channels(
    router: str, tmp_path: Path,
) -> None:
    path = tmp_path / "keys.mcap"
    log = tmp_path / "recorder.log"
    genuine = state_key(FLEET, "r1")
    block = zenoh.CongestionControl.BLOCK  # every put reaches the recorder, none dropped
    with log.open("w") as out:
        recorder = subprocess.Popen(
            [sys.executable, "-m", "supervisor.cli", "record", "--fleet", FLEET, "--connect",
             router, str(path)], stdout=out, stderr=subprocess.STDOUT)
    peak_mb = 0.0
    try:
        with zenoh.open(client_config(router)) as robot, zenoh.open(
                client_config(router)) as stranger:
            wait_alive(robot, alive_key(FLEET, "recorder", "recorder"))
            for seq in range(5):  # the fleet runs before the flood: r1 has its channel
                robot.put(genuine, _state("r1", seq), congestion_control=block)
            _wait_recorded(path, genuine, 4)
            # Valid states of made-up robots (the cap's test) and bytes on keys off the
            # contract, every key distinct: one session, put in a bounded loop.
            for i in range(DISTINCT_KEYS):
                if i % 2:
                    key, payload = f"formation/{FLEET}/stranger/{i}", b"x"
                else:
                    key, payload = state_key(FLEET, f"s{i}"), _state(f"s{i}", i)
                stranger.put(key, payload, congestion_control=block)
                if i % 5000 == 0:
                    peak_mb = max(peak_mb, _rss_mb(recorder.pid))
            for seq in range(5, 10):  # and after it
                robot.put(genuine, _state("r1", seq), congestion_control=block)
            _wait_recorded(path, genuine, 9)
            assert recorder.poll() is None, "the recorder ended during the flood"
            peak_mb = max(peak_mb, _rss_mb(recorder.pid))
    finally:
        recorder.send_signal(signal.SIGINT)
        recorder.wait(TIMEOUT_S)
    text = log.read_text()
    assert recorder.returncode == 0, text
    assert peak_mb < RSS_BOUND_MB, f"the recorder grew to {peak_mb:.0f} MB"
    assert f"past the cap of {MAX_CONTRACT_CHANNELS} channels" in text
    with path.open("rb") as f:  # the official reader
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        topics = [c.topic for c in summary.channels.values()]
        assert MAX_CONTRACT_CHANNELS <= len(topics) <= MAX_CONTRACT_CHANNELS + 1
        assert RAW_TOPIC in topics
        r1 = [m.sequence for _, _, m in reader.iter_messages(topics=[genuine])]
    assert r1 == list(range(10)), "the genuine states before and after the flood"
    counts = LogReader(path).recorder_counts()
    assert counts is not None
    assert counts.received == counts.written + counts.dropped
    assert counts.received == DISTINCT_KEYS + 10, "every put is blocking: none is lost"
    assert summary.statistics.message_count == counts.written
    # What had no channel of its own: the keys off the contract and the made-up robots
    # past the cap (every state beyond the first MAX_CONTRACT_CHANNELS - 1 keys).
    assert counts.invalid + counts.dropped >= DISTINCT_KEYS // 2
    assert counts.over_cap + counts.dropped >= DISTINCT_KEYS // 2 - MAX_CONTRACT_CHANNELS
