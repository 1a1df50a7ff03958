"""Robot states as Foxglove's well-known 3D messages: frame transforms and scene entities.

Pure conversion, no I/O beyond reading the two vendored schemas: ``frame_transform``
places a robot's frame ``<robot_id>`` in the frame ``world`` (z up, the plane of motion
z = 0), and ``scene_update`` draws the robot in its own frame (body, wheels, heading
arrow, name) and, for a follower, its formation target l* in its leader's frame with a
line from where its controlled point is (l = l* − e) to where it should be.
``FleetScene`` adds what needs the fleet's recent past: a trail of each robot's last
seconds and each follower's link to its leader. ``state_latency`` is a state's latency
(receipt minus stamp) as a message of its own, for the Plot panel. Export
(``formation export --foxglove``), the live view and log playback all convert here.

Both are JSON messages (``message_encoding`` ``json``) of the official Foxglove JSON
schemas ``foxglove.FrameTransform`` and ``foxglove.SceneUpdate``, vendored unchanged in
``bus/schemas/`` (see the README there). Times are ``{"sec", "nsec"}`` of the state's
``stamp_ns``.
"""

from __future__ import annotations

import json
import math
from collections import deque
from collections.abc import Callable
from functools import cache
from pathlib import Path
from typing import Any

from pydantic import BaseModel

from bus.keys import ROOT, state_key
from bus.messages import RobotState
from robots.scenario import RobotDefaults, Scenario

__all__ = [
    "FRAME_TRANSFORM",
    "SCENE_UPDATE",
    "STATE_LATENCY",
    "TRAIL_S",
    "TRAIL_STEP_S",
    "WORLD_FRAME",
    "FleetScene",
    "StateLatency",
    "foxglove_time",
    "frame_transform",
    "latency_topic",
    "scenario_geometry",
    "scene_topic",
    "scene_update",
    "schema_data",
    "state_latency",
    "transform_topic",
    "wire_schema",
    "yaw_quaternion",
]

FRAME_TRANSFORM = "foxglove.FrameTransform"
SCENE_UPDATE = "foxglove.SceneUpdate"
STATE_LATENCY = "formation.StateLatency"
TRAIL_S = 5.0
"""How far back a robot's trail reaches (s of state stamps)."""
TRAIL_STEP_S = 0.1
"""Spacing of a trail's points (s of state stamps): 50 points for the default 5 s."""
WORLD_FRAME = "world"
"""The fixed frame every robot frame hangs from (the scenario's world frame)."""

_SCHEMA_DIR = Path(__file__).with_name("schemas")
_SCHEMA_FILES = {FRAME_TRANSFORM: "FrameTransform.json", SCENE_UPDATE: "SceneUpdate.json"}

JsonDict = dict[str, Any]

_LEADER_RGBA = (0.20, 0.45, 0.90, 1.0)
_FOLLOWER_RGBA = (0.95, 0.55, 0.10, 1.0)
_SATURATED_RGBA = (0.90, 0.10, 0.10, 1.0)
_WHEEL_RGBA = (0.15, 0.15, 0.15, 1.0)
_TARGET_RGBA = (0.10, 0.80, 0.30, 0.45)
_POINT_RGBA = (0.10, 0.80, 0.30, 1.0)
_TEXT_RGBA = (1.0, 1.0, 1.0, 1.0)
_TRAIL_RGBA = (0.60, 0.60, 0.60, 0.8)
_LINK_RGBA = (0.55, 0.55, 0.95, 0.8)


def transform_topic(fleet: str) -> str:
    """Topic of the fleet's ``foxglove.FrameTransform`` messages, one per robot state."""
    return f"{ROOT}/{fleet}/tf"


def scene_topic(fleet: str) -> str:
    """Topic of the fleet's ``foxglove.SceneUpdate`` messages, one per robot state."""
    return f"{ROOT}/{fleet}/scene"


def scenario_geometry(scenario: Scenario | None) -> Callable[[str], RobotDefaults]:
    """Each robot's dimensions in ``scenario`` by id (its own overrides on the fleet's
    defaults); an unknown id, or no scenario, gets the fleet's or the built-in defaults."""
    fleet_default = RobotDefaults() if scenario is None else scenario.robot
    own = {} if scenario is None else {r.id: r.physical(scenario.robot) for r in scenario.robots}
    return lambda robot_id: own.get(robot_id, fleet_default)


def latency_topic(fleet: str, robot_id: str) -> str:
    """Topic of robot ``robot_id``'s ``formation.StateLatency`` messages, one per state."""
    return state_key(fleet, robot_id).removesuffix("/state") + "/latency"


