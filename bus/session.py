"""Zenoh sessions of the fleet's processes: a router, and clients that go through it.

Every process but the router is a client of the router: clients always talk through it
(peers behind a router talk directly and bypass it, see PLATFORM-NOTES), which is what
makes the recorder, timestamps and access control see all traffic. Multicast scouting
and gossip are off, so fleets on different ports never find each other.
"""

from __future__ import annotations

import atexit
import contextlib
import ipaddress
import json
import logging
import os
import signal
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from types import FrameType
from typing import Any

import zenoh

from bus.endpoints import check_endpoint, plain_zenoh_error
from robots.errors import FormationError

__all__ = [
    "ACCEPT_PENDING",
    "ACCEPT_TIMEOUT_MS",
    "DEFAULT_ENDPOINT",
    "DEFAULT_LEASE_MS",
    "STOPPED_NOTICE",
    "SessionError",
    "ShutdownBeforeOpenError",
    "ShutdownFlag",
    "client_config",
    "has_router",
    "insecure_endpoint_reason",
    "open_session",
    "router_config",
    "settle",
    "tls_settings",
]

log = logging.getLogger("formation.session")

WAITING_NOTICE_S = 1.0
"""A client still waiting for its router after this long says so, once, naming it."""

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
DEFAULT_LEASE_MS = 3000
"""Transport lease: a hung process is declared gone after this (zenoh's default is 10 s)."""

ACCEPT_PENDING = 512
"""Connections the router keeps in their handshake at once (zenoh's default is 100): past
it a new connection is closed at once, so 100 silent sockets locked every new client out
until they timed out; 300 silent sockets now leave room (tests/test_half_open.py)."""
ACCEPT_TIMEOUT_MS = 3000
"""How long a connection may take over its handshake before the router closes it (zenoh's
default is 10 s): a handshake on loopback takes milliseconds, a silent socket holds its
place no longer than this."""

_TLS_PROTOCOLS = frozenset({"tls", "quic"})
_LOCAL_PROTOCOLS = frozenset({"unixsock-stream", "unixpipe", "vsock"})


class SessionError(FormationError, RuntimeError):
    """A zenoh session that could not be configured or opened."""


def _base(mode: str, lease_ms: int, extra_config: Path | None) -> zenoh.Config:
    if extra_config is not None:
        try:
            config = zenoh.Config.from_file(str(extra_config))
        except zenoh.ZError as exc:  # a missing file, or one that does not parse
            raise SessionError(f"{extra_config}: not a valid zenoh config: "
                               f"{plain_zenoh_error(exc)}") from None
    else:
        config = zenoh.Config()
    settings: dict[str, Any] = {
        "mode": mode,
        "scouting/multicast/enabled": False,
        "scouting/gossip/enabled": False,
        "transport/link/tx/lease": lease_ms,
        "transport/link/tx/keep_alive": 4,
    }
    for key, value in settings.items():
        _insert(config, key, value)
    return config


def _insert(config: zenoh.Config, key: str, value: object) -> None:
    try:
        config.insert_json5(key, json.dumps(value))
    except zenoh.ZError as exc:
        raise SessionError(f"zenoh config {key}: {plain_zenoh_error(exc)}") from None


def _endpoint(text: str) -> str:
    try:
        return check_endpoint(text)
    except ValueError as exc:
        raise SessionError(f"endpoint {exc}") from None


def router_config(
    listen: str = DEFAULT_ENDPOINT, *, lease_ms: int = DEFAULT_LEASE_MS,
    extra_config: Path | None = None, connect: Sequence[str] = (),
) -> zenoh.Config:
    """A router listening on ``listen`` (e.g. ``tcp/127.0.0.1:7447``) and linked to the
    routers at ``connect`` (other hosts' routers: it starts without them and keeps trying
    until they answer)."""
    config = _base("router", lease_ms, extra_config)
    if extra_config is not None:
        # A host's secure folder names its dictionary beside the config, wherever the
        # folder was copied to (bus.access.write_host_folders).
        dictionary = json.loads(config.get_json("transport/auth/usrpwd/dictionary_file"))
        if isinstance(dictionary, str) and not Path(dictionary).is_absolute():
            _insert(config, "transport/auth/usrpwd/dictionary_file",
                    str(extra_config.absolute().parent / dictionary))
    _insert(config, "listen/endpoints", [_endpoint(listen)])
    if connect:
        _insert(config, "connect/endpoints", [_endpoint(c) for c in connect])
        _insert(config, "connect/exit_on_failure", False)
        _insert(config, "connect/retry",
                {"period_init_ms": 50, "period_max_ms": 1000, "period_increase_factor": 2})
    _insert(config, "timestamping/enabled", True)
    _insert(config, "transport/unicast/accept_pending", ACCEPT_PENDING)
    _insert(config, "transport/unicast/accept_timeout", ACCEPT_TIMEOUT_MS)
    # Read-only: it lists who holds a token (``bus.presence.token_holders``).
    _insert(config, "adminspace", {"enabled": True, "permissions": {"read": True, "write": False}})
    return config


