"""A simulated run written as a formation recording, on the same keys a live fleet uses."""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path

import numpy as np

from bus.keys import scenario_key, state_key
from bus.messages import (
    RobotState,
    ScenarioMessage,
)
from bus.recording import LogWriter
from robots.errors import FormationError
from robots.scenario import Scenario
from robots.simulation import Trace

__all__ = ["SIM_EPOCH_NS", "SimulationError", "write_trace"]


class SimulationError(FormationError, ArithmeticError):
    """A simulation whose numbers cannot be recorded (NaN or infinite values)."""

SIM_EPOCH_NS = 0
"""log_time and publish_time of a simulated message are this epoch plus its sim time."""


def _stamp_ns(t_s: float) -> int:
    return SIM_EPOCH_NS + round(t_s * 1e9)


def write_trace(
    path: str | Path,
    trace: Trace,
    scenario: Scenario,
    fleet: str,
    progress: Callable[[int, int], None] | None = None,
) -> int:
    """Write every robot's state at every tick of ``trace``; returns the message count."""
    followers = [i for i, lead in enumerate(trace.leader_ids) if lead is not None]
    checked = [trace.pose, trace.twist, trace.wheels, trace.reference[:, followers],
               trace.error[:, followers]]
    for name, values in zip(("pose", "twist", "wheels", "reference", "error"), checked,
                            strict=True):
        bad = ~np.isfinite(values)
        if bad.any():
            k = int(np.argwhere(bad)[0][0])
            raise SimulationError(
                f"the simulation produced a non-finite {name} at t = {trace.time_s[k]:g} s"
            )
    index = {rid: i for i, rid in enumerate(trace.robot_ids)}
    topics = [state_key(fleet, rid) for rid in trace.robot_ids]
    ticks = len(trace.time_s)
    # Converting whole arrays to Python floats at once is far cheaper than per element.
    pose = trace.pose.tolist()
    twist = trace.twist.tolist()
    wheels = trace.wheels.tolist()
    saturated = trace.saturated.tolist()
    reference = trace.reference.tolist()
    error = trace.error.tolist()
    times = trace.time_s.tolist()
    leaders = [None if lid is None else (lid, index[lid]) for lid in trace.leader_ids]
    with LogWriter(path) as log:
        log.add_scenario(fleet, scenario)
        log.write(
            scenario_key(fleet),
            ScenarioMessage(seq=0, stamp_ns=_stamp_ns(0.0), fleet=fleet, scenario=scenario),
            log_time_ns=_stamp_ns(0.0),
        )
        for k in range(ticks):
            stamp = _stamp_ns(times[k])
            for i, rid in enumerate(trace.robot_ids):
                p, tw, wh = pose[k][i], twist[k][i], wheels[k][i]
                lead = leaders[i]
                ref, err = reference[k][i], error[k][i]
                # One validation call for the whole nested message is about twice as fast
                # as building each nested model (pydantic-core does it in one pass).
                state = RobotState.model_validate({
                    "robot_id": rid,
                    "seq": k,
                    "stamp_ns": stamp,
                    "sim_time_s": times[k],
                    "mode": "leading" if lead is None else "tracking",
                    "pose": {"x_m": p[0], "y_m": p[1], "theta_rad": p[2]},
                    "twist": {"v_mps": tw[0], "omega_rad_s": tw[1]},
                    "wheels": {"left_rad_s": wh[0], "right_rad_s": wh[1]},
                    "saturated": saturated[k][i],
                    "leader": None if lead is None else {
                        "id": lead[0], "seq": k, "stamp_ns": stamp},
                    "reference": None if lead is None else {
                        "l_m": ref[0], "phi_rad": math.remainder(ref[1], math.tau),
                        "dl_mps": ref[2], "dphi_rad_s": ref[3]},
                    "error": None if lead is None else {
                        "ex_m": err[0], "ey_m": err[1], "etheta_rad": err[2]},
                })
                log.write(topics[i], state, log_time_ns=stamp)
            if progress is not None and k % 50 == 0:
                progress(k, ticks)
        count = log.message_count
    return count