@cache
def schema_data(name: str) -> bytes:
    """The JSON schema ``name``: the official Foxglove ``FRAME_TRANSFORM`` or
    ``SCENE_UPDATE``, or the project's ``STATE_LATENCY``."""
    if name == STATE_LATENCY:
        return wire_schema(StateLatency)
    try:
        filename = _SCHEMA_FILES[name]
    except KeyError:
        known = sorted([*_SCHEMA_FILES, STATE_LATENCY])
        raise ValueError(f"schema {name!r}: expected one of {', '.join(known)}") from None
    return (_SCHEMA_DIR / filename).read_bytes()


@cache
def wire_schema(model: type[BaseModel]) -> bytes:
    """``model``'s JSON schema as the recordings carry it (compact JSON of pydantic's
    ``model_json_schema``), so a channel served live matches the recorded one."""
    return json.dumps(model.model_json_schema(), separators=(",", ":")).encode()


class StateLatency(BaseModel):
    """How long a robot state took from its sender to whoever received it (the live view,
    or in a log the recorder): ``latency_ms`` = (received_ns − stamp_ns) / 1e6."""

    robot_id: str
    seq: int
    stamp_ns: int
    received_ns: int
    latency_ms: float



def state_latency(state: RobotState, received_ns: int) -> JsonDict:
    """The ``formation.StateLatency`` of ``state`` received at ``received_ns`` (integer ns
    since the Unix epoch, the clock of ``stamp_ns``)."""
    return {"robot_id": state.robot_id, "seq": state.seq, "stamp_ns": state.stamp_ns,
            "received_ns": received_ns, "latency_ms": (received_ns - state.stamp_ns) / 1e6}


def foxglove_time(stamp_ns: int) -> dict[str, int]:
    """``stamp_ns`` (integer ns, >= 0) as Foxglove's ``{"sec", "nsec"}`` time."""
    sec, nsec = divmod(stamp_ns, 1_000_000_000)
    return {"sec": sec, "nsec": nsec}


def yaw_quaternion(theta_rad: float) -> dict[str, float]:
    """The rotation by ``theta_rad`` about +z as a unit quaternion ``{x, y, z, w}``."""
    half = 0.5 * theta_rad
    return {"x": 0.0, "y": 0.0, "z": math.sin(half), "w": math.cos(half)}


def _vec(x: float, y: float, z: float) -> dict[str, float]:
    return {"x": x, "y": y, "z": z}


def _rgba(c: tuple[float, float, float, float]) -> dict[str, float]:
    return {"r": c[0], "g": c[1], "b": c[2], "a": c[3]}


_IDENTITY = {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}
_WHEEL_AXIS_ALONG_Y = {"x": math.sqrt(0.5), "y": 0.0, "z": 0.0, "w": math.sqrt(0.5)}


def _pose(x: float, y: float, z: float, orientation: dict[str, float] | None = None
          ) -> JsonDict:
    return {"position": _vec(x, y, z), "orientation": dict(orientation or _IDENTITY)}


def frame_transform(state: RobotState) -> JsonDict:
    """A ``foxglove.FrameTransform`` placing frame ``state.robot_id`` (origin at the axle
    centre, +x the heading) in ``WORLD_FRAME`` at ``state.pose``, time ``state.stamp_ns``."""
    return {
        "timestamp": foxglove_time(state.stamp_ns),
        "parent_frame_id": WORLD_FRAME,
        "child_frame_id": state.robot_id,
        "translation": _vec(state.pose.x_m, state.pose.y_m, 0.0),
        "rotation": yaw_quaternion(state.pose.theta_rad),
    }


def _entity(state: RobotState, entity_id: str, frame_id: str, **primitives: list[JsonDict]
            ) -> JsonDict:
    entity: JsonDict = {
        "timestamp": foxglove_time(state.stamp_ns),
        "frame_id": frame_id,
        "id": entity_id,
        "lifetime": {"sec": 0, "nsec": 0},
        "frame_locked": True,
        "metadata": [
            {"key": "mode", "value": state.mode},
            {"key": "saturated", "value": "true" if state.saturated else "false"},
        ],
    }
    for kind in ("arrows", "cubes", "spheres", "cylinders", "lines", "triangles", "texts",
                 "models"):
        entity[kind] = primitives.get(kind, [])
    return entity


