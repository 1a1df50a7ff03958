"""``formation view``: a running fleet, live in Foxglove, from a process of its own.

It subscribes to ``formation/<fleet>/**`` as the recorder does and serves, through
``bus.foxglove_server``, every fleet topic as it is on the wire (JSON, with the schema
the recordings carry) plus what ``bus.foxglove`` makes of each robot state: a
``foxglove.FrameTransform`` (world → robot), a ``foxglove.SceneUpdate`` (body, target,
trail, link) and a ``formation.StateLatency``, all at the state's own stamp. Services
``set``, ``shape`` and ``status`` go to the supervisor exactly as ``formation command``
does (``command_cmd.ask_supervisor``), so they are validated and answered the same way.

It never slows the fleet: zenoh callbacks only queue the bytes (a bounded queue, the
oldest dropped when it is full), one thread converts and logs, only what a client has
subscribed to is converted, and the SDK's per-client backlog drops rather than blocks.
"""

from __future__ import annotations

import json
import logging
import os
import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import foxglove
import zenoh
from pydantic_core import to_json

from bus.foxglove import (
    FRAME_TRANSFORM,
    SCENE_UPDATE,
    STATE_LATENCY,
    FleetScene,
    frame_transform,
    latency_topic,
    scenario_geometry,
    scene_topic,
    schema_data,
    state_latency,
    transform_topic,
    wire_schema,
)
from bus.foxglove_server import FoxgloveServer, JsonService, ServiceFailedError
from bus.keys import (
    command_key,
    fleet_pattern,
    parse_key,
    replies_key,
    scenario_key,
    start_key,
    state_key,
    tick_key,
)
from bus.messages import MessageError, RobotState, ScenarioMessage, decode, schema_name
from bus.recording import message_type_for_topic
from bus.session import SessionError, ShutdownFlag, client_config, open_session
from robots.scenario import Scenario
from supervisor.live.command_cmd import (
    OPTIONS,
    ConflictingAnswersError,
    ReplyTimeoutError,
    ask_supervisor,
    reply_timeout_s,
)

__all__ = ["QUEUE_SAMPLES", "LiveView", "Operator", "ViewStats", "advertise_fleet", "run_view"]

log = logging.getLogger("formation.view")

QUEUE_SAMPLES = 4096
"""Samples waiting to be served; when the view falls behind, the oldest go first."""
TIME_EVERY_NS = 100_000_000
"""The app's clock is moved to the newest state stamp at most this often."""

_NUMBERS = {"l_m", "phi_deg", "duration_s", "spacing_m"}
_REQUIRED = {"set": ("robot",), "shape": ("shape", "spacing_m"), "status": ()}


def _request_schema(action: str) -> dict[str, object]:
    props = {k: {"type": "number" if k in _NUMBERS else "string"} for k in OPTIONS[action]}
    return {"type": "object", "properties": props, "required": list(_REQUIRED[action]),
            "additionalProperties": False}


def _options(action: str, payload: bytes) -> dict[str, Any]:
    """The request's options, checked for shape only (the supervisor checks the values):
    a JSON object of ``OPTIONS[action]``, numbers where the command line takes numbers."""
    if not payload.strip():
        payload = b"{}"
    try:
        options = json.loads(payload)
    except ValueError as exc:
        raise ServiceFailedError(f"{action}: the request is not JSON ({exc})") from None
    if not isinstance(options, dict):
        raise ServiceFailedError(f"{action}: expected a JSON object, got {payload[:80]!r}")
    allowed = OPTIONS[action]
    for key, value in options.items():
        if key not in allowed:
            raise ServiceFailedError(f"{action}: unknown field {key!r}; expected "
                                     f"{', '.join(allowed) or 'none'}")
        number = isinstance(value, int | float) and not isinstance(value, bool)
        if key in _NUMBERS and not number:
            raise ServiceFailedError(f"{action}: {key}: expected a number, got {value!r}")
        if key not in _NUMBERS and not isinstance(value, str):
            raise ServiceFailedError(f"{action}: {key}: expected a string, got {value!r}")
    missing = [k for k in _REQUIRED[action] if k not in options]
    if missing:
        raise ServiceFailedError(f"{action}: missing {', '.join(missing)}")
    return options


