"""A recording as numpy arrays: one robot's states, one topic's MCAP times, a whole log.

Pure data, no I/O: ``supervisor.offline.log_series.load_series`` fills them from a file,
and the analyses (``analysis``, ``latency``, ``ideal``, ``plots``) take them.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from bus.messages import FormationCommand, StartMessage
from robots.controller import formation_error
from robots.reference import ReferenceSample
from robots.scenario import Scenario

__all__ = ["Array", "LoadedLog", "RobotSeries", "TopicSeries", "fill_true_errors"]

Array = NDArray[np.float64]


@dataclass
class RobotSeries:
    """One robot's recorded states, in receipt order; arrays have one row per state.

    ``pose`` ``(n, 3)`` = ``[x_m, y_m, theta_rad]``; ``error`` ``(n, 3)`` =
    ``[ex_m, ey_m, etheta_rad]`` (NaN rows for states without a leader);
    ``reference`` ``(n, 4)`` = ``[l_m, phi_rad, dl_mps, dphi_rad_s]``.
    """

    robot_id: str
    topic: str
    leader_id: str | None = None
    sim_time_s: Array = field(default_factory=lambda: np.empty(0))
    seq: NDArray[np.int64] = field(default_factory=lambda: np.empty(0, dtype=np.int64))
    stamp_ns: NDArray[np.int64] = field(default_factory=lambda: np.empty(0, dtype=np.int64))
    log_time_ns: NDArray[np.int64] = field(default_factory=lambda: np.empty(0, dtype=np.int64))
    pose: Array = field(default_factory=lambda: np.empty((0, 3)))
    error: Array = field(default_factory=lambda: np.empty((0, 3)))
    reference: Array = field(default_factory=lambda: np.empty((0, 4)))
    leader_seq: NDArray[np.int64] = field(default_factory=lambda: np.empty(0, dtype=np.int64))
    leader_stamp_ns: NDArray[np.int64] = field(
        default_factory=lambda: np.empty(0, dtype=np.int64)
    )
    modes: list[str] = field(default_factory=list)
    leaders: list[str] = field(default_factory=list)
    """Per state, the id of the leader it followed ("" for none)."""
    true_error: Array = field(default_factory=lambda: np.empty((0, 3)))
    """``(n, 3)`` errors against the leader's *recorded* pose at the same tick (not the
    pose the controller believed, which may be stale or predicted); NaN where unknown."""

    @property
    def position_error_m(self) -> Array:
        """|(e^x, e^y)| as the controller computed it."""
        return np.hypot(self.error[:, 0], self.error[:, 1])

    @property
    def true_position_error_m(self) -> Array:
        """|(e^x, e^y)| against the leader's recorded pose at the same tick, where known,
        else the controller's own figure."""
        if self.true_error.shape != self.error.shape:
            return self.position_error_m
        true = np.hypot(self.true_error[:, 0], self.true_error[:, 1])
        return np.where(np.isnan(true), self.position_error_m, true)


@dataclass
class TopicSeries:
    """Every message of one topic: MCAP ``log_time``, ``publish_time`` and ``sequence``,
    one entry per message in file order (int64 ns / counts)."""

    topic: str
    schema_name: str
    log_time_ns: NDArray[np.int64]
    publish_time_ns: NDArray[np.int64]
    sequence: NDArray[np.int64]


@dataclass
class LoadedLog:
    """Robot series of a log, with what the reader learned about the file."""

    robots: dict[str, RobotSeries]
    topics: dict[str, TopicSeries]
    commands: list[FormationCommand]
    start: StartMessage | None
    scenario: Scenario | None
    fleet: str | None
    message_count: int
    invalid_messages: int
    truncated: bool
    problem: str | None
    raw_messages: int = 0
    """Of ``invalid_messages``, those the recorder kept raw (bytes that were no valid
    message, keys off the fleet's contract: ``bus.recording.raw``)."""


def fill_true_errors(robots: dict[str, RobotSeries], scenario: Scenario) -> None:
    """Fill each follower's ``true_error`` from its leader's state of the same tick (a
    robot the scenario does not hold, or one with no leader, gets NaN rows)."""
    rate = scenario.control_rate_hz
    ids = {r.id for r in scenario.robots}
    for series in robots.values():
        series.true_error = np.full_like(series.error, np.nan)
        if series.leader_id is None or series.robot_id not in ids:
            continue
        d = scenario.robot_by_id(series.robot_id).physical(scenario.robot).lookahead_m
        ticks = np.rint(series.sim_time_s * rate).astype(np.int64)
        leaders = np.array(series.leaders)
        for leader_id in set(series.leaders) - {""}:
            lead = robots.get(leader_id)
            if lead is None or lead.sim_time_s.size == 0:
                continue
            lead_ticks = np.rint(lead.sim_time_s * rate).astype(np.int64)
            order = np.argsort(lead_ticks, kind="stable")
            sorted_ticks = lead_ticks[order]
            mine = np.flatnonzero(leaders == leader_id)
            pos = np.clip(np.searchsorted(sorted_ticks, ticks[mine]), 0, sorted_ticks.size - 1)
            found = sorted_ticks[pos] == ticks[mine]
            rows, match = mine[found], order[pos[found]]
            if rows.size == 0:
                continue
            ref = series.reference[rows]
            reference = ReferenceSample(ref[:, 0], ref[:, 1], ref[:, 2], ref[:, 3])
            err = formation_error(series.pose[rows], lead.pose[match], reference, d)
            series.true_error[rows] = np.stack([err.ex_m, err.ey_m, err.etheta_rad], axis=-1)
