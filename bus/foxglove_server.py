"""Serving the fleet to the Foxglove app: the Foxglove SDK's WebSocket server, wrapped.

The live view (``formation view``) and log playback (``formation replay --foxglove``)
both serve through ``FoxgloveServer``: one SDK server with a context of its own, JSON
channels created on first use by topic, JSON services, a per-client backlog of
``BACKLOG_MESSAGES`` (the SDK drops a slow client's oldest data messages when it is full:
logging never blocks), and the line that tells a person what to open. What the messages
hold is ``bus.foxglove``'s business.
"""

from __future__ import annotations

import json
import logging
import socket
import threading
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING
from urllib.parse import urlencode

from robots.errors import FormationError

if TYPE_CHECKING:  # the SDK is imported only by the processes that serve (about 40 ms)
    import foxglove
    from foxglove.websocket import PlaybackControlRequest, PlaybackState, ServerListener

PlaybackHandler = Callable[["PlaybackControlRequest"], "PlaybackState"]

__all__ = [
    "BACKLOG_MESSAGES",
    "DEFAULT_ADDRESS",
    "STOP_TIMEOUT_S",
    "FoxgloveAddressError",
    "FoxgloveServer",
    "JsonService",
    "ServiceFailedError",
    "app_link",
    "check_address",
    "parse_address",
    "ws_url",
]

log = logging.getLogger("formation.foxglove")

DEFAULT_ADDRESS = "127.0.0.1:8765"
"""Where Foxglove's own bridges listen by default, and so where the app looks first."""
STOP_TIMEOUT_S = 1.0
"""How long ``FoxgloveServer.stop`` waits for the SDK."""
BACKLOG_MESSAGES = 256
"""Messages queued per client before the SDK drops its oldest data message: about half
a second of a 10-robot fleet's states, transforms and scenes."""


class FoxgloveAddressError(FormationError, ValueError):
    """A ``--foxglove`` address that is malformed, or where no server can listen."""


class ServiceFailedError(FormationError, RuntimeError):
    """A service call that got no answer; the SDK sends the client its message."""


def parse_address(text: str) -> tuple[str, int]:
    """``HOST:PORT`` (``[::1]:PORT`` for IPv6; port 0 = any free port) as (host, port)."""
    host, sep, port_text = text.rpartition(":")
    host = host.strip()
    if host.startswith("[") and host.endswith("]"):
        host = host[1:-1]
    try:
        port = int(port_text)
    except ValueError:
        port = -1
    if not sep or not host or not 0 <= port <= 65535:
        raise FoxgloveAddressError(
            f"--foxglove {text!r}: expected HOST:PORT with a port from 0 to 65535, "
            f"e.g. {DEFAULT_ADDRESS}")
    return host, port