def _body_entity(state: RobotState, geometry: RobotDefaults) -> JsonDict:
    r, D, d = geometry.wheel_radius_m, geometry.half_axle_m, geometry.lookahead_m
    is_follower = state.leader is not None
    colour = _SATURATED_RGBA if state.saturated else (
        _FOLLOWER_RGBA if is_follower else _LEADER_RGBA)
    top_m = 1.6 * r
    body = {
        "pose": _pose(0.0, 0.0, r),
        "size": _vec(1.6 * D, 1.6 * D, 1.2 * r),
        "bottom_scale": 1.0, "top_scale": 1.0,
        "color": _rgba(colour),
    }
    wheels = [
        {
            "pose": _pose(0.0, side * D, r, _WHEEL_AXIS_ALONG_Y),
            "size": _vec(2.0 * r, 2.0 * r, 0.25 * D),
            "bottom_scale": 1.0, "top_scale": 1.0,
            "color": _rgba(_WHEEL_RGBA),
        }
        for side in (1.0, -1.0)
    ]
    heading = {
        "pose": _pose(0.0, 0.0, top_m + 0.1 * D),
        "shaft_length": D, "shaft_diameter": 0.2 * D,
        "head_length": 0.6 * D, "head_diameter": 0.5 * D,
        "color": _rgba(colour),
    }
    label = {
        "pose": _pose(0.0, 0.0, top_m + 0.8 * D),
        "billboard": True, "font_size": 14.0, "scale_invariant": True,
        "color": _rgba(_TEXT_RGBA), "text": state.robot_id,
    }
    spheres = []
    if is_follower:
        # The controlled point the law steers onto l*: d ahead of the axle centre.
        spheres.append({"pose": _pose(d, 0.0, r), "size": _vec(0.3 * D, 0.3 * D, 0.3 * D),
                        "color": _rgba(_POINT_RGBA)})
    return _entity(state, state.robot_id, state.robot_id, cylinders=[body, *wheels],
                   arrows=[heading], texts=[label], spheres=spheres)


def _formation_entity(state: RobotState, geometry: RobotDefaults) -> JsonDict | None:
    if state.leader is None or state.reference is None:
        return None
    r, D = geometry.wheel_radius_m, geometry.half_axle_m
    ref = state.reference
    tx, ty = ref.l_m * math.cos(ref.phi_rad), ref.l_m * math.sin(ref.phi_rad)
    target = {"pose": _pose(tx, ty, r), "size": _vec(0.6 * D, 0.6 * D, 0.6 * D),
              "color": _rgba(_TARGET_RGBA)}
    lines = []
    if state.error is not None:
        lx, ly = tx - state.error.ex_m, ty - state.error.ey_m
        lines.append({
            "type": 0,  # LINE_STRIP
            "pose": _pose(0.0, 0.0, r),
            "thickness": 2.0, "scale_invariant": True,
            "points": [_vec(lx, ly, 0.0), _vec(tx, ty, 0.0)],
            "color": _rgba(_POINT_RGBA), "colors": [], "indices": [],
        })
    return _entity(state, _formation_id(state.robot_id), state.leader.id, spheres=[target],
                   lines=lines)


def _formation_id(robot_id: str) -> str:
    return f"{robot_id}/formation"


def scene_update(state: RobotState, geometry: RobotDefaults) -> JsonDict:
    """A ``foxglove.SceneUpdate`` drawing the robot of ``state``, sized by ``geometry``.

    Entities, all frame-locked, replaced by the next update of the same robot:

    * ``<robot_id>`` in frame ``<robot_id>``: the body (a cylinder of diameter
      1.6·half_axle), two wheels of radius ``wheel_radius_m`` at ±half_axle, a heading
      arrow along +x and the robot's name; for a follower also a small sphere at its
      controlled point (``lookahead_m`` ahead). Blue for a leader, orange for a follower,
      red while the wheel speeds are saturated.
    * ``<robot_id>/formation`` in the frame of its current leader (followers only): a
      translucent sphere at l* = l*(cos φ*, sin φ*) and a line to it from l = l* − e. A
      state without a reference deletes it.
    """
    entities = [_body_entity(state, geometry)]
    deletions: list[JsonDict] = []
    formation = _formation_entity(state, geometry)
    if formation is not None:
        entities.append(formation)
    elif state.leader is not None:
        deletions.append({"timestamp": foxglove_time(state.stamp_ns), "type": 0,
                          "id": _formation_id(state.robot_id)})
    return {"deletions": deletions, "entities": entities}


