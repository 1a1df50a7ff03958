"""The recorder process: every message of a fleet into an MCAP file, nothing lost
that it can keep, and a count of what it could not.

Zenoh callbacks only stamp the receipt time and queue the bytes; one writer thread
validates, writes and flushes at least every ``flush_interval_s``, so a crash loses at
most that much. On shutdown the queue is drained and the file finished with its
summary and index, and the counts of what it received, wrote and dropped.

No input can exhaust the file's channels: a channel is given only to a key of the
fleet's contract (``bus.keys.parse_key`` knows it and a message type belongs to it) that
carried a valid message, to at most ``MAX_CONTRACT_CHANNELS`` keys; everything else (bytes
that are no valid message, a key off the contract, a valid message past the cap) goes to
the file's one raw channel with its topic (``bus.recording.raw``), counted.

Its memory is bounded whatever the input rate: the queue holds at most
``MAX_QUEUED_MESSAGES`` messages and ``MAX_QUEUED_BYTES`` bytes, and what arrives beyond
that is dropped and counted (a flood on a fleet key, a writer slower than the bus). Its
C heap is kept from creeping up in a long run (``bus.recording.heap``). A
write error (a full disk, an I/O error) stops it at once with one line: the file keeps
its complete chunks and reads as truncated, ``formation repair`` makes it whole, and the
process exits 1.
"""

from __future__ import annotations

import logging
import os
import queue
import threading
import time
from collections.abc import Callable
from contextlib import ExitStack
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import IO

import zenoh

from bus.keys import alive_key, fleet_pattern, parse_key, settle_key
from bus.messages import MessageError, ScenarioMessage, decode
from bus.recording.clock import CLOCK_METADATA, clock_metadata
from bus.recording.full_disk import FullDiskFile
from bus.recording.heap import pin_malloc_thresholds, release_free_memory
from bus.recording.per_host import RECORDER_NAME, OwnTraffic, recorder_name
from bus.recording.reader import message_type_for_topic
from bus.recording.writer import LogWriter, RecorderCounts
from bus.session import ShutdownFlag, client_config, open_session, settle
from robots.scenario import Scenario

__all__ = [
    "EXIT_WRITE_FAILED",
    "MAX_CONTRACT_CHANNELS",
    "MAX_QUEUED_BYTES",
    "MAX_QUEUED_MESSAGES",
    "TEST_DISK_BYTES_ENV",
    "MessageSorter",
    "Recorder",
    "RecorderStats",
    "run_recorder",
]

log = logging.getLogger("formation.record")

MAX_QUEUED_MESSAGES = 200_000
"""Messages received and not yet written, at most (about 4 s of a 50-robot fleet at
1 kHz; each costs some 200 bytes of bookkeeping beyond its payload)..."""
MAX_QUEUED_BYTES = 32 * 1024 * 1024
"""...and their payload bytes, at most: beyond either bound what arrives is dropped."""
MAX_CONTRACT_CHANNELS = 4096
"""Keys that get a channel of their own, at most: a fleet has two per robot (state,
command) and a handful more, so this holds 2,000 robots, far beyond the scenario's robot
cap (``robots.scenario.DEFAULT_MAX_ROBOTS``), and stays far below the 65,535 channels an
MCAP file can hold. A valid message on a key past it goes to the raw channel
(``RecorderCounts.over_cap``)."""
EXIT_WRITE_FAILED = 1
"""The recorder's exit status after a write error (a full disk, an I/O error)."""
TEST_DISK_BYTES_ENV = "FORMATION_TEST_DISK_BYTES"
"""Tests only: a byte budget after which the recording file refuses writes with ENOSPC,
as a full disk does (``bus.recording.full_disk``). Read in ``run_recorder`` alone."""