def check_address(text: str) -> tuple[str, int]:
    """``parse_address``, then make sure a server could listen there now (a launcher
    checks before it starts the view, so a port in use is one line, not a dead child)."""
    host, port = parse_address(text)
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)
    except OSError as exc:
        raise FoxgloveAddressError(f"--foxglove {text}: unknown host ({exc.strerror})") from None
    family, _, _, _, sockaddr = infos[0]
    with socket.socket(family, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(sockaddr)
        except OSError as exc:
            raise FoxgloveAddressError(
                f"--foxglove {text}: cannot listen there ({exc.strerror}); another view may "
                "be using this port: pick another with --foxglove 127.0.0.1:<port>") from None
    return host, port


def ws_url(host: str, port: int) -> str:
    """The WebSocket URL to open in Foxglove (Open connection → Foxglove WebSocket)."""
    return f"ws://[{host}]:{port}" if ":" in host else f"ws://{host}:{port}"


def app_link(host: str, port: int) -> str:
    """The link that opens ``ws_url`` in the Foxglove web app, as the SDK's ``app_url``
    makes it (for a launcher that has no server object of its own)."""
    return "https://app.foxglove.dev?" + urlencode(
        {"ds": "foxglove-websocket", "ds.url": ws_url(host, port)})


class JsonService:
    """A service whose request and response are JSON: ``handler(request_bytes)`` returns
    the response bytes, or raises ``ServiceFailedError`` (the client gets the message as
    a service call failure). ``request_schema`` (a JSON schema) lets the app prefill the
    request."""

    def __init__(self, name: str, handler: Callable[[bytes], bytes], *,
                 request_schema: dict[str, object] | None = None) -> None:
        self.name = name
        self.handler = handler
        self.request_schema = request_schema

    def _sdk(self) -> foxglove.Service:
        import foxglove

        request = None
        if self.request_schema is not None:
            request = foxglove.MessageSchema(encoding="json", schema=foxglove.Schema(
                name=f"formation.{self.name}.Request", encoding="jsonschema",
                data=json.dumps(self.request_schema).encode()))
        return foxglove.Service(
            self.name, schema=foxglove.ServiceSchema(f"formation.{self.name}", request=request),
            handler=lambda call: self.handler(bytes(call.payload)))


def _listener(server: FoxgloveServer, on_playback: PlaybackHandler | None) -> ServerListener:
    """The SDK listener of ``server``: counts subscriptions, hands playback requests on."""
    from foxglove.websocket import ChannelView, Client, ServerListener

    class Listener(ServerListener):
        def on_subscribe(self, client: Client, channel: ChannelView) -> None:
            with server._lock:
                server.subscriptions += 1

        def on_unsubscribe(self, client: Client, channel: ChannelView) -> None:
            with server._lock:
                server.subscriptions -= 1

        def on_playback_control_request(self, playback_control_request: PlaybackControlRequest
                                        ) -> PlaybackState | None:
            return None if on_playback is None else on_playback(playback_control_request)

    return Listener()


class FoxgloveServer:
    """One SDK WebSocket server on ``address`` (``HOST:PORT``) with its own channels.

    ``playback_range_ns`` (first, last log time) advertises playback control, and
    ``on_playback(request)`` then answers the app's playback requests with the new
    ``PlaybackState``; ``time`` advertises the server clock (``broadcast_time``).
    ``subscriptions`` counts the clients' subscriptions (0: nobody is watching). Raises
    ``FoxgloveAddressError`` for a malformed address or one where it cannot listen.
    ``stop()`` ends it.
    """

    def __init__(self, address: str, *, name: str, services: Sequence[JsonService] = (),
                 on_playback: PlaybackHandler | None = None,
                 playback_range_ns: tuple[int, int] | None = None, time: bool = False,
                 backlog: int = BACKLOG_MESSAGES) -> None:
        import foxglove
        from foxglove.websocket import Capability

        host, port = parse_address(address)
        self._context = foxglove.Context()
        self._channels: dict[str, foxglove.Channel] = {}
        self._lock = threading.Lock()
        self.subscriptions = 0
        capabilities = []
        if services:
            capabilities.append(Capability.Services)
        if time or playback_range_ns is not None:
            capabilities.append(Capability.Time)
        try:
            self._server = foxglove.start_server(
                name=name, host=host, port=port, context=self._context,
                capabilities=capabilities, supported_encodings=["json"],
                services=[s._sdk() for s in services],
                server_listener=_listener(self, on_playback),
                playback_time_range=playback_range_ns, message_backlog_size=backlog)
        except RuntimeError as exc:
            why = str(exc).removeprefix("FoxgloveError: ")
            raise FoxgloveAddressError(f"--foxglove {address}: {why}") from None
        self.host = host
        self.port = self._server.port
        self.url = ws_url(host, self.port)

    def app_url(self) -> str:
        """The SDK's link that opens this server in the Foxglove web app."""
        return self._server.app_url() or app_link(self.host, self.port)

    def url_line(self) -> str:
        """What to tell a person: the URL to open, and the app link."""
        return f"foxglove: open {self.url} in Foxglove, or {self.app_url()}"

    def channel(self, topic: str, schema_name: str, schema: bytes) -> foxglove.Channel:
        """The JSON channel of ``topic``, advertised on first use with ``schema`` (a JSON
        schema, ``jsonschema`` encoding) under ``schema_name``."""
        channel = self._channels.get(topic)
        if channel is None:
            import foxglove

            channel = foxglove.Channel(
                topic, message_encoding="json", context=self._context,
                schema=foxglove.Schema(name=schema_name, encoding="jsonschema", data=schema))
            self._channels[topic] = channel
        return channel

    def wanted(self, topic: str) -> bool:
        """Whether a client is subscribed to ``topic`` (nothing to convert otherwise)."""
        channel = self._channels.get(topic)
        return channel is not None and channel.has_sinks()

    def broadcast_time(self, time_ns: int) -> None:
        self._server.broadcast_time(time_ns)

    def broadcast_playback_state(self, state: PlaybackState) -> None:
        self._server.broadcast_playback_state(state)

    def stop(self, timeout_s: float = STOP_TIMEOUT_S) -> bool:
        """Stop serving; False when the SDK had not finished within ``timeout_s``.

        The SDK's stop can wait for ever on a client that stopped reading once its
        backlog is full (seen with 0.30); the caller then ends its process without
        waiting (nothing of the fleet depends on the server).
        """
        for channel in self._channels.values():
            channel.close()
        stopper = threading.Thread(target=self._server.stop, name="foxglove-stop", daemon=True)
        stopper.start()
        stopper.join(timeout_s)
        if stopper.is_alive():
            log.warning("the Foxglove server had not stopped after %g s (a client that "
                        "stopped reading?); not waiting for it", timeout_s)
            return False
        return True
