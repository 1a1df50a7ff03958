"""The supervisor process: starts the fleet together, sends formation changes, and is the
clock in lockstep mode.

It follows every process through liveliness, publishes the scenario so that the
recording describes itself, picks the common start instant, and sends each scheduled
formation change ``COMMAND_LEAD_S`` ahead of its start so every follower has it in time.

It tells the loss of its own link to the router from the loss of a robot: zenoh reports
every token gone when its own link drops (PLATFORM-NOTES), so while it has no router it
declares nobody gone and sends nothing, and once it has one again it asks liveliness
afresh and goes on; scheduled changes that fell in the gap go out then, late, and the
robots apply them from their next tick.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import deque
from collections.abc import Callable
from contextlib import ExitStack
from dataclasses import dataclass, field
from pathlib import Path

import zenoh

from bus.keys import (
    alive_key,
    alive_pattern,
    command_key,
    parse_key,
    replies_key,
    request_key,
    resume_pattern,
    scenario_key,
    settle_key,
    start_key,
    state_pattern,
    status_key,
    tick_key,
)
from bus.messages import (
    CommandReply,
    FleetStatus,
    FormationCommand,
    MessageError,
    RequestEnvelope,
    ResumeInfo,
    RobotState,
    RobotStatus,
    ScenarioMessage,
    SetRequest,
    ShapeRequest,
    StartMessage,
    TickMessage,
    decode,
)
from bus.recording.per_host import recorder_names
from bus.session import DEFAULT_LEASE_MS, ShutdownFlag, client_config, has_router, open_session
from robots.fleet import build_fleet
from robots.reference import ReferenceChange, ReferenceSchedule
from robots.scenario import LOCKSTEP_WINDOW_TICKS, Scenario, tick_count
from supervisor.live.validation import (
    FleetView,
    FollowerChange,
    PlannedChange,
    RequestRejectedError,
    RobotView,
    ShapeChange,
    plan_request,
)

__all__ = [
    "COMMAND_LEAD_S",
    "START_DELAY_S",
    "Supervisor",
    "formation_commands",
    "lockstep_batch",
    "lockstep_release",
    "missing_by_host",
    "missing_reason",
    "requested_change",
    "run_supervisor",
]

log = logging.getLogger("formation.supervisor")

COMMAND_LEAD_S = 0.5
"""Scheduled changes are sent this long before they start (sim time)."""
START_DELAY_S = 0.5
"""The common start instant is this far after the supervisor decides to start."""
LOCKSTEP_TICK_TIMEOUT_S = 10.0
"""A lockstep tick that not every robot answers within this long fails the run."""
LOCKSTEP_RESEND_S = 1.0
"""Lockstep: the latest tick is sent again after this long without an answer, since a
router restart may have lost it, or the states that answered it. A robot takes a tick it
has done as the word to send its last states again (``robots.node.lockstep``)."""
_STATE_RING_CAPACITY = 8192
"""Real time: states the supervisor keeps between two turns of its loop (oldest go first)."""
_LOCKSTEP_POLL_S = 0.002
"""Lockstep: how often the clock takes the states that arrived (each tick's answers)."""
_LOCKSTEP_CHECK_S = 0.05
"""Lockstep: how often the clock, waiting for a tick's answers, checks its link, the
members gone, its deadline and whether to send its tick again."""
_GONE_GRACE_S = 0.2
"""A token that went is gone once this passed with the router still there (zenoh may drop
every token a moment before its session reports the router lost)."""
_RECONNECT_GRACE_S = DEFAULT_LEASE_MS / 1000
"""After the router came back, how long a member that has not reconnected yet is still
counted alive (clients reconnect by themselves within about 0.3 s)."""
_LIVELINESS_QUERY_TIMEOUT_S = 2.0
"""How long asking the router who is alive may take after a reconnection (it answers in
about a millisecond; the bound is for a router that goes again meanwhile)."""
_RESEND_BEFORE_LOSS_S = 1.0
"""Commands put this long before the router was found gone, or before a robot's token
went, are put again once the router, or the robot, is back (a SIGKILLed router is noticed
within milliseconds; a loaded machine's scheduling adds the rest)."""
_RECENT_COMMANDS = 1024
"""The latest commands remembered for that."""


def requested_change(request: SetRequest | ShapeRequest) -> FollowerChange | ShapeChange:
    """The plain change a wire request asks for, field for field (validation's input)."""
    if isinstance(request, SetRequest):
        return FollowerChange(robot=request.robot, duration_s=request.duration_s,
                              l_m=request.l_m, phi_rad=request.phi_rad, leader=request.leader)
    return ShapeChange(shape=request.shape, spacing_m=request.spacing_m,
                       duration_s=request.duration_s, root=request.root)


def formation_commands(
    planned: list[PlannedChange], start_s: float, stamp_ns: int,
    next_seq: Callable[[str], int],
) -> list[FormationCommand]:
    """The commands that carry out a validated plan from sim time ``start_s``;
    ``next_seq(robot_id)`` hands out each one's command sequence number."""
    return [
        FormationCommand(seq=next_seq(p.robot_id), stamp_ns=stamp_ns, robot_id=p.robot_id,
                         start_s=start_s, duration_s=p.duration_s, l_m=p.l_m,
                         phi_rad=p.phi_rad, leader=p.leader)
        for p in planned
    ]


def _alive_role(key: str) -> str | None:
    """The role (``robot``, ``recorder``, ``supervisor``) of a liveliness key
    ``formation/<fleet>/alive/<role>/<name>``, or None for any other key."""
    info = parse_key(key)
    return info.role if info is not None and info.kind == "alive" else None


def _resume_robot(key: str) -> str | None:
    """The robot id of a resume query's key ``formation/<fleet>/supervisor/resume/<id>``,
    or None for any other key."""
    info = parse_key(key)
    return info.name if info is not None and info.kind == "resume" else None


@dataclass
class _Knowledge:
    """What the supervisor knows of the fleet, updated by zenoh callbacks; every field is
    guarded by ``changed``'s lock."""

    alive: dict[str, set[str]] = field(default_factory=dict)
    last_seq: dict[str, int] = field(default_factory=dict)
    last_time_s: dict[str, float] = field(default_factory=dict)
    latest: dict[str, RobotState] = field(default_factory=dict)
    received_ns: dict[str, int] = field(default_factory=dict)
    leaders: dict[str, str | None] = field(default_factory=dict)
    targets: dict[str, tuple[float, float]] = field(default_factory=dict)
    """Per follower, the (l*, phi*) its reference ends at after every accepted change."""
    history: dict[str, list[FormationCommand]] = field(default_factory=dict)
    rejected: int = 0
    """Messages that reached the supervisor and did not validate."""
    recent: deque[tuple[float, FormationCommand]] = field(
        default_factory=lambda: deque(maxlen=_RECENT_COMMANDS))
    """The latest commands put, with the monotonic time of each put."""
    lost_link_at: float = 0.0
    """Monotonic time the router was last found gone."""
    lost: dict[str, int] = field(default_factory=dict)
    """Real time: per robot, the states it never received (gaps in ``seq``)."""
    answered: dict[int, set[str]] = field(default_factory=dict)
    """Lockstep: the robots that have published their state of each tick not yet done (a
    state sent again after a loss, or out of order, is counted once)."""
    first_open_tick: int = 0
    """Lockstep: every tick below this one is done; states of those are not counted."""
    leaving: dict[tuple[str, str], float] = field(default_factory=dict)
    """(role, name) of each member whose token went, with the instant (monotonic) after
    which it is gone unless its token came back (``Supervisor.confirm_departures``)."""
    reconnecting: set[tuple[str, str]] = field(default_factory=set)
    """Members given a lease to come back after the router came back (asked once more by
    name before they are declared gone: word of a return may not reach this session)."""
    away_since: dict[str, float] = field(default_factory=dict)
    """Per robot whose token went and has not come back, the monotonic time it went."""
    resend_to: dict[str, float] = field(default_factory=dict)
    """Per robot whose token came back, the monotonic time from which the commands put to
    it are to be put again (``Supervisor.confirm_departures`` does, outside the callback)."""
    returned: set[tuple[str, str]] = field(default_factory=set)
    """(role, name) of each member whose token came back since the link was last lost and
    has not gone again: its PUT may arrive before the fresh liveliness query is answered,
    so the query's silence about it is no sign of its loss."""
    linked: bool = True
    """Whether the supervisor's own session has its router (False from the moment zenoh
    reports the link gone until liveliness has been asked afresh after it came back)."""
    changed: threading.Condition = field(default_factory=threading.Condition)


class Supervisor:
    """Coordinates the robots of ``scenario`` on ``session`` as fleet ``fleet``.

    A context manager: its liveliness token, subscribers and queryables are undeclared
    on leaving the ``with`` block (the session itself is the caller's).
    """

    def __init__(
        self,
        scenario: Scenario,
        session: zenoh.Session,
        fleet: str,
        shutdown: ShutdownFlag,
        *,
        lockstep: bool = False,
        duration_s: float | None = None,
        wait_for_recorder: bool = False,
    ) -> None:
        self.scenario = scenario
        self.session = session
        self.fleet = fleet
        self.shutdown = shutdown
        self.lockstep = lockstep
        self.duration_s = scenario.duration_s if duration_s is None else duration_s
        self.ticks = tick_count(self.duration_s, scenario.control_rate_hz)
        self.robot_ids = [r.id for r in scenario.robots]
        self.wait_for_recorder = wait_for_recorder
        self.known = _Knowledge()
        self.specs = build_fleet(scenario)
        for r in scenario.robots:
            self.known.leaders[r.id] = r.leader
            if r.leader is not None:
                self.known.targets[r.id] = (r.l_m, math.radians(r.phi_deg))
        self.start_message: StartMessage | None = None
        self._lockstep_tick = 0
        self._reply_seq = 0
        self._status_seq = 0
        self._command_seq: dict[str, int] = {}
        self._pending = sorted(
            scenario.commands, key=lambda c: max(0.0, c.at_s - COMMAND_LEAD_S)
        )
        self._state_ring: zenoh.Subscriber[zenoh.handlers.Handler[zenoh.Sample]] | None = None
        with ExitStack() as stack:
            stack.enter_context(session.liveliness().declare_subscriber(
                alive_pattern(fleet), self._on_alive, history=True))
            stack.enter_context(session.declare_queryable(start_key(fleet), self._on_start_query))
            stack.enter_context(session.declare_queryable(request_key(fleet), self._on_request))
            stack.enter_context(session.declare_queryable(status_key(fleet), self._on_status))
            stack.enter_context(session.declare_queryable(resume_pattern(fleet), self._on_resume))
            # States arrive through a callback until the run starts; then the loop (the
            # real-time one wakes every 10 ms anyway, the lockstep clock polls every 2 ms)
            # takes them from a ring channel in batches, which spares a thread wake-up per
            # state. The callback subscription has a stack of its own to end it early.
            self._state_callback = stack.enter_context(ExitStack())
            self._state_callback.enter_context(
                session.declare_subscriber(state_pattern(fleet), self._on_state))
            stack.enter_context(session.liveliness().declare_token(
                alive_key(fleet, "supervisor", "supervisor")))
            self._declarations = stack.pop_all()

    def __enter__(self) -> Supervisor:
        return self

    def __exit__(self, *_exc: object) -> None:
        self._declarations.close()

    # -- callbacks -----------------------------------------------------------------------------

    def _has_router(self) -> bool:
        return has_router(self.session)

    def _on_alive(self, sample: zenoh.Sample) -> None:
        info = parse_key(str(sample.key_expr))
        role = _alive_role(str(sample.key_expr))
        if info is None or info.name is None or role is None:
            return
        with self.known.changed:
            members = self.known.alive.setdefault(role, set())
            if sample.kind == zenoh.SampleKind.PUT:
                if role == "robot" and info.name in self.known.latest and info.name not in members:
                    log.info("%s %s is back", role, info.name)
                members.add(info.name)
                self.known.leaving.pop((role, info.name), None)
                self.known.returned.add((role, info.name))
                self.known.reconnecting.discard((role, info.name))
                went = self.known.away_since.pop(info.name, None) if role == "robot" else None
                if went is not None:
                    # What was put to it while it was away went nowhere (a router holds no
                    # subscriber of a client that has not reconnected yet).
                    self.known.resend_to[info.name] = min(
                        went, self.known.resend_to.get(info.name, went))
            else:
                self.known.returned.discard((role, info.name))
                if role == "robot":
                    self.known.away_since.setdefault(info.name, time.monotonic())
                # Zenoh drops every token when this session loses its router, sometimes a
                # moment before the session says the router is gone: a token is only
                # gone once its grace is over with the router still there.
                self.known.leaving.setdefault((role, info.name),
                                              time.monotonic() + _GONE_GRACE_S)
                self._note_link()
            self.known.changed.notify_all()

    def _note_link(self) -> None:
        """Mark the link lost if the session has no router (lock held)."""
        if self.known.linked and not self._has_router():
            self.known.linked = False
            self.known.lost_link_at = time.monotonic()
            self.known.returned.clear()
            log.warning("lost the router; nobody is declared gone until it is back")

    def confirm_departures(self) -> None:
        """Declare gone every member whose token went and did not come back within its
        grace while the supervisor had its router (one given a lease after a router
        restart is asked for by name first)."""
        now = time.monotonic()
        ask: list[tuple[str, str]] = []
        with self.known.changed:
            self._note_link()
            if not self.known.linked:
                return
            for robot_id, went in self.known.resend_to.items():
                self._send_again_since(went - _RESEND_BEFORE_LOSS_S, robot_id)
            self.known.resend_to.clear()
            for (role, name), deadline in list(self.known.leaving.items()):
                if now < deadline:
                    continue
                del self.known.leaving[(role, name)]
                if (role, name) in self.known.reconnecting:
                    self.known.reconnecting.discard((role, name))
                    ask.append((role, name))
                else:
                    self._declare_gone(role, name)
        for role, name in ask:
            here = any(reply.ok is not None for reply in self.session.liveliness().get(
                alive_key(self.fleet, role, name), timeout=_LIVELINESS_QUERY_TIMEOUT_S))
            with self.known.changed:
                if here:
                    log.info("%s %s is back (asked by name)", role, name)
                elif self.known.linked:
                    self._declare_gone(role, name)

    def _declare_gone(self, role: str, name: str) -> None:
        """Take ``name`` off the alive members of ``role`` (lock held), saying why."""
        if name in self.known.alive.get(role, set()):
            self.known.alive[role].discard(name)
            if role == "robot" and self._reached_the_end(name):
                log.info("robot %s finished the run and left", name)
            else:
                log.warning("%s %s is gone", role, name)
            self.known.changed.notify_all()

    def _reached_the_end(self, robot_id: str) -> bool:
        """Whether ``robot_id`` published its state of the run's last tick (lock held): its
        token going then is a normal end, not a loss."""
        final_s = self.ticks / self.scenario.control_rate_hz
        return self.known.last_time_s.get(robot_id, -1.0) >= final_s - 1e-9

    def check_link(self) -> bool:
        """Whether the supervisor has its router; after the link came back, ask liveliness
        afresh first (tokens that went while it was away sent no word of it)."""
        if self.known.linked:
            return True
        if not self._has_router():
            return False
        alive: dict[str, set[str]] = {}
        for reply in self.session.liveliness().get(alive_pattern(self.fleet),
                                                   timeout=_LIVELINESS_QUERY_TIMEOUT_S):
            if reply.ok is None:
                continue
            info = parse_key(str(reply.ok.key_expr))
            role = _alive_role(str(reply.ok.key_expr))
            if info is not None and info.name is not None and role is not None:
                alive.setdefault(role, set()).add(info.name)
        if not self._has_router():
            return False  # lost again while asking: the answer may be partial
        with self.known.changed:
            # Whoever did not answer yet may still be reconnecting (each client does so
            # by itself, at its own pace): they have a lease's time to come back.
            # A token whose PUT came in while the query was on the wire is back too.
            self.known.leaving.clear()
            back_by = time.monotonic() + _RECONNECT_GRACE_S
            for role, members in self.known.alive.items():
                for name in members - alive.get(role, set()):
                    if (role, name) not in self.known.returned:
                        self.known.leaving[(role, name)] = back_by
                        self.known.reconnecting.add((role, name))
                        if role == "robot":
                            self.known.away_since.setdefault(name, self.known.lost_link_at)
                members.update(alive.get(role, set()))
            for name in alive.get("robot", set()):
                # Reachable now: what is put from here on reaches it, and what was put
                # before the loss was noticed is put again just below.
                self.known.away_since.pop(name, None)
            for role, names in alive.items():
                self.known.alive.setdefault(role, set()).update(names)
            self.known.linked = True
            self._send_again_since(self.known.lost_link_at - _RESEND_BEFORE_LOSS_S)
            self.known.changed.notify_all()
            robots = alive.get("robot", set()) | {
                name for role, name in self.known.returned if role == "robot"}
        log.info("router back: %d of %d robots answered at once", len(robots),
                 len(self.robot_ids))
        return True

    def _on_state(self, sample: zenoh.Sample) -> None:
        try:
            state = decode(RobotState, sample.payload.to_bytes())
        except MessageError as exc:
            with self.known.changed:
                self.known.rejected += 1
                count = self.known.rejected
            if count <= 10 or count % 1000 == 0:
                log.warning("ignored a state that does not validate (%d so far): %s", count, exc)
            return
        info = parse_key(str(sample.key_expr))
        if info is None or info.name != state.robot_id or state.robot_id not in self.specs:
            with self.known.changed:
                self.known.rejected += 1
            return
        with self.known.changed:
            # (A lockstep state sent again after a loss is older than what came since.)
            last = self.known.last_seq.get(state.robot_id, -1)
            if not self.lockstep and state.seq > last + 1:
                self.known.lost[state.robot_id] = (
                    self.known.lost.get(state.robot_id, 0) + state.seq - last - 1)
            if not self.lockstep or state.seq >= last:
                self.known.last_seq[state.robot_id] = state.seq
                self.known.last_time_s[state.robot_id] = state.sim_time_s
                self.known.latest[state.robot_id] = state
                self.known.received_ns[state.robot_id] = time.time_ns()
            if self.lockstep and state.seq >= self.known.first_open_tick:
                # In lockstep a state's seq is its tick: note the robots done with it,
                # and wake the clock only when the last one is.
                done = self.known.answered.setdefault(state.seq, set())
                done.add(state.robot_id)
                if len(done) >= len(self.robot_ids):
                    self.known.changed.notify_all()
            else:
                self.known.changed.notify_all()

    def _put(self, key: str, payload: bytes) -> None:
        """Everything the supervisor says matters and is rare (or, in lockstep, is the
        clock): block rather than drop when a queue is full."""
        self.session.put(key, payload, congestion_control=zenoh.CongestionControl.BLOCK)

    def _on_start_query(self, query: zenoh.Query) -> None:
        if self.start_message is not None:
            query.reply(start_key(self.fleet), self.start_message.model_dump_json().encode())

    def sim_time_s(self) -> float:
        """The fleet's sim time now: the wall time since the start, or the lockstep tick."""
        if self.start_message is None:
            return 0.0
        if self.lockstep:
            return self._lockstep_tick / self.scenario.control_rate_hz
        return max(0.0, (time.time_ns() - self.start_message.start_ns) / 1e9)

    def _fleet_view(self) -> FleetView:
        robots = {}
        for rid, spec in self.specs.items():
            state = self.known.latest.get(rid)
            robots[rid] = RobotView(
                robot_id=rid,
                leader=self.known.leaders[rid],
                wheel_radius_m=spec.geometry.wheel_radius_m,
                lookahead_m=spec.lookahead_m,
                max_wheel_speed_rad_s=spec.geometry.max_wheel_speed_rad_s,
                pose=None if state is None else (state.pose.x_m, state.pose.y_m,
                                                 state.pose.theta_rad),
                twist=None if state is None else (state.twist.v_mps, state.twist.omega_rad_s),
                target=self.known.targets.get(rid),
                schedule=None if state is None or state.reference is None
                else ReferenceSchedule.resumed(state.reference.sample(), state.sim_time_s, [
                    ReferenceChange(c.start_s, c.duration_s, c.l_m, c.phi_rad)
                    for c in self.known.history.get(rid, [])]),
            )
        return FleetView(robots, self.scenario.effective_min_separation_m())

    def _next_command_seq(self, robot_id: str) -> int:
        seq = self._command_seq.get(robot_id, 0)
        self._command_seq[robot_id] = seq + 1
        return seq

    def _send(self, commands: list[FormationCommand]) -> None:
        """Publish accepted commands and remember them (for status, resume and validation);
        the caller holds ``known.changed``'s lock."""
        for cmd in commands:
            self._put(command_key(self.fleet, cmd.robot_id), cmd.model_dump_json().encode())
            self.known.recent.append((time.monotonic(), cmd))
            self.known.history.setdefault(cmd.robot_id, []).append(cmd)
            if cmd.leader is not None:
                self.known.leaders[cmd.robot_id] = cmd.leader
            old = self.known.targets.get(cmd.robot_id, (0.0, 0.0))
            self.known.targets[cmd.robot_id] = (
                cmd.l_m if cmd.l_m is not None else old[0],
                cmd.phi_rad if cmd.phi_rad is not None else old[1],
            )
            log.info("sent %s", cmd.model_dump_json())

    def _send_again_since(self, since: float, robot_id: str | None = None) -> None:
        """Put again every command put since monotonic time ``since`` (to ``robot_id``
        only, when given; the lock held): a put in the moment before the session noticed
        its router gone, or while a robot was away, went nowhere, and a robot takes a
        command it has already taken once (``robots.node.robot``)."""
        again = [cmd for at, cmd in self.known.recent
                 if at >= since and robot_id in (None, cmd.robot_id)]
        for cmd in again:
            self._put(command_key(self.fleet, cmd.robot_id), cmd.model_dump_json().encode())
        if not again:
            return
        plural = "" if len(again) == 1 else "s"
        if robot_id is None:
            log.info("sent again the %d command%s put in the %g s before the router was "
                     "lost", len(again), plural, _RESEND_BEFORE_LOSS_S)
        else:
            log.info("sent %s again the %d command%s put since it went away", robot_id,
                     len(again), plural)

    def _on_request(self, query: zenoh.Query) -> None:
        raw = b"" if query.payload is None else query.payload.to_bytes()
        now_ns = time.time_ns()
        with self.known.changed:
            self._reply_seq += 1
            try:
                envelope = decode(RequestEnvelope, raw)
            except MessageError as exc:
                reply = CommandReply(seq=self._reply_seq, stamp_ns=now_ns, accepted=False,
                                     reason=f"malformed request: {exc}",
                                     raw_request=raw[:2000].decode("utf-8", "replace"))
            else:
                reply = self._answer(envelope, now_ns)
            data = reply.model_dump_json().encode()
            self._put(replies_key(self.fleet), data)
        query.reply(request_key(self.fleet), data)
        log.info("request %s: %s", "accepted" if reply.accepted else "rejected",
                 reply.reason or reply.start_s)

    def _answer(self, envelope: RequestEnvelope, now_ns: int) -> CommandReply:
        # Start on a tick a little ahead, so that every follower has the command in time
        # and all begin together.
        rate = self.scenario.control_rate_hz
        start_s = math.ceil((self.sim_time_s() + COMMAND_LEAD_S) * rate - 1e-9) / rate
        try:
            planned = plan_request(self._fleet_view(), requested_change(envelope.request),
                                   start_s=start_s)
        except RequestRejectedError as exc:
            return CommandReply(seq=self._reply_seq, stamp_ns=now_ns, accepted=False,
                                reason=str(exc), request=envelope.request)
        commands = formation_commands(planned, start_s, now_ns, self._next_command_seq)
        self._send(commands)
        return CommandReply(seq=self._reply_seq, stamp_ns=now_ns, accepted=True,
                            start_s=start_s, request=envelope.request, commands=commands)

    def status(self) -> FleetStatus:
        now = time.time_ns()
        with self.known.changed:
            alive = self.known.alive.get("robot", set())
            robots = []
            for rid in self.robot_ids:
                st = self.known.latest.get(rid)
                err = None if st is None or st.error is None else math.hypot(st.error.ex_m,
                                                                            st.error.ey_m)
                robots.append(RobotStatus(
                    robot_id=rid, alive=rid in alive,
                    mode=None if st is None else st.mode,
                    leader=self.known.leaders[rid],
                    sim_time_s=None if st is None else st.sim_time_s,
                    reference=None if st is None else st.reference,
                    position_error_m=err,
                    rejected_messages=0 if st is None else st.rejected_messages,
                    age_s=None if st is None else (now - self.known.received_ns[rid]) / 1e9,
                    lost_states=self.known.lost.get(rid, 0),
                    host=self.scenario.host_of(rid),
                ))
            self._status_seq += 1
            return FleetStatus(seq=self._status_seq, stamp_ns=now, fleet=self.fleet,
                               started=self.start_message is not None, lockstep=self.lockstep,
                               sim_time_s=self.sim_time_s(), robots=robots,
                               supervisor_rejected=self.known.rejected)

    def _on_status(self, query: zenoh.Query) -> None:
        query.reply(status_key(self.fleet), self.status().model_dump_json().encode())

    def _on_resume(self, query: zenoh.Query) -> None:
        robot_id = _resume_robot(str(query.key_expr))
        if robot_id is None or robot_id not in self.specs:
            return
        with self.known.changed:
            info = ResumeInfo(
                seq=0, stamp_ns=time.time_ns(), last_state=self.known.latest.get(robot_id),
                commands=list(self.known.history.get(robot_id, [])),
                leader=self.known.leaders[robot_id],
            )
        query.reply(str(query.key_expr), info.model_dump_json().encode())

    # -- the run ---------------------------------------------------------------------------------

    def _missing(self) -> list[str]:
        robots = self.known.alive.get("robot", set())
        missing = [r for r in self.robot_ids if r not in robots]
        if self.wait_for_recorder:
            # One recorder of any name, or with a recorder per host, each host's own.
            recorders = self.known.alive.get("recorder", set())
            if self.scenario.record == "per-host":
                missing += [f"({name})" for name in recorder_names(self.scenario)
                            if name not in recorders]
            elif not recorders:
                missing.append("(recorder)")
        return missing

    def wait_for_fleet(self, timeout_s: float) -> list[str]:
        """Wait until every robot (and the recorder, or each host's, if asked) is alive;
        returns who is still missing when ``timeout_s`` runs out or shutdown is
        requested."""
        deadline = time.monotonic() + timeout_s
        with self.known.changed:
            while (missing := self._missing()) and time.monotonic() < deadline:
                if self.shutdown.requested:
                    break
                self.known.changed.wait(0.05)
                self.confirm_departures()
        return missing

    def _send_due_commands(self, t_s: float) -> None:
        """Send the scenario's scheduled changes that are due ``COMMAND_LEAD_S`` ahead."""
        while self._pending and max(0.0, self._pending[0].at_s - COMMAND_LEAD_S) <= t_s:
            c = self._pending.pop(0)
            with self.known.changed:
                cmd = FormationCommand(
                    seq=self._next_command_seq(c.robot), stamp_ns=time.time_ns(),
                    robot_id=c.robot, start_s=c.at_s, duration_s=c.duration_s, l_m=c.l_m,
                    phi_rad=None if c.phi_deg is None else math.radians(c.phi_deg),
                )
                self._send([cmd])

    def begin(self) -> StartMessage:
        """Publish the scenario and the common start instant."""
        self._put(
            scenario_key(self.fleet),
            ScenarioMessage(seq=0, stamp_ns=time.time_ns(), fleet=self.fleet,
                            scenario=self.scenario).model_dump_json().encode(),
        )
        now = time.time_ns()
        delay = 0 if self.lockstep else round(START_DELAY_S * 1e9)
        self.start_message = StartMessage(seq=0, stamp_ns=now, start_ns=now + delay,
                                          lockstep=self.lockstep, duration_s=self.duration_s)
        self._put(start_key(self.fleet), self.start_message.model_dump_json().encode())
        return self.start_message

    def _pull_states(self) -> None:
        """From now on, take states from a ring channel (declared before the callback
        subscription goes, so none is missed)."""
        self._state_ring = self._declarations.enter_context(self.session.declare_subscriber(
            state_pattern(self.fleet), zenoh.handlers.RingChannel(_STATE_RING_CAPACITY)))
        self._state_callback.close()

    def _drain_states(self) -> None:
        if self._state_ring is not None:
            while (sample := self._state_ring.try_recv()) is not None:
                self._on_state(sample)

    def _wait_for_link(self) -> float:
        """Without a router nothing sent would arrive and nobody can be judged gone: wait
        until it is back (or shutdown is asked); the seconds waited."""
        away_from = time.monotonic()
        while not self.shutdown.wait(0.01) and not self.check_link():
            pass
        return time.monotonic() - away_from

    def run_realtime(self) -> int:
        assert self.start_message is not None
        final_s = self.ticks / self.scenario.control_rate_hz
        deadline = time.monotonic() + START_DELAY_S + self.duration_s + 5.0
        self._pull_states()
        while not self.shutdown.requested:
            self._drain_states()
            self.confirm_departures()
            if not self.check_link():
                deadline += self._wait_for_link()  # the run's deadline moves on by it
                continue
            t_s = (time.time_ns() - self.start_message.start_ns) / 1e9
            self._send_due_commands(t_s)
            with self.known.changed:
                alive = self.known.alive.get("robot", set())
                # A robot that died counts as done (the launcher decides whether that
                # stops the run); once alive again it has to reach the end like the rest.
                done = all(self.known.last_time_s.get(r, -1.0) >= final_s - 1e-9
                           or (r not in alive and t_s > final_s) for r in self.robot_ids)
                gone = not alive
            if done:
                return 0
            if gone and t_s > 0.0:
                log.error("every robot is gone before the end of the run")
                return 1
            if time.monotonic() > deadline:
                log.error("the run did not finish in time")
                return 1
            self.shutdown.wait(0.01)
        return 0

    def lockstep_window(self) -> int:
        """Ticks the clock may run ahead of the slowest robot. Robots still step in order,
        each from its leader's state of the same tick, so the result is the same; the
        window only hides the round trips. It stays below the command lead, so a change
        sent on time still reaches every robot before its start tick."""
        lead_ticks = int(COMMAND_LEAD_S * self.scenario.control_rate_hz)
        return max(1, min(LOCKSTEP_WINDOW_TICKS, lead_ticks - 1))

    def run_lockstep(self) -> int:
        """Hand out ticks as the fleet answers them: every tick up to ``done + window`` may
        go once every robot has answered tick ``done``, in batches of
        ``lockstep_batch(window)`` ticks per tick message (a tick message is the word for
        every tick up to it, so each robot hears from the clock once a batch, not once a
        tick)."""
        window = self.lockstep_window()
        batch = lockstep_batch(window)
        everyone = len(self.robot_ids)
        tick_s = 1.0 / self.scenario.control_rate_hz
        latest: bytes | None = None  # the last tick message sent
        released = -1  # the last tick handed out
        sent = 0  # tick messages so far (their seq)
        self._pull_states()
        for done in range(-1, self.ticks + 1):
            if done >= 0 and not self._await_tick(done, everyone, latest):
                return 0 if self.shutdown.requested else 1
            upto = lockstep_release(done, released, self.ticks, window, batch)
            if upto is None:
                continue
            self._send_due_commands(upto * tick_s)
            self._lockstep_tick = upto
            latest = TickMessage(seq=sent, stamp_ns=time.time_ns(),
                                 tick=upto).model_dump_json().encode()
            sent += 1
            self._put(tick_key(self.fleet), latest)
            released = upto
        return 0

    def _await_tick(self, done: int, everyone: int, latest: bytes | None) -> bool:
        """Wait until every robot answered tick ``done``, taking states from the ring as
        they come; False on shutdown or when one did not within
        ``LOCKSTEP_TICK_TIMEOUT_S`` with the router there. While the router is gone the
        clock waits; after ``LOCKSTEP_RESEND_S`` without an answer it sends its latest
        tick again (a tick is the word for every tick up to it)."""
        deadline = time.monotonic() + LOCKSTEP_TICK_TIMEOUT_S
        resend_at = time.monotonic() + LOCKSTEP_RESEND_S
        check_at = time.monotonic() + _LOCKSTEP_CHECK_S
        while True:
            self._drain_states()
            with self.known.changed:
                if len(self.known.answered.get(done, ())) >= everyone:
                    self.known.answered.pop(done, None)
                    self.known.first_open_tick = done + 1
                    return True
            # Polling the ring wakes this thread far fewer times than a callback per
            # state would (every robot answers every tick); the window of ticks handed
            # out ahead hides the poll's delay.
            if self.shutdown.wait(_LOCKSTEP_POLL_S):
                return False
            if time.monotonic() < check_at:
                continue
            check_at = time.monotonic() + _LOCKSTEP_CHECK_S
            self.confirm_departures()
            if not self.check_link():
                deadline += self._wait_for_link()
                resend_at = time.monotonic()
                continue
            now = time.monotonic()
            if now > deadline:
                with self.known.changed:
                    late = [r for r in self.robot_ids
                            if r not in self.known.answered.get(done, set())]
                log.error("lockstep tick %d: no state from %s", done, ", ".join(late))
                return False
            if latest is not None and now >= resend_at:
                self._put(tick_key(self.fleet), latest)
                resend_at = now + LOCKSTEP_RESEND_S


def lockstep_batch(window: int) -> int:
    """Ticks handed out by one tick message when the clock may run ``window`` ticks ahead
    of the slowest robot: half the window, so robots never wait for the clock while
    they have ticks in hand."""
    return max(1, window // 2)


def lockstep_release(done: int, released: int, ticks: int, window: int, batch: int
                     ) -> int | None:
    """The tick to hand out once every robot has answered tick ``done`` (-1: none yet),
    ticks up to ``released`` having been handed out (-1: none): ``done + window`` (at
    most the last tick, ``ticks``) when that is at least ``batch`` past ``released`` or is
    the last tick; None when it is not yet worth a message."""
    upto = min(ticks, done + window)
    if upto <= released:
        return None
    return upto if upto - released >= batch or upto == ticks else None


def run_supervisor(
    scenario: Scenario,
    *,
    connect: str,
    fleet: str,
    lockstep: bool = False,
    duration_s: float | None = None,
    wait_for_recorder: bool = False,
    startup_timeout_s: float | None = None,
    zenoh_config: Path | None = None,
) -> int:
    """Wait for the fleet (``startup_timeout_s``, default the scenario's), start it, run it
    to the end; returns an exit code."""
    shutdown = ShutdownFlag()
    timeout_s = scenario.startup_timeout_s if startup_timeout_s is None else startup_timeout_s
    with ExitStack() as stack:
        session = stack.enter_context(open_session(
            client_config(connect, extra_config=zenoh_config), shutdown,
            settle_on=settle_key(fleet)))
        sup = stack.enter_context(Supervisor(
            scenario, session, fleet, shutdown, lockstep=lockstep, duration_s=duration_s,
            wait_for_recorder=wait_for_recorder))
        missing = sup.wait_for_fleet(timeout_s)
        if shutdown.requested:
            return 0
        if missing:
            why = missing_reason(scenario, missing, lockstep=lockstep)
            for line in missing_by_host(scenario, missing):
                log.log(logging.ERROR if why else logging.WARNING, "%s", line)
            if why is not None:
                log.error("not alive after %g s: %s; %s", timeout_s, ", ".join(missing), why)
                return 1
            log.warning("not alive after %g s: %s; going on without them (on_failure = "
                        "\"continue\")", timeout_s, ", ".join(missing))
        start = sup.begin()
        log.info("fleet %s started (%s), start instant %d", fleet,
                 "lockstep" if lockstep else "real time", start.start_ns)
        return sup.run_lockstep() if lockstep else sup.run_realtime()


def missing_by_host(scenario: Scenario, missing: list[str]) -> list[str]:
    """A line for each host some of whose robots are in ``missing`` (robot ids), naming
    them; none for a fleet without ``[[hosts]]``."""
    lines = []
    for host in scenario.host_names():
        here = [rid for rid in scenario.robots_on(host) if rid in missing]
        if here:
            lines.append(f"host {host!r} did not come up: robot"
                         f"{'s' if len(here) > 1 else ''} {', '.join(here)} not alive")
    return lines


def missing_reason(scenario: Scenario, missing: list[str], *, lockstep: bool) -> str | None:
    """Why the run cannot start with ``missing`` (robot ids, ``(recorder)``) not alive, or
    None when it goes on without them: ``on_failure = "continue"``, a real-time run, the
    recorder there and at least one robot alive."""
    if scenario.on_failure != "continue":
        return "the run ends (on_failure = \"continue\" would go on without them)"
    if "(recorder)" in missing:
        return "the run cannot go on without its recorder"
    if lockstep:
        return "a lockstep run cannot go on without every robot"
    if len(missing) >= len(scenario.robots):
        return "no robot is alive"
    return None
