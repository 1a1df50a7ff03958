"""What a robot's zenoh callbacks hand to its control loop, and the callbacks themselves.

The callbacks (``on_start``, ``on_tick``, ``on_command``, ``on_leader``, each
``(sample: zenoh.Sample) -> None``) run on zenoh's threads: they decode, check the
message against ``robots.rules`` and hand it over, and never block. The control loop
takes what they left through the other methods. ``changed`` guards every field a
callback writes and the loop reads, and is notified when a leader state arrives.
"""

from __future__ import annotations

import logging
import queue
import threading
from collections.abc import Iterator

import zenoh

from bus.impairment import DelayLine, LinkImpairment
from bus.keys import parse_key
from bus.messages import (
    FormationCommand,
    MessageError,
    RobotState,
    StartMessage,
    TickMessage,
    decode,
)
from robots.node.clock import RobotClock
from robots.rules import (
    CommandLimits,
    LinkClock,
    ScheduledChange,
    supersedes,
    why_command_refused,
    why_from_the_future,
)

__all__ = ["MAX_QUEUED_TICKS", "Inbox"]

log = logging.getLogger("formation.robot")

MAX_QUEUED_TICKS = 10_000
"""Lockstep ticks kept unconsumed before more count as rejected (a flood, or no lockstep)."""
_MAX_CACHED_KEYS = 64


