"""A simulated run written as a formation recording, on the same keys a live fleet uses."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import pydantic_core

from bus.keys import scenario_key, state_key
from bus.messages import RobotState, ScenarioMessage, state_fields
from bus.recording import LogWriter
from robots.decision import Decision
from robots.errors import FormationError
from robots.reference import ReferenceSample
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
    """Write every robot's state at every tick of ``trace``; returns the message count.

    The values are checked finite in bulk first; each robot's first state is validated as
    a RobotState, and the rest, the same layout with other numbers, are encoded straight
    from ``bus.messages.state_fields`` (validating 150,000 states one by one cost more
    than the simulation itself)."""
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
    reference_accel = trace.reference_accel.tolist()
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
                decision = Decision(
                    "leading" if lead is None else "tracking", tw[0], tw[1], wh[0], wh[1],
                    saturated[k][i],
                    reference=None if lead is None else ReferenceSample(*ref,
                                                                        *reference_accel[k][i]),
                    error=None if lead is None else (err[0], err[1], err[2]),
                )
                fields = state_fields(rid, k, stamp, times[k], p, decision)
                if lead is not None:  # the leader's state of the same tick
                    fields["leader"] = {"id": lead[0], "seq": k, "stamp_ns": stamp}
                if k == 0:
                    RobotState.model_validate(fields)
                # pydantic-core's encoder of plain values: the bytes model_dump_json would
                # write, several times faster than json.dumps (finiteness is checked above).
                log.write_raw(topics[i], RobotState, pydantic_core.to_json(fields),
                              log_time_ns=stamp, publish_time_ns=stamp, sequence=k)
            if progress is not None and k % 50 == 0:
                progress(k, ticks)
        count = log.message_count
    return count
