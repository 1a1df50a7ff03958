"""Tests for supervisor.offline.latency's clock offsets: two clocks of a link that
disagree are named, with the offset their delays imply, and agreeing ones are not."""

from __future__ import annotations

import numpy as np
import pytest

from supervisor.offline.latency import (
    IMPLAUSIBLE_DELAY_MS,
    leader_age_clock_offset,
    topic_clock_offset,
)
from supervisor.offline.series import RobotSeries, TopicSeries

MS = 1_000_000


def _topic(delays_ms: list[float]) -> TopicSeries:
    publish = np.arange(len(delays_ms), dtype=np.int64) * 20 * MS + 10**18
    log = publish + np.round(np.array(delays_ms) * MS).astype(np.int64)
    return TopicSeries("formation/f/robot/f1/state", "formation.RobotState", log, publish,
                       np.arange(len(delays_ms), dtype=np.int64))


@pytest.mark.parametrize("delays_ms", [[0.3, 0.5, 2.0], [0.0, 5.0], [-0.9, 0.4],
                                       [IMPLAUSIBLE_DELAY_MS[1], 1200.0]])
def test_a_link_with_plausible_delays_has_no_clock_offset(delays_ms: list[float]) -> None:
    assert topic_clock_offset(_topic(delays_ms), "robot f1") is None


def test_negative_latencies_name_a_sender_ahead_of_the_recorder_with_the_offset() -> None:
    offset = topic_clock_offset(_topic([-1999.6, -1999.8, -1990.0]), "robot f1")
    assert offset is not None
    assert offset.offset_ms == pytest.approx(1999.8)
    assert offset.messages == 3
    line = offset.line()
    assert "robot f1's clock is about 2000 ms ahead of the recorder's" in line
    assert "\n" not in line


def test_latencies_of_seconds_name_a_sender_behind_the_recorder() -> None:
    offset = topic_clock_offset(_topic([2000.2, 2001.0]), "robot f1")
    assert offset is not None and offset.offset_ms == pytest.approx(-2000.2)
    assert "behind" in offset.line()


def test_negative_ages_name_a_leader_ahead_of_its_follower() -> None:
    stamps = np.arange(5, dtype=np.int64) * 20 * MS + 10**18
    series = RobotSeries("f1", "formation/f/robot/f1/state", leader_id="leader",
                         stamp_ns=stamps, leader_stamp_ns=stamps + 150 * MS)
    offset = leader_age_clock_offset(series)
    assert offset is not None
    assert offset.link == "leader -> f1"
    assert offset.offset_ms == pytest.approx(150.0)


def test_states_without_a_leader_state_give_no_age_offset() -> None:
    stamps = np.arange(3, dtype=np.int64) * 20 * MS + 10**18
    series = RobotSeries("f1", "t", leader_id="leader", stamp_ns=stamps,
                         leader_stamp_ns=np.full(3, -1, dtype=np.int64))
    assert leader_age_clock_offset(series) is None
