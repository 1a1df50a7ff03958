"""A Foxglove WebSocket client for the tests, speaking the protocol as the app does.

Subprotocol ``foxglove.sdk.v1`` over a plain ``websockets`` connection: the server sends
``serverInfo``, ``advertise`` and ``advertiseServices`` (JSON); a subscription gets
binary message data (opcode 0x01: u32 subscription id, u64 log time, payload); a service
call is binary 0x02 (u32 service id, u32 call id, u32 encoding length, encoding,
payload), answered by binary 0x03 of the same layout or a JSON ``serviceCallFailure``; a
playback control request is binary 0x03 (u8 command 0 play / 1 pause, f32 speed, u8 had
seek, u64 seek time, u32 request id length, request id), answered by binary 0x05 (u8
status, u64 current time, f32 speed, u8 did seek, u32 request id length, request id);
binary 0x02 from the server is its time (u64). Little-endian throughout.
"""

from __future__ import annotations

import json
import struct
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from websockets.exceptions import ConnectionClosed
from websockets.sync.client import ClientConnection, connect

__all__ = ["FoxgloveClient", "PlaybackReply", "Received", "ServiceAnswer"]

SUBPROTOCOL = "foxglove.sdk.v1"


@dataclass(frozen=True)
class Received:
    topic: str
    log_time_ns: int
    data: bytes

    def json(self) -> Any:
        return json.loads(self.data)


@dataclass(frozen=True)
class ServiceAnswer:
    """A service call's outcome: ``payload`` for a response, ``failure`` for a failure."""

    payload: bytes | None
    failure: str | None


@dataclass(frozen=True)
class PlaybackReply:
    status: int
    """0 playing, 1 paused, 2 buffering, 3 ended."""
    current_ns: int
    speed: float
    did_seek: bool
    request_id: str