@dataclass
class RecorderStats:
    """Counts so far: messages received, written on their channel (``written``) or on the
    raw channel (``invalid``: no valid message of a contract key; ``over_cap``: valid, on a
    key past ``MAX_CONTRACT_CHANNELS``), and dropped because the queue was full.
    ``per_topic`` counts the messages of each key with a channel (so it is bounded too)."""

    written: int = 0
    invalid: int = 0
    over_cap: int = 0
    per_topic: dict[str, int] = field(default_factory=dict)
    received: int = 0
    dropped: int = 0
    dropped_bytes: int = 0

    def counts(self) -> RecorderCounts:
        return RecorderCounts(received=self.received, written=self.kept,
                              invalid=self.invalid, dropped=self.dropped,
                              dropped_bytes=self.dropped_bytes, over_cap=self.over_cap)

    @property
    def kept(self) -> int:
        """Messages written to the file, on any channel."""
        return self.written + self.invalid + self.over_cap

    def summary(self) -> str:
        """What was written and what went elsewhere, for the recorder's final line."""
        raw = [f"{self.invalid} kept raw as invalid or off the contract"]
        if self.over_cap:
            raw.append(f"{self.over_cap} valid ones kept raw past the cap of "
                       f"{MAX_CONTRACT_CHANNELS} channels")
        dropped = (f", {self.dropped} dropped (queue full, or the writer stopped)"
                   if self.dropped else "")
        return f"{self.kept} messages ({', '.join(raw)}){dropped}"


class MessageSorter:
    """Writes each message received into ``writer``: on its key's channel when the key is
    of the fleet's contract, the bytes a valid message and the key within the channel cap;
    on the raw channel otherwise. Counts into ``stats``; the first scenario message also
    goes into the file's metadata.

    The cap is ``MAX_CONTRACT_CHANNELS`` keys, but the keys of the scenario's own robots
    (once its message has come) always get their channel: a stranger who fills the cap
    with made-up robots cannot push a robot of the run onto the raw channel."""

    def __init__(self, writer: LogWriter, stats: RecorderStats) -> None:
        self._writer = writer
        self.stats = stats
        self._robots: frozenset[str] = frozenset()
        self._scenario_stored = False

    def store_scenario(self, fleet: str, scenario: Scenario) -> None:
        """Put the run's scenario into the file's metadata now (a host's recorder, which
        never sees the scenario message: that is the supervisor's host's)."""
        self._writer.add_scenario(fleet, scenario)
        self._scenario_stored = True
        self._robots = frozenset(r.id for r in scenario.robots)

    def write(self, topic: str, data: bytes, received_ns: int) -> None:
        """Write ``data`` received on ``topic`` at ``received_ns`` (ns since the epoch)."""
        model = message_type_for_topic(topic)
        try:
            if model is None:
                raise MessageError(f"no message type for key {topic[:200]!r}")
            message = decode(model, data)
        except MessageError as exc:
            self._writer.write_unparsed(topic, data, log_time_ns=received_ns)
            self.stats.invalid += 1
            if self.stats.invalid <= 10:
                log.warning("kept an invalid message raw: %s", exc)
            return
        if isinstance(message, ScenarioMessage) and not self._scenario_stored:
            self._writer.add_scenario(message.fleet, message.scenario)
            self._scenario_stored = True
            self._robots = frozenset(r.id for r in message.scenario.robots)
        if not self._writer.has_channel(topic) and not self._room_for(topic):
            self._writer.write_unparsed(topic, data, log_time_ns=received_ns)
            self.stats.over_cap += 1
            if self.stats.over_cap == 1:
                log.warning("%d keys have a channel already: valid messages on any other key "
                            "(%r first) are kept raw", MAX_CONTRACT_CHANNELS, topic[:200])
            return
        self._writer.write_raw(
            topic, model, data, log_time_ns=received_ns,
            publish_time_ns=message.stamp_ns, sequence=message.seq,
        )
        self.stats.written += 1
        self.stats.per_topic[topic] = self.stats.per_topic.get(topic, 0) + 1

    def _room_for(self, topic: str) -> bool:
        if self._writer.channel_count < MAX_CONTRACT_CHANNELS:
            return True
        key = parse_key(topic)
        return key is not None and key.name in self._robots


