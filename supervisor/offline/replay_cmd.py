"""``formation replay``: republish a recording on a live zenoh network at any speed.

The recording is streamed: each message is read, chosen (``bus.recording.replay``) and
sent in turn, so the first one goes out as soon as the session is open and memory stays
bounded whatever the recording's length. What a replay says before it starts (how many
messages over how long, the topics it skips, the fleets it publishes onto) comes from the
files' summaries; a file without one (cut short) is replayed without a total, and what
only a full read can tell is said at the end of the first pass.

A replay onto the keys of a fleet that is running (a supervisor or robot of it alive on
the router) would mix old states into the live ones, and into the live recording: it is
refused unless asked for with ``into_live``, before it starts for the fleets the summary
names, and before the first message onto any other (a raw message's key, a file without
a summary).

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
from collections.abc import Callable, Iterable, Iterator, Sequence
from contextlib import ExitStack
from dataclasses import dataclass
from pathlib import Path

import zenoh

from bus.keys import parse_key, settle_key
from bus.presence import running_fleets
from bus.recording import LoggedMessage, LogReader
from bus.recording.merge import LogSet
from bus.recording.raw import is_raw_channel
from bus.recording.replay import (
    Lateness,
    ReplayError,
    ReplaySelection,
    ReplayStream,
    replay,
    skip_warnings,
)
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
)

__all__ = ["EXIT_INTERRUPTED", "EXIT_REFUSED", "MAX_KEY_BYTES", "MAX_PUBLISHERS",
           "ReceivedMessages", "live_refusal", "run_replay"]

_PROGRESS_EVERY = 200
"""Messages read between two progress updates."""


class _ShutdownRequestedError(Exception):
    """SIGINT/SIGTERM came while messages were being read or sent."""


class _LiveFleetError(Exception):
    """A message was about to go out onto the keys of a fleet that runs."""

    def __init__(self, fleet: str) -> None:
        super().__init__(fleet)
        self.fleet = fleet


class _Sender(Sender):
    """A ``Sender`` that raises ``_ShutdownRequestedError`` once ``shutdown`` is requested,
    and ``_LiveFleetError`` for a key of one of the ``running`` fleets (None: any key)."""

    def __init__(self, session: zenoh.Session, declarations: ExitStack,
                 shutdown: ShutdownFlag, running: set[str] | None) -> None:
        super().__init__(session, declarations)
        self._shutdown = shutdown
        self._running = running

    def __call__(self, key: str, data: bytes) -> None:
        if self._shutdown.requested:
            raise _ShutdownRequestedError
        if self._running and (info := parse_key(key)) is not None \
                and info.fleet in self._running:
            raise _LiveFleetError(info.fleet)
        super().__call__(key, data)


class ReceivedMessages:
    """``messages`` one at a time, each raw one on the topic it came on, with its bytes
    (``LoggedMessage.received``); ``damaged`` counts the raw ones left out as their
    envelope is damaged."""

    def __init__(self, messages: Iterable[LoggedMessage]) -> None:
        self._messages = messages
        self.damaged = 0

    def __iter__(self) -> Iterator[LoggedMessage]:
        for m in self._messages:
            if m.raw:
                try:
                    topic, data = m.received()
                except LogError:
                    self.damaged += 1
                    continue
                m = dataclasses.replace(m, topic=topic, data=data, raw=False)
            yield m


def _open(log_path: Path | Sequence[Path]) -> LogReader | LogSet:
    return LogReader(log_path) if isinstance(log_path, Path) else LogSet(log_path)


@dataclass(frozen=True)
class _Foretold:
    """What the files' summaries say of a replay before it starts.

    ``total``: every message of the files (what a pass reads). ``chosen``: those on the
    channels it takes, raw channels whole (``exact`` when that is what goes out: no raw
    channel taken, no start offset). ``span_ns``: from the first to the last of them, the
    start offset taken off (``exact_span`` when every channel is taken, else bounded by
    the chunks holding them). ``fleets``: the target fleets of the channels taken (raw
    ones aside). ``skipped``: channels let through but no key to publish on."""

    total: int
    chosen: int
    exact: bool
    span_ns: int
    exact_span: bool
    fleets: list[str]
    skipped: dict[str, tuple[str, int]]


def _foretold(reader: LogReader | LogSet, selection: ReplaySelection) -> _Foretold | None:
    """``_Foretold`` from the summaries, or None when a file has no summary with its
    statistics (cut short)."""
    readers = reader.readers if isinstance(reader, LogSet) else [reader]
    total = chosen = 0
    every_channel = True
    raw_taken = False
    start, end = None, None
    fleets: set[str] = set()
    listed: list[tuple[str, int]] = []
    for r in readers:
        summary = r.summary()
        if summary is None or summary.statistics is None:
            return None
        stats = summary.statistics
        total += stats.message_count
        taken: set[int] = set()
        for c in summary.channels.values():
            n = stats.channel_message_counts.get(c.id, 0)
            if is_raw_channel(c.metadata):
                raw_taken = raw_taken or n > 0
                taken.add(c.id)
            elif selection.problem(c.topic) is None:
                taken.add(c.id)
                if (info := parse_key(selection.key_for(c.topic))) is not None:
                    fleets.add(info.fleet)
            else:
                every_channel = every_channel and n == 0
                listed.append((c.topic, n))
                continue
            chosen += n
        spans = [(ci.message_start_time, ci.message_end_time) for ci in summary.chunk_indexes
                 if taken & ci.message_index_offsets.keys()]
        if not spans and taken and stats.message_count:  # no index of what is where
            spans = [(stats.message_start_time, stats.message_end_time)]
        for lo, hi in spans:
            start = lo if start is None else min(start, lo)
            end = hi if end is None else max(end, hi)
    span_ns = 0 if start is None or end is None else max(
        0, end - start - selection.start_offset_ns)
    return _Foretold(total=total, chosen=chosen,
                     exact=not raw_taken and selection.start_offset_ns == 0,
                     span_ns=span_ns, exact_span=every_channel and not raw_taken,
                     fleets=sorted(fleets), skipped=selection.unpublishable(listed))


class _Pass:
    """One pass over the recording: its messages read in turn (counted, ended by a
    shutdown request), raw ones unwrapped, chosen as ``selection`` says (``stream``)."""

    def __init__(self, log_path: Path | Sequence[Path], selection: ReplaySelection,
                 shutdown: ShutdownFlag) -> None:
        self.reader = _open(log_path)
        self.read = 0
        self.on_read: Callable[[int], None] | None = None
        self._shutdown = shutdown
        self.received = ReceivedMessages(self._read())
        self.stream = ReplayStream(self.received, selection)

    def _read(self) -> Iterator[LoggedMessage]:
        for m in self.reader.messages():
            if self._shutdown.requested:
                raise _ShutdownRequestedError
            self.read += 1
            if self.on_read is not None and self.read % _PROGRESS_EVERY == 0:
                self.on_read(self.read)
            yield m


def _settle_key_for(key: str) -> str:
    """The key to settle on before closing: the target fleet's, else the first message's
    own (any key makes the round trip when the router has no access control)."""
    info = parse_key(key)
    return settle_key(info.fleet) if info is not None else key


def _progress(bar: Progress, foretold: _Foretold | None) -> Callable[[int], None]:
    """Shows the messages read: against the files' total when their summaries tell it,
    else as a count alone."""
    if foretold is None:
        return lambda n: bar.update(n, None)
    total = foretold.total
    return lambda n: bar.update(n, max(n, total))


def _header(foretold: _Foretold | None, rate: float, where: str, connect: str,
            path: str) -> str:
    if foretold is None:
        pace = "as fast as possible" if rate == 0 else f"at {rate:g}x"
        return (f"replaying the messages of {path} as they are read, {pace}{where} via "
                f"{connect} (no summary: how many and over how long is known at the end)")
    span_s = foretold.span_ns / 1e9
    pace = "as fast as possible" if rate == 0 else f"at {rate:g}x ({span_s / rate:.2f} s)"
    return (f"replaying {'' if foretold.exact else 'up to '}{foretold.chosen:,} messages "
            f"spanning {'' if foretold.exact_span else 'at most '}{span_s:.2f} s {pace}"
            f"{where} via {connect}")


def _end_of_first_pass(first: _Pass, foretold: _Foretold | None, path: str) -> None:
    """What only a full read tells, said once the first pass has read everything."""
    first.reader.check_not_refused()
    if first.received.damaged:
        print(f"warning: skipped {first.received.damaged:,} raw messages whose envelope is "
              "damaged (no topic to put them on)", file=sys.stderr)
    if first.reader.truncated:
        print(f"warning: {path} was cut short ({first.reader.problem}); replayed its "
              f"{first.read:,} complete messages", file=sys.stderr)
    # Skipped topics the summary named were warned of before the replay; these are those
    # only the messages named (raw ones', or every topic of a file without a summary).
    selection = first.stream.selection
    told = foretold.skipped if foretold is not None else {}
    for line in skip_warnings({t: s for t, s in selection.skipped.items() if t not in told},
                              selection.skipped_elsewhere):
        print(line, file=sys.stderr)
    if first.stream.out_of_order:
        print(f"warning: {first.stream.out_of_order:,} messages came more than the reorder "
              "window after later ones and went out as they came", file=sys.stderr)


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
    selection = ReplaySelection(rate=rate, topics=topics, start_offset_s=start_offset_s,
                                fleet=fleet)
    shutdown = ShutdownFlag()
    first = _Pass(log_path, selection, shutdown)
    path = (f"{log_path}" if isinstance(log_path, Path) else "a recording")
    foretold = _foretold(first.reader, selection)
    if foretold is None:
        print(f"warning: {first.reader.path}: a file without a summary (cut short?): "
              "replaying its complete messages as they are read, without a total",
              file=sys.stderr)
    else:
        for line in skip_warnings(foretold.skipped):
            print(line, file=sys.stderr)
    try:
        head = first.stream.peek()  # read before connecting: a file may have nothing to send
    except _ShutdownRequestedError:
        print(f"formation replay: interrupted while reading {first.reader.path}",
              file=sys.stderr)
        return EXIT_INTERRUPTED
    if head is None:
        _end_of_first_pass(first, foretold, path)
        print(f"{first.reader.path}: no message matches; nothing to replay", file=sys.stderr)
        return 1
    first_key = selection.key_for(head.topic)
    where = f" onto fleet {fleet!r}" if fleet else ""
    total_late = Lateness()
    rounds = 0
    config = client_config(connect, extra_config=zenoh_config)
    # The publishers are undeclared before the session settles and closes.
    with (open_session(config, shutdown, settle_on=_settle_key_for(first_key)) as session,
          ExitStack() as declarations):
        running: set[str] | None = None
        if not into_live:
            running = set(running_fleets(session))
            ahead = set(foretold.fleets if foretold is not None else [])
            if (info := parse_key(first_key)) is not None:
                ahead.add(info.fleet)
            if (live := sorted(ahead & running)) and (why := live_refusal(session, live)):
                print(f"formation replay: refused: {why}", file=sys.stderr)
                return EXIT_REFUSED
        print(_header(foretold, rate, where, connect, str(first.reader.path)), flush=True)
        send = _Sender(session, declarations, shutdown, running)
        this: _Pass = first
        try:
            while True:
                with Progress(f"replay{f' #{rounds + 1}' if loop else ''}", unit=" msgs",
                              delay_s=0.5, interval_s=2.0) as bar:
                    this.on_read = show = _progress(bar, foretold)
                    show(this.read)  # the first pass has read ahead already
                    try:
                        late = replay(this.stream, send, clock_ns=time.monotonic_ns,
                                      sleep_s=shutdown.wait)
                    except _ShutdownRequestedError:
                        late = Lateness()  # a pass cut short: its lateness is not reported
                    if not shutdown.requested:
                        show(this.read)
                total_late.merge(late)
                rounds += 1
                if this is first and not shutdown.requested:
                    _end_of_first_pass(first, foretold, path)
                if not loop or shutdown.requested:
                    break
                this = _Pass(log_path, selection, shutdown)
        except _LiveFleetError as exc:
            why = live_refusal(session, [exc.fleet]) or (
                f"fleet {exc.fleet!r} was running on this router when the replay began")
            print(f"formation replay: refused after {send.sent:,} messages: {why}",
                  file=sys.stderr)
            return EXIT_REFUSED
    print(f"sent {send.sent:,} messages in {rounds} pass{'es' if rounds != 1 else ''}"
          f"{' (interrupted)' if shutdown.requested else ''}")
    if (skipped := send.skipped_line()) is not None:
        print(skipped, file=sys.stderr)
    if rate > 0 and total_late.count:
        print(f"lateness against the schedule: p50 {total_late.percentile_ns(50) / 1e6:.3f} "
              f"ms, p99 {total_late.percentile_ns(99) / 1e6:.3f} ms, max "
              f"{total_late.max_ns / 1e6:.3f} ms")
    return EXIT_INTERRUPTED if shutdown.requested else 0
