"""Pieces every benchmark script shares: the robot's pacing, and the script entry point."""

from __future__ import annotations

import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator
from typing import NoReturn

__all__ = ["paced_ticks", "script_main"]


def paced_ticks(first_ns: int, period_ns: int, ticks: int) -> Iterator[tuple[int, int, int]]:
    """Tick k = 0 .. ticks-1 due at ``first_ns + k * period_ns``, paced the way a robot
    paces its ticks (``threading.Event.wait`` to the deadline); yields ``(k, due_ns,
    woke_ns)`` once the tick is due, ``woke_ns`` being the instant the wait ended."""
    pause = threading.Event()
    k = 0
    while k < ticks:
        due_ns = first_ns + k * period_ns
        now = time.time_ns()
        if now < due_ns:
            pause.wait((due_ns - now) / 1e9)
            continue
        yield k, due_ns, now
        k += 1


def script_main(main: Callable[[], int]) -> NoReturn:
    """Run a benchmark's ``main`` as a script: SIGTERM raises KeyboardInterrupt like SIGINT,
    so its ``finally`` blocks stop the processes it started, then it exits 130."""
    signal.signal(signal.SIGTERM, signal.default_int_handler)
    try:
        sys.exit(main())
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        sys.exit(130)
