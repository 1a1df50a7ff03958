"""The robot process: one robot's plant and controller around a zenoh session.

It publishes its state every control tick on ``formation/<fleet>/robot/<id>/state``;
a follower subscribes to its leader's state and to its own command key. Real-time mode
ticks against the wall clock from the supervisor's common start instant, each robot at
its own phase of the period (``robots.fleet.tick_phases``); lockstep mode
steps once per supervisor tick, from the leader's state of that same tick. A robot that
joins a running fleet (a restart) asks the supervisor for its last published state and
the commands sent to it, and carries on from there.
"""

from __future__ import annotations

import logging
import math
import queue
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import zenoh

from bus.impairment import DelayLine, LinkImpairment
from bus.keys import (
    alive_key,
    command_key,
    resume_key,
    settle_key,
    start_key,
    state_key,
    tick_key,
)
from bus.messages import (
    FormationCommand,
    MessageError,
    ResumeInfo,
    RobotState,
    StartMessage,
    TickMessage,
    decode,
    make_state,
    stamp_encoded_state,
)
from bus.session import ShutdownFlag, client_config, open_session
from robots.decision import Pose, decide, leader_pose_at
from robots.fleet import RobotSpec, build_fleet, tick_phases
from robots.plant import step_pose
from robots.reference import (
    FormationReference,
    ReferenceChange,
    ReferenceSchedule,
    relative_motion,
)
from robots.scenario import Scenario

__all__ = ["RobotNode", "run_robot"]

log = logging.getLogger("formation.robot")

_WAIT_SLICE_S = 0.05
"""Longest uninterrupted wait, so a shutdown request is seen within this time."""
_RESUME_TIMEOUT_S = 2.0
_FUTURE_TOLERANCE_NS = 1_000_000_000
"""Clock skew tolerated between machines before a leader state counts as from the future."""
_MAX_TICKS = 10_000
MAX_CATCH_UP_TICKS = 10
"""A real-time robot more ticks behind than this skips ahead instead of bursting."""
_LEADER_RING = 32
"""Real time: leader states a robot keeps between two ticks (the oldest go first)."""


@dataclass
class _Inbox:
    """What the zenoh callbacks hand to the control loop (callbacks never block); guarded
    by ``changed``'s lock where a field is written by a callback and read by the loop."""

    latest: dict[str, RobotState] = field(default_factory=dict)
    """Newest state of each robot this one subscribes to (its leader, a future leader)."""
    received_ns: dict[str, int] = field(default_factory=dict)
    by_seq: dict[tuple[str, int], RobotState] = field(default_factory=dict)
    """Lockstep: states of the leaders by (robot id, seq)."""
    commands: queue.SimpleQueue[FormationCommand] = field(default_factory=queue.SimpleQueue)
    ticks: queue.SimpleQueue[int] = field(default_factory=queue.SimpleQueue)
    start: StartMessage | None = None
    started: threading.Event = field(default_factory=threading.Event)
    changed: threading.Condition = field(default_factory=threading.Condition)
    rejected: int = 0
    delayed: DelayLine[RobotState] = field(default_factory=DelayLine)
    dropped: int = 0


@dataclass(frozen=True)
class _LeaderSwitch:
    leader: str
    change: ReferenceChange


