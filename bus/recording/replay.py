"""Replaying a recording: which messages, when, and how late they went out.

Pure scheduling over logged messages; the caller supplies the clock, the sleep and the
publish function, so pacing is testable without a network. Only concrete keys are
republished: a recorded topic with a wildcard or an empty segment is skipped (it would
reach every key it matches, other fleets' included), and so is, with ``fleet``, a
formation topic that is not one of a fleet's keys (``bus.keys.parse_key``).

``ReplayStream`` chooses the messages one at a time as a reader yields them, so a replay
starts at once and holds a bounded number of messages whatever the recording's length;
``ReplayPlan`` is the same choice made over a whole list (Foxglove's playback seeks in it).
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field

import zenoh

from bus.keys import ROOT, concrete_key_problem, parse_key, remap_fleet
from bus.recording.reader import LoggedMessage
from robots.errors import FormationError

__all__ = ["MAX_HELD", "MAX_HELD_BYTES", "MAX_SKIP_WARNINGS", "MAX_TOPICS_NOTED",
           "REORDER_WINDOW_NS", "Lateness", "ReplayError", "ReplayPlan", "ReplaySelection",
           "ReplayStream", "TopicFilter", "replay", "skip_warnings"]

MAX_SKIP_WARNINGS = 10
"""Skipped topics named one a line; the rest are counted in one more line."""
REORDER_WINDOW_NS = 100_000_000
"""Log time a replay stream reads ahead before a message goes out, to put messages back in
log-time order: a recorder writes in receipt order, which its zenoh threads may stamp in
the other order by microseconds (``bus.recording.merge``)."""
MAX_HELD = 10_000
"""Messages a replay stream holds at most while it reorders: past it (or past
``MAX_HELD_BYTES``), the earliest goes out whatever the window."""
MAX_HELD_BYTES = 16 * 2**20
"""Bytes of messages a replay stream holds at most while it reorders."""
MAX_TOPICS_NOTED = 65_536
"""Distinct topics whose check is remembered, and skipped topics counted one by one (a
file's channels never exceed it; a flood kept raw may): the rest are checked each time
and counted together."""

_BAD_KEY_EXPR = (zenoh.ZError, UnicodeEncodeError)
"""What ``zenoh.KeyExpr`` raises for a string that is not a key expression (a lone
surrogate cannot even be encoded to pass it on)."""
_FILTERED = "left out by --topics"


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


class ReplaySelection:
    """The options of a replay, checked: ``rate`` divides the recorded spacing (0 = as
    fast as possible), ``topics`` are the patterns let through, ``start_offset_s`` skips
    the first seconds, ``fleet`` remaps the fleet segment of every formation key.

    ``chooses`` says of each message whether it is sent, and notes in ``skipped`` every
    topic left out as no key to publish on, with why and how many messages it had
    (``skipped_elsewhere`` counts those past ``MAX_TOPICS_NOTED`` topics). Raises
    ``ReplayError`` naming the bad option."""

    def __init__(self, *, rate: float = 1.0, topics: Sequence[str] = (),
                 start_offset_s: float = 0.0, fleet: str | None = None) -> None:
        if not (rate == 0.0 or 1e-6 <= rate < float("inf")):
            raise ReplayError(
                f"--rate {rate!r}: expected 0 (unpaced) or a finite speed factor >= 1e-6"
            )
        if not (start_offset_s >= 0.0 and math.isfinite(start_offset_s * 1e9)):
            raise ReplayError(f"--start-offset-s {start_offset_s!r}: expected a number >= 0")
        self.rate = rate
        self.fleet = fleet
        self.start_offset_ns = round(start_offset_s * 1e9)
        self.skipped: dict[str, tuple[str, int]] = {}
        self.skipped_elsewhere = 0
        self._keep = TopicFilter(topics)
        self._problems: dict[str, str | None] = {}

    def problem(self, topic: str) -> str | None:
        """Why ``topic`` is not sent (``--topics`` leaves it out, or it is no key to
        publish on), or None."""
        if topic in self._problems:
            return self._problems[topic]
        why = _FILTERED if not self._keep(topic) else _publish_problem(topic, self.fleet)
        if len(self._problems) < MAX_TOPICS_NOTED:
            self._problems[topic] = why
        return why

    def unpublishable(self, topics: Iterable[tuple[str, int]]) -> dict[str, tuple[str, int]]:
        """Of (topic, message count) pairs (a file's channels), those let through but no
        key to publish on, as ``skipped`` would note them."""
        out: dict[str, tuple[str, int]] = {}
        for topic, n in topics:
            why = self.problem(topic)
            if why is not None and why != _FILTERED:
                out[topic] = (why, out.get(topic, (why, 0))[1] + n)
        return out

    def chooses(self, m: LoggedMessage) -> bool:
        """Whether ``m`` is sent (the start offset aside); a skip is noted."""
        why = self.problem(m.topic)
        if why is None:
            return True
        if why != _FILTERED:
            if m.topic in self.skipped or len(self.skipped) < MAX_TOPICS_NOTED:
                self.skipped[m.topic] = (why, self.skipped.get(m.topic, (why, 0))[1] + 1)
            else:
                self.skipped_elsewhere += 1
        return False

    def key_for(self, topic: str) -> str:
        return _key_for(topic, self.fleet)

    def warnings(self) -> list[str]:
        """One line per skipped topic (at most ``MAX_SKIP_WARNINGS``, then a count)."""
        return skip_warnings(self.skipped, self.skipped_elsewhere)


def skip_warnings(skipped: Mapping[str, tuple[str, int]], elsewhere: int = 0) -> list[str]:
    """One line per skipped topic (at most ``MAX_SKIP_WARNINGS``, then a count of the rest
    and of the ``elsewhere`` messages on topics not noted one by one)."""
    lines = [f"warning: skipped {n} message{'s' if n != 1 else ''} on topic {topic!r}: "
             f"{why}" for topic, (why, n) in list(skipped.items())[:MAX_SKIP_WARNINGS]]
    more = max(0, len(skipped) - MAX_SKIP_WARNINGS)
    rest = sum(n for _, n in list(skipped.values())[MAX_SKIP_WARNINGS:]) + elsewhere
    if rest:
        topics = f"{more} more topics" if not elsewhere else f"over {more:,} more topics"
        lines.append(f"warning: skipped {rest} messages on {topics} that are no key to "
                     "publish on")
    return lines


@dataclass(frozen=True)
class ReplayPlan:
    """Messages to send, in log-time order, and how to pace them: ``ReplaySelection``'s
    choice made over a whole list, sorted (what Foxglove's playback seeks in).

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
        selection = ReplaySelection(rate=rate, topics=topics, start_offset_s=start_offset_s,
                                    fleet=fleet)
        chosen = sorted((m for m in messages if selection.chooses(m)),
                        key=lambda m: m.log_time_ns)
        if chosen and selection.start_offset_ns > 0:
            first = chosen[0].log_time_ns + selection.start_offset_ns
            chosen = [m for m in chosen if m.log_time_ns >= first]
        return cls(chosen, rate, fleet, selection.skipped)

    def __iter__(self) -> Iterator[LoggedMessage]:
        return iter(self.messages)

    def key_for(self, topic: str) -> str:
        return _key_for(topic, self.fleet)

    def warnings(self) -> list[str]:
        """One line per skipped topic (at most ``MAX_SKIP_WARNINGS``, then a count)."""
        return skip_warnings(self.skipped)


class ReplayStream:
    """The messages ``selection`` chooses of ``messages``, one at a time as they are read,
    in log-time order within ``REORDER_WINDOW_NS`` (at most ``MAX_HELD`` messages and
    ``MAX_HELD_BYTES`` held), from the first one's log time plus the start offset on.

    Iterate it once; ``peek`` reads the first message ahead. A message logged earlier
    than one already yielded (a file further out of order than the window) is yielded as
    it comes, and counted in ``out_of_order``.
    """

    def __init__(self, messages: Iterable[LoggedMessage], selection: ReplaySelection) -> None:
        self._messages = messages
        self.selection = selection
        self.rate = selection.rate
        self.out_of_order = 0
        self._chosen = self._from_start()
        self._head: LoggedMessage | None = None

    def key_for(self, topic: str) -> str:
        return self.selection.key_for(topic)

    def peek(self) -> LoggedMessage | None:
        """The first message, read now and still yielded first; None if there is none."""
        if self._head is None:
            self._head = next(self._chosen, None)
        return self._head

    def __iter__(self) -> Iterator[LoggedMessage]:
        if self._head is not None:
            head, self._head = self._head, None
            yield head
        yield from self._chosen

    def _from_start(self) -> Iterator[LoggedMessage]:
        start: int | None = None
        for m in self._ordered():
            if start is None:
                start = m.log_time_ns + self.selection.start_offset_ns
            if m.log_time_ns >= start:
                yield m

    def _ordered(self) -> Iterator[LoggedMessage]:
        held: list[tuple[int, int, LoggedMessage]] = []
        held_bytes = 0
        released = -1
        for n, m in enumerate(self._messages):
            if not self.selection.chooses(m):
                continue
            if m.log_time_ns < released:
                self.out_of_order += 1
                yield m
                continue
            heapq.heappush(held, (m.log_time_ns, n, m))
            held_bytes += len(m.data)
            while held and (len(held) > MAX_HELD or held_bytes > MAX_HELD_BYTES
                            or held[0][0] + REORDER_WINDOW_NS <= m.log_time_ns):
                released, _, first = heapq.heappop(held)
                held_bytes -= len(first.data)
                yield first
        while held:
            yield heapq.heappop(held)[2]


class Lateness:
    """How late messages went out against their schedule, in bounded memory: counts in
    buckets 1 % wide (so a percentile is within 1 % of the true one) and the exact max."""

    _WIDTH = math.log(1.01)

    def __init__(self) -> None:
        self.count = 0
        self.max_ns = 0
        self._buckets: dict[int, int] = {}

    def add(self, late_ns: int) -> None:
        self.count += 1
        self.max_ns = max(self.max_ns, late_ns)
        bucket = -1 if late_ns < 1 else int(math.log(late_ns) / self._WIDTH)
        self._buckets[bucket] = self._buckets.get(bucket, 0) + 1

    def merge(self, other: Lateness) -> None:
        self.count += other.count
        self.max_ns = max(self.max_ns, other.max_ns)
        for bucket, n in other._buckets.items():
            self._buckets[bucket] = self._buckets.get(bucket, 0) + n

    def percentile_ns(self, q: float) -> float:
        """The ``q``-th percentile (0-100), to 1 %; 0 with nothing counted."""
        rank = q / 100.0 * self.count
        seen = 0
        for bucket in sorted(self._buckets):
            seen += self._buckets[bucket]
            if seen >= rank:
                if bucket < 0:
                    return 0.0
                return min(math.exp((bucket + 0.5) * self._WIDTH), float(self.max_ns))
        return float(self.max_ns)


def replay(
    schedule: ReplayPlan | ReplayStream,
    publish: Callable[[str, bytes], None],
    *,
    clock_ns: Callable[[], int],
    sleep_s: Callable[[float], bool],
) -> Lateness:
    """Publish every message of ``schedule`` on time; returns how late they went out.

    Message i is due at ``t0 + (log_time_i - log_time_0) / rate``, ``t0`` when the first
    one comes. ``sleep_s(seconds)`` returns True to abort (shutdown). Lateness is the time
    it went out minus its due time (0 for unpaced replays, where nothing is due).
    """
    lateness = Lateness()
    base_log: int | None = None
    t0 = 0
    for m in schedule:
        if base_log is None:
            base_log, t0 = m.log_time_ns, clock_ns()
        if schedule.rate > 0.0:
            due = t0 + round((m.log_time_ns - base_log) / schedule.rate)
            while (wait := due - clock_ns()) > 0:
                if sleep_s(min(wait / 1e9, 0.05)):
                    return lateness
            publish(schedule.key_for(m.topic), m.data)
            lateness.add(max(0, clock_ns() - due))
        else:
            publish(schedule.key_for(m.topic), m.data)
            lateness.add(0)
    return lateness


def _key_for(topic: str, fleet: str | None) -> str:
    """The key ``topic`` goes out on: remapped onto ``fleet`` if it is a formation key."""
    if fleet is None or not topic.startswith(f"{ROOT}/"):
        return topic
    return remap_fleet(topic, fleet)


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
