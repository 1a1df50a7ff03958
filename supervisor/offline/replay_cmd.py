"""``formation replay``: republish a recording on a live zenoh network at any speed.

A replay onto the keys of a fleet that is running (a supervisor or robot of it alive on
the router) would mix old states into the live ones, and into the live recording: it is
refused unless asked for with ``into_live``.

A file cannot make it slow or deaf: keys and publishers are bounded as
``supervisor.offline.republish`` says, and SIGINT/SIGTERM ends it between two messages,
whether paced or not, and while the file is read.

Messages of the raw channel (``bus.recording.raw``) go out on the topic each came on, as
the recorder received them (so a replay reproduces a flood as well as a run), under the
same key checks as every other; a damaged envelope is skipped and counted.

Several recordings of one run (a recorder per host) are replayed as one, their messages
merged by log time (``bus.recording.merge.LogSet``).
"""

from __future__ import annotations

import dataclasses
import sys
import time
from collections.abc import Iterable, Iterator, Sequence
from contextlib import ExitStack
from pathlib import Path

import numpy as np
import zenoh

from bus.keys import parse_key, settle_key
from bus.recording import LoggedMessage, LogReader
from bus.recording.merge import LogSet
from bus.recording.replay import ReplayError, ReplayPlan, replay
from bus.session import ShutdownFlag, client_config, open_session
from robots.errors import LogError
from supervisor.offline.progress import Progress
from supervisor.offline.republish import (
    EXIT_INTERRUPTED,
    EXIT_REFUSED,
    MAX_KEY_BYTES,
    MAX_PUBLISHERS,
    Sender,
    live_refusal,
    target_fleets,
)

__all__ = ["EXIT_INTERRUPTED", "EXIT_REFUSED", "MAX_KEY_BYTES", "MAX_PUBLISHERS", "live_refusal",
           "received_messages", "run_replay", "target_fleets"]


class _ShutdownRequestedError(Exception):
    """SIGINT/SIGTERM came while messages were being read or sent."""


class _Sender(Sender):
    """A ``Sender`` that raises ``_ShutdownRequestedError`` once ``shutdown`` is requested."""

    def __init__(self, session: zenoh.Session, declarations: ExitStack,
                 shutdown: ShutdownFlag) -> None:
        super().__init__(session, declarations)
        self._shutdown = shutdown

    def __call__(self, key: str, data: bytes) -> None:
        if self._shutdown.requested:
            raise _ShutdownRequestedError
        super().__call__(key, data)


def received_messages(messages: Iterable[LoggedMessage]) -> tuple[list[LoggedMessage], int]:
    """``messages`` with each raw one on the topic it came on, with its bytes
    (``LoggedMessage.received``); and how many raw ones had a damaged envelope (left out)."""
    kept = []
    damaged = 0
    for m in messages:
        if m.raw:
            try:
                topic, data = m.received()
            except LogError:
                damaged += 1
                continue
            m = dataclasses.replace(m, topic=topic, data=data, raw=False)
        kept.append(m)
    return kept, damaged


def _read_all(reader: LogReader | LogSet, shutdown: ShutdownFlag
              ) -> tuple[list[LoggedMessage], int]:
    def until_shutdown() -> Iterator[LoggedMessage]:
        for m in reader.messages():
            if shutdown.requested:
                raise _ShutdownRequestedError
            yield m

    return received_messages(until_shutdown())


def _settle_key_for(plan: ReplayPlan) -> str:
    """The key to settle on before closing: the target fleet's, else the first message's
    own (any key makes the round trip when the router has no access control)."""
    first = plan.key_for(plan.messages[0].topic)
    info = parse_key(first)
    return settle_key(info.fleet) if info is not None else first