class Inbox:
    """The messages robot ``robot_id`` has received and not yet acted on.

    ``min_separation_m`` is the smallest l* a command may ask for; ``impairment`` is the
    network impairment applied to leader states in a real-time run; a leader state in use
    older than ``leader_timeout_ns`` (by receipt) gives way to any valid state of its
    leader, whatever its seq (None: only to a later one). Receipt times are read from
    ``clock`` (the robot's, by default). ``scheduled`` are the robot's scheduled changes
    as their commands carry them (``robots.rules.CommandLimits``).
    """

    def __init__(self, robot_id: str, min_separation_m: float,
                 impairment: LinkImpairment, leader_timeout_ns: int | None = None,
                 clock: RobotClock | None = None,
                 scheduled: frozenset[ScheduledChange] = frozenset()) -> None:
        self.robot_id = robot_id
        self.clock = RobotClock(robot_id) if clock is None else clock
        self.min_separation_m = min_separation_m
        self.limits = CommandLimits(robot_id, min_separation_m, scheduled)
        """What a command must pass on receipt (``robots.rules.why_command_refused``); the
        control loop judges its wheel speed against the robot's reference."""
        self.impairment = impairment
        self.leader_timeout_ns = leader_timeout_ns
        self.clocks: dict[str, LinkClock] = {}
        """Per leader, what its states' stamps tell of its clock (``robots.rules``)."""
        self.latest: dict[str, RobotState] = {}
        """Newest state of each robot this one subscribes to (its leader, a future leader)."""
        self.received_ns: dict[str, int] = {}
        """When the state in ``latest`` was received (or released by the impairment)."""
        self.by_seq: dict[tuple[str, int], RobotState] = {}
        """Lockstep: states of the leaders by (robot id, seq)."""
        self.commands: queue.SimpleQueue[FormationCommand] = queue.SimpleQueue()
        self.ticks: queue.SimpleQueue[int] = queue.SimpleQueue()
        self.start: StartMessage | None = None
        self.started = threading.Event()
        self.changed = threading.Condition()
        self.rejected = 0
        """Messages rejected so far (published in every state as ``rejected_messages``)."""
        self.supervisor_here = threading.Event()
        """Whether the supervisor's liveliness token is up, as this session sees it (its own
        link's loss looks like the token going too)."""
        self.supervisor_seen = False
        """Whether the token was ever seen (under ``--secure`` a robot may not watch it)."""
        self.delayed: DelayLine[RobotState] = DelayLine()
        self.dropped = 0
        """Leader states the impairment dropped."""
        self._key_owners: dict[str, str | None] = {}

    def reject(self, what: str, reason: str | Exception) -> None:
        """Count a rejected ``what`` and log why (the first ten, then every 1000th)."""
        with self.changed:
            self.rejected += 1
            count = self.rejected
        # A flood of bad messages must not flood the log.
        if count <= 10 or count % 1000 == 0:
            log.warning("rejected %s (%d so far): %s", what, count, reason)

    # -- callbacks (zenoh threads) -----------------------------------------------------------

    def on_start(self, sample: zenoh.Sample) -> None:
        try:
            msg = decode(StartMessage, sample.payload.to_bytes())
        except MessageError as exc:
            self.reject("start message", exc)
            return
        if self.start is None:
            self.start = msg
            self.started.set()

    def on_supervisor(self, sample: zenoh.Sample) -> None:
        if sample.kind == zenoh.SampleKind.PUT:
            self.supervisor_seen = True
            self.supervisor_here.set()
        else:
            self.supervisor_here.clear()

    def on_tick(self, sample: zenoh.Sample) -> None:
        try:
            tick = decode(TickMessage, sample.payload.to_bytes()).tick
        except MessageError as exc:
            self.reject("tick", exc)
            return
        start = self.start
        # Only a lockstep run consumes ticks; anything else would pile up unread. (A tick
        # may overtake the start message: the two arrive through different subscribers.)
        if (start is not None and not start.lockstep) or self.ticks.qsize() > MAX_QUEUED_TICKS:
            self.reject("tick", "not a lockstep run, or ticks not consumed")
            return
        self.ticks.put(tick)

    def on_command(self, sample: zenoh.Sample) -> None:
        # Anyone on the router can put here without --secure: a command counts only on
        # this robot's own command key (never a pattern) and within the limits the
        # supervisor checks before sending one.
        key = parse_key(str(sample.key_expr))
        if key is None or key.kind != "command" or key.name != self.robot_id:
            self.reject("command", f"on {str(sample.key_expr)!r}, not this robot's command key")
            return
        try:
            cmd = decode(FormationCommand, sample.payload.to_bytes())
        except MessageError as exc:
            self.reject("command", exc)
            return
        if (why := why_command_refused(self.limits, cmd.robot_id, cmd.start_s, cmd.duration_s,
                                       cmd.l_m, cmd.phi_rad, cmd.leader)) is not None:
            self.reject("command", why)
            return
        self.commands.put(cmd)

    def on_leader(self, sample: zenoh.Sample) -> None:
        try:
            state = decode(RobotState, sample.payload.to_bytes())
        except MessageError as exc:
            self.reject("leader state", exc)
            return
        key_text = str(sample.key_expr)
        owner = self._state_key_owner(key_text)
        if owner is None:
            self.reject("leader state", f"on {key_text!r}, not a state key")
            return
        if state.robot_id != owner:
            self.reject("leader state", f"state of {state.robot_id!r} on {owner!r}'s key")
            return
        now = self.clock.now_ns()
        start = self.start
        realtime_start_ns = None if start is None or start.lockstep else start.start_ns
        with self.changed:
            clock = self.clocks.get(state.robot_id, LinkClock())
        if (why := why_from_the_future(state.stamp_ns, state.sim_time_s, now,
                                       realtime_start_ns, clock.offset_ns)) is not None:
            self.reject("leader state", why)
            return
        with self.changed:
            self.clocks[state.robot_id] = clock.observed(now, state.stamp_ns)
            if start is None or start.lockstep:
                # Before the start message is processed (it comes through another
                # subscriber and may be overtaken) keep states for lockstep too.
                self.by_seq[(state.robot_id, state.seq)] = state
            if start is not None and start.lockstep:
                self.changed.notify_all()
                return
            if self.impairment.active:
                delay = self.impairment.delay_ns()
                if delay is None:
                    self.dropped += 1
                else:
                    self.delayed.push(now + delay, state)
                return
            self._deliver(state, now)
            self.changed.notify_all()

    def _state_key_owner(self, key: str) -> str | None:
        """The robot whose state key ``key`` is (None: not a state key), parsed once per
        key: leader states come on the few keys this robot subscribes to."""
        try:
            return self._key_owners[key]
        except KeyError:
            pass
        info = parse_key(key)
        owner = info.name if info is not None and info.kind == "state" else None
        if len(self._key_owners) < _MAX_CACHED_KEYS:
            self._key_owners[key] = owner
        return owner

    def _deliver(self, state: RobotState, received_ns: int) -> None:
        """Make ``state`` the leader state in use unless a newer one is (lock held)."""
        current = self.latest.get(state.robot_id)
        if current is not None:
            fresh = (self.leader_timeout_ns is None
                     or received_ns - self.received_ns[state.robot_id] <= self.leader_timeout_ns)
            if not supersedes(state.seq, state.sim_time_s, current.seq, current.sim_time_s,
                              fresh):
                return
        self.latest[state.robot_id] = state
        self.received_ns[state.robot_id] = received_ns

    # -- what the control loop takes ---------------------------------------------------------

    def waiting_commands(self) -> Iterator[FormationCommand]:
        """The commands received and not yet taken, oldest first, until none is left."""
        while True:
            try:
                yield self.commands.get_nowait()
            except queue.Empty:
                return

    def newest(self, robot_id: str) -> RobotState | None:
        """The newest state of ``robot_id`` in use, if any."""
        with self.changed:
            return self.latest.get(robot_id)

    def forget(self, robot_id: str) -> None:
        """Drop the state in use of a robot this one no longer follows."""
        with self.changed:
            self.latest.pop(robot_id, None)

    def leader_at(self, leader_id: str, now_ns: int) -> tuple[RobotState | None, int]:
        """Real time: the states the impairment held back that are due by ``now_ns`` are
        released first; then the newest state of ``leader_id`` and when it was received
        (0 when there is none)."""
        with self.changed:
            for released_ns, state in self.delayed.pop_due(now_ns):
                self._deliver(state, released_ns)
            return self.latest.get(leader_id), self.received_ns.get(leader_id, 0)

    def clock_offset_ns(self, leader_id: str) -> int:
        """How far ``leader_id``'s clock runs ahead of this one, as its states tell
        (``robots.rules.LinkClock``); 0 before any came."""
        with self.changed:
            clock = self.clocks.get(leader_id)
        offset = None if clock is None else clock.offset_ns
        return 0 if offset is None else offset

    def forget_lockstep(self) -> None:
        """Real time: drop the states kept by seq in case the run was a lockstep one."""
        with self.changed:
            self.by_seq.clear()

    def next_tick(self, timeout_s: float) -> int | None:
        """Lockstep: the next tick received, waiting up to ``timeout_s``; None if none came."""
        try:
            return self.ticks.get(timeout=timeout_s)
        except queue.Empty:
            return None

    def take_leader_state(self, leader_id: str, seq: int, timeout_s: float
                          ) -> RobotState | None:
        """Lockstep: the state ``seq`` of ``leader_id``, waiting up to ``timeout_s`` for it
        (None if it did not come); older states of every leader are dropped with it."""
        with self.changed:
            if not self.changed.wait_for(lambda: (leader_id, seq) in self.by_seq, timeout_s):
                return None
            state = self.by_seq.pop((leader_id, seq))
            for old in [key for key in self.by_seq if key[1] < seq]:
                del self.by_seq[old]
            return state
