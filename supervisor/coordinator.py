"""The supervisor process: starts the fleet together, sends formation changes, and is the
clock in lockstep mode.

It follows every process through liveliness, publishes the scenario so that the
recording describes itself, picks the common start instant, and sends each scheduled
formation change ``COMMAND_LEAD_S`` ahead of its start so every follower has it in time.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import zenoh

from bus.keys import (
    alive_key,
    alive_pattern,
    command_key,
    parse_key,
    scenario_key,
    start_key,
    state_pattern,
    tick_key,
)
from bus.messages import (
    FormationCommand,
    MessageError,
    RobotState,
    ScenarioMessage,
    StartMessage,
    TickMessage,
    decode,
)
from bus.session import ShutdownFlag, client_config, open_session
from robots.scenario import Scenario

__all__ = ["COMMAND_LEAD_S", "START_DELAY_S", "Supervisor", "run_supervisor"]

log = logging.getLogger("formation.supervisor")

COMMAND_LEAD_S = 0.5
"""Scheduled changes are sent this long before they start (sim time)."""
START_DELAY_S = 0.5
"""The common start instant is this far after the supervisor decides to start."""
LOCKSTEP_TICK_TIMEOUT_S = 10.0
"""A lockstep tick that not every robot answers within this long fails the run."""


@dataclass
class _FleetView:
    """What the supervisor knows of the fleet, updated by zenoh callbacks."""

    alive: dict[str, set[str]] = field(default_factory=dict)
    last_seq: dict[str, int] = field(default_factory=dict)
    last_time_s: dict[str, float] = field(default_factory=dict)
    changed: threading.Condition = field(default_factory=threading.Condition)


class Supervisor:
    """Coordinates the robots of ``scenario`` on ``session`` as fleet ``fleet``."""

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
        self.ticks = max(1, math.floor(self.duration_s * scenario.control_rate_hz + 1e-9))
        self.robot_ids = [r.id for r in scenario.robots]
        self.wait_for_recorder = wait_for_recorder
        self.view = _FleetView()
        self.start: StartMessage | None = None
        self._command_seq: dict[str, int] = {}
        self._pending = sorted(
            scenario.commands, key=lambda c: max(0.0, c.at_s - COMMAND_LEAD_S)
        )
        self._handles: list[zenoh.Subscriber[None] | zenoh.Queryable[None]] = [
            session.liveliness().declare_subscriber(
                alive_pattern(fleet), self._on_alive, history=True
            ),
            session.declare_subscriber(state_pattern(fleet), self._on_state),
            session.declare_queryable(start_key(fleet), self._on_start_query),
        ]
        self._token = session.liveliness().declare_token(
            alive_key(fleet, "supervisor", "supervisor")
        )

    # -- callbacks -----------------------------------------------------------------------------

    def _on_alive(self, sample: zenoh.Sample) -> None:
        info = parse_key(str(sample.key_expr))
        if info is None or info.name is None:
            return
        role = str(sample.key_expr).split("/")[-2]
        with self.view.changed:
            members = self.view.alive.setdefault(role, set())
            if sample.kind == zenoh.SampleKind.PUT:
                members.add(info.name)
            else:
                members.discard(info.name)
                log.warning("%s %s is gone", role, info.name)
            self.view.changed.notify_all()

    def _on_state(self, sample: zenoh.Sample) -> None:
        try:
            state = decode(RobotState, sample.payload.to_bytes())
        except MessageError as exc:
            log.warning("ignored a state that does not validate: %s", exc)
            return
        with self.view.changed:
            self.view.last_seq[state.robot_id] = state.seq
            self.view.last_time_s[state.robot_id] = state.sim_time_s
            self.view.changed.notify_all()

    def _on_start_query(self, query: zenoh.Query) -> None:
        if self.start is not None:
            query.reply(start_key(self.fleet), self.start.model_dump_json().encode())

    # -- the run ---------------------------------------------------------------------------------

    def _missing(self) -> list[str]:
        robots = self.view.alive.get("robot", set())
        missing = [r for r in self.robot_ids if r not in robots]
        if self.wait_for_recorder and not self.view.alive.get("recorder"):
            missing.append("(recorder)")
        return missing

    def wait_for_fleet(self, timeout_s: float) -> list[str]:
        """Wait until every robot (and the recorder, if asked) is alive; returns who is
        still missing when ``timeout_s`` runs out or shutdown is requested."""
        deadline = time.monotonic() + timeout_s
        with self.view.changed:
            while (missing := self._missing()) and time.monotonic() < deadline:
                if self.shutdown.requested:
                    break
                self.view.changed.wait(0.05)
        return missing

    def _send_due_commands(self, t_s: float) -> None:
        while self._pending and max(0.0, self._pending[0].at_s - COMMAND_LEAD_S) <= t_s:
            c = self._pending.pop(0)
            seq = self._command_seq.get(c.robot, 0)
            self._command_seq[c.robot] = seq + 1
            cmd = FormationCommand(
                seq=seq, stamp_ns=time.time_ns(), robot_id=c.robot, start_s=c.at_s,
                duration_s=c.duration_s, l_m=c.l_m,
                phi_rad=None if c.phi_deg is None else math.radians(c.phi_deg),
            )
            self.session.put(command_key(self.fleet, c.robot), cmd.model_dump_json().encode())
            log.info("sent %s", cmd.model_dump_json())

    def begin(self) -> StartMessage:
        """Publish the scenario and the common start instant."""
        self.session.put(
            scenario_key(self.fleet),
            ScenarioMessage(seq=0, stamp_ns=time.time_ns(), fleet=self.fleet,
                            scenario=self.scenario).model_dump_json().encode(),
        )
        now = time.time_ns()
        delay = 0 if self.lockstep else round(START_DELAY_S * 1e9)
        self.start = StartMessage(seq=0, stamp_ns=now, start_ns=now + delay,
                                  lockstep=self.lockstep, duration_s=self.duration_s)
        self.session.put(start_key(self.fleet), self.start.model_dump_json().encode())
        return self.start

    def run_realtime(self) -> int:
        assert self.start is not None
        final_s = self.ticks / self.scenario.control_rate_hz
        deadline = time.monotonic() + START_DELAY_S + self.duration_s + 5.0
        while not self.shutdown.requested:
            t_s = (time.time_ns() - self.start.start_ns) / 1e9
            self._send_due_commands(t_s)
            with self.view.changed:
                done = all(self.view.last_time_s.get(r, -1.0) >= final_s - 1e-9
                           for r in self.robot_ids)
                gone = not self.view.alive.get("robot")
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

    def run_lockstep(self) -> int:
        tick_s = 1.0 / self.scenario.control_rate_hz
        for k in range(self.ticks + 1):
            self._send_due_commands(k * tick_s)
            self.session.put(
                tick_key(self.fleet),
                TickMessage(seq=k, stamp_ns=time.time_ns(), tick=k).model_dump_json().encode(),
            )
            deadline = time.monotonic() + LOCKSTEP_TICK_TIMEOUT_S
            with self.view.changed:
                while True:
                    late = [r for r in self.robot_ids if self.view.last_seq.get(r, -1) < k]
                    if not late:
                        break
                    if self.shutdown.requested:
                        return 0
                    if time.monotonic() > deadline:
                        log.error("lockstep tick %d: no state from %s", k, ", ".join(late))
                        return 1
                    self.view.changed.wait(0.05)
        return 0

    def close(self) -> None:
        self._token.undeclare()
        for handle in self._handles:
            handle.undeclare()  # type: ignore[no-untyped-call]


def run_supervisor(
    scenario: Scenario,
    *,
    connect: str,
    fleet: str,
    lockstep: bool = False,
    duration_s: float | None = None,
    wait_for_recorder: bool = False,
    startup_timeout_s: float = 60.0,
    zenoh_config: Path | None = None,
) -> int:
    """Wait for the fleet, start it, run it to the end; returns an exit code."""
    shutdown = ShutdownFlag()
    with open_session(client_config(connect, extra_config=zenoh_config)) as session:
        sup = Supervisor(scenario, session, fleet, shutdown, lockstep=lockstep,
                         duration_s=duration_s, wait_for_recorder=wait_for_recorder)
        try:
            missing = sup.wait_for_fleet(startup_timeout_s)
            if shutdown.requested:
                return 0
            if missing:
                log.error("not alive after %.0f s: %s", startup_timeout_s, ", ".join(missing))
                return 1
            start = sup.begin()
            log.info("fleet %s started (%s), start instant %d", fleet,
                     "lockstep" if lockstep else "real time", start.start_ns)
            return sup.run_lockstep() if lockstep else sup.run_realtime()
        finally:
            sup.close()
