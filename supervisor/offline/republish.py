"""What a replay puts on a live zenoh network, whether to zenoh alone (``formation
replay``) or as Foxglove plays it (``formation replay --foxglove``).

A file cannot make it slow: the first ``MAX_PUBLISHERS`` keys get a declared publisher
and every other key goes out with a plain put (zenoh's declarations grow quadratically:
65,535 of them took 15 minutes); a key longer than ``MAX_KEY_BYTES`` or that zenoh
refuses is skipped and counted. A replay onto the keys of a fleet that is running would
mix old states into the live ones, and into the live recording: ``live_refusal`` says so.
"""

from __future__ import annotations

from collections.abc import Sequence
from contextlib import ExitStack

import zenoh

from bus.keys import parse_key
from bus.presence import running_fleets
from bus.recording.replay import ReplayPlan

__all__ = ["EXIT_INTERRUPTED", "EXIT_REFUSED", "MAX_KEY_BYTES", "MAX_PUBLISHERS",
           "MAX_REFUSED_KEYS", "Sender", "live_refusal", "target_fleets"]

EXIT_INTERRUPTED = 130
"""SIGINT/SIGTERM ended the replay (128 + SIGINT)."""
EXIT_REFUSED = 1
"""The replay was refused: its target fleet is running."""
MAX_PUBLISHERS = 256
"""Keys that get a declared publisher (a fleet's own keys fit many times over)."""
MAX_KEY_BYTES = 1024
"""The longest key replayed: a key thousands of levels deep costs zenoh gigabytes."""
MAX_REFUSED_KEYS = 4096
"""Keys zenoh refused that are remembered (and skipped without asking zenoh again); past
them each is tried and counted, so that a file of millions of raw messages on distinct
bad keys costs no more memory than 4 MiB of keys."""


class Sender:
    """Puts messages on ``session``: a declared publisher for each of the first
    ``MAX_PUBLISHERS`` keys, a plain put for the rest; keys that cannot be put are
    skipped and counted. The publishers are declared on ``declarations``, to be undeclared
    before the session closes."""

    def __init__(self, session: zenoh.Session, declarations: ExitStack) -> None:
        self._session = session
        self._declarations = declarations
        self._publishers: dict[str, zenoh.Publisher] = {}
        self._refused: set[str] = set()
        self._refused_more = False
        self.sent = 0
        self.too_long = 0
        """Messages skipped because their key is longer than ``MAX_KEY_BYTES``."""
        self.refused = 0
        """Messages skipped because zenoh refuses their key (``a//b``, a bad character)."""

    def __call__(self, key: str, data: bytes) -> None:
        if key in self._refused:
            self.refused += 1
            return
        if len(key.encode("utf-8", "surrogatepass")) > MAX_KEY_BYTES:
            self.too_long += 1
            return
        try:
            pub = self._publishers.get(key)
            if pub is None and len(self._publishers) < MAX_PUBLISHERS:
                pub = self._publishers[key] = self._declarations.enter_context(
                    self._session.declare_publisher(
                        key, congestion_control=zenoh.CongestionControl.BLOCK,
                        reliability=zenoh.Reliability.RELIABLE))
            if pub is not None:
                pub.put(data)
            else:
                self._session.put(key, data, congestion_control=zenoh.CongestionControl.BLOCK)
            self.sent += 1
        except (zenoh.ZError, UnicodeEncodeError):
            if len(self._refused) < MAX_REFUSED_KEYS:
                self._refused.add(key)
            else:
                self._refused_more = True
            self.refused += 1

    def skipped_line(self) -> str | None:
        """The warning for what was skipped, or None."""
        parts = []
        if self.refused:
            over = "over " if self._refused_more else ""
            parts.append(f"{self.refused:,} on {over}{len(self._refused):,} keys zenoh refuses")
        if self.too_long:
            parts.append(f"{self.too_long:,} on keys longer than {MAX_KEY_BYTES:,} bytes")
        return f"warning: skipped {' and '.join(parts)}" if parts else None


def target_fleets(plan: ReplayPlan) -> list[str]:
    """The fleets whose keys the replay publishes on, sorted."""
    fleets = set()
    for m in plan.messages:
        info = parse_key(plan.key_for(m.topic))
        if info is not None:
            fleets.add(info.fleet)
    return sorted(fleets)


def live_refusal(session: zenoh.Session, fleets: Sequence[str]) -> str | None:
    """Why the replay must not go on (a target fleet runs), or None."""
    running = {}
    for fleet in fleets:
        running.update(running_fleets(session, fleet))
    if not running:
        return None
    named = ", ".join(f"{f!r} ({', '.join(sorted(roles))} alive)"
                      for f, roles in sorted(running.items()))
    return (f"fleet {named} is running on this router: the replay would publish onto its "
            "live keys (and into its recording); replay onto another fleet name with "
            "--fleet NAME, or add --into-live to do it anyway")
