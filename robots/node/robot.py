"""One robot on a zenoh session: its declarations, its state between ticks, and the tick.

Both runtimes (``robots.node.realtime``, ``robots.node.lockstep``) drive a ``RobotNode``
the same way at each tick: ``apply_commands(t_s)``, then ``publish(t_s, leader, ...)``
with the leader state they chose, then ``coast(dt_s)``. They differ only in when a tick
happens and which leader state it uses.
"""

from __future__ import annotations

import logging
import math
from collections import deque
from collections.abc import Iterator
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass
from types import TracebackType

import zenoh

from bus.impairment import LinkImpairment
from bus.keys import alive_key, command_key, resume_key, start_key, state_key, tick_key
from bus.messages import (
    FormationCommand,
    MessageError,
    ResumeInfo,
    RobotState,
    StartMessage,
    decode,
    encode_state,
    stamp_encoded_state,
)
from bus.session import ShutdownFlag
from robots.decision import Pose, decide
from robots.fleet import RobotSpec, build_fleet, initial_reference, tick_phases
from robots.node.clock import RobotClock
from robots.node.feeds import LeaderFeeds
from robots.node.inbox import Inbox
from robots.plant import step_pose
from robots.reference import ReferenceChange, ReferenceSchedule
from robots.rules import (
    RECEIPT_WHEEL_MARGIN,
    ScheduledChange,
    reference_after_switch,
    wheel_speed_needed_rad_s,
    wheel_speed_of_rad_s,
    why_too_fast,
)
from robots.scenario import LOCKSTEP_WINDOW_TICKS, Scenario

__all__ = ["STATE_PRIORITY", "WAIT_SLICE_S", "RobotNode"]

log = logging.getLogger("formation.robot")

COMMANDS_REMEMBERED = 256
"""How many of its latest commands a robot knows again when they are sent twice."""

WAIT_SLICE_S = 0.05
"""Longest uninterrupted wait, so a shutdown request is seen within this time."""
STATE_PRIORITY = zenoh.Priority.INTERACTIVE_HIGH
"""Zenoh priority of a robot's states: above the default, below real time."""
_START_QUERY_TIMEOUT_S = 0.2
_RESUME_TIMEOUT_S = 2.0


@dataclass(frozen=True)
class _LeaderSwitch:
    leader: str
    change: ReferenceChange


def _scheduled_changes(scenario: Scenario, robot_id: str) -> frozenset[ScheduledChange]:
    """``robot_id``'s scheduled changes as the supervisor's commands carry them."""
    return frozenset((c.at_s, c.duration_s, c.l_m,
                      None if c.phi_deg is None else math.radians(c.phi_deg))
                     for c in scenario.commands if c.robot == robot_id)


