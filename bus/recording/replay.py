"""Replaying a recording: which messages, when, and how late they went out.

Pure scheduling over logged messages; the caller supplies the clock, the sleep and the
publish function, so pacing is testable without a network.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass

import zenoh

from bus.keys import remap_fleet
from bus.recording.reader import LoggedMessage
from robots.errors import FormationError

__all__ = ["ReplayError", "ReplayPlan", "TopicFilter", "replay"]

_BAD_KEY_EXPR = (zenoh.ZError, UnicodeEncodeError)
"""What ``zenoh.KeyExpr`` raises for a string that is not a key expression (a lone
surrogate cannot even be encoded to pass it on)."""


class ReplayError(FormationError, ValueError):
    """A replay that cannot be done as asked (a bad pattern, a bad rate)."""


class TopicFilter:
    """Zenoh key-expression patterns (``*``, ``**``); no patterns lets everything through."""

    def __init__(self, patterns: Sequence[str]) -> None:
        self._patterns = []
        for p in patterns:
            try:
                self._patterns.append(zenoh.KeyExpr(p))
            except _BAD_KEY_EXPR as exc:
                raise ReplayError(f"--topics {p!r}: not a valid key expression: {exc}") from None

    def __call__(self, topic: str) -> bool:
        if not self._patterns:
            return True
        try:
            key = zenoh.KeyExpr(topic)
        except _BAD_KEY_EXPR:
            return False
        return any(p.intersects(key) for p in self._patterns)


@dataclass(frozen=True)
class ReplayPlan:
    """Messages to send, in log-time order, and how to pace them.

    ``rate`` divides the recorded spacing (0 = as fast as possible); ``fleet`` remaps the
    fleet segment of every formation key.
    """

    messages: list[LoggedMessage]
    rate: float
    fleet: str | None = None

    @classmethod
    def build(
        cls, messages: Iterable[LoggedMessage], *, rate: float = 1.0,
        topics: Sequence[str] = (), start_offset_s: float = 0.0, fleet: str | None = None,
    ) -> ReplayPlan:
        if not (rate == 0.0 or 1e-6 <= rate < float("inf")):
            raise ReplayError(
                f"--rate {rate!r}: expected 0 (unpaced) or a finite speed factor >= 1e-6"
            )
        if not (start_offset_s >= 0.0 and math.isfinite(start_offset_s * 1e9)):
            raise ReplayError(f"--start-offset-s {start_offset_s!r}: expected a number >= 0")
        keep = TopicFilter(topics)
        chosen = sorted((m for m in messages if keep(m.topic)), key=lambda m: m.log_time_ns)
        if chosen and start_offset_s > 0.0:
            first = chosen[0].log_time_ns + round(start_offset_s * 1e9)
            chosen = [m for m in chosen if m.log_time_ns >= first]
        return cls(chosen, rate, fleet)

    def key_for(self, topic: str) -> str:
        if self.fleet is None or not topic.startswith("formation/"):
            return topic
        return remap_fleet(topic, self.fleet)


def replay(
    plan: ReplayPlan,
    publish: Callable[[str, bytes], None],
    *,
    clock_ns: Callable[[], int],
    sleep_s: Callable[[float], bool],
    progress: Callable[[int, int], None] | None = None,
) -> list[int]:
    """Publish every message of ``plan`` on schedule; returns each one's lateness (ns).

    Message i is due at ``t0 + (log_time_i - log_time_0) / rate``. ``sleep_s(seconds)``
    returns True to abort (shutdown). Lateness is the time it went out minus its due time
    (0 for unpaced replays, where nothing is due).
    """
    lateness: list[int] = []
    if not plan.messages:
        return lateness
    base_log = plan.messages[0].log_time_ns
    t0 = clock_ns()
    for i, m in enumerate(plan.messages):
        if plan.rate > 0.0:
            due = t0 + round((m.log_time_ns - base_log) / plan.rate)
            while (wait := due - clock_ns()) > 0:
                if sleep_s(min(wait / 1e9, 0.05)):
                    return lateness
            publish(plan.key_for(m.topic), m.data)
            lateness.append(clock_ns() - due)
        else:
            publish(plan.key_for(m.topic), m.data)
            lateness.append(0)
        if progress is not None and i % 200 == 0:
            progress(i + 1, len(plan.messages))
    if progress is not None:
        progress(len(plan.messages), len(plan.messages))
    return lateness
