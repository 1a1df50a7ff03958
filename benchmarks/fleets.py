"""Synthetic fleets of any size for benchmarks: a wedge of rows behind a circling leader."""

from __future__ import annotations

from typing import Any

from robots.scenario import Scenario

__all__ = ["wedge_fleet"]


def wedge_fleet(robots: int, duration_s: float, name: str = "bench") -> Scenario:
    """``robots`` robots: a leader on a 2 m circle and V-shaped chains behind it.

    Follower k follows follower k-2 (or the leader), alternating sides, so the fleet is a
    tree of depth about robots/2 with two branches.
    """
    entries: list[dict[str, Any]] = [
        {"id": "r0", "trajectory": {"kind": "circle", "speed_mps": 0.05, "radius_m": 2.0}}
    ]
    for k in range(1, robots):
        leader = "r0" if k <= 2 else f"r{k - 2}"
        entries.append({
            "id": f"r{k}",
            "leader": leader,
            "l_m": 0.3,
            "phi_deg": 140.0 if k % 2 else -140.0,
            "initial_error": {"ex_m": 0.02, "ey_m": -0.02} if k <= 2 else None,
        })
    for e in entries:
        if e.get("initial_error") is None:
            e.pop("initial_error", None)
    return Scenario.model_validate(
        {"name": name, "duration_s": duration_s, "robot": {"gains": [1.5, 1.5]},
         "robots": entries}
    )
