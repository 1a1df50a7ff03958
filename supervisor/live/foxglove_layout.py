"""The Foxglove layout for watching a fleet: a 3D panel on the world frame, a plot of
each follower's formation errors e^x and e^y, a plot of each robot's state latency, and a
service call panel for ``set``.

Pure: ``fleet_layout`` returns the layout as the JSON the app imports (Layouts → Import
from file). ``foxglove_layout.json`` beside this module is the paper fleet's, made by it
(``formation view --write-layout`` writes one for any scenario).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from bus.foxglove import WORLD_FRAME, latency_topic, scene_topic
from bus.keys import state_key
from robots.scenario import Scenario

__all__ = ["LAYOUT_FILE", "fleet_layout", "layout_json"]

LAYOUT_FILE = Path(__file__).with_name("foxglove_layout.json")
"""The paper fleet's layout, shipped with the package for users to import."""

_COLOURS = ["#4e98e2", "#f5774d", "#61cbff", "#b87fe6", "#67c23a", "#e6a23c", "#f56c6c",
            "#909399"]


def _path(topic: str, field: str) -> str:
    # Topics without a leading slash are quoted in Foxglove message paths.
    return f'"{topic}".{field}'


def _series(values: list[tuple[str, str]]) -> list[dict[str, Any]]:
    return [{"value": value, "enabled": True, "timestampMethod": "receiveTime",
             "label": label, "color": _COLOURS[i % len(_COLOURS)]}
            for i, (value, label) in enumerate(values)]


def _plot(title: str, values: list[tuple[str, str]]) -> dict[str, Any]:
    return {"title": title, "paths": _series(values), "showXAxisLabels": True,
            "showYAxisLabels": True, "showLegend": True, "legendDisplay": "floating",
            "showPlotValuesInLegend": True, "isSynced": True, "xAxisVal": "timestamp",
            "sidebarDimension": 240}


def fleet_layout(fleet: str, scenario: Scenario) -> dict[str, Any]:
    """The layout for fleet ``fleet`` running ``scenario`` (its robots name the series)."""
    followers = [r.id for r in scenario.robots if r.leader is not None]
    errors = []
    for rid in followers:
        topic = state_key(fleet, rid)
        errors += [(_path(topic, "error.ex_m"), f"{rid} e_x m"),
                   (_path(topic, "error.ey_m"), f"{rid} e_y m")]
    latency = [(_path(latency_topic(fleet, r.id), "latency_ms"), f"{r.id} ms")
               for r in scenario.robots]
    example = {"robot": followers[0] if followers else "ROBOT", "l_m": 0.4, "phi_deg": 150.0,
               "duration_s": 5.0}
    three_d = {
        "cameraState": {"distance": 1.5, "perspective": False, "phi": 0.0,
                        "thetaOffset": 90.0, "target": [0.0, 0.0, 0.0],
                        "targetOffset": [0.0, 0.0, 0.0], "targetOrientation": [0, 0, 0, 1],
                        "fovy": 45.0, "near": 0.01, "far": 5000.0},
        "followMode": "follow-none",
        "followTf": WORLD_FRAME,
        "scene": {},
        "transforms": {},
        "topics": {scene_topic(fleet): {"visible": True}},
        "layers": {"grid": {"visible": True, "frameLocked": True, "label": "Grid (0.1 m)",
                            "instanceId": "grid", "layerId": "foxglove.Grid", "size": 4,
                            "divisions": 40, "lineWidth": 1, "color": "#248eff",
                            "position": [0, 0, 0], "rotation": [0, 0, 0]}},
        "publish": {"type": "point"},
        "imageMode": {},
    }
    return {
        "configById": {
            "3D!fleet": three_d,
            "Plot!errors": _plot("Formation errors e = l* - l (m, leader frame)", errors),
            "Plot!latency": _plot("State latency (ms)", latency),
            "CallService!set": {"serviceName": "set", "layout": "vertical",
                                "timeoutSeconds": 10,
                                "requestPayload": json.dumps(example, indent=2)},
        },
        "globalVariables": {},
        "userNodes": {},
        "playbackConfig": {"speed": 1.0},
        "layout": {
            "direction": "row", "splitPercentage": 55, "first": "3D!fleet",
            "second": {"direction": "column", "splitPercentage": 40, "first": "Plot!errors",
                       "second": {"direction": "column", "splitPercentage": 55,
                                  "first": "Plot!latency", "second": "CallService!set"}},
        },
    }


def layout_json(fleet: str, scenario: Scenario) -> str:
    """``fleet_layout`` as the file's text."""
    return json.dumps(fleet_layout(fleet, scenario), indent=2) + "\n"
