"""``formation replay LOG --foxglove``: a recording served to Foxglove, its playback bar
driving the replay (play, pause, speed, seek), optionally republished on zenoh as well.

Every topic of the log is served as recorded (its schema record, JSON), and each robot
state also as ``bus.foxglove``'s frame transform, scene update and latency, all at the
log's times. A seek jumps to the instant asked for and shows the fleet as it was then:
each robot's newest state at or before it (with the trail of the seconds before), then
playback goes on from there. Only messages played forward are republished on zenoh.

It refuses what ``formation replay`` to zenoh refuses: a chunk that would inflate past
its bound (``bus.recording.chunks``) is one line, exit 2; a topic with a wildcard or an
empty segment is neither served nor republished, with a warning; republishing onto a
fleet that is running is refused unless asked for (``into_live``); keys and publishers
are bounded as ``supervisor.offline.republish`` says. SIGINT/SIGTERM ends it while the
file is read too.
"""

from __future__ import annotations

import bisect
import contextlib
import logging
import os
import sys
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

from foxglove.websocket import (
    PlaybackCommand,
    PlaybackControlRequest,
    PlaybackState,
    PlaybackStatus,
)
from pydantic_core import to_json

from bus.foxglove import (
    FRAME_TRANSFORM,
    SCENE_UPDATE,
    STATE_LATENCY,
    TRAIL_S,
    FleetScene,
    frame_transform,
    latency_topic,
    scenario_geometry,
    scene_topic,
    schema_data,
    state_latency,
    transform_topic,
)
from bus.foxglove_server import FoxgloveServer
from bus.keys import parse_key, settle_key
from bus.messages import MessageError, RobotState, ScenarioMessage, decode, schema_name
from bus.recording import LoggedMessage, LogReader
from bus.recording.replay import ReplayError, ReplayPlan
from bus.session import ShutdownFlag, client_config, open_session
from robots.errors import LogError
from robots.scenario import RobotDefaults, Scenario
from supervisor.offline.republish import (
    EXIT_INTERRUPTED,
    EXIT_REFUSED,
    Sender,
    live_refusal,
    target_fleets,
)

__all__ = ["Playback", "ReadInterruptedError", "run_playback"]

log = logging.getLogger("formation.playback")

TIME_EVERY_NS = 50_000_000
"""While playing, the app's clock is moved at most this often (ns of log time)."""
_STATE_SCHEMA = schema_name(RobotState)


class ReadInterruptedError(Exception):
    """SIGINT/SIGTERM came while the recording was being read (``Playback.of_log``)."""