class Operator:
    """The view's services: ``set``, ``shape`` (options as ``formation command``'s, e.g.
    ``{"robot": "follower", "l_m": 0.4, "phi_deg": 150}``) and ``status``. Each answer is
    the supervisor's, unchanged (a ``CommandReply`` or ``FleetStatus``), sent with
    ``config`` as the zenoh configuration. ``receive_only`` (a view with its own identity
    under ``--secure``) refuses them all, naming what would allow them."""

    def __init__(self, fleet: str, connect: str, config: Path | None, *,
                 receive_only: bool = False) -> None:
        self.fleet = fleet
        self.connect = connect
        self.config = config
        self.receive_only = receive_only

    def call(self, action: str, payload: bytes) -> bytes:
        if self.receive_only:
            raise ServiceFailedError(
                f"{action}: this view is receive-only (it has its own identity under "
                "--secure); to operate from Foxglove start `formation view` with "
                "--operator-config <the run's operator.json5>")
        options = _options(action, payload)
        try:
            timeout_s = reply_timeout_s()
            data = ask_supervisor(action, options, fleet=self.fleet, connect=self.connect,
                                  zenoh_config=self.config, timeout_s=timeout_s)
        except SessionError as exc:
            raise ServiceFailedError(f"cannot reach the router at {self.connect}: {exc}"
                                     ) from None
        except (ConflictingAnswersError, ReplyTimeoutError) as exc:
            raise ServiceFailedError(str(exc)) from None
        if data is None:
            raise ServiceFailedError(f"no supervisor of fleet {self.fleet!r} answered within "
                                     f"{timeout_s:g} s at {self.connect}")
        return data

    def services(self) -> list[JsonService]:
        def handler(action: str) -> Callable[[bytes], bytes]:
            return lambda payload: self.call(action, payload)

        return [JsonService(action, handler(action), request_schema=_request_schema(action))
                for action in ("set", "shape", "status")]


@dataclass
class ViewStats:
    """Counts so far: samples received, messages served, samples dropped because the
    view fell behind, and samples that did not validate (not served)."""

    received: int = 0
    served: int = 0
    dropped: int = 0
    invalid: int = 0


class _Inbox:
    """What the zenoh callbacks hand the serving thread: bounded, the oldest dropped."""

    def __init__(self, size: int) -> None:
        self.items: deque[tuple[str, bytes, int]] = deque(maxlen=size)
        self.ready = threading.Condition()
        self.closed = False
        self.dropped = 0
        self.received = 0

    def skip(self) -> None:
        with self.ready:
            self.received += 1

    def put(self, item: tuple[str, bytes, int]) -> None:
        with self.ready:
            if len(self.items) == self.items.maxlen:
                self.dropped += 1
            self.items.append(item)
            self.received += 1
            self.ready.notify()

    def take(self) -> list[tuple[str, bytes, int]] | None:
        """Everything queued (waiting for some), or None once closed and empty."""
        with self.ready:
            while not self.items and not self.closed:
                self.ready.wait()
            if not self.items:
                return None
            batch = list(self.items)
            self.items.clear()
            return batch

    def close(self) -> None:
        with self.ready:
            self.closed = True
            self.ready.notify()


class LiveView:
    """Serves fleet ``fleet`` from ``session`` on ``server`` until ``stop()``.

    Robots are drawn with ``scenario``'s geometry; with ``scenario_from_wire`` the
    scenario the supervisor publishes at the start replaces it.
    """

    def __init__(self, server: FoxgloveServer, session: zenoh.Session, fleet: str,
                 scenario: Scenario | None, *, scenario_from_wire: bool = False,
                 queue_samples: int = QUEUE_SAMPLES) -> None:
        self.fleet = fleet
        self._server = server
        self._geometry = scenario_geometry(scenario)
        self._scenario_from_wire = scenario_from_wire
        self._scene = FleetScene(lambda robot_id: self._geometry(robot_id))
        self._stats = ViewStats()
        self._time_sent_ns = 0
        self._tf = server.channel(transform_topic(fleet), FRAME_TRANSFORM,
                                  schema_data(FRAME_TRANSFORM))
        self._scene_channel = server.channel(scene_topic(fleet), SCENE_UPDATE,
                                             schema_data(SCENE_UPDATE))
        if scenario is not None:
            advertise_fleet(server, fleet, scenario)
        self._inbox = _Inbox(queue_samples)
        self._known: set[str] = set()
        """Keys served once, whose channels exist: skipped while nobody is subscribed."""
        self._thread = threading.Thread(target=self._serve_all, name="foxglove-view",
                                        daemon=True)
        self._thread.start()
        self._subscriber = session.declare_subscriber(fleet_pattern(fleet), self._on_sample)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        if not self._server.subscriptions and key in self._known:
            self._inbox.skip()  # nobody watching, and nothing to learn from it
            return
        self._inbox.put((key, sample.payload.to_bytes(), time.time_ns()))

    def _serve_all(self) -> None:
        while (batch := self._inbox.take()) is not None:
            for item in batch:
                try:
                    self._serve(*item)
                except Exception:  # one bad sample must not end the view
                    log.exception("could not serve a sample on %s", item[0])

    def _serve(self, key: str, data: bytes, received_ns: int) -> None:
        model = message_type_for_topic(key)
        info = parse_key(key)
        if model is None or info is None:
            return
        channel = self._server.channel(key, schema_name(model), wire_schema(model))
        latency = None
        if model is RobotState and info.name is not None:
            latency = self._server.channel(latency_topic(self.fleet, info.name), STATE_LATENCY,
                                           schema_data(STATE_LATENCY))
        wanted = channel.has_sinks() or (latency is not None and (
            self._tf.has_sinks() or self._scene_channel.has_sinks() or latency.has_sinks()))
        if model is not ScenarioMessage:
            self._known.add(key)
        if not wanted and model is not ScenarioMessage:
            return
        try:
            message = decode(model, data)
        except MessageError:
            self._stats.invalid += 1
            return
        if isinstance(message, ScenarioMessage) and self._scenario_from_wire:
            self._geometry = scenario_geometry(message.scenario)
        stamp_ns = message.stamp_ns
        channel.log(data, log_time=stamp_ns)
        self._stats.served += 1
        if isinstance(message, RobotState) and latency is not None:
            self._serve_state(message, received_ns, latency)
            if stamp_ns - self._time_sent_ns >= TIME_EVERY_NS:
                self._server.broadcast_time(stamp_ns)
                self._time_sent_ns = stamp_ns

    def _serve_state(self, state: RobotState, received_ns: int, latency: foxglove.Channel
                     ) -> None:
        stamp_ns = state.stamp_ns
        if self._tf.has_sinks():
            self._tf.log(_json(frame_transform(state)), log_time=stamp_ns)
        if self._scene_channel.has_sinks():
            self._scene_channel.log(_json(self._scene.update(state)), log_time=stamp_ns)
        if latency.has_sinks():
            latency.log(_json(state_latency(state, received_ns)), log_time=stamp_ns)

    def stats(self) -> ViewStats:
        with self._inbox.ready:
            self._stats.received = self._inbox.received
            self._stats.dropped = self._inbox.dropped
        return self._stats

    def stop(self) -> ViewStats:
        """Stop receiving, serve what is queued, and return the counts."""
        self._subscriber.undeclare()
        self._inbox.close()
        self._thread.join()
        return self.stats()