class RobotNode:
    """Robot ``robot_id`` of ``scenario`` on ``session``, in fleet ``fleet``.

    A context manager: the subscriptions and the liveliness token are declared on
    construction and undeclared on leaving it (or by ``close``); the state publisher
    lives in ``publishing``. ``pose`` is ``(x_m, y_m, theta_rad)``; ``twist`` =
    ``(v_mps, omega_rad_s)`` is the command of the last published state.
    """

    def __init__(
        self,
        scenario: Scenario,
        robot_id: str,
        session: zenoh.Session,
        fleet: str,
        shutdown: ShutdownFlag,
    ) -> None:
        specs = build_fleet(scenario)
        if robot_id not in specs:
            raise KeyError(robot_id)
        self.spec: RobotSpec = specs[robot_id]
        self.phase = tick_phases(specs)[robot_id]
        """This robot's real-time tick offset, a fraction of the period (``tick_phases``)."""
        self.scenario = scenario
        self.session = session
        self.fleet = fleet
        self.shutdown = shutdown
        net = scenario.network
        self.clock = RobotClock(robot_id)
        """This robot's wall clock (offset only in tests, ``robots.node.clock``)."""
        self.inbox = Inbox(robot_id, scenario.effective_min_separation_m(),
                           LinkImpairment.seeded(net.delay_ms, net.jitter_ms, net.loss,
                                                 net.seed, robot_id),
                           round(scenario.effective_leader_timeout_s() * 1e9), self.clock,
                           _scheduled_changes(scenario, robot_id))
        p = self.spec.initial_pose
        self.pose: Pose = (float(p[0]), float(p[1]), float(p[2]))
        self.twist = (0.0, 0.0)
        self.seq = 0
        self._recent: deque[bytes] = deque(maxlen=LOCKSTEP_WINDOW_TICKS + 1)
        """The last states published, encoded (lockstep sends them again when asked)."""
        self._commands_seen: deque[tuple[int, int]] = deque(maxlen=COMMANDS_REMEMBERED)
        """(seq, stamp_ns) of the latest commands taken: one sent again (the supervisor
        repeats those it put just before it found its router gone) is taken once."""
        self.leader_id = self.spec.leader_id
        # Scheduled changes come from the supervisor as commands, not from the file.
        self.reference: ReferenceSchedule | None = None
        if self.leader_id is not None:
            self.reference = initial_reference(scenario.robot_by_id(robot_id))
        self._switches: list[_LeaderSwitch] = []
        self._publisher: zenoh.Publisher | None = None
        with ExitStack() as stack:
            for key, callback in ((start_key(fleet), self.inbox.on_start),
                                  (tick_key(fleet), self.inbox.on_tick),
                                  (command_key(fleet, robot_id), self.inbox.on_command)):
                stack.enter_context(session.declare_subscriber(key, callback))
            stack.enter_context(session.liveliness().declare_subscriber(
                alive_key(fleet, "supervisor", "supervisor"), self.inbox.on_supervisor,
                history=True))
            self.feeds = stack.enter_context(LeaderFeeds(session, fleet, self.inbox.on_leader))
            if self.leader_id is not None:
                self.feeds.follow(self.leader_id)
            # Declared last, once the robot hears everything it needs; undeclared last too
            # (``close``), so the token goes only as the process is about to end.
            self._token = session.liveliness().declare_token(alive_key(fleet, "robot", robot_id))
            self._declarations = stack.pop_all()
        self._mode: str | None = None
        log.info("robot %s of fleet %s is up (%s); waiting for the start", robot_id, fleet,
                 f"follows {self.leader_id}" if self.leader_id else "leads")

    def __enter__(self) -> RobotNode:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    def close(self) -> None:
        """Undeclare the leader feeds and the subscriptions, then the token: the launcher
        takes a token gone while the process still runs for a hang, so it goes last."""
        try:
            self._declarations.close()
        finally:
            self._token.undeclare()

    @contextmanager
    def publishing(self, *, lockstep: bool) -> Iterator[None]:
        """Declare the state publisher for the run, and undeclare it when the run is over."""
        # Lockstep states are the clock's answers and must never be dropped; a real-time
        # robot must never stall on a slow consumer, so it drops instead (after zenoh's
        # short wait) and the recording shows the gap.
        congestion = (zenoh.CongestionControl.BLOCK if lockstep
                      else zenoh.CongestionControl.DROP)
        # Above zenoh's default priority (DATA): the router queues each priority apart,
        # so a flood put at the default on this key (a stranger without --secure) waits
        # behind the fleet's own states instead of pushing them out.
        with self.session.declare_publisher(state_key(self.fleet, self.spec.robot_id),
                                            congestion_control=congestion,
                                            priority=STATE_PRIORITY) as publisher:
            self._publisher = publisher
            try:
                yield
            finally:
                self._publisher = None

    # -- the start ---------------------------------------------------------------------------

    def wait_start(self) -> StartMessage | None:
        """The run's start message, or None if shutdown came first. A robot that joins
        after the start asks the supervisor for it."""
        while not self.shutdown.requested:
            if self.inbox.started.wait(WAIT_SLICE_S):
                start = self.inbox.start
                if start is not None:
                    log.info("start received: %s, %g s", "lockstep" if start.lockstep
                             else "real time", start.duration_s)
                return start
            for reply in self.session.get(start_key(self.fleet), timeout=_START_QUERY_TIMEOUT_S):
                if reply.ok is not None and self.inbox.start is None:
                    self.inbox.on_start(reply.ok)
        return None

    def resume(self) -> None:
        """Rejoin a running fleet where this robot's last published state left off."""
        info = self._ask_resume()
        if info is None:
            log.warning("no resume information from the supervisor; starting afresh")
            return
        rebuilt = False  # the reference, from the last state and the commands so far
        if info.last_state is not None:
            p = info.last_state.pose
            self.pose = (p.x_m, p.y_m, p.theta_rad)
            self.seq = info.last_state.seq + 1
            ref = info.last_state.reference
            if ref is not None and self.reference is not None:
                rebuilt = True
                self.reference = ReferenceSchedule.resumed(
                    ref.sample(), info.last_state.sim_time_s,
                    [ReferenceChange(c.start_s, c.duration_s, c.l_m, c.phi_rad)
                     for c in info.commands])
        since = -math.inf if info.last_state is None else info.last_state.sim_time_s
        if info.leader is not None and info.leader != self.leader_id:
            self.leader_id = info.leader
            self.feeds.follow(info.leader)
            self._unfollow_others()
        self._commands_seen.extend((c.seq, c.stamp_ns) for c in info.commands)
        for cmd in [] if rebuilt else info.commands:
            if cmd.start_s + cmd.duration_s > since:
                self._apply(cmd.model_copy(update={"leader": None}))
        log.info("resumed at seq %d from pose %s", self.seq, list(self.pose))

    def _ask_resume(self) -> ResumeInfo | None:
        info: ResumeInfo | None = None
        replies = self.session.get(resume_key(self.fleet, self.spec.robot_id),
                                   timeout=_RESUME_TIMEOUT_S)
        for reply in replies:
            if reply.ok is not None:
                try:
                    info = decode(ResumeInfo, reply.ok.payload.to_bytes())
                except MessageError as exc:
                    log.warning("ignored a resume reply that does not validate: %s", exc)
        return info

    # -- commands and leader switches --------------------------------------------------------

    def apply_commands(self, t_s: float) -> None:
        """Apply the commands received since the last tick, and the leader switches due by
        sim time ``t_s``."""
        for cmd in self.inbox.waiting_commands():
            if (cmd.seq, cmd.stamp_ns) in self._commands_seen:
                continue  # sent again after a router's loss: taken (or refused) already
            self._commands_seen.append((cmd.seq, cmd.stamp_ns))
            if (why := self._why_too_fast(cmd)) is not None:
                self.inbox.reject("command", why)
                continue
            self._apply(cmd)
        while self._switches and self._switches[0].change.t0_s <= t_s:
            if not self._switch_leader(self._switches[0], t_s):
                break  # no state from the new leader yet: keep the old one a little longer
            self._switches.pop(0)
            self._unfollow_others()

    def _why_too_fast(self, cmd: FormationCommand) -> str | None:
        """Why ``cmd``'s blend would need more than this robot's wheels can turn, judged as
        the supervisor does (``robots.rules.wheel_speed_needed_rad_s``) on this robot's
        reference and its leader's newest twist (none yet, or lockstep: the blend alone).
        A command the supervisor sent passes; one put on the key by anyone else must pass
        too. A leader switch's blend starts from where the robot will be, so it is judged
        when it happens (``_switch_leader``)."""
        if self.reference is None or (cmd.leader is not None and cmd.leader != self.leader_id):
            return None
        leader = None if self.leader_id is None else self.inbox.newest(self.leader_id)
        twist = (0.0, 0.0) if leader is None else (leader.twist.v_mps, leader.twist.omega_rad_s)
        geometry = self.spec.geometry
        need = wheel_speed_needed_rad_s(
            self.reference.at(cmd.start_s),
            ReferenceChange(cmd.start_s, cmd.duration_s, cmd.l_m, cmd.phi_rad),
            twist, geometry.wheel_radius_m)
        return why_too_fast(need, geometry.max_wheel_speed_rad_s, RECEIPT_WHEEL_MARGIN)

    def _apply(self, cmd: FormationCommand) -> None:
        if self.reference is None:
            self.inbox.reject("command", "this robot has no leader")
            return
        change = ReferenceChange(cmd.start_s, cmd.duration_s, cmd.l_m, cmd.phi_rad)
        if cmd.leader is not None and cmd.leader != self.leader_id:
            self.feeds.follow(cmd.leader)
            self._switches.append(_LeaderSwitch(cmd.leader, change))
            self._switches.sort(key=lambda s: s.change.t0_s)
        else:
            self.reference = self.reference.with_change(change)

    def _switch_leader(self, switch: _LeaderSwitch, t_s: float) -> bool:
        """Take the new leader (``robots.rules.reference_after_switch``) unless the blend
        from where the robot is would need more than its wheels can turn (then the switch
        is refused and counted, and the robot keeps its leader); False while there is no
        state of it yet."""
        state = self.inbox.newest(switch.leader)
        if state is None or self.reference is None:
            return False
        reference = reference_after_switch(self.pose, state.leader_sample(),
                                           self.spec.lookahead_m, self.reference,
                                           switch.change, t_s, twist=self.twist)
        geometry = self.spec.geometry
        need = wheel_speed_of_rad_s(reference.at(t_s), t_s,
                                    (state.twist.v_mps, state.twist.omega_rad_s),
                                    geometry.wheel_radius_m)
        if (why := why_too_fast(need, geometry.max_wheel_speed_rad_s,
                                RECEIPT_WHEEL_MARGIN)) is not None:
            self.inbox.reject("command", f"the switch to leader {switch.leader!r}: {why}")
            return True  # done with: the robot keeps its leader and its reference
        self.reference = reference
        log.info("now following %s (was %s)", switch.leader, self.leader_id)
        self.leader_id = switch.leader
        return True

    def _unfollow_others(self) -> None:
        keep = {s.leader for s in self._switches}
        if self.leader_id is not None:
            keep.add(self.leader_id)
        for robot_id in self.feeds.keep_only(keep):
            self.inbox.forget(robot_id)

    # -- the tick ----------------------------------------------------------------------------

    def publish(self, t_s: float, leader: RobotState | None, *, fresh: bool, predict: bool
                ) -> None:
        """Decide at sim time ``t_s`` from ``leader`` (fresh or not, predicted to ``t_s``
        or not) and publish the state; ``twist`` becomes the decided command."""
        decision = decide(
            self.spec, self.pose, t_s, reference=self.reference,
            leader=None if leader is None else leader.leader_sample(),
            predict=predict, leader_fresh=fresh,
        )
        if self._publisher is None:
            raise RuntimeError("RobotNode.publish outside RobotNode.publishing")
        # The layout checked value by value, no model built (byte for byte what
        # RobotState.model_dump_json writes); serialised first and stamped last, so the
        # stamp is the instant the message leaves.
        data = stamp_encoded_state(
            encode_state(self.spec.robot_id, self.seq, 0, t_s, self.pose, decision,
                         self.inbox.rejected), self.clock.now_ns())
        self._publisher.put(data)
        self._recent.append(data)
        if decision.mode != self._mode:
            log.info("%s at sim time %.2f s (seq %d): mode %s", "first tick" if self._mode is None
                     else "mode change", t_s, self.seq, decision.mode)
            self._mode = decision.mode
        self.seq += 1
        self.twist = (decision.v_mps, decision.omega_rad_s)

    def republish_recent(self) -> None:
        """Lockstep: send the last ``LOCKSTEP_WINDOW_TICKS`` states again, as they were
        (the clock asks for them when it heard nothing for a while: a router restart may
        have lost them); whoever has them already keeps the first copy."""
        if self._publisher is None:
            return
        log.info("the clock asked again: sending the last %d states again", len(self._recent))
        for data in self._recent:
            self._publisher.put(data)

    def coast(self, dt_s: float) -> None:
        """Carry the pose ``dt_s`` on with the command held (``twist``), as the wheels do."""
        self.pose = step_pose(self.pose, self.twist[0], self.twist[1], dt_s)