class Playback:
    """Serves ``plan``'s messages on ``address`` (``HOST:PORT``) as Foxglove asks.

    It starts paused at the first message. ``schemas`` maps a schema name of the log to
    its data (messages of a schema it lacks, such as bytes kept raw as invalid, are not
    served). ``geometry(robot_id)`` sizes the robots. With ``loop`` the end starts over;
    ``publish(key, data)`` is called for every message played forward. ``clock_ns`` is
    the pace's clock. Raises ``FoxgloveAddressError`` when it cannot listen there.
    """

    def __init__(
        self, plan: ReplayPlan, address: str, *, schemas: Mapping[str, bytes],
        geometry: Callable[[str], RobotDefaults], loop: bool = False,
        publish: Callable[[str, bytes], None] | None = None,
        clock_ns: Callable[[], int] = time.monotonic_ns,
    ) -> None:
        if not plan.messages:
            raise ReplayError("nothing to serve: no message matches")
        self.plan = plan
        self._msgs: list[LoggedMessage] = plan.messages
        self._keys = [plan.key_for(m.topic) for m in plan.messages]
        self._times = [m.log_time_ns for m in plan.messages]
        self._robots = {info.name for k in self._keys
                        if (info := parse_key(k)) is not None and info.kind == "state"}
        self._schemas = schemas
        self._loop = loop
        self._publish = publish
        self._clock_ns = clock_ns
        self._scene = FleetScene(geometry)
        self.range_ns = (self._times[0], self._times[-1])
        self._cond = threading.Condition()
        self._status = PlaybackStatus.Paused
        self._speed = 1.0
        self._index = 0
        self._current_ns = self.range_ns[0]
        self._anchor = (clock_ns(), self._current_ns)
        self._seek_to: int | None = None
        self._time_sent_ns = 0
        self._stopping = False
        self.stuck = False
        """Set by ``stop()`` when the SDK did not stop (a client that stopped reading)."""
        self._server = FoxgloveServer(address, name="formation replay",
                                      on_playback=self.control,
                                      playback_range_ns=self.range_ns)
        self.url = self._server.url
        self.fleets = sorted({info.fleet for k in self._keys if (info := parse_key(k))})
        """The fleets whose keys the log holds (after any remapping)."""
        for fleet in self.fleets:  # advertised from the start, so a layout finds them
            self._server.channel(transform_topic(fleet), FRAME_TRANSFORM,
                                 schema_data(FRAME_TRANSFORM))
            self._server.channel(scene_topic(fleet), SCENE_UPDATE, schema_data(SCENE_UPDATE))
        for key, msg in zip(self._keys, self._msgs, strict=True):
            if msg.schema_name in schemas:
                self._server.channel(key, msg.schema_name, schemas[msg.schema_name])
        self._thread = threading.Thread(target=self._run, name="foxglove-playback", daemon=True)
        self._thread.start()

    @classmethod
    def of_log(
        cls, log_path: Path, address: str, *, topics: Sequence[str] = (),
        start_offset_s: float = 0.0, fleet: str | None = None, loop: bool = False,
        publish: Callable[[str, bytes], None] | None = None,
        shutdown: ShutdownFlag | None = None,
    ) -> Playback:
        """The playback of ``log_path`` (what ``formation replay --foxglove`` serves);
        ``topics``, ``start_offset_s`` and ``fleet`` as ``ReplayPlan.build`` takes them.
        Raises ``ReadInterruptedError`` as soon as ``shutdown`` is requested while the
        file is read.

        Raises ``LogError`` for a file that is not a recording or holds a chunk that would
        inflate past its bound, ``ReplayError`` when no message matches; a file cut short
        is served up to its last complete chunk, with a warning on stderr, and so is each
        topic left out as no key to publish on (``ReplayPlan.warnings``)."""
        reader = LogReader(log_path)
        messages = []
        for m in reader.messages():
            if shutdown is not None and shutdown.requested:
                raise ReadInterruptedError
            messages.append(m)
        reader.check_not_refused()
        if reader.truncated:
            print(f"warning: {log_path} was cut short ({reader.problem}); serving its "
                  f"{len(messages)} complete messages", file=sys.stderr)
        plan = ReplayPlan.build(messages, topics=topics, start_offset_s=start_offset_s,
                                fleet=fleet)
        for line in plan.warnings():
            print(line, file=sys.stderr)
        schemas = {s.name: bytes(s.data) for s in reader.schemas.values()}
        return cls(plan, address, schemas=schemas,
                   geometry=scenario_geometry(_scenario_of(reader, messages)), loop=loop,
                   publish=publish)

    @property
    def message_count(self) -> int:
        return len(self._msgs)

    def url_line(self) -> str:
        return self._server.url_line()

    # -- the app's requests (SDK thread) --------------------------------------------------

    def _state(self, did_seek: bool, request_id: str | None) -> PlaybackState:
        return PlaybackState(status=self._status, current_time=self._current_ns,
                             playback_speed=self._speed, did_seek=did_seek,
                             request_id=request_id)

    def _jump(self, t_ns: int) -> None:
        """Go to log time ``t_ns``: the next message played is the first after it."""
        self._current_ns = min(max(t_ns, self.range_ns[0]), self.range_ns[1])
        self._index = bisect.bisect_right(self._times, self._current_ns)
        self._seek_to = self._current_ns

    def control(self, request: PlaybackControlRequest) -> PlaybackState:
        """Carry out the app's play/pause/speed/seek request; returns the new state."""
        with self._cond:
            did_seek = request.seek_time is not None
            if request.seek_time is not None:
                self._jump(request.seek_time)
            if request.playback_speed > 0.0:
                self._speed = float(request.playback_speed)
            play = request.playback_command == PlaybackCommand.Play
            if play and self._index >= len(self._msgs) and not did_seek:
                self._jump(self.range_ns[0])  # play at the end starts over
                did_seek = True
            self._status = PlaybackStatus.Playing if play else PlaybackStatus.Paused
            self._anchor = (self._clock_ns(), self._current_ns)
            self._cond.notify_all()
            return self._state(did_seek, request.request_id)

    # -- the player (its own thread) ------------------------------------------------------

    def _run(self) -> None:
        while True:
            with self._cond:
                if self._stopping:
                    return
                if self._seek_to is not None:
                    t_ns, self._seek_to = self._seek_to, None
                    self._show_instant(t_ns)
                    continue
                if self._status != PlaybackStatus.Playing:
                    self._cond.wait()
                    continue
                if self._index >= len(self._msgs):
                    if self._loop:
                        self._jump(self.range_ns[0])
                        self._anchor = (self._clock_ns(), self._current_ns)
                        continue
                    self._status = PlaybackStatus.Ended
                    self._server.broadcast_playback_state(self._state(False, None))
                    continue
                wall0, log0 = self._anchor
                due = wall0 + (self._times[self._index] - log0) / self._speed
                wait_ns = due - self._clock_ns()
                if wait_ns > 0:
                    self._cond.wait(min(wait_ns / 1e9, 0.05))
                    continue
                i = self._index
                self._index += 1
                self._current_ns = self._times[i]
                self._emit(i, republish=True)
                if self._current_ns - self._time_sent_ns >= TIME_EVERY_NS:
                    self._server.broadcast_time(self._current_ns)
                    self._time_sent_ns = self._current_ns

    def _state_at(self, i: int) -> RobotState | None:
        info = parse_key(self._keys[i])
        if info is None or info.kind != "state" or self._msgs[i].schema_name != _STATE_SCHEMA:
            return None
        try:
            return decode(RobotState, self._msgs[i].data)
        except MessageError:
            return None

    def _emit(self, i: int, *, republish: bool, whole_trail: bool = False) -> None:
        msg, key = self._msgs[i], self._keys[i]
        if republish and self._publish is not None:
            self._publish(key, msg.data)
        schema = self._schemas.get(msg.schema_name)
        if schema is None:
            return
        self._server.channel(key, msg.schema_name, schema).log(msg.data, log_time=msg.log_time_ns)
        info = parse_key(key)
        if info is None or info.kind != "state" or info.name is None:
            return
        tf = self._server.channel(transform_topic(info.fleet), FRAME_TRANSFORM,
                                  schema_data(FRAME_TRANSFORM))
        scene = self._server.channel(scene_topic(info.fleet), SCENE_UPDATE,
                                     schema_data(SCENE_UPDATE))
        latency = self._server.channel(latency_topic(info.fleet, info.name), STATE_LATENCY,
                                       schema_data(STATE_LATENCY))
        if not (tf.has_sinks() or scene.has_sinks() or latency.has_sinks()):
            return
        state = self._state_at(i)
        if state is None:
            return
        at = msg.log_time_ns
        tf.log(_json(frame_transform(state)), log_time=at)
        scene.log(_json(self._scene.update(state, whole_trail=whole_trail)), log_time=at)
        # In a log, the state was received when the recorder logged it.
        latency.log(_json(state_latency(state, msg.log_time_ns)), log_time=at)

    def _show_instant(self, t_ns: int) -> None:
        """Each robot's newest state at or before ``t_ns``, its trail rebuilt from the
        states of the ``TRAIL_S`` before."""
        end = bisect.bisect_right(self._times, t_ns)
        newest: dict[str | None, int] = {}
        for i in range(end - 1, -1, -1):
            info = parse_key(self._keys[i])
            if info is not None and info.kind == "state" and info.name not in newest:
                newest[info.name] = i
                if len(newest) == len(self._robots):
                    break
        self._scene.reset()
        window = bisect.bisect_left(self._times, t_ns - round(TRAIL_S * 1e9))
        chosen = set(newest.values())
        for i in range(window, end):
            if i not in chosen and (state := self._state_at(i)) is not None:
                self._scene.update(state)
        for i in sorted(chosen):
            self._emit(i, republish=False, whole_trail=True)
        self._server.broadcast_time(t_ns)
        self._time_sent_ns = t_ns

    def stop(self) -> None:
        """Stop playing and serving (again: nothing)."""
        with self._cond:
            if self._stopping:
                return
            self._stopping = True
            self._cond.notify_all()
        self._thread.join()
        if not self._server.stop():
            self.stuck = True


