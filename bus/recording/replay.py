"""Replaying a recording: which messages, when, and how late they went out.

Pure scheduling over logged messages; the caller supplies the clock, the sleep and the
publish function, so pacing is testable without a network. Only concrete keys are
republished: a recorded topic with a wildcard or an empty segment is skipped (it would
reach every key it matches, other fleets' included), and so is, with ``fleet``, a
formation topic that is not one of a fleet's keys (``bus.keys.parse_key``).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field

import zenoh

from bus.keys import ROOT, concrete_key_problem, parse_key, remap_fleet
from bus.recording.reader import LoggedMessage
from robots.errors import FormationError

__all__ = ["MAX_SKIP_WARNINGS", "ReplayError", "ReplayPlan", "TopicFilter", "replay"]

MAX_SKIP_WARNINGS = 10
"""Skipped topics named one a line; the rest are counted in one more line."""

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
    fleet segment of every formation key. ``skipped`` is every recorded topic left out as
    no key to publish on, with why and how many messages it had.
    """

    messages: list[LoggedMessage]
    rate: float
    fleet: str | None = None
    skipped: dict[str, tuple[str, int]] = field(default_factory=dict)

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
        problems: dict[str, str | None] = {}
        skipped: dict[str, tuple[str, int]] = {}
        chosen = []
        for m in messages:
            if not keep(m.topic):
                continue
            if m.topic not in problems:
                problems[m.topic] = _publish_problem(m.topic, fleet)
            if (why := problems[m.topic]) is not None:
                skipped[m.topic] = (why, skipped.get(m.topic, (why, 0))[1] + 1)
            else:
                chosen.append(m)
        chosen.sort(key=lambda m: m.log_time_ns)
        if chosen and start_offset_s > 0.0:
            first = chosen[0].log_time_ns + round(start_offset_s * 1e9)
            chosen = [m for m in chosen if m.log_time_ns >= first]
        return cls(chosen, rate, fleet, skipped)

    def key_for(self, topic: str) -> str:
        if self.fleet is None or not topic.startswith(f"{ROOT}/"):
            return topic
        return remap_fleet(topic, self.fleet)

    def warnings(self) -> list[str]:
        """One line per skipped topic (at most ``MAX_SKIP_WARNINGS``, then a count)."""
        lines = [f"warning: skipped {n} message{'s' if n != 1 else ''} on topic {topic!r}: "
                 f"{why}" for topic, (why, n) in list(self.skipped.items())[:MAX_SKIP_WARNINGS]]
        if (more := len(self.skipped) - MAX_SKIP_WARNINGS) > 0:
            rest = sum(n for _, n in list(self.skipped.values())[MAX_SKIP_WARNINGS:])
            lines.append(f"warning: skipped {rest} messages on {more} more topics that are "
                         "no key to publish on")
        return lines


def _publish_problem(topic: str, fleet: str | None) -> str | None:
    """Why ``topic`` is not republished (remapped onto ``fleet``, if given), or None."""
    if (why := concrete_key_problem(topic)) is not None:
        return f"{why}: not a concrete key"
    try:
        zenoh.KeyExpr(topic)
    except _BAD_KEY_EXPR:
        return "not a valid zenoh key"
    if fleet is not None and topic.startswith(f"{ROOT}/") and parse_key(topic) is None:
        return f"not one of a fleet's keys, so not remapped onto fleet {fleet!r}"
    return None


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
