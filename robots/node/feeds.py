"""A robot's subscriptions to its leaders' states, declared and undeclared as leaders change.

Leader states arrive through a callback until a real-time run starts; from then on the
control loop takes them from ring channels at its own tick (``drain``), which spares a
thread wake-up and a GIL hand-over per message. Lockstep keeps the callback: the
leader's state of a tick is what the follower waits for.
"""

from __future__ import annotations

from collections.abc import Callable, Collection
from contextlib import ExitStack
from types import TracebackType

import zenoh

from bus.keys import state_key

__all__ = ["LEADER_RING", "LeaderFeeds"]

LEADER_RING = 32
"""Real time: leader states a robot keeps between two ticks (the oldest go first)."""


class LeaderFeeds:
    """The state subscriptions of the robots that one robot follows or is about to.

    ``on_state(sample)`` handles every leader state, from zenoh's thread (callback
    subscriptions) or from ``drain`` (ring channels). A context manager: leaving it
    undeclares every subscription still held.
    """

    def __init__(self, session: zenoh.Session, fleet: str,
                 on_state: Callable[[zenoh.Sample], None]) -> None:
        self._session = session
        self._fleet = fleet
        self._on_state = on_state
        self._pulling = False
        self._callbacks: dict[str, zenoh.Subscriber[None]] = {}
        self._rings: dict[str, zenoh.Subscriber[zenoh.handlers.Handler[zenoh.Sample]]] = {}

    def __enter__(self) -> LeaderFeeds:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    def follow(self, leader_id: str) -> None:
        """Subscribe to ``leader_id``'s state, unless already subscribed."""
        key = state_key(self._fleet, leader_id)
        if self._pulling:
            if leader_id not in self._rings:
                self._rings[leader_id] = self._session.declare_subscriber(
                    key, zenoh.handlers.RingChannel(LEADER_RING))
        elif leader_id not in self._callbacks:
            self._callbacks[leader_id] = self._session.declare_subscriber(key, self._on_state)

    def pull(self) -> None:
        """Real time from here on: ring channels instead of callbacks (each callback
        subscription goes once its ring replacement is declared, so no state is missed)."""
        self._pulling = True
        for leader_id in list(self._callbacks):
            self.follow(leader_id)
            self._callbacks.pop(leader_id).undeclare()

    def drain(self) -> None:
        """Hand the states that arrived in the rings since the last call to ``on_state``,
        oldest first."""
        for ring in self._rings.values():
            while (sample := ring.try_recv()) is not None:
                self._on_state(sample)

    def keep_only(self, keep: Collection[str]) -> list[str]:
        """Undeclare the subscriptions of every robot not in ``keep``; returns those robots."""
        dropped = [r for r in (*self._callbacks, *self._rings) if r not in keep]
        for leader_id in dropped:
            if (sub := self._callbacks.pop(leader_id, None)) is not None:
                sub.undeclare()
            if (ring := self._rings.pop(leader_id, None)) is not None:
                ring.undeclare()
        return dropped

    def close(self) -> None:
        """Undeclare every subscription still held (each one, even if another fails)."""
        with ExitStack() as stack:
            for sub in self._callbacks.values():
                stack.callback(sub.undeclare)
            for ring in self._rings.values():
                stack.callback(ring.undeclare)
            self._callbacks.clear()
            self._rings.clear()