class Recorder:
    """Records ``formation/<fleet>/**`` from ``session`` into ``path`` until ``stop()``, the
    end of its ``with`` block or a write error (``failed``), whichever comes first.

    ``open_output(path)``, if given, opens the file to write (tests use it to inject a
    full disk); the recorder closes what it returns. With ``traffic`` it records one
    host's own traffic only (``bus.recording.per_host``), and with ``scenario`` it
    stores the run's scenario in the file as it opens it. The file's ``formation.clock``
    metadata notes its host and clocks (``bus.recording.clock``).
    """

    def __init__(
        self, path: Path, fleet: str, session: zenoh.Session, *, flush_interval_s: float = 0.5,
        name: str = RECORDER_NAME, open_output: Callable[[Path], IO[bytes]] | None = None,
        traffic: OwnTraffic | None = None, scenario: Scenario | None = None,
    ) -> None:
        self.path = path
        self.fleet = fleet
        self.stats = RecorderStats()
        self.failed = threading.Event()
        """Set when a write failed; ``failure`` says how."""
        self.failure: OSError | None = None
        self._flush_interval_s = flush_interval_s
        self._queue: queue.SimpleQueue[tuple[str, bytes, int] | None] = queue.SimpleQueue()
        self._queued = 0
        self._queued_bytes = 0
        self._count_lock = threading.Lock()
        self._session = session
        self._stopped = False
        self._keeps = None if traffic is None else traffic.keeper()
        subscriptions = ([fleet_pattern(fleet)] if traffic is None
                         else traffic.subscriptions())
        # Closed in reverse on stop: the subscribers are undeclared, the writer thread
        # drains the queue and ends, the file is finished, and the token goes last (the
        # launcher takes a token gone while the process still runs for a hang).
        with ExitStack() as resources:
            resources.callback(lambda: self._token.undeclare())
            if open_output is not None:
                self._writer = LogWriter(resources.enter_context(open_output(path)))
            else:
                self._writer = LogWriter(path)
            self._writer.add_metadata(CLOCK_METADATA, clock_metadata(
                None if traffic is None else traffic.host))
            self._sorter = MessageSorter(self._writer, self.stats)
            if scenario is not None:
                self._sorter.store_scenario(fleet, scenario)
            resources.callback(self._finish_file)
            self._thread = threading.Thread(target=self._drain, name="mcap-writer", daemon=True)
            self._thread.start()
            resources.callback(self._end_drain)
            for key_expr in subscriptions:
                resources.enter_context(session.declare_subscriber(key_expr, self._on_sample))
            # Declared after the subscribers: whoever sees it knows the recorder listens.
            self._token = session.liveliness().declare_token(alive_key(fleet, "recorder", name))
            self._resources = resources.pop_all()

    def __enter__(self) -> Recorder:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.stop()

    def _on_sample(self, sample: zenoh.Sample) -> None:
        received_ns = time.time_ns()
        if self._keeps is not None and not self._keeps(str(sample.key_expr)):
            return  # another host's recorder keeps it
        data = sample.payload.to_bytes()
        with self._count_lock:
            self.stats.received += 1
            failed = self.failed.is_set()
            drop = (failed or self._queued >= MAX_QUEUED_MESSAGES
                    or self._queued_bytes + len(data) > MAX_QUEUED_BYTES)
            if drop:
                self.stats.dropped += 1
                self.stats.dropped_bytes += len(data)
                dropped = self.stats.dropped
            else:
                self._queued += 1
                self._queued_bytes += len(data)
        if drop:
            # After a write error the writer is gone, and its error already said so.
            if not failed and (dropped == 1 or dropped % 100_000 == 0):
                log.warning("dropped %d messages so far: the writer cannot keep up (queue "
                            "full at %d messages or %d MiB)", dropped, MAX_QUEUED_MESSAGES,
                            MAX_QUEUED_BYTES >> 20)
            return
        self._queue.put((str(sample.key_expr), data, received_ns))

    def _write(self, topic: str, data: bytes, received_ns: int) -> None:
        self._sorter.write(topic, data, received_ns)

    def _drain(self) -> None:
        try:
            self._drain_until_stopped()
        except OSError as exc:
            self.failure = exc
            log.error("cannot write %s: %s; recording stopped (the file keeps what was "
                      "flushed before: formation repair makes it whole)", self.path,
                      exc.strerror or exc)
            self.failed.set()

    def _drain_until_stopped(self) -> None:
        last_flush = time.monotonic()
        while True:
            try:
                item = self._queue.get(timeout=self._flush_interval_s / 2)
            except queue.Empty:
                item = ()  # type: ignore[assignment]
            if item is None:
                return
            if item:
                with self._count_lock:
                    self._queued -= 1
                    self._queued_bytes -= len(item[1])
                self._write(*item)
            now = time.monotonic()
            if now - last_flush >= self._flush_interval_s:
                self._writer.flush()
                release_free_memory()  # the chunk's buffers, back to the system
                last_flush = now

    def _end_drain(self) -> None:
        self._queue.put(None)
        self._thread.join()

    def _finish_file(self) -> None:
        """The summary and the counts after a clean drain; after a write error, or one in
        the summary itself, only the complete chunks (the file reads as truncated)."""
        if not self.failed.is_set():
            try:
                self._writer.add_recorder_counts(self.stats.counts())
                self._writer.close()
                return
            except OSError as exc:
                self.failure = exc
                log.error("cannot finish %s: %s; it keeps what was flushed before "
                          "(formation repair makes it whole)", self.path, exc.strerror or exc)
                self.failed.set()
        self._writer.abandon()

    def stop(self) -> RecorderStats:
        """Stop receiving, write what is queued, finish the file; idempotent.

        It settles first (``bus.session.settle``), which gives what the router is still
        handing it (a replay's or a fleet's last messages) time to come in. Zenoh orders
        the answer after none of it, so this narrows the window without closing it:
        whoever must have every message waits for it before stopping the recorder."""
        if self._stopped:
            return self.stats
        self._stopped = True
        try:
            settle(self._session, settle_key(self.fleet))
        except zenoh.ZError as exc:  # a closed session, say; the file must be finished anyway
            log.warning("could not settle before stopping: %s", exc)
        self._resources.close()
        return self.stats


