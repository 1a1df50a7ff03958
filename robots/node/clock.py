"""The robot process's wall clock (ns since the Unix epoch): ``time.time_ns``, offset in
tests only, to play a machine whose clock is off.

``TEST_CLOCK_OFFSETS_ENV`` holds ``id:seconds`` pairs (``"f1:0.15,f2:-2"``); a robot named
there reads its clock that far ahead (negative: behind). It is read here alone, once per
``RobotClock``; nothing outside the tests sets it.
"""

from __future__ import annotations

import os
import time
from collections.abc import Mapping

__all__ = ["TEST_CLOCK_OFFSETS_ENV", "RobotClock"]

TEST_CLOCK_OFFSETS_ENV = "FORMATION_TEST_CLOCK_OFFSETS"


def _offsets_ns(text: str) -> dict[str, int]:
    offsets: dict[str, int] = {}
    for pair in filter(None, (p.strip() for p in text.split(","))):
        robot_id, sep, seconds = pair.partition(":")
        if not sep:
            raise ValueError(f"{TEST_CLOCK_OFFSETS_ENV}: expected id:seconds, got {pair!r}")
        offsets[robot_id.strip()] = round(float(seconds) * 1e9)
    return offsets


class RobotClock:
    """The wall clock of robot ``robot_id``: ``now_ns()`` is ``time.time_ns()`` plus the
    offset a test set for it in ``environ`` (``TEST_CLOCK_OFFSETS_ENV``), else plus 0."""

    def __init__(self, robot_id: str, environ: Mapping[str, str] = os.environ) -> None:
        self.offset_ns = _offsets_ns(environ.get(TEST_CLOCK_OFFSETS_ENV, "")).get(robot_id, 0)

    def now_ns(self) -> int:
        return time.time_ns() + self.offset_ns