def tls_settings(config_file: Path) -> dict[str, Any]:
    """The TLS settings (``transport.link.tls``, the ones given) of a zenoh config file."""
    try:
        config = zenoh.Config.from_file(str(config_file))
    except zenoh.ZError as exc:
        raise SessionError(f"{config_file}: not a valid zenoh config: {exc}") from None
    given = json.loads(config.get_json("transport/link/tls"))
    return {k: v for k, v in given.items() if v is not None}


def insecure_endpoint_reason(endpoint: str, *, tls: bool) -> str | None:
    """Why passwords must not be sent through ``endpoint`` (they cross a link without TLS
    in clear), or None: a TLS endpoint with ``tls`` settings, a loopback address, or a
    link that stays on this machine."""
    proto, _, address = endpoint.partition("/")
    if proto in _TLS_PROTOCOLS:
        return None if tls else f"{endpoint} is a TLS endpoint but no TLS settings were given"
    if proto in _LOCAL_PROTOCOLS:
        return None
    host = address.split("#")[0].rpartition(":")[0].strip("[]")
    if host == "localhost":
        return None
    try:
        if ipaddress.ip_address(host).is_loopback:
            return None
    except ValueError:
        pass
    return (f"{endpoint} is not a loopback address and not TLS: the fleet's passwords "
            "would cross the network in clear")


def client_config(
    connect: str = DEFAULT_ENDPOINT, *, lease_ms: int = DEFAULT_LEASE_MS,
    extra_config: Path | None = None, wait_for_router: bool = True,
) -> zenoh.Config:
    """A client of the router at ``connect`` that waits for the router if it is not up yet
    and reconnects if it goes away; with ``wait_for_router`` False, opening fails after
    about two seconds instead (for one-shot tools)."""
    config = _base("client", lease_ms, extra_config)
    _insert(config, "connect/endpoints", [_endpoint(connect)])
    _insert(config, "connect/timeout_ms", -1 if wait_for_router else 2000)
    _insert(config, "connect/exit_on_failure", not wait_for_router)
    _insert(config, "connect/retry",
            {"period_init_ms": 50, "period_max_ms": 500, "period_increase_factor": 2})
    return config


class ShutdownBeforeOpenError(FormationError, InterruptedError):
    """SIGINT/SIGTERM arrived while the session was still opening: a client waiting for
    its router (``waiting`` True) or a router starting up. ``signal_name`` says which
    signal (``SIGINT`` or ``SIGTERM``)."""

    def __init__(self, message: str, signal_name: str | None = None, *,
                 waiting: bool = True) -> None:
        super().__init__(message)
        self.signal_name = signal_name
        self.waiting = waiting


def _open_interruptibly(
    config: zenoh.Config, shutdown: ShutdownFlag, give_up: Callable[[], str | None] | None
) -> zenoh.Session:
    # zenoh.open blocks in native code while a client waits for its router, where no
    # Python signal handler can run; open in a helper thread and keep watching the flag.
    result: dict[str, Any] = {}
    lock = threading.Lock()

    def opener() -> None:
        try:
            session = zenoh.open(config)
        except zenoh.ZError as exc:  # handed to the caller below
            result["error"] = exc
            return
        with lock:
            if result.get("abandoned"):
                session.close()  # the caller gave up waiting: no session outlives that
            else:
                result["session"] = session

    def abandon() -> None:
        with lock:
            result["abandoned"] = True
            if "session" in result:
                result.pop("session").close()

    thread = threading.Thread(target=opener, name="zenoh-open", daemon=True)
    thread.start()
    notice_at = time.monotonic() + WAITING_NOTICE_S
    while thread.is_alive():
        if shutdown.wait(0.05):
            abandon()
            # The command line ends at once on this error (os._exit: zenoh's opener
            # thread cannot be joined), so no atexit runs: say when it ended now.
            shutdown.log_stopped()
            if json.loads(config.get_json("mode")) == "router":
                raise ShutdownBeforeOpenError(
                    f"{shutdown.signal_name} while the router was starting; it was stopped",
                    shutdown.signal_name, waiting=False)
            raise ShutdownBeforeOpenError(
                f"{shutdown.signal_name} while waiting for the router; nothing was started",
                shutdown.signal_name,
            )
        if give_up is not None and (reason := give_up()) is not None:
            abandon()
            raise SessionError(f"cannot open zenoh session: {reason}")
        if notice_at and time.monotonic() >= notice_at:
            notice_at = 0.0
            log.warning("waiting for the router at %s (is `formation router` or `formation "
                        "run` up there?); Ctrl-C to stop",
                        ", ".join(json.loads(config.get_json("connect/endpoints"))) or "?")
    if "error" in result:
        raise result["error"]
    if "session" not in result:  # the opener died of an error zenoh does not raise (on stderr)
        raise SessionError("cannot open zenoh session: the opening thread ended without one")
    session: zenoh.Session = result["session"]
    return session


