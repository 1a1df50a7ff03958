"""Network impairment of a link, to study what latency and loss cost a formation.

A robot applies it where it receives its leader's state: each message is dropped with
probability ``loss`` or held back ``max(0, delay + jitter * N(0, 1))``. Randomness is an
explicit generator seeded from the scenario's seed and the receiving robot, so a run's
impairment is reproducible.
"""

from __future__ import annotations

import heapq
import zlib
from dataclasses import dataclass, field
from typing import Generic, TypeVar

import numpy as np

__all__ = ["DelayLine", "LinkImpairment"]

T = TypeVar("T")


@dataclass
class LinkImpairment:
    """Delay (ms), jitter (ms, standard deviation) and loss (0..1) of one receiving link."""

    delay_ms: float
    jitter_ms: float
    loss: float
    rng: np.random.Generator

    @classmethod
    def seeded(cls, delay_ms: float, jitter_ms: float, loss: float, seed: int, link: str
               ) -> LinkImpairment:
        sequence = np.random.SeedSequence([seed, zlib.crc32(link.encode())])
        return cls(delay_ms, jitter_ms, loss, np.random.default_rng(sequence))

    @property
    def active(self) -> bool:
        return self.delay_ms > 0.0 or self.jitter_ms > 0.0 or self.loss > 0.0

    def delay_ns(self) -> int | None:
        """How long to hold the next message back, or None to drop it."""
        if self.loss > 0.0 and self.rng.random() < self.loss:
            return None
        delay = self.delay_ms
        if self.jitter_ms > 0.0:
            delay += self.jitter_ms * float(self.rng.standard_normal())
        return max(0, round(delay * 1e6))


@dataclass
class DelayLine(Generic[T]):
    """Items held until their release time (ns); not thread-safe, guard it outside."""

    _heap: list[tuple[int, int, T]] = field(default_factory=list)
    _count: int = 0

    def push(self, release_ns: int, item: T) -> None:
        self._count += 1
        heapq.heappush(self._heap, (release_ns, self._count, item))

    def pop_due(self, now_ns: int) -> list[tuple[int, T]]:
        """Every item due by ``now_ns`` with its release time, in release order."""
        out = []
        while self._heap and self._heap[0][0] <= now_ns:
            release, _, item = heapq.heappop(self._heap)
            out.append((release, item))
        return out