class RobotNode:
    """One robot of ``scenario`` on ``session``; ``run()`` returns when the run is over."""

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
        self._phase = tick_phases(specs)[robot_id]
        self.scenario = scenario
        self.session = session
        self.fleet = fleet
        self.shutdown = shutdown
        self.inbox = _Inbox()
        p = self.spec.initial_pose
        self.pose: Pose = (float(p[0]), float(p[1]), float(p[2]))
        self.leader_id = self.spec.leader_id
        # Scheduled changes come from the supervisor as commands, not from the file.
        self.reference: ReferenceSchedule | None = None
        if self.leader_id is not None:
            cfg = scenario.robot_by_id(robot_id)
            self.reference = ReferenceSchedule.constant(cfg.l_m, math.radians(cfg.phi_deg))
        self._switches: list[_LeaderSwitch] = []
        net = scenario.network
        self._impairment = LinkImpairment.seeded(net.delay_ms, net.jitter_ms, net.loss,
                                                 net.seed, robot_id)
        self.seq = 0
        self._v_mps = 0.0
        self._w_rad_s = 0.0
        self._publisher: zenoh.Publisher | None = None
        self._subscribers = [
            session.declare_subscriber(start_key(fleet), self._on_start),
            session.declare_subscriber(tick_key(fleet), self._on_tick),
            session.declare_subscriber(command_key(fleet, robot_id), self._on_command),
        ]
        # Leader states arrive through callbacks until a real-time run starts; from then on
        # the control loop takes them from ring channels at its own tick (``_drain``), which
        # spares a thread wake-up and a GIL hand-over per message.
        self._pulling = False
        self._leader_subs: dict[str, zenoh.Subscriber[None]] = {}
        self._leader_rings: dict[str, zenoh.Subscriber[zenoh.handlers.Handler[zenoh.Sample]]] = {}
        if self.leader_id is not None:
            self._follow(self.leader_id)
        self._token = session.liveliness().declare_token(alive_key(fleet, "robot", robot_id))

    # -- callbacks (zenoh threads): decode, hand over, never block -------------------------

    def _reject(self, what: str, exc: Exception) -> None:
        with self.inbox.changed:
            self.inbox.rejected += 1
            count = self.inbox.rejected
        # A flood of bad messages must not flood the log: the first ten, then every 1000th.
        if count <= 10 or count % 1000 == 0:
            log.warning("rejected %s (%d so far): %s", what, count, exc)

    def _on_start(self, sample: zenoh.Sample) -> None:
        try:
            msg = decode(StartMessage, sample.payload.to_bytes())
        except MessageError as exc:
            self._reject("start message", exc)
            return
        if self.inbox.start is None:
            self.inbox.start = msg
            self.inbox.started.set()

    def _on_tick(self, sample: zenoh.Sample) -> None:
        try:
            tick = decode(TickMessage, sample.payload.to_bytes()).tick
        except MessageError as exc:
            self._reject("tick", exc)
            return
        start = self.inbox.start
        # Only a lockstep run consumes ticks; anything else would pile up unread. (A tick
        # may overtake the start message: the two arrive through different subscribers.)
        if (start is not None and not start.lockstep) or self.inbox.ticks.qsize() > _MAX_TICKS:
            self._reject("tick", ValueError("not a lockstep run, or ticks not consumed"))
            return
        self.inbox.ticks.put(tick)

    def _on_command(self, sample: zenoh.Sample) -> None:
        try:
            cmd = decode(FormationCommand, sample.payload.to_bytes())
        except MessageError as exc:
            self._reject("command", exc)
            return
        if cmd.robot_id != self.spec.robot_id:
            self._reject("command", ValueError(f"addressed to {cmd.robot_id!r}"))
            return
        if cmd.leader == self.spec.robot_id:
            self._reject("command", ValueError("a robot cannot lead itself"))
            return
        if cmd.l_m is not None and cmd.l_m < self.scenario.min_separation():
            self._reject("command", ValueError(
                f"l_m {cmd.l_m} below min_separation_m {self.scenario.min_separation()}"))
            return
        self.inbox.commands.put(cmd)

    def _on_leader(self, sample: zenoh.Sample) -> None:
        try:
            state = decode(RobotState, sample.payload.to_bytes())
        except MessageError as exc:
            self._reject("leader state", exc)
            return
        expected = str(sample.key_expr).split("/")[-2]
        if state.robot_id != expected:
            self._reject("leader state", ValueError(
                f"state of {state.robot_id!r} on {expected!r}'s key"))
            return
        now = time.time_ns()
        if state.stamp_ns > now + _FUTURE_TOLERANCE_NS:
            self._reject("leader state", ValueError("stamped in the future"))
            return
        start = self.inbox.start
        if (start is not None and not start.lockstep
                and state.sim_time_s > (now - start.start_ns) / 1e9 + _FUTURE_TOLERANCE_NS / 1e9):
            self._reject("leader state", ValueError(f"sim time {state.sim_time_s} is ahead of "
                                                    "the fleet's clock"))
            return
        with self.inbox.changed:
            if start is None or start.lockstep:
                # Before the start message is processed (it comes through another
                # subscriber and may be overtaken) keep states for lockstep too.
                self.inbox.by_seq[(state.robot_id, state.seq)] = state
            if start is not None and start.lockstep:
                self.inbox.changed.notify_all()
                return
            if self._impairment.active:
                delay = self._impairment.delay_ns()
                if delay is None:
                    self.inbox.dropped += 1
                else:
                    self.inbox.delayed.push(now + delay, state)
                return
            self._deliver(state, now)
            self.inbox.changed.notify_all()

    def _deliver(self, state: RobotState, received_ns: int) -> None:
        """Make ``state`` the leader state in use unless a newer one is (lock held)."""
        current = self.inbox.latest.get(state.robot_id)
        if current is None or state.sim_time_s >= current.sim_time_s:
            self.inbox.latest[state.robot_id] = state
            self.inbox.received_ns[state.robot_id] = received_ns

    # -- leaders and references ---------------------------------------------------------------

    def _follow(self, leader_id: str) -> None:
        key = state_key(self.fleet, leader_id)
        if self._pulling:
            if leader_id not in self._leader_rings:
                self._leader_rings[leader_id] = self.session.declare_subscriber(
                    key, zenoh.handlers.RingChannel(_LEADER_RING))
        elif leader_id not in self._leader_subs:
            self._leader_subs[leader_id] = self.session.declare_subscriber(key, self._on_leader)

    def _pull_leaders(self) -> None:
        """Real time from here on: take leader states from ring channels (the callback
        subscriptions go once their ring replacements are declared, so none is missed)."""
        self._pulling = True
        for rid in list(self._leader_subs):
            self._follow(rid)
            self._leader_subs.pop(rid).undeclare()

    def _drain(self) -> None:
        """Handle the leader states that arrived since the last tick, oldest first."""
        for ring in self._leader_rings.values():
            while (sample := ring.try_recv()) is not None:
                self._on_leader(sample)

    def _unfollow_others(self) -> None:
        keep = {self.leader_id} | {s.leader for s in self._switches}
        for rid in [r for r in (*self._leader_subs, *self._leader_rings) if r not in keep]:
            if (sub := self._leader_subs.pop(rid, None)) is not None:
                sub.undeclare()
            if (ring := self._leader_rings.pop(rid, None)) is not None:
                ring.undeclare()
            with self.inbox.changed:
                self.inbox.latest.pop(rid, None)

    def _apply(self, cmd: FormationCommand) -> None:
        if self.reference is None:
            self._reject("command", ValueError("this robot has no leader"))
            return
        change = ReferenceChange(cmd.start_s, cmd.duration_s, cmd.l_m, cmd.phi_rad)
        if cmd.leader is not None and cmd.leader != self.leader_id:
            self._follow(cmd.leader)
            self._switches.append(_LeaderSwitch(cmd.leader, change))
            self._switches.sort(key=lambda s: s.change.t0_s)
        else:
            self.reference = self.reference.with_change(change)

    def _apply_commands(self, t_s: float) -> None:
        while True:
            try:
                self._apply(self.inbox.commands.get_nowait())
            except queue.Empty:
                break
        while self._switches and self._switches[0].change.t0_s <= t_s:
            if not self._switch_leader(self._switches[0], t_s):
                break  # no state from the new leader yet: keep the old one a little longer
            self._switches.pop(0)
            self._unfollow_others()

    def _switch_leader(self, switch: _LeaderSwitch, t_s: float) -> bool:
        """Take the new leader; the reference starts from where and how this robot moves
        relative to it now and blends to the targets (or to the current values where none
        is given)."""
        with self.inbox.changed:
            state = self.inbox.latest.get(switch.leader)
        if state is None or self.reference is None:
            return False
        leader_pose = leader_pose_at(state.leader_sample(), t_s, True)
        now = self.reference.sample(t_s)
        c = switch.change
        target_l = c.l_m if c.l_m is not None else float(now.l_m)
        target_phi = c.phi_rad if c.phi_rad is not None else float(now.phi_rad)
        here = relative_motion(self.pose, (self._v_mps, self._w_rad_s), leader_pose,
                               (state.twist.v_mps, state.twist.omega_rad_s),
                               self.spec.lookahead_m)
        self.reference = ReferenceSchedule(
            FormationReference.from_state(here, t_s, c.duration_s, target_l, target_phi))
        log.info("now following %s (was %s)", switch.leader, self.leader_id)
        self.leader_id = switch.leader
        return True

    # -- the loop ----------------------------------------------------------------------------

    def _publish(self, t_s: float, leader: RobotState | None, fresh: bool, predict: bool
                 ) -> tuple[float, float]:
        decision = decide(
            self.spec, self.pose, t_s, reference=self.reference,
            leader=None if leader is None else leader.leader_sample(),
            predict=predict, leader_fresh=fresh,
        )
        state = make_state(self.spec.robot_id, self.seq, 0, t_s, self.pose, decision,
                           self.inbox.rejected)
        assert self._publisher is not None, "run() declares the publisher"
        # Serialise first and stamp last, so the stamp is the instant the message leaves.
        data = state.model_dump_json().encode()
        self._publisher.put(stamp_encoded_state(data, time.time_ns()))
        self.seq += 1
        return decision.v_mps, decision.omega_rad_s

    def _wait_start(self) -> StartMessage | None:
        while not self.shutdown.requested:
            if self.inbox.started.wait(_WAIT_SLICE_S):
                return self.inbox.start
            # A robot that joins after the start asks the supervisor for it.
            for reply in self.session.get(start_key(self.fleet), timeout=0.2):
                if reply.ok is not None and self.inbox.start is None:
                    self._on_start(reply.ok)
        return None

    def _resume(self) -> None:
        """Rejoin a running fleet where this robot's last published state left off."""
        info: ResumeInfo | None = None
        replies = self.session.get(resume_key(self.fleet, self.spec.robot_id),
                                   timeout=_RESUME_TIMEOUT_S)
        for reply in replies:
            if reply.ok is not None:
                try:
                    info = decode(ResumeInfo, reply.ok.payload.to_bytes())
                except MessageError as exc:
                    log.warning("ignored a resume reply that does not validate: %s", exc)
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
            self._follow(info.leader)
            self._unfollow_others()
        for cmd in [] if rebuilt else info.commands:
            if cmd.start_s + cmd.duration_s > since:
                self._apply(cmd.model_copy(update={"leader": None}))
        log.info("resumed at seq %d from pose %s", self.seq, list(self.pose))

    def run(self) -> int:
        start = self._wait_start()
        if start is None:
            return 0
        ticks = max(1, int(np.floor(start.duration_s * self.scenario.control_rate_hz + 1e-9)))
        # Lockstep states are the clock's answers and must never be dropped; a real-time
        # robot must never stall on a slow consumer, so it drops instead (after zenoh's
        # short wait) and the recording shows the gap.
        congestion = (zenoh.CongestionControl.BLOCK if start.lockstep
                      else zenoh.CongestionControl.DROP)
        self._publisher = self.session.declare_publisher(
            state_key(self.fleet, self.spec.robot_id), congestion_control=congestion
        )
        if start.lockstep:
            return self._run_lockstep(ticks)
        return self._run_realtime(start, ticks)

    def _leader_now(self, now_ns: int) -> tuple[RobotState | None, bool]:
        if self.leader_id is None:
            return None, True
        timeout_ns = round(self.scenario.leader_timeout() * 1e9)
        with self.inbox.changed:
            for released_ns, state in self.inbox.delayed.pop_due(now_ns):
                self._deliver(state, released_ns)
            leader = self.inbox.latest.get(self.leader_id)
            received = self.inbox.received_ns.get(self.leader_id, 0)
        # Fresh means recently received *and* recently stamped: a backlog that arrives in a
        # burst after a network cut is old news however new its arrival.
        fresh = (leader is not None and now_ns - received <= timeout_ns
                 and now_ns - leader.stamp_ns <= timeout_ns)
        return leader, fresh

    def _run_realtime(self, start: StartMessage, ticks: int) -> int:
        self._pull_leaders()
        with self.inbox.changed:
            self.inbox.by_seq.clear()  # kept only in case this was a lockstep run
        dt_s = self.scenario.tick_s()
        dt_ns = round(dt_s * 1e9)
        first_ns = start.start_ns + round(self._phase * dt_ns)  # see tick_phases
        k = 0
        if time.time_ns() > first_ns + dt_ns:
            self._resume()
            k = math.ceil((time.time_ns() - first_ns) / dt_ns)
        while k <= ticks and not self.shutdown.requested:
            deadline_ns = first_ns + k * dt_ns
            now = time.time_ns()
            if now < deadline_ns:
                self.shutdown.wait((deadline_ns - now) / 1e9)
                continue
            behind = (now - deadline_ns) // dt_ns
            if behind > MAX_CATCH_UP_TICKS and k < ticks:
                # Far behind (the process was stopped or starved): the wheels kept turning
                # with the held command; carry the plant over the gap to the current tick.
                skip = min(int(behind), ticks - k)
                self.pose = step_pose(self.pose, self._v_mps, self._w_rad_s, skip * dt_s)
                log.warning("fell %d ticks behind; carried on at tick %d", skip, k + skip)
                k += skip
            # A tick a little late still runs, at its own sim time.
            t_s = k * dt_s
            self._drain()
            self._apply_commands(t_s)
            leader, fresh = self._leader_now(now)
            v, w = self._publish(t_s, leader, fresh, self.scenario.predict_leader)
            self._v_mps, self._w_rad_s = v, w
            if k < ticks:
                self.pose = step_pose(self.pose, v, w, dt_s)
            k += 1
        return 0

    def _run_lockstep(self, ticks: int) -> int:
        dt_s = self.scenario.tick_s()
        for k in range(ticks + 1):
            tick = self._next_tick()
            if tick is None:
                return 0
            if tick != k:
                log.error("lockstep: expected tick %d, got %d", k, tick)
                return 1
            self._apply_commands(k * dt_s)
            leader = None
            if self.leader_id is not None:
                leader = self._leader_state(self.leader_id, k)
                if leader is None:
                    return 0 if self.shutdown.requested else 1
            v, w = self._publish(k * dt_s, leader, True, predict=False)
            self._v_mps, self._w_rad_s = v, w
            if k < ticks:
                self.pose = step_pose(self.pose, v, w, dt_s)
        return 0

    def _next_tick(self) -> int | None:
        while not self.shutdown.requested:
            try:
                return self.inbox.ticks.get(timeout=_WAIT_SLICE_S)
            except queue.Empty:
                continue
        return None

    def _leader_state(self, leader_id: str, seq: int) -> RobotState | None:
        with self.inbox.changed:
            while (leader_id, seq) not in self.inbox.by_seq:
                if self.shutdown.requested:
                    return None
                self.inbox.changed.wait(_WAIT_SLICE_S)
            state = self.inbox.by_seq.pop((leader_id, seq))
            for old in [key for key in self.inbox.by_seq if key[1] < seq]:
                del self.inbox.by_seq[old]
            return state

    def close(self) -> None:
        self._token.undeclare()
        for sub in self._subscribers:
            sub.undeclare()
        for sub in self._leader_subs.values():
            sub.undeclare()
        for ring in self._leader_rings.values():
            ring.undeclare()
        if self._publisher is not None:
            self._publisher.undeclare()


def run_robot(
    scenario: Scenario, robot_id: str, *, connect: str, fleet: str,
    zenoh_config: Path | None = None,
) -> int:
    """Run robot ``robot_id`` until the run ends or SIGINT/SIGTERM; returns an exit code."""
    shutdown = ShutdownFlag()
    with open_session(client_config(connect, extra_config=zenoh_config), shutdown,
                      settle_on=settle_key(fleet)) as session:
        node = RobotNode(scenario, robot_id, session, fleet, shutdown)
        try:
            return node.run()
        finally:
            node.close()