def _json(payload: Mapping[str, object]) -> bytes:
    return to_json(payload)


def _scenario_of(reader: LogReader, messages: Sequence[LoggedMessage]) -> Scenario | None:
    """The run's scenario: the metadata record, else the first scenario message."""
    with contextlib.suppress(LogError):
        found = reader.scenario()
        if found is not None:
            return found[1]
    for msg in messages:
        info = parse_key(msg.topic)
        if info is not None and info.kind == "scenario":
            with contextlib.suppress(MessageError):
                return decode(ScenarioMessage, msg.data).scenario
    return None


class _Republisher:
    """Puts what is played on zenoh through ``sender``, once the session is open (until
    then the playback is paused at the start, or played with nothing to put it on)."""

    def __init__(self) -> None:
        self.sender: Sender | None = None

    def put(self, key: str, data: bytes) -> None:
        sender = self.sender
        if sender is not None:
            sender(key, data)

    def close(self) -> None:
        self.sender = None


def run_playback(
    log_path: Path, address: str, *, rate: float, loop: bool, topics: Sequence[str],
    start_offset_s: float, fleet: str | None, connect: str, zenoh_config: Path | None,
    serve_only: bool, into_live: bool = False,
) -> int:
    """Serve ``log_path`` on ``address`` until SIGINT/SIGTERM (exit 0; 130 if it came
    while the file was read); with ``serve_only`` False, every message played is also
    republished on zenoh, unless a fleet it would publish onto is running and
    ``into_live`` is False (refused, exit 1)."""
    if rate != 1.0:
        raise ReplayError(f"--rate {rate!r}: with --foxglove the playback bar sets the "
                          "speed; leave --rate out")
    shutdown = ShutdownFlag()
    republisher = None if serve_only else _Republisher()
    sender: Sender | None = None
    try:
        playback = Playback.of_log(
            log_path, address, topics=topics, start_offset_s=start_offset_s, fleet=fleet,
            loop=loop, publish=None if republisher is None else republisher.put,
            shutdown=shutdown)
    except ReadInterruptedError:
        print(f"formation replay: interrupted while reading {log_path}", file=sys.stderr)
        return EXIT_INTERRUPTED
    with contextlib.ExitStack() as stack:
        stack.callback(playback.stop)
        span_s = (playback.range_ns[1] - playback.range_ns[0]) / 1e9
        where = "served only" if serve_only else f"republished on zenoh via {connect}"
        print(f"serving {playback.message_count} messages spanning {span_s:.2f} s of "
              f"{log_path} ({where}); paused at the start: press play in Foxglove")
        print(playback.url_line(), flush=True)
        if republisher is not None:
            settle_on = settle_key(playback.fleets[0]) if playback.fleets else None
            session = stack.enter_context(open_session(
                client_config(connect, extra_config=zenoh_config), shutdown,
                settle_on=settle_on))
            if not into_live and (why := live_refusal(session, target_fleets(playback.plan))):
                print(f"formation replay: refused: {why}", file=sys.stderr)
                return EXIT_REFUSED
            # Undeclared after the player stopped, before the session settles and closes.
            declarations = stack.enter_context(contextlib.ExitStack())
            stack.callback(republisher.close)
            sender = republisher.sender = Sender(session, declarations)
            stack.callback(playback.stop)  # before the publishers and the session go
        while not shutdown.wait(1.0):
            pass
    if sender is not None and (skipped := sender.skipped_line()) is not None:
        print(skipped, file=sys.stderr)
    if playback.stuck:  # see FoxgloveServer.stop: exit handlers would wait on the SDK too
        sys.stdout.flush()
        os._exit(0)
    return 0
