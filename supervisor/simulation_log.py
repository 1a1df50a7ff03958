"""A simulated run written as a formation recording, on the same keys a live fleet uses."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from bus.keys import scenario_key, state_key
from bus.messages import (
    ErrorState,
    LeaderStamp,
    Pose2D,
    ReferenceState,
    RobotState,
    ScenarioMessage,
    Twist2D,
    WheelSpeeds,
)
from bus.recording import LogWriter
from robots.scenario import Scenario
from robots.simulation import Trace

__all__ = ["SIM_EPOCH_NS", "write_trace"]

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
                state = RobotState(
                    robot_id=rid,
                    seq=k,
                    stamp_ns=stamp,
                    sim_time_s=times[k],
                    mode="leading" if lead is None else "tracking",
                    pose=Pose2D(x_m=p[0], y_m=p[1], theta_rad=p[2]),
                    twist=Twist2D(v_mps=tw[0], omega_rad_s=tw[1]),
                    wheels=WheelSpeeds(left_rad_s=wh[0], right_rad_s=wh[1]),
                    saturated=saturated[k][i],
                    leader=None if lead is None else LeaderStamp(id=lead[0], seq=k, stamp_ns=stamp),
                    reference=None if lead is None else ReferenceState(
                        l_m=reference[k][i][0], phi_rad=reference[k][i][1],
                        dl_mps=reference[k][i][2], dphi_rad_s=reference[k][i][3],
                    ),
                    error=None if lead is None else ErrorState(
                        ex_m=error[k][i][0], ey_m=error[k][i][1], etheta_rad=error[k][i][2]
                    ),
                )
                log.write(topics[i], state, log_time_ns=stamp)
            if progress is not None and k % 50 == 0:
                progress(k, ticks)
        count = log.message_count
    return count