def _test_output() -> Callable[[Path], IO[bytes]] | None:
    """The full disk a test asked for through ``TEST_DISK_BYTES_ENV``, if any."""
    budget = os.environ.get(TEST_DISK_BYTES_ENV)
    if budget is None:
        return None
    budget_bytes = int(budget)
    log.warning("test only: the disk is full after %d bytes (%s)", budget_bytes,
                TEST_DISK_BYTES_ENV)

    def open_output(path: Path) -> IO[bytes]:
        return FullDiskFile(path, budget_bytes)  # type: ignore[return-value]

    return open_output


def run_recorder(
    path: Path, *, fleet: str, connect: str, flush_interval_s: float = 0.5,
    zenoh_config: Path | None = None, scenario: Scenario | None = None,
    traffic: OwnTraffic | None = None,
) -> int:
    """Record until SIGINT/SIGTERM or a write error, then finish the file; returns an exit
    code (``EXIT_WRITE_FAILED`` after a write error). With ``traffic`` it records one
    host's own traffic only, as ``recorder-<host>``; ``scenario`` goes into the file's
    metadata at once."""
    host = None if traffic is None else traffic.host
    shutdown = ShutdownFlag()
    pin_malloc_thresholds()  # its memory flat in a long run (bus.recording.heap)
    path.parent.mkdir(parents=True, exist_ok=True)
    config = client_config(connect, extra_config=zenoh_config)
    with (open_session(config, shutdown) as session,
          Recorder(path, fleet, session, flush_interval_s=flush_interval_s,
                   open_output=_test_output(), name=recorder_name(host), traffic=traffic,
                   scenario=scenario) as recorder):
        if traffic is None:
            log.info("recording formation/%s/** to %s", fleet, path)
        else:
            log.info("recording host %s's own traffic of fleet %s to %s (subscribed to %s)",
                     host, fleet, path, ", ".join(traffic.subscriptions()) or "nothing")
        while not shutdown.wait(0.1):
            if recorder.failed.is_set():
                break
    stats = recorder.stats
    if recorder.failed.is_set():
        log.error("stopped on a write error: written to %s: %s", path, stats.summary())
        return EXIT_WRITE_FAILED
    log.info("finished %s: %s", path, stats.summary())
    return 0
