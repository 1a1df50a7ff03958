"""The recorder process: every message of a fleet into an MCAP file, nothing lost.

Zenoh callbacks only stamp the receipt time and queue the bytes; one writer thread
validates, writes and flushes at least every ``flush_interval_s``, so a crash loses at
most that much. On shutdown the queue is drained and the file finished with its
summary and index.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from contextlib import ExitStack
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType

import zenoh

from bus.keys import alive_key, fleet_pattern, settle_key
from bus.messages import MessageError, ScenarioMessage, decode
from bus.recording.reader import message_type_for_topic
from bus.recording.writer import LogWriter
from bus.session import ShutdownFlag, client_config, open_session, settle

__all__ = ["Recorder", "RecorderStats", "run_recorder"]

log = logging.getLogger("formation.record")


@dataclass
class RecorderStats:
    """Counts so far: messages written, and those kept raw because they did not validate."""

    written: int = 0
    invalid: int = 0
    per_topic: dict[str, int] = field(default_factory=dict)


class Recorder:
    """Records ``formation/<fleet>/**`` from ``session`` into ``path`` until ``stop()`` or
    the end of its ``with`` block, whichever comes first."""

    def __init__(
        self, path: Path, fleet: str, session: zenoh.Session, *, flush_interval_s: float = 0.5,
        name: str = "recorder",
    ) -> None:
        self.path = path
        self.fleet = fleet
        self.stats = RecorderStats()
        self._flush_interval_s = flush_interval_s
        self._queue: queue.SimpleQueue[tuple[str, bytes, int] | None] = queue.SimpleQueue()
        self._session = session
        self._scenario_stored = False
        self._stopped = False
        # Closed in reverse on stop: the token and the subscriber are undeclared, the
        # writer thread drains the queue and ends, the file is finished.
        with ExitStack() as resources:
            self._writer = resources.enter_context(LogWriter(path))
            self._thread = threading.Thread(target=self._drain, name="mcap-writer", daemon=True)
            self._thread.start()
            resources.callback(self._end_drain)
            resources.enter_context(session.declare_subscriber(fleet_pattern(fleet),
                                                               self._on_sample))
            resources.enter_context(
                session.liveliness().declare_token(alive_key(fleet, "recorder", name)))
            self._resources = resources.pop_all()

    def __enter__(self) -> Recorder:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.stop()

    def _on_sample(self, sample: zenoh.Sample) -> None:
        self._queue.put((str(sample.key_expr), sample.payload.to_bytes(), time.time_ns()))

    def _write(self, topic: str, data: bytes, received_ns: int) -> None:
        model = message_type_for_topic(topic)
        try:
            if model is None:
                raise MessageError(f"no message type for key {topic!r}")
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
        self._writer.write_raw(
            topic, model, data, log_time_ns=received_ns,
            publish_time_ns=message.stamp_ns, sequence=message.seq,
        )
        self.stats.written += 1
        self.stats.per_topic[topic] = self.stats.per_topic.get(topic, 0) + 1

    def _drain(self) -> None:
        last_flush = time.monotonic()
        while True:
            try:
                item = self._queue.get(timeout=self._flush_interval_s / 2)
            except queue.Empty:
                item = ()  # type: ignore[assignment]
            if item is None:
                return
            if item:
                self._write(*item)
            now = time.monotonic()
            if now - last_flush >= self._flush_interval_s:
                self._writer.flush()
                last_flush = now

    def _end_drain(self) -> None:
        self._queue.put(None)
        self._thread.join()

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


def run_recorder(
    path: Path, *, fleet: str, connect: str, flush_interval_s: float = 0.5,
    zenoh_config: Path | None = None,
) -> int:
    """Record until SIGINT/SIGTERM, then finish the file; returns an exit code."""
    shutdown = ShutdownFlag()
    path.parent.mkdir(parents=True, exist_ok=True)
    config = client_config(connect, extra_config=zenoh_config)
    with (open_session(config, shutdown) as session,
          Recorder(path, fleet, session, flush_interval_s=flush_interval_s) as recorder):
        log.info("recording formation/%s/** to %s", fleet, path)
        while not shutdown.wait(1.0):
            pass
    stats = recorder.stats
    log.info("finished %s: %d messages (%d kept raw as invalid)", path,
             stats.written + stats.invalid, stats.invalid)
    return 0