def advertise_fleet(server: FoxgloveServer, fleet: str, scenario: Scenario) -> None:
    """Open the channels ``scenario``'s fleet will use, before any client connects: the
    SDK (0.30) can refuse a subscription that follows an advertisement too closely, and a
    layout finds its topics at once. A robot the scenario does not name gets its channels
    when its first state arrives."""
    keys = [scenario_key(fleet), start_key(fleet), tick_key(fleet), replies_key(fleet)]
    for r in scenario.robots:
        keys += [state_key(fleet, r.id), command_key(fleet, r.id)]
        server.channel(latency_topic(fleet, r.id), STATE_LATENCY, schema_data(STATE_LATENCY))
    for key in keys:
        model = message_type_for_topic(key)
        if model is not None:
            server.channel(key, schema_name(model), wire_schema(model))
    for topic, name in ((transform_topic(fleet), FRAME_TRANSFORM),
                        (scene_topic(fleet), SCENE_UPDATE)):
        server.channel(topic, name, schema_data(name))


def _json(payload: Mapping[str, Any]) -> bytes:
    # pydantic-core's encoder: about ten times json.dumps on a scene update.
    return to_json(payload)


def run_view(
    *, fleet: str, scenario: Scenario, scenario_from_wire: bool, connect: str,
    zenoh_config: Path | None, address: str, operator_config: Path | None = None,
    receive_only: bool = False,
) -> int:
    """Serve fleet ``fleet`` on ``address`` (``HOST:PORT``) until SIGINT/SIGTERM.

    Service calls use ``operator_config`` when given, else ``zenoh_config``; with
    ``receive_only`` and no ``operator_config`` they are refused. Raises
    ``FoxgloveAddressError`` when it cannot listen on ``address``.
    """
    shutdown = ShutdownFlag()
    operator = Operator(fleet, connect, operator_config or zenoh_config,
                        receive_only=receive_only and operator_config is None)
    server = FoxgloveServer(address, name=f"formation {fleet}", services=operator.services(),
                            time=True)
    try:
        advertise_fleet(server, fleet, scenario)
        print(server.url_line(), flush=True)
        with open_session(client_config(connect, extra_config=zenoh_config),
                          shutdown) as session:
            view = LiveView(server, session, fleet, scenario,
                            scenario_from_wire=scenario_from_wire)
            log.info("serving formation/%s/** from %s on %s", fleet, connect, server.url)
            try:
                while not shutdown.wait(1.0):
                    pass
            finally:
                stats = view.stop()
                log.info("served %d messages from %d samples (%d dropped behind, %d invalid)",
                         stats.served, stats.received, stats.dropped, stats.invalid)
    finally:
        if not server.stop():
            # The zenoh session is closed; only the SDK's runtime is left, stuck on a
            # client. End the process without it (exit handlers would wait on it too).
            logging.shutdown()
            sys.stdout.flush()
            os._exit(0)
    return 0
