"""The cost of sampling and the network: a recorded run against the ideal system.

Re-simulates the scenario stored in the log (continuous, the paper's Theorem 1) with the
formation changes the log actually carried, and compares the recorded errors with the
ideal ones at the same sim times.
"""

from __future__ import annotations

import math

import numpy as np
from pydantic import BaseModel

from bus.messages import FormationCommand
from robots.errors import FormationError
from robots.scenario import CommandConfig, Scenario, tick_count
from robots.simulation import Trace, simulate
from supervisor.offline.series import LoadedLog

__all__ = ["MAX_IDEAL_BYTES", "IdealComparison", "IdealRunTooLargeError", "against_ideal",
           "ideal_run_bytes", "ideal_scenario"]

MAX_IDEAL_BYTES = 1 << 30
"""Most memory the ideal run may take: a 2-robot run of 20 s at 50 Hz needs about 0.2 MB;
a spoofed state at 1e6 s in a 10 kHz log asked for 74.5 GiB."""

_TRACE_BYTES_PER_ROBOT = 14 * 8 + 1
"""A ``robots.simulation.Trace`` per tick and robot: pose 3, twist 2, wheels 2,
reference 4 and error 3 float64, and one bool."""


class IdealRunTooLargeError(FormationError, MemoryError):
    """An ideal run that would take more memory than ``MAX_IDEAL_BYTES``."""


def ideal_run_bytes(duration_s: float, control_rate_hz: float, robots: int) -> int:
    """Memory (bytes) of the trace of an ideal run of ``robots`` for ``duration_s``."""
    ticks = tick_count(duration_s, control_rate_hz)
    return (ticks + 1) * (robots * _TRACE_BYTES_PER_ROBOT + 8)


class IdealComparison(BaseModel):
    """Difference |e_recorded - e_ideal| of the (e^x, e^y) errors at each recorded state."""

    states: int
    rms_difference_m: float
    max_difference_m: float
    ideal_final_error_m: float
    note: str | None = None


def ideal_scenario(
    scenario: Scenario, commands: list[FormationCommand]
) -> tuple[Scenario, str | None]:
    """The stored scenario with the formation changes the log carried (scheduled or live).

    Leader changes cannot be expressed in a scenario; they are left out and noted.
    """
    if not commands:
        return scenario, None
    configs = []
    skipped = 0
    for c in sorted(commands, key=lambda c: c.start_s):
        if c.leader is not None:
            skipped += 1
            continue
        if c.l_m is None and c.phi_rad is None:
            continue
        configs.append(CommandConfig(
            at_s=max(0.0, c.start_s), robot=c.robot_id, l_m=c.l_m,
            phi_deg=None if c.phi_rad is None else math.degrees(c.phi_rad),
            duration_s=c.duration_s,
        ))
    note = f"{skipped} leader change(s) not modelled in the ideal run" if skipped else None
    return scenario.model_copy(update={"commands": configs}), note


def against_ideal(log: LoadedLog) -> tuple[dict[str, IdealComparison], Trace] | None:
    """Per follower comparison with the ideal run; None if the log holds no scenario.
    Raises ``IdealRunTooLargeError`` when the run would take more than
    ``MAX_IDEAL_BYTES``, before it allocates anything."""
    if log.scenario is None or not log.robots:
        return None
    scenario, note = ideal_scenario(log.scenario, log.commands)
    end_s = max(float(s.sim_time_s.max()) for s in log.robots.values() if s.sim_time_s.size)
    duration_s = max(end_s, scenario.tick_s())
    rate = scenario.control_rate_hz
    needed = ideal_run_bytes(duration_s, rate, len(scenario.robots))
    if needed > MAX_IDEAL_BYTES:
        raise IdealRunTooLargeError(
            f"--against-ideal: the ideal run of {len(scenario.robots)} robots to the log's "
            f"newest state at {duration_s:.6g} s, at {rate:g} Hz, would take "
            f"{needed / 2**30:.1f} GiB, more than the bound of {MAX_IDEAL_BYTES / 2**30:g} "
            "GiB; analyze without --against-ideal")
    trace = simulate(scenario, duration_s=duration_s)
    out = {}
    for i, rid in enumerate(trace.robot_ids):
        series = log.robots.get(rid)
        if trace.leader_ids[i] is None or series is None:
            continue
        # The true errors (against the leader's recorded pose), not the controller's view.
        errors = np.where(np.isnan(series.true_error), series.error, series.true_error)
        mask = ~np.isnan(errors[:, 0])
        k = np.clip(np.rint(series.sim_time_s[mask] * rate).astype(np.int64), 0,
                    len(trace.time_s) - 1)
        diff = np.hypot(errors[mask, 0] - trace.error[k, i, 0],
                        errors[mask, 1] - trace.error[k, i, 1])
        if diff.size == 0:
            continue
        out[rid] = IdealComparison(
            states=int(diff.size),
            rms_difference_m=float(np.sqrt(np.mean(diff**2))),
            max_difference_m=float(diff.max()),
            ideal_final_error_m=float(np.hypot(*trace.error[-1, i, :2])),
            note=note,
        )
    return out, trace