def has_router(session: zenoh.Session) -> bool:
    """Whether ``session`` is connected to a router now (a client that lost its router
    sees every liveliness token go: its own link's loss, not their holders')."""
    return bool(session.info.routers_zid())


def settle(session: zenoh.Session, key: str, timeout_s: float = 1.0) -> bool:
    """Make a round trip through the router, as a liveliness query on ``key`` (a fleet's
    ``bus.keys.settle_key``, which its members may ask about under access control); True
    if it came back within ``timeout_s``, False when there is no router to ask (gone:
    then there is nothing to wait for) or it did not answer in time.

    A process that closes its session right after publishing can lose its last
    messages: ``formation replay --rate 0`` of a 404-message run, recorded again, lost
    its last 202 in about half the tries, and none in 24 tries with this round trip
    before the close. That is a measurement, not a guarantee zenoh gives: the answer
    need not travel behind the data. The recorder also settles before it stops
    receiving (``bus.recording.recorder.Recorder.stop``). About a millisecond.
    """
    if not has_router(session):
        return False
    started = time.monotonic()
    for _ in session.liveliness().get(key, timeout=timeout_s):
        pass  # no token has this key; the iteration ends at the router's final answer
    return time.monotonic() - started < timeout_s


@contextmanager
def open_session(
    config: zenoh.Config, shutdown: ShutdownFlag | None = None, *, settle_on: str | None = None,
    give_up: Callable[[], str | None] | None = None,
) -> Iterator[zenoh.Session]:
    """Open a session and always close it, so no callback thread outlives the process.

    With ``shutdown``, a SIGINT/SIGTERM while waiting for the router raises
    ``ShutdownBeforeOpenError`` instead of waiting on, and ``give_up``, asked every 50 ms
    of the wait, may end it with a ``SessionError`` by returning why (the launcher's
    router died, say). With ``settle_on`` (a key), the session settles (``settle``)
    before it closes, so the close does not drop the last of what it published.
    """
    try:
        session = zenoh.open(config) if shutdown is None else _open_interruptibly(
            config, shutdown, give_up)
    except zenoh.ZError as exc:
        raise SessionError(f"cannot open zenoh session: {plain_zenoh_error(exc)}") from None
    try:
        yield session
    finally:
        try:
            if settle_on is not None:
                settle(session, settle_on)
        finally:
            session.close()


STOPPED_NOTICE = "ended %.3f s after %s"
"""What a process logs as it exits after SIGINT/SIGTERM: the time from the signal to the
end of the interpreter's shutdown (non-daemon threads joined) by its own clock, which a
test can hold to a bound that a loaded machine's scheduling does not blur."""


class ShutdownFlag:
    """Turns SIGINT and SIGTERM into a flag (and an event to wait on), so loops end and
    ``finally`` blocks run instead of the interpreter being killed mid-write. At exit it
    logs how long the process took to end after the signal (``STOPPED_NOTICE``)."""

    def __init__(self) -> None:
        self.event = threading.Event()
        self.signal_name: str | None = None
        self._signalled_at: float | None = None
        self._stop_logged = False
        # The handler runs in the main thread between two bytecodes, possibly while that
        # thread holds the event's lock inside ``wait``: setting the event there can
        # deadlock. It writes a byte to a pipe instead (no Python lock), and a helper
        # thread sets the event.
        self._wake_r, self._wake_w = os.pipe()
        os.set_blocking(self._wake_w, False)
        threading.Thread(target=self._set_on_wake, name="shutdown-flag", daemon=True).start()
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, self._handle)
        # atexit runs after the interpreter has joined every non-daemon thread, so a
        # thread that holds the exit up is inside the time logged.
        atexit.register(self.log_stopped)

    def _set_on_wake(self) -> None:
        with contextlib.suppress(OSError):
            os.read(self._wake_r, 1)
        self.event.set()

    def _handle(self, signum: int, _frame: FrameType | None) -> None:
        if self._signalled_at is None:
            self._signalled_at = time.monotonic()
        self.signal_name = signal.Signals(signum).name
        with contextlib.suppress(BlockingIOError):
            os.write(self._wake_w, b"!")

    def log_stopped(self) -> None:
        """Log how long after the signal the process is ending (once; nothing without a
        signal). Runs at exit by itself; call it before an exit that skips atexit."""
        if self._signalled_at is not None and not self._stop_logged:
            self._stop_logged = True
            log.info(STOPPED_NOTICE, time.monotonic() - self._signalled_at, self.signal_name)

    @property
    def requested(self) -> bool:
        return self.signal_name is not None or self.event.is_set()

    def wait(self, timeout_s: float) -> bool:
        """Sleep up to ``timeout_s``; True if shutdown was requested meanwhile."""
        return self.requested or self.event.wait(timeout_s)
