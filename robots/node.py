"""The robot process: one robot's plant and controller around a zenoh session.

It publishes its state every control tick on ``formation/<fleet>/robot/<id>/state``;
a follower subscribes to its leader's state and to its own command key. Real-time mode
ticks against the wall clock from the supervisor's common start instant; lockstep mode
steps once per supervisor tick, from the leader's state of that same tick.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import zenoh

from bus.keys import alive_key, command_key, start_key, state_key, tick_key
from bus.messages import (
    FormationCommand,
    MessageError,
    RobotState,
    StartMessage,
    TickMessage,
    decode,
)
from bus.session import ShutdownFlag, client_config, open_session
from robots.agent import decide, make_state
from robots.fleet import RobotSpec, build_fleet
from robots.plant import integrate_pose
from robots.reference import ReferenceChange, ReferenceSchedule
from robots.scenario import Scenario

__all__ = ["RobotNode", "run_robot"]

log = logging.getLogger("formation.robot")

_WAIT_SLICE_S = 0.05
"""Longest uninterrupted wait, so a shutdown request is seen within this time."""


@dataclass
class _Inbox:
    """What the zenoh callbacks hand to the control loop (callbacks never block)."""

    leader: RobotState | None = None
    leader_received_ns: int = 0
    leader_by_seq: dict[int, RobotState] = field(default_factory=dict)
    commands: queue.SimpleQueue[FormationCommand] = field(default_factory=queue.SimpleQueue)
    ticks: queue.SimpleQueue[int] = field(default_factory=queue.SimpleQueue)
    start: StartMessage | None = None
    started: threading.Event = field(default_factory=threading.Event)
    changed: threading.Condition = field(default_factory=threading.Condition)
    rejected: int = 0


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
        self.scenario = scenario
        self.session = session
        self.fleet = fleet
        self.shutdown = shutdown
        self.inbox = _Inbox()
        self.pose = self.spec.initial_pose.copy()
        # Scheduled changes come from the supervisor as commands, not from the file.
        self.reference: ReferenceSchedule | None = None
        if self.spec.leader_id is not None:
            cfg = scenario.robot_by_id(robot_id)
            self.reference = ReferenceSchedule.constant(cfg.l_m, float(np.radians(cfg.phi_deg)))
        self.seq = 0
        self._publisher = session.declare_publisher(state_key(fleet, robot_id))
        self._subscribers = [
            session.declare_subscriber(start_key(fleet), self._on_start),
            session.declare_subscriber(tick_key(fleet), self._on_tick),
            session.declare_subscriber(command_key(fleet, robot_id), self._on_command),
        ]
        if self.spec.leader_id is not None:
            self._subscribers.append(
                session.declare_subscriber(state_key(fleet, self.spec.leader_id), self._on_leader)
            )
        self._token = session.liveliness().declare_token(alive_key(fleet, "robot", robot_id))

    # -- callbacks (zenoh threads): decode, hand over, never block -------------------------

    def _reject(self, what: str, exc: Exception) -> None:
        self.inbox.rejected += 1
        log.warning("rejected %s: %s", what, exc)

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
            self.inbox.ticks.put(decode(TickMessage, sample.payload.to_bytes()).tick)
        except MessageError as exc:
            self._reject("tick", exc)

    def _on_command(self, sample: zenoh.Sample) -> None:
        try:
            cmd = decode(FormationCommand, sample.payload.to_bytes())
        except MessageError as exc:
            self._reject("command", exc)
            return
        if cmd.robot_id != self.spec.robot_id:
            self._reject("command", ValueError(f"addressed to {cmd.robot_id!r}"))
            return
        self.inbox.commands.put(cmd)

    def _on_leader(self, sample: zenoh.Sample) -> None:
        try:
            state = decode(RobotState, sample.payload.to_bytes())
        except MessageError as exc:
            self._reject("leader state", exc)
            return
        if state.robot_id != self.spec.leader_id:
            self._reject("leader state", ValueError(f"from {state.robot_id!r}"))
            return
        with self.inbox.changed:
            current = self.inbox.leader
            if current is None or state.sim_time_s >= current.sim_time_s:
                self.inbox.leader = state
                self.inbox.leader_received_ns = time.time_ns()
            if self.inbox.start is not None and self.inbox.start.lockstep:
                self.inbox.leader_by_seq[state.seq] = state
            self.inbox.changed.notify_all()

    # -- the loop ----------------------------------------------------------------------------

    def _apply_commands(self) -> None:
        while True:
            try:
                cmd = self.inbox.commands.get_nowait()
            except queue.Empty:
                return
            if self.reference is None:
                self._reject("command", ValueError("this robot has no leader"))
                continue
            self.reference = self.reference.with_change(
                ReferenceChange(cmd.start_s, cmd.duration_s, cmd.l_m, cmd.phi_rad)
            )

    def _publish(self, t_s: float, leader: RobotState | None, fresh: bool, predict: bool
                 ) -> tuple[float, float]:
        decision = decide(
            self.spec, self.pose, t_s, reference=self.reference, leader=leader,
            predict=predict, leader_fresh=fresh,
        )
        state = make_state(self.spec.robot_id, self.seq, time.time_ns(), t_s, self.pose,
                           decision, self.inbox.rejected)
        self._publisher.put(state.model_dump_json().encode())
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

    def run(self) -> int:
        start = self._wait_start()
        if start is None:
            return 0
        ticks = max(1, int(np.floor(start.duration_s * self.scenario.control_rate_hz + 1e-9)))
        if start.lockstep:
            return self._run_lockstep(ticks)
        return self._run_realtime(start, ticks)

    def _run_realtime(self, start: StartMessage, ticks: int) -> int:
        dt_s = self.scenario.tick_s()
        dt_ns = round(dt_s * 1e9)
        timeout_ns = round(self.scenario.leader_timeout() * 1e9)
        k = 0
        while k <= ticks and not self.shutdown.requested:
            deadline_ns = start.start_ns + k * dt_ns
            now = time.time_ns()
            if now < deadline_ns:
                self.shutdown.wait((deadline_ns - now) / 1e9)
                continue
            # A late tick still runs, at its own sim time: one state per tick, none skipped.
            self._apply_commands()
            leader = self.inbox.leader
            fresh = leader is not None and now - self.inbox.leader_received_ns <= timeout_ns
            v, w = self._publish(k * dt_s, leader, fresh, self.scenario.predict_leader)
            if k < ticks:
                self.pose = integrate_pose(self.pose, v, w, dt_s)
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
            self._apply_commands()
            leader = None
            if self.spec.leader_id is not None:
                leader = self._leader_state(k)
                if leader is None:
                    return 0 if self.shutdown.requested else 1
            v, w = self._publish(k * dt_s, leader, True, predict=False)
            if k < ticks:
                self.pose = integrate_pose(self.pose, v, w, dt_s)
        return 0

    def _next_tick(self) -> int | None:
        while not self.shutdown.requested:
            try:
                return self.inbox.ticks.get(timeout=_WAIT_SLICE_S)
            except queue.Empty:
                continue
        return None

    def _leader_state(self, seq: int) -> RobotState | None:
        with self.inbox.changed:
            while seq not in self.inbox.leader_by_seq:
                if self.shutdown.requested:
                    return None
                self.inbox.changed.wait(_WAIT_SLICE_S)
            state = self.inbox.leader_by_seq.pop(seq)
            for old in [s for s in self.inbox.leader_by_seq if s < seq]:
                del self.inbox.leader_by_seq[old]
            return state

    def close(self) -> None:
        self._token.undeclare()
        for sub in self._subscribers:
            sub.undeclare()
        self._publisher.undeclare()


def run_robot(
    scenario: Scenario, robot_id: str, *, connect: str, fleet: str,
    zenoh_config: Path | None = None,
) -> int:
    """Run robot ``robot_id`` until the run ends or SIGINT/SIGTERM; returns an exit code."""
    shutdown = ShutdownFlag()
    with open_session(client_config(connect, extra_config=zenoh_config)) as session:
        node = RobotNode(scenario, robot_id, session, fleet, shutdown)
        try:
            return node.run()
        finally:
            node.close()
