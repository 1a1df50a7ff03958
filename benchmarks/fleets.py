"""Synthetic fleets of any size for benchmarks: a wedge of rows behind a circling (or
straight-driving) leader."""

from __future__ import annotations

from typing import Any

from robots.scenario import Scenario
from robots.scenario_toml import scenario_toml

__all__ = ["wedge_fleet", "wedge_fleet_toml"]


_PATHS: dict[str, dict[str, Any]] = {
    "circle": {"kind": "circle", "speed_mps": 0.05, "radius_m": 2.0},
    "line": {"kind": "line", "speed_mps": 0.05},
}


def _wedge_data(robots: int, duration_s: float, name: str, path: str) -> dict[str, Any]:
    """The scenario mapping (as a TOML file would decode) of ``wedge_fleet``."""
    entries: list[dict[str, Any]] = [{"id": "r0", "trajectory": _PATHS[path]}]
    for k in range(1, robots):
        entry: dict[str, Any] = {
            "id": f"r{k}",
            "leader": "r0" if k <= 2 else f"r{k - 2}",
            "l_m": 0.3,
            "phi_deg": 140.0 if k % 2 else -140.0,
        }
        if k <= 2:
            entry["initial_error"] = {"ex_m": 0.02, "ey_m": -0.02}
        entries.append(entry)
    return {"name": name, "duration_s": duration_s, "robot": {"gains": [1.5, 1.5]},
            "robots": entries}


def wedge_fleet(robots: int, duration_s: float, name: str = "bench",
                path: str = "circle") -> Scenario:
    """``robots`` robots: a leader on a 2 m circle (or a straight line, ``path="line"``)
    and V-shaped chains behind it.

    Follower k follows follower k-2 (or the leader), alternating sides, so the fleet is a
    tree of depth about robots/2 with two branches. The first two followers' initial errors
    travel down the chains (leader-follower chains are not string-stable), so in a deep
    wedge the last followers have not converged after 10 s even in the ideal run.
    """
    return Scenario.model_validate(_wedge_data(robots, duration_s, name, path))


def wedge_fleet_toml(robots: int, duration_s: float, name: str = "bench",
                     path: str = "circle") -> str:
    """``wedge_fleet(robots, duration_s, name, path)`` as the text of a scenario file, for
    runs whose processes read the scenario from disk."""
    return scenario_toml(_wedge_data(robots, duration_s, name, path))
