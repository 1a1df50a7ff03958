"""What the network cost, from a recording: per-topic rate, loss and latency, and the age
of the leader state each follower's control step used.

All reductions are vectorised over numpy arrays of the raw MCAP fields, so a log of a
million messages takes no longer to reduce than to read.
"""

from __future__ import annotations

import itertools
from collections.abc import Iterable

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel

from supervisor.offline.series import RobotSeries, TopicSeries

__all__ = [
    "IMPLAUSIBLE_DELAY_MS", "AgeBin", "AgeReport", "ClockOffset", "TopicReport", "age_report",
    "has_network", "leader_age_clock_offset", "leader_age_ms", "sequence_gaps",
    "topic_clock_offset", "topic_report"]

IMPLAUSIBLE_DELAY_MS = (-1.0, 1000.0)
"""The smallest one-way delay of a link between two clocks is plausible within these
bounds (ms): below, a message arrived before it was sent; above, not one of the link's
messages came through in under a second. Outside them the two clocks disagree."""


class ClockOffset(BaseModel):
    """Two clocks of one link that disagree: ``sender``'s stamps against ``receiver``'s
    (the recorder's receipt time, or a follower's own stamp for the leader state it
    used). ``min_delay_ms`` is the smallest delay seen; ``offset_ms`` estimates how far
    the sender's clock is ahead of the receiver's (its negative: behind), taking the
    fastest message to have taken no time."""

    link: str
    sender: str
    receiver: str
    messages: int
    min_delay_ms: float
    offset_ms: float

    def line(self) -> str:
        """One line for a person: what was seen and the offset it implies."""
        ahead = "ahead of" if self.offset_ms > 0 else "behind"
        return (f"clock offset on {self.link}: delays from {self.min_delay_ms:.1f} ms over "
                f"{self.messages} messages; {self.sender}'s clock is about "
                f"{abs(self.offset_ms):.0f} ms {ahead} {self.receiver}'s, so its latencies "
                f"and ages are off by as much")


def _clock_offset(link: str, sender: str, receiver: str, delay_ns: NDArray[np.int64]
                  ) -> ClockOffset | None:
    if delay_ns.size == 0:
        return None
    min_ms = float(delay_ns.min()) / 1e6
    low, high = IMPLAUSIBLE_DELAY_MS
    if low <= min_ms <= high:
        return None
    return ClockOffset(link=link, sender=sender, receiver=receiver,
                       messages=int(delay_ns.size), min_delay_ms=min_ms, offset_ms=-min_ms)


class TopicReport(BaseModel):
    """One channel: ``lost`` counts the gaps in ``sequence``; latency is
    ``log_time - publish_time`` (receipt at the recorder minus the sender's stamp)."""

    topic: str
    schema_name: str
    count: int
    rate_hz: float | None
    lost: int
    latency_ms_p50: float
    latency_ms_p90: float
    latency_ms_p99: float
    latency_ms_max: float


class AgeBin(BaseModel):
    age_ms_min: float
    age_ms_max: float
    states: int
    mean_error_m: float


class AgeReport(BaseModel):
    """Age of the leader state used at each control step: own stamp minus the stamp of
    the leader state it names; and the position error against that age."""

    states: int
    age_ms_p50: float
    age_ms_p99: float
    age_ms_max: float
    error_slope_m_per_s: float | None
    """Least-squares slope of position error against age (m of error per s of age)."""
    bins: list[AgeBin]


def sequence_gaps(sequence: NDArray[np.int64]) -> int:
    """How many sequence numbers are missing between the lowest and the highest of
    ``sequence`` (shape ``(n,)``, in any order, repeats counted once): the messages lost
    on the way. 0 for an empty array."""
    if sequence.size == 0:
        return 0
    unique = np.unique(sequence)
    return int(unique[-1] - unique[0] + 1 - unique.size)


def has_network(topics: Iterable[TopicSeries]) -> bool:
    """Whether the messages crossed a network: some message was received at another
    instant than it was stamped. A simulated log (``formation simulate``) stamps both
    times with the sim time, so its latencies and ages are zero by construction."""
    return any(bool(np.any(t.log_time_ns != t.publish_time_ns)) for t in topics)


def topic_report(series: TopicSeries) -> TopicReport:
    latency_ms = (series.log_time_ns - series.publish_time_ns).astype(np.float64) / 1e6
    times = series.log_time_ns
    span_ns = int(times.max() - times.min()) if times.size else 0
    if latency_ms.size > 1:
        p50, p90, p99 = np.percentile(latency_ms, [50, 90, 99])
    else:  # (numpy's percentile costs 60 us a call: a file of 65,535 one-message channels)
        p50 = p90 = p99 = float(latency_ms[0]) if latency_ms.size else 0.0
    return TopicReport(
        topic=series.topic,
        schema_name=series.schema_name,
        count=int(series.log_time_ns.size),
        rate_hz=None if span_ns <= 0 else (series.log_time_ns.size - 1) / (span_ns / 1e9),
        lost=sequence_gaps(series.sequence),
        latency_ms_p50=float(p50),
        latency_ms_p90=float(p90),
        latency_ms_p99=float(p99),
        latency_ms_max=float(latency_ms.max()) if latency_ms.size else 0.0,
    )


def topic_clock_offset(series: TopicSeries, sender: str) -> ClockOffset | None:
    """The clock offset between ``sender`` (who stamped the topic's messages) and the
    recorder, if its latencies (``log_time - publish_time``) are implausible."""
    return _clock_offset(f"{sender} -> recorder", sender, "the recorder",
                         series.log_time_ns - series.publish_time_ns)


def leader_age_clock_offset(series: RobotSeries) -> ClockOffset | None:
    """The clock offset between a follower and its leader, if the ages of the leader
    states it used (its stamp minus theirs) are implausible."""
    age_ns = series.stamp_ns - series.leader_stamp_ns
    used = series.leader_stamp_ns >= 0
    leader = series.leader_id or "its leader"
    return _clock_offset(f"{leader} -> {series.robot_id}", leader, series.robot_id,
                         age_ns[used])


def leader_age_ms(series: RobotSeries) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Age (ms) of the leader state each state used, and the mask of states that had one."""
    used = series.leader_stamp_ns >= 0
    age = (series.stamp_ns - series.leader_stamp_ns).astype(np.float64) / 1e6
    return age, used


def age_report(series: RobotSeries, bins: int = 5) -> AgeReport | None:
    """The age figures of one follower, or None if it never used a leader state."""
    age, used = leader_age_ms(series)
    tracking = used & np.array([m == "tracking" for m in series.modes], dtype=bool)
    if not tracking.any():
        return None
    a = age[tracking]
    err = series.true_position_error_m[tracking]
    slope = None
    if a.size >= 3 and np.ptp(a) > 0:
        slope = float(np.polyfit(a / 1e3, err, 1)[0])
    edges = np.unique(np.percentile(a, np.linspace(0, 100, bins + 1)))
    out = []
    for lo, hi in itertools.pairwise(edges):
        sel = (a >= lo) & ((a <= hi) if hi == edges[-1] else (a < hi))
        if sel.any():
            out.append(AgeBin(age_ms_min=float(lo), age_ms_max=float(hi), states=int(sel.sum()),
                              mean_error_m=float(err[sel].mean())))
    p50, p99 = np.percentile(a, [50, 99])
    return AgeReport(states=int(a.size), age_ms_p50=float(p50), age_ms_p99=float(p99),
                     age_ms_max=float(a.max()), error_slope_m_per_s=slope, bins=out)