def run_replay(
    log_path: Path | Sequence[Path], *, rate: float, loop: bool, topics: Sequence[str],
    start_offset_s: float,
    fleet: str | None, connect: str, zenoh_config: Path | None = None,
    foxglove: str | None = None, serve_only: bool = False,
    into_live: bool = False,
) -> int:
    if foxglove is not None:  # served to Foxglove, its playback bar driving the pace
        if not isinstance(log_path, Path):
            raise ReplayError("--foxglove: serves one recording; formation merge the run's "
                              "files into one first")
        from supervisor.offline.playback import run_playback

        return run_playback(log_path, foxglove, rate=rate, loop=loop, topics=topics,
                            start_offset_s=start_offset_s, fleet=fleet, connect=connect,
                            zenoh_config=zenoh_config, serve_only=serve_only,
                            into_live=into_live)
    if serve_only:
        raise ReplayError("--serve-only: it goes with --foxglove (without it there is "
                          "nothing but zenoh to replay to)")
    shutdown = ShutdownFlag()
    reader = LogReader(log_path) if isinstance(log_path, Path) else LogSet(log_path)
    try:
        messages, damaged = _read_all(reader, shutdown)
    except _ShutdownRequestedError:
        print(f"formation replay: interrupted while reading {reader.path}", file=sys.stderr)
        return EXIT_INTERRUPTED
    reader.check_not_refused()
    if damaged:
        print(f"warning: skipped {damaged:,} raw messages whose envelope is damaged (no "
              "topic to put them on)", file=sys.stderr)
    if reader.truncated:
        cut = (f"{log_path} was cut short ({reader.problem})" if isinstance(log_path, Path)
               else f"a recording was cut short ({reader.problem})")
        print(f"warning: {cut}; replaying its {len(messages)} complete messages",
              file=sys.stderr)
    plan = ReplayPlan.build(messages, rate=rate, topics=topics, start_offset_s=start_offset_s,
                            fleet=fleet)
    for line in plan.warnings():
        print(line, file=sys.stderr)
    if not plan.messages:
        print(f"{reader.path}: no message matches; nothing to replay", file=sys.stderr)
        return 1
    span_s = (plan.messages[-1].log_time_ns - plan.messages[0].log_time_ns) / 1e9
    pace = "as fast as possible" if rate == 0 else f"at {rate:g}x ({span_s / rate:.2f} s)"
    where = f" onto fleet {fleet!r}" if fleet else ""
    all_late: list[int] = []
    rounds = 0
    config = client_config(connect, extra_config=zenoh_config)
    # The publishers are undeclared before the session settles and closes.
    with (open_session(config, shutdown, settle_on=_settle_key_for(plan)) as session,
          ExitStack() as declarations):
        if not into_live and (why := live_refusal(session, target_fleets(plan))):
            print(f"formation replay: refused: {why}", file=sys.stderr)
            return EXIT_REFUSED
        print(f"replaying {len(plan.messages):,} messages spanning {span_s:.2f} s {pace}"
              f"{where} via {connect}")
        send = _Sender(session, declarations, shutdown)
        while True:
            with Progress(f"replay{f' #{rounds + 1}' if loop else ''}", unit=" msgs",
                          delay_s=0.5, interval_s=2.0) as bar:
                try:
                    late = replay(plan, send, clock_ns=time.monotonic_ns,
                                  sleep_s=shutdown.wait, progress=bar.update)
                except _ShutdownRequestedError:
                    late = []  # a pass cut short: its lateness is not reported
            all_late += late
            rounds += 1
            if not loop or shutdown.requested:
                break
    print(f"sent {send.sent:,} messages in {rounds} pass{'es' if rounds != 1 else ''}"
          f"{' (interrupted)' if shutdown.requested else ''}")
    if (skipped := send.skipped_line()) is not None:
        print(skipped, file=sys.stderr)
    if rate > 0 and all_late:
        ms = np.asarray(all_late, dtype=np.float64) / 1e6
        print(f"lateness against the schedule: p50 {np.percentile(ms, 50):.3f} ms, "
              f"p99 {np.percentile(ms, 99):.3f} ms, max {ms.max():.3f} ms")
    return EXIT_INTERRUPTED if shutdown.requested else 0
