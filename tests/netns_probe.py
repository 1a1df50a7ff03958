"""Prints a fleet's robot states and liveliness changes as JSON lines, for tests that
cannot open a zenoh session in their own process (e.g. inside a network namespace).

Run as ``python netns_probe.py --connect ENDPOINT --fleet NAME --max-s S``; it ends on
SIGINT/SIGTERM, when its stdout is closed, or after ``--max-s`` seconds. One line per
event, each with ``received_ns`` (this process's wall clock):

- ``{"kind": "ready", ...}`` once the subscribers are declared;
- ``{"kind": "state", "received_ns": N, "state": {RobotState}}``;
- ``{"kind": "alive", "received_ns": N, "key": KEY, "alive": BOOL}``.
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time

import zenoh

from bus.keys import alive_pattern, state_pattern
from bus.session import ShutdownFlag, client_config, open_session

__all__ = ["main"]


class _LinePrinter:
    """Writes one JSON line at a time from zenoh's callback threads; a closed stdout asks
    the process to end."""

    def __init__(self, shutdown: ShutdownFlag) -> None:
        self._lock = threading.Lock()
        self._shutdown = shutdown

    def emit(self, record: dict[str, object]) -> None:
        line = json.dumps(record, separators=(",", ":"))
        with self._lock:
            try:
                sys.stdout.write(line + "\n")
                sys.stdout.flush()
            except (BrokenPipeError, ValueError):
                self._shutdown.event.set()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--connect", required=True, help="router endpoint")
    parser.add_argument("--fleet", required=True, help="fleet name")
    parser.add_argument("--max-s", type=float, default=120.0, help="end after this long")
    args = parser.parse_args()
    shutdown = ShutdownFlag()
    printer = _LinePrinter(shutdown)

    def on_state(sample: zenoh.Sample) -> None:
        received_ns = time.time_ns()
        state = json.loads(sample.payload.to_bytes())
        printer.emit({"kind": "state", "received_ns": received_ns, "state": state})

    def on_alive(sample: zenoh.Sample) -> None:
        printer.emit({"kind": "alive", "received_ns": time.time_ns(),
                      "key": str(sample.key_expr),
                      "alive": sample.kind == zenoh.SampleKind.PUT})

    deadline = time.monotonic() + args.max_s
    with open_session(client_config(args.connect), shutdown) as session:
        handles = [
            session.declare_subscriber(state_pattern(args.fleet), on_state),
            session.liveliness().declare_subscriber(alive_pattern(args.fleet), on_alive,
                                                    history=True),
        ]
        try:
            printer.emit({"kind": "ready", "received_ns": time.time_ns()})
            while time.monotonic() < deadline and not shutdown.wait(0.1):
                pass
        finally:
            for handle in handles:
                handle.undeclare()
    return 0


if __name__ == "__main__":
    sys.exit(main())
