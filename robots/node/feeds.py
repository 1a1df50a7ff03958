"""A robot's subscriptions to its leaders' states, declared and undeclared as leaders change.

Every leader state goes through a callback that validates it on arrival
(``Inbox.on_leader``), in real time as in lockstep, so the newest *valid* state is kept
apart from whatever else arrives on the key: a flood of garbage on a leader's key costs
the robot CPU but cannot push a genuine state out (a ring channel of raw samples, drained
at the tick, let 32 garbage messages evict every real one).
"""

from __future__ import annotations

from collections.abc import Callable, Collection
from contextlib import ExitStack
from types import TracebackType

import zenoh

from bus.keys import state_key

__all__ = ["LeaderFeeds"]


class LeaderFeeds:
    """The state subscriptions of the robots that one robot follows or is about to.

    ``on_state(sample)`` handles every leader state, on zenoh's thread. A context
    manager: leaving it undeclares every subscription still held.
    """

    def __init__(self, session: zenoh.Session, fleet: str,
                 on_state: Callable[[zenoh.Sample], None]) -> None:
        self._session = session
        self._fleet = fleet
        self._on_state = on_state
        self._subscribers: dict[str, zenoh.Subscriber[None]] = {}

    def __enter__(self) -> LeaderFeeds:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    def follow(self, leader_id: str) -> None:
        """Subscribe to ``leader_id``'s state, unless already subscribed."""
        if leader_id not in self._subscribers:
            self._subscribers[leader_id] = self._session.declare_subscriber(
                state_key(self._fleet, leader_id), self._on_state)

    def keep_only(self, keep: Collection[str]) -> list[str]:
        """Undeclare the subscriptions of every robot not in ``keep``; returns those robots."""
        dropped = [r for r in self._subscribers if r not in keep]
        for leader_id in dropped:
            self._subscribers.pop(leader_id).undeclare()
        return dropped

    def close(self) -> None:
        """Undeclare every subscription still held (each one, even if another fails)."""
        with ExitStack() as stack:
            for sub in self._subscribers.values():
                stack.callback(sub.undeclare)
            self._subscribers.clear()