class FoxgloveClient:
    """Connects to ``url`` and collects everything the server sends, on a thread of its
    own; tests wait on ``wait_for`` (bounded) instead of sleeping. A context manager."""

    def __init__(self, url: str, timeout_s: float = 10.0) -> None:
        self.url = url
        # Entered here, left in close(): the connection lives as long as this client.
        self._ws: ClientConnection = connect(
            url, subprotocols=[SUBPROTOCOL],  # type: ignore[list-item]
            open_timeout=timeout_s, max_size=None).__enter__()
        self.changed = threading.Condition()
        self.server_info: dict[str, Any] | None = None
        self.channels: dict[int, dict[str, Any]] = {}
        self.services: dict[str, int] = {}
        self.messages: list[Received] = []
        self.answers: dict[int, ServiceAnswer] = {}
        self.playback: list[PlaybackReply] = []
        self.times_ns: list[int] = []
        self._subscriptions: dict[int, str] = {}
        self._channel_of: dict[int, int] = {}
        self.refused = 0
        self._next_id = 1
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()

    def _read(self) -> None:
        try:
            for frame in self._ws:
                with self.changed:
                    if isinstance(frame, str):
                        self._on_text(json.loads(frame))
                    else:
                        self._on_binary(frame)
                    self.changed.notify_all()
        except ConnectionClosed:
            pass

    def _on_text(self, msg: dict[str, Any]) -> None:
        op = msg["op"]
        if op == "serverInfo":
            self.server_info = msg
        elif op == "advertise":
            for ch in msg["channels"]:
                self.channels[ch["id"]] = ch
        elif op == "unadvertise":
            for cid in msg["channelIds"]:
                self.channels.pop(cid, None)
        elif op == "advertiseServices":
            for s in msg["services"]:
                self.services[s["name"]] = s["id"]
        elif op == "serviceCallFailure":
            self.answers[msg["callId"]] = ServiceAnswer(None, msg["message"])
        elif op == "status" and msg["message"].startswith("Unknown channel ID: "):
            # The SDK (0.30) can refuse a subscription that follows an advertisement too
            # closely; ask again, as often as it is refused.
            cid = int(msg["message"].rsplit(" ", 1)[1])
            sid = next((s for s, c in self._channel_of.items() if c == cid), None)
            if sid is not None and cid in self.channels:
                self.refused += 1
                self._ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                    {"id": sid, "channelId": cid}]}))

    def _on_binary(self, frame: bytes) -> None:
        op = frame[0]
        if op == 0x01:
            sub, log_time = struct.unpack_from("<IQ", frame, 1)
            self.messages.append(Received(self._subscriptions.get(sub, "?"), log_time,
                                          bytes(frame[13:])))
        elif op == 0x02:
            self.times_ns.append(struct.unpack_from("<Q", frame, 1)[0])
        elif op == 0x03:
            _sid, call, enc_len = struct.unpack_from("<III", frame, 1)
            self.answers[call] = ServiceAnswer(bytes(frame[13 + enc_len:]), None)
        elif op == 0x05:
            status, current, speed, seek, id_len = struct.unpack_from("<BQfBI", frame, 1)
            rid = bytes(frame[19:19 + id_len]).decode()
            self.playback.append(PlaybackReply(status, current, speed, bool(seek), rid))

    def wait_for(self, predicate: Callable[[], Any], timeout_s: float = 20.0,
                 what: str = "the server") -> Any:
        """The first truthy ``predicate()`` (asked under the lock at every frame)."""
        deadline = time.monotonic() + timeout_s
        with self.changed:
            while not (result := predicate()):
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    raise AssertionError(f"waited {timeout_s} s for {what}")
                self.changed.wait(remaining)
            return result

    def channel_id(self, topic: str, timeout_s: float = 20.0) -> int:
        def find() -> int | None:
            return next((c for c, ch in self.channels.items() if ch["topic"] == topic), None)

        cid: int = self.wait_for(find, timeout_s, f"channel {topic!r} to be advertised")
        return cid

    def subscribe(self, *topics: str) -> None:
        subs = []
        for topic in topics:
            cid = self.channel_id(topic)
            with self.changed:
                sid = self._next_id
                self._next_id += 1
                self._subscriptions[sid] = topic
                self._channel_of[sid] = cid
            subs.append({"id": sid, "channelId": cid})
        self._ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))

    def received(self, topic: str) -> list[Received]:
        with self.changed:
            return [m for m in self.messages if m.topic == topic]

    def call(self, service: str, request: dict[str, Any], timeout_s: float = 30.0
             ) -> ServiceAnswer:
        """Call ``service`` with the JSON ``request`` and wait for its outcome."""
        sid = self.wait_for(lambda: self.services.get(service), 10.0, f"service {service!r}")
        with self.changed:
            call = self._next_id
            self._next_id += 1
        enc = b"json"
        self._ws.send(b"\x02" + struct.pack("<III", sid, call, len(enc)) + enc
                      + json.dumps(request).encode())
        answer: ServiceAnswer = self.wait_for(lambda: self.answers.get(call), timeout_s,
                                              f"the answer to {service}")
        return answer

    def control(self, *, play: bool, speed: float = 1.0, seek_ns: int | None = None,
                timeout_s: float = 10.0) -> PlaybackReply:
        """Send a playback control request and wait for the state that answers it."""
        with self.changed:
            rid = f"req-{self._next_id}"
            self._next_id += 1
        rid_b = rid.encode()
        self._ws.send(b"\x03" + struct.pack("<BfBQI", 0 if play else 1, speed,
                                            seek_ns is not None, seek_ns or 0, len(rid_b))
                      + rid_b)

        def answer() -> PlaybackReply | None:
            return next((p for p in self.playback if p.request_id == rid), None)

        reply: PlaybackReply = self.wait_for(answer, timeout_s, f"the playback state of {rid}")
        return reply

    def close(self) -> None:
        self._ws.close()
        self._thread.join(5.0)

    def __enter__(self) -> FoxgloveClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