def _line(frame_id: str, entity_id: str, stamp_ns: int, points: list[dict[str, float]],
          colour: tuple[float, float, float, float], *, z_m: float, frame_locked: bool,
          thickness_px: float) -> JsonDict:
    return {
        "timestamp": foxglove_time(stamp_ns), "frame_id": frame_id, "id": entity_id,
        "lifetime": {"sec": 0, "nsec": 0}, "frame_locked": frame_locked, "metadata": [],
        "arrows": [], "cubes": [], "spheres": [], "cylinders": [], "triangles": [],
        "texts": [], "models": [],
        "lines": [{
            "type": 0,  # LINE_STRIP
            "pose": _pose(0.0, 0.0, z_m), "thickness": thickness_px, "scale_invariant": True,
            "points": points, "color": _rgba(colour), "colors": [], "indices": [],
        }],
    }


class FleetScene:
    """Scene updates that also show the fleet's recent past, one robot state at a time.

    ``update(state)`` is ``scene_update(state, geometry(state.robot_id))`` with two more
    entities: ``<robot_id>/trail`` in ``WORLD_FRAME``, a line through the robot's axle
    positions of the last ``trail_s`` seconds of stamps, a point every ``trail_step_s``
    (sent only by the updates that add a point: it stays drawn in between, and the
    messages stay small), and, for a follower with a reference, ``<robot_id>/link`` in
    its leader's frame, a line from the leader's axle centre to the follower's controlled
    point l = l* − e (deleted when the reference goes). Feed states in stamp order per
    robot; a stamp earlier than the last one seen (a seek back in a log) starts that
    robot's trail over. ``geometry(robot_id)`` gives a robot's dimensions.
    """

    def __init__(self, geometry: Callable[[str], RobotDefaults], *, trail_s: float = TRAIL_S,
                 trail_step_s: float = TRAIL_STEP_S) -> None:
        if not (trail_s >= 0.0 and trail_step_s > 0.0):
            raise ValueError(f"trail_s {trail_s!r}, trail_step_s {trail_step_s!r}: expected "
                             "trail_s >= 0 and trail_step_s > 0")
        self._geometry = geometry
        self._trail_ns = round(trail_s * 1e9)
        self._step_ns = round(trail_step_s * 1e9)
        self._trails: dict[str, deque[tuple[int, float, float]]] = {}
        self._last_ns: dict[str, int] = {}

    def reset(self) -> None:
        """Forget every trail (after a seek)."""
        self._trails.clear()
        self._last_ns.clear()

    def _trail_points(self, state: RobotState, always: bool) -> list[dict[str, float]] | None:
        """The trail's points when ``state`` adds one to it (or ``always``), else None."""
        rid, now = state.robot_id, state.stamp_ns
        trail = self._trails.setdefault(rid, deque())
        if now < self._last_ns.get(rid, now):
            trail.clear()
        self._last_ns[rid] = now
        if trail and now - trail[-1][0] < self._step_ns:
            return [_vec(x, y, 0.0) for _, x, y in trail] if always else None
        trail.append((now, state.pose.x_m, state.pose.y_m))
        while trail[0][0] < now - self._trail_ns:
            trail.popleft()
        return [_vec(x, y, 0.0) for _, x, y in trail]

    def update(self, state: RobotState, *, whole_trail: bool = False) -> JsonDict:
        """The ``foxglove.SceneUpdate`` of ``state`` (see the class docstring); with
        ``whole_trail`` the trail is sent even without a new point (after a seek)."""
        geometry = self._geometry(state.robot_id)
        update = scene_update(state, geometry)
        r = geometry.wheel_radius_m
        trail = self._trail_points(state, whole_trail)
        if trail is not None:
            update["entities"].append(_line(
                WORLD_FRAME, f"{state.robot_id}/trail", state.stamp_ns, trail, _TRAIL_RGBA,
                z_m=0.0, frame_locked=False, thickness_px=1.5))
        link_id = f"{state.robot_id}/link"
        if state.leader is not None and state.reference is not None and state.error is not None:
            ref, err = state.reference, state.error
            lx = ref.l_m * math.cos(ref.phi_rad) - err.ex_m
            ly = ref.l_m * math.sin(ref.phi_rad) - err.ey_m
            update["entities"].append(_line(
                state.leader.id, link_id, state.stamp_ns, [_vec(0.0, 0.0, 0.0), _vec(lx, ly, 0.0)],
                _LINK_RGBA, z_m=r, frame_locked=True, thickness_px=1.0))
        elif state.leader is not None:
            update["deletions"].append({"timestamp": foxglove_time(state.stamp_ns), "type": 0,
                                        "id": link_id})
        return update
