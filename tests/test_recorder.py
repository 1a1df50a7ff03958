"""The recorder's lifecycle: in a ``with`` block it announces itself, records, and on the
way out undeclares its token and subscriber and finishes its file."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import IO, cast

import pytest
import zenoh
from mcap.reader import make_reader

from bus.keys import alive_key, alive_pattern, tick_key
from bus.messages import TickMessage
from bus.recording import LogReader
from bus.recording import recorder as recorder_module
from bus.recording.recorder import Recorder
from bus.session import client_config, open_session, router_config
from fleet_helpers import free_endpoint, wait_alive

pytestmark = pytest.mark.fleet

FLEET = "rec"
TIMEOUT_S = 10.0


class _Token:
    """Sees the recorder's liveliness token come and go."""

    def __init__(self, key: str) -> None:
        self.key = key
        self.appeared = threading.Event()
        self.vanished = threading.Event()

    def __call__(self, sample: zenoh.Sample) -> None:
        if str(sample.key_expr) != self.key:
            return
        if sample.kind == zenoh.SampleKind.PUT:
            self.appeared.set()
        else:
            self.vanished.set()


def _wait_until(done: Callable[[], bool], timeout_s: float = TIMEOUT_S) -> bool:
    """Whether ``done()`` came true within ``timeout_s`` (asked every 10 ms)."""
    deadline = time.monotonic() + timeout_s
    pause = threading.Event()
    while not done():
        if time.monotonic() > deadline:
            return False
        pause.wait(0.01)
    return True


def test_a_recorder_in_a_with_block_records_then_undeclares_and_finishes_its_file(
    tmp_path: Path,
) -> None:
    endpoint = free_endpoint()
    path = tmp_path / "rec.mcap"
    token = _Token(alive_key(FLEET, "recorder", "recorder"))
    with (open_session(router_config(endpoint)) as router,
          router.liveliness().declare_subscriber(alive_pattern(FLEET), token),
          open_session(client_config(endpoint)) as client):
        with Recorder(path, FLEET, client) as recorder:
            assert token.appeared.wait(TIMEOUT_S)
            for k in range(3):
                router.put(tick_key(FLEET), TickMessage(seq=k, stamp_ns=k, tick=k)
                           .model_dump_json())
            assert _wait_until(lambda: recorder.stats.written == 3)
        assert token.vanished.wait(TIMEOUT_S)
        assert recorder.stop() is recorder.stats  # a second stop is a no-op
        router.put(tick_key(FLEET), TickMessage(seq=9, stamp_ns=9, tick=9).model_dump_json())
    assert recorder.stats.written == 3  # nothing after the block
    with path.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        assert summary.statistics.message_count == 3
        assert [m.sequence for _, _, m in reader.iter_messages()] == [0, 1, 2]


class _GatedFile:
    """A file whose writes wait for ``gate`` (a disk that stalls); ``stalled`` is set once
    a write is waiting."""

    def __init__(self, path: Path) -> None:
        self._file = path.open("wb")
        self.gate = threading.Event()
        self.gate.set()
        self.stalled = threading.Event()

    def write(self, data: bytes) -> int:
        if not self.gate.is_set():
            self.stalled.set()
            self.gate.wait(TIMEOUT_S)
        return self._file.write(data)

    def tell(self) -> int:
        return self._file.tell()

    def flush(self) -> None:
        self._file.flush()

    def close(self) -> None:
        self._file.close()

    def __enter__(self) -> _GatedFile:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()


def test_a_recorder_whose_writer_stalls_keeps_a_bounded_queue_and_counts_what_it_drops(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
) -> None:
    queued = 50
    monkeypatch.setattr(recorder_module, "MAX_QUEUED_MESSAGES", queued)
    endpoint = free_endpoint()
    path = tmp_path / "stalled.mcap"
    disk = _GatedFile(path)
    sent = 2000
    output = cast(IO[bytes], disk)
    with (open_session(router_config(endpoint)) as router,
          open_session(client_config(endpoint)) as client,
          Recorder(path, FLEET, client, open_output=lambda _: output) as recorder):
        wait_alive(router, alive_key(FLEET, "recorder", "recorder"))
        disk.gate.clear()  # the next write stalls: at the first flush, within 0.5 s
        router.put(tick_key(FLEET), TickMessage(seq=0, stamp_ns=0, tick=0).model_dump_json())
        assert disk.stalled.wait(TIMEOUT_S)
        for k in range(1, sent + 1):
            router.put(tick_key(FLEET), TickMessage(seq=k, stamp_ns=k, tick=k)
                       .model_dump_json(), congestion_control=zenoh.CongestionControl.BLOCK)
        assert _wait_until(lambda: recorder.stats.received == sent + 1)
        # The writer holds the first tick; the queue takes its bound; the rest is dropped.
        assert recorder.stats.dropped == sent - queued
        disk.gate.set()
    stats = recorder.stats
    assert stats.written + stats.dropped == stats.received == sent + 1
    assert LogReader(path).recorder_counts() == stats.counts()


def test_a_recorder_flooded_past_its_byte_bound_queues_no_more_and_counts_the_bytes_dropped(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
) -> None:
    payload = b"\x00" * 1000  # no valid message: it goes to the raw channel
    queued = 50
    monkeypatch.setattr(recorder_module, "MAX_QUEUED_BYTES", queued * len(payload))
    endpoint = free_endpoint()
    path = tmp_path / "bytes.mcap"
    disk = _GatedFile(path)
    sent = 1000
    output = cast(IO[bytes], disk)
    with (open_session(router_config(endpoint)) as router,
          open_session(client_config(endpoint)) as client,
          Recorder(path, FLEET, client, open_output=lambda _: output) as recorder):
        wait_alive(router, alive_key(FLEET, "recorder", "recorder"))
        disk.gate.clear()
        router.put(tick_key(FLEET), payload)
        assert disk.stalled.wait(TIMEOUT_S)
        for _ in range(sent):
            router.put(tick_key(FLEET), payload, congestion_control=zenoh.CongestionControl.BLOCK)
        assert _wait_until(lambda: recorder.stats.received == sent + 1)
        assert recorder.stats.dropped == sent - queued
        assert recorder.stats.dropped_bytes == (sent - queued) * len(payload)
        disk.gate.set()
    stats = recorder.stats
    assert stats.invalid == queued + 1 and stats.kept + stats.dropped == stats.received
    assert LogReader(path).recorder_counts() == stats.counts()
