"""Tests for robots.node.clock: the test-only offset of a robot's wall clock."""

from __future__ import annotations

import time

import pytest

from robots.node.clock import TEST_CLOCK_OFFSETS_ENV, RobotClock


def test_a_robot_named_in_the_offsets_reads_its_clock_that_far_off() -> None:
    env = {TEST_CLOCK_OFFSETS_ENV: "f1:0.15, f2:-2"}
    assert RobotClock("f1", env).offset_ns == 150_000_000
    assert RobotClock("f2", env).offset_ns == -2_000_000_000
    before = time.time_ns()
    now = RobotClock("f2", env).now_ns()
    assert before - 2_000_000_000 <= now <= time.time_ns() - 2_000_000_000


def test_a_robot_not_named_or_no_offsets_at_all_reads_the_real_clock() -> None:
    assert RobotClock("f3", {TEST_CLOCK_OFFSETS_ENV: "f1:1"}).offset_ns == 0
    assert RobotClock("f1", {}).offset_ns == 0


def test_an_offset_without_seconds_is_refused_naming_the_variable() -> None:
    with pytest.raises(ValueError, match=TEST_CLOCK_OFFSETS_ENV):
        RobotClock("f1", {TEST_CLOCK_OFFSETS_ENV: "f1"})
