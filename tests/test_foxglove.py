"""Foxglove export: the original recording copied unchanged, 3D messages beside it."""

from __future__ import annotations

import itertools
import json
import math
from pathlib import Path
from typing import Any

import jsonschema
import pytest
from mcap.reader import make_reader

from bus.foxglove import (
    FRAME_TRANSFORM,
    SCENE_UPDATE,
    STATE_LATENCY,
    FleetScene,
    foxglove_time,
    frame_transform,
    latency_topic,
    scene_topic,
    scene_update,
    schema_data,
    state_latency,
    transform_topic,
    yaw_quaternion,
)
from bus.keys import state_key
from bus.messages import (
    ErrorState,
    LeaderStamp,
    Pose2D,
    ReferenceState,
    RobotState,
    Twist2D,
    WheelSpeeds,
)
from bus.recording import LogReader, LogWriter
from robots.errors import LogError
from robots.scenario import RobotDefaults, Scenario
from robots.simulation import simulate
from supervisor.offline.export_cmd import run_export
from supervisor.offline.simulation_log import write_trace

Row = tuple[Any, ...]


def _state(robot_id: str = "follower", *, theta_rad: float = 0.0, stamp_ns: int = 0,
           leader: str | None = "leader") -> RobotState:
    return RobotState(
        robot_id=robot_id, seq=0, stamp_ns=stamp_ns, sim_time_s=stamp_ns * 1e-9,
        mode="tracking" if leader else "leading",
        pose=Pose2D(x_m=0.25, y_m=-0.5, theta_rad=theta_rad),
        twist=Twist2D(v_mps=0.05, omega_rad_s=0.0),
        wheels=WheelSpeeds(left_rad_s=5.0, right_rad_s=5.0),
        leader=None if leader is None else LeaderStamp(id=leader, seq=0, stamp_ns=stamp_ns),
        reference=None if leader is None else ReferenceState(
            l_m=0.3, phi_rad=2 * math.pi / 3, dl_mps=0.0, dphi_rad_s=0.0),
        error=None if leader is None else ErrorState(ex_m=0.1, ey_m=0.05, etheta_rad=0.2),
    )


def _read(path: Path) -> tuple[list[Row], dict[str, dict[str, str]]]:
    """Every message of ``path`` through the official reader, with its channel and schema."""
    rows: list[Row] = []
    with path.open("rb") as f:
        reader = make_reader(f)
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            rows.append((
                channel.topic, channel.message_encoding, dict(channel.metadata),
                None if schema is None else (schema.name, schema.encoding, bytes(schema.data)),
                message.log_time, message.publish_time, message.sequence, bytes(message.data),
            ))
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    return rows, metadata


def _validator(schema: str) -> jsonschema.protocols.Validator:
    data = json.loads(schema_data(schema))
    cls = jsonschema.validators.validator_for(data)
    cls.check_schema(data)
    validator: jsonschema.protocols.Validator = cls(data)
    return validator


@pytest.fixture(scope="module")
def exported(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """A one-second simulated paper run and its Foxglove export."""
    folder = tmp_path_factory.mktemp("foxglove")
    scenario = Scenario(duration_s=1.0)
    log = folder / "sim.mcap"
    write_trace(log, simulate(scenario), scenario, "paper")
    out = folder / "sim-foxglove.mcap"
    assert run_export(log, out) == 0
    return log, out


def test_an_export_holds_every_original_message_and_record_unchanged(
    exported: tuple[Path, Path],
) -> None:
    log, out = exported
    original, original_meta = _read(log)
    rows, meta = _read(out)
    foxglove = {transform_topic("paper"), scene_topic("paper")}
    assert [r for r in rows if r[0] not in foxglove] == original
    assert meta == original_meta and "formation.scenario" in meta
    assert len(original) == 2 * 51 + 1


def test_every_foxglove_message_validates_against_the_official_schema(
    exported: tuple[Path, Path],
) -> None:
    _, out = exported
    validators = {FRAME_TRANSFORM: _validator(FRAME_TRANSFORM),
                  SCENE_UPDATE: _validator(SCENE_UPDATE)}
    topics = {transform_topic("paper"): FRAME_TRANSFORM, scene_topic("paper"): SCENE_UPDATE}
    counts = dict.fromkeys(topics, 0)
    rows, _ = _read(out)
    for topic, encoding, _meta, schema, *_times, data in rows:
        if topic in topics:
            assert encoding == "json"
            assert schema[:2] == (topics[topic], "jsonschema")
            assert schema[2] == schema_data(topics[topic])
            validators[topics[topic]].validate(json.loads(data))
            counts[topic] += 1
    assert counts == dict.fromkeys(topics, 2 * 51)


def test_each_frame_transform_puts_its_robot_at_its_pose_at_the_state_stamp(
    exported: tuple[Path, Path],
) -> None:
    log, out = exported
    poses = {}
    for msg in LogReader(log).messages():
        if msg.topic.endswith("/state"):
            state = json.loads(msg.data)
            poses[(state["robot_id"], msg.publish_time_ns)] = state
    rows, _ = _read(out)
    seen = 0
    for topic, _enc, _meta, _schema, log_time, publish_time, _seq, data in rows:
        if topic != transform_topic("paper"):
            continue
        tf = json.loads(data)
        state = poses[(tf["child_frame_id"], publish_time)]
        pose, theta = state["pose"], state["pose"]["theta_rad"]
        assert log_time == publish_time == state["stamp_ns"]
        assert tf["timestamp"] == {"sec": state["stamp_ns"] // 10**9,
                                   "nsec": state["stamp_ns"] % 10**9}
        assert tf["parent_frame_id"] == "world"
        assert tf["translation"] == {"x": pose["x_m"], "y": pose["y_m"], "z": 0.0}
        assert tf["rotation"] == pytest.approx(
            {"x": 0.0, "y": 0.0, "z": math.sin(theta / 2), "w": math.cos(theta / 2)})
        seen += 1
    assert seen == len(poses) == 2 * 51
    follower_turned = [s for s in poses.values() if abs(s["pose"]["theta_rad"]) > 0.1]
    assert follower_turned, "the paper's follower starts 30 degrees off the leader's heading"


@pytest.mark.parametrize("theta_rad", [0.0, math.pi / 2, -math.pi / 3, math.pi, 2.5])
def test_a_frame_transform_rotates_the_robot_x_axis_onto_its_heading(theta_rad: float) -> None:
    q = frame_transform(_state(theta_rad=theta_rad))["rotation"]
    assert math.isclose(q["x"] ** 2 + q["y"] ** 2 + q["z"] ** 2 + q["w"] ** 2, 1.0)
    # First column of the rotation matrix of q: where the child's +x points in the parent.
    x_axis = (1 - 2 * q["z"] ** 2, 2 * q["z"] * q["w"])
    assert x_axis == pytest.approx((math.cos(theta_rad), math.sin(theta_rad)), abs=1e-12)
    assert q == yaw_quaternion(theta_rad)


@pytest.mark.parametrize(("stamp_ns", "sec", "nsec"), [
    (0, 0, 0), (999_999_999, 0, 999_999_999), (1_500_000_123, 1, 500_000_123),
    (1_765_000_000_000_000_001, 1_765_000_000, 1),
])
def test_foxglove_times_are_the_stamp_split_into_sec_and_nsec(
    stamp_ns: int, sec: int, nsec: int,
) -> None:
    assert foxglove_time(stamp_ns) == {"sec": sec, "nsec": nsec}
    assert frame_transform(_state(stamp_ns=stamp_ns))["timestamp"] == {"sec": sec, "nsec": nsec}


def test_a_scene_update_sizes_the_robot_from_its_geometry_and_marks_its_target() -> None:
    geometry = RobotDefaults(wheel_radius_m=0.02, half_axle_m=0.05, lookahead_m=0.07)
    update = scene_update(_state(), geometry)
    _validator(SCENE_UPDATE).validate(update)
    body, formation = update["entities"]
    assert (body["id"], body["frame_id"]) == ("follower", "follower")
    wheels = [c for c in body["cylinders"] if abs(c["pose"]["position"]["y"]) > 0]
    assert sorted(w["pose"]["position"]["y"] for w in wheels) == [-0.05, 0.05]
    assert all(w["size"]["x"] == w["size"]["y"] == 0.04 for w in wheels)
    assert body["spheres"][0]["pose"]["position"]["x"] == 0.07
    assert body["arrows"][0]["pose"]["orientation"] == {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}
    assert (formation["id"], formation["frame_id"]) == ("follower/formation", "leader")
    target = formation["spheres"][0]["pose"]["position"]
    assert (target["x"], target["y"]) == pytest.approx(
        (0.3 * math.cos(2 * math.pi / 3), 0.3 * math.sin(2 * math.pi / 3)))
    start, end = formation["lines"][0]["points"]
    assert (end["x"] - start["x"], end["y"] - start["y"]) == pytest.approx((0.1, 0.05))


def test_a_leader_has_no_formation_target_and_a_follower_without_reference_loses_it() -> None:
    leader = scene_update(_state("leader", leader=None), RobotDefaults())
    assert [e["id"] for e in leader["entities"]] == ["leader"]
    assert leader["deletions"] == []
    waiting = _state().model_copy(update={"reference": None, "error": None, "mode": "waiting"})
    update = scene_update(waiting, RobotDefaults())
    _validator(SCENE_UPDATE).validate(update)
    assert [e["id"] for e in update["entities"]] == ["follower"]
    assert [d["id"] for d in update["deletions"]] == ["follower/formation"]


def test_the_vendored_schemas_carry_the_well_known_names() -> None:
    for name in (FRAME_TRANSFORM, SCENE_UPDATE):
        assert json.loads(schema_data(name))["title"] == name
    with pytest.raises(ValueError, match="expected one of"):
        schema_data("foxglove.Nothing")


def test_a_log_cut_short_exports_its_complete_part_with_a_warning(
    tmp_path: Path, capsys: pytest.CaptureFixture[str],
) -> None:
    log = tmp_path / "cut.mcap"
    with LogWriter(log, chunk_size=4096) as writer:
        for seq in range(400):
            state = _state("leader", leader=None, stamp_ns=seq * 20_000_000)
            writer.write(state_key("f", "leader"), state.model_copy(update={"seq": seq}),
                         log_time_ns=state.stamp_ns)
    log.write_bytes(log.read_bytes()[: log.stat().st_size * 2 // 3])
    readable = [m for m in LogReader(log).messages()]
    assert 0 < len(readable) < 400
    out = tmp_path / "out.mcap"
    assert run_export(log, out) == 0
    err = capsys.readouterr().err
    assert "cut short" in err and f"exported its {len(readable)} complete messages" in err
    rows, _ = _read(out)
    copied = [r for r in rows if r[0] == state_key("f", "leader")]
    assert [(r[4], r[5], r[6], r[7]) for r in copied] == [
        (m.log_time_ns, m.publish_time_ns, m.sequence, m.data) for m in readable]
    assert sum(r[0] == transform_topic("f") for r in rows) == len(readable)
    assert not list(tmp_path.glob("*.part"))


@pytest.mark.parametrize(("name", "content", "problem"), [
    ("missing.mcap", None, "no such file"),
    ("text.mcap", b"not a recording\n", "not an MCAP file"),
])
def test_a_missing_or_non_mcap_input_is_a_log_error(
    tmp_path: Path, name: str, content: bytes | None, problem: str,
) -> None:
    log = tmp_path / name
    if content is not None:
        log.write_bytes(content)
    with pytest.raises(LogError, match=problem):
        run_export(log, tmp_path / "out.mcap")
    assert not (tmp_path / "out.mcap").exists()


def test_an_export_refuses_to_overwrite_its_input(exported: tuple[Path, Path]) -> None:
    log, _ = exported
    before = log.read_bytes()
    with pytest.raises(LogError, match="overwrite its input"):
        run_export(log, log)
    assert log.read_bytes() == before


def _moving(robot_id: str, t_s: float, **kw: Any) -> RobotState:
    """``_state`` at ``t_s`` with the axle at (t_s, 0): one metre a second along +x."""
    state = _state(robot_id, stamp_ns=round(t_s * 1e9), **kw)
    return state.model_copy(update={"pose": Pose2D(x_m=t_s, y_m=0.0, theta_rad=0.0)})


def _entity(update: dict[str, Any], entity_id: str) -> dict[str, Any]:
    return next(e for e in update["entities"] if e["id"] == entity_id)


def test_a_fleet_scene_adds_a_trail_of_the_last_seconds_to_each_scene_update() -> None:
    scene = FleetScene(lambda _rid: RobotDefaults(), trail_s=5.0, trail_step_s=0.1)
    for k in range(501):  # 10 s at 50 Hz
        update = scene.update(_moving("follower", k * 0.02))
    _validator(SCENE_UPDATE).validate(update)
    assert [e["id"] for e in update["entities"]][:2] == ["follower", "follower/formation"]
    trail = _entity(update, "follower/trail")
    assert (trail["frame_id"], trail["frame_locked"]) == ("world", False)
    xs = [p["x"] for p in trail["lines"][0]["points"]]
    assert xs[0] == pytest.approx(5.0) and xs[-1] == pytest.approx(10.0)
    assert len(xs) == 51 and all(b > a for a, b in itertools.pairwise(xs))
    between = scene.update(_moving("follower", 10.02))
    assert "follower/trail" not in [e["id"] for e in between["entities"]], \
        "a trail is sent only with a new point"
    whole = scene.update(_moving("follower", 10.04), whole_trail=True)
    assert _entity(whole, "follower/trail")["lines"][0]["points"] == trail["lines"][0]["points"]


def test_a_fleet_scene_starts_a_trail_over_when_the_stamps_go_back() -> None:
    scene = FleetScene(lambda _rid: RobotDefaults())
    for k in range(100):
        scene.update(_moving("leader", 2.0 + k * 0.02, leader=None))
    update = scene.update(_moving("leader", 1.0, leader=None))  # a seek back in a log
    assert [p["x"] for p in _entity(update, "leader/trail")["lines"][0]["points"]] == [1.0]


def test_a_fleet_scene_links_a_follower_to_its_leader_and_removes_the_link_with_its_reference(
) -> None:
    scene = FleetScene(lambda _rid: RobotDefaults(wheel_radius_m=0.02))
    update = scene.update(_state())
    link = _entity(update, "follower/link")
    assert (link["frame_id"], link["frame_locked"]) == ("leader", True)
    origin, end = link["lines"][0]["points"]
    assert (origin["x"], origin["y"]) == (0.0, 0.0)
    # l = l* - e in the leader's frame: where the follower's controlled point is.
    assert (end["x"], end["y"]) == pytest.approx(
        (0.3 * math.cos(2 * math.pi / 3) - 0.1, 0.3 * math.sin(2 * math.pi / 3) - 0.05))
    assert link["lines"][0]["pose"]["position"]["z"] == 0.02
    waiting = _state().model_copy(update={"reference": None, "error": None, "mode": "waiting"})
    update = scene.update(waiting)
    _validator(SCENE_UPDATE).validate(update)
    assert {d["id"] for d in update["deletions"]} == {"follower/formation", "follower/link"}
    leader = scene.update(_state("leader", leader=None))
    assert [e["id"] for e in leader["entities"]] == ["leader", "leader/trail"]


def test_a_state_latency_is_its_receipt_minus_its_stamp_and_validates() -> None:
    latency = state_latency(_state(stamp_ns=1_000_000_000), 1_002_500_000)
    assert latency["latency_ms"] == 2.5 and latency["received_ns"] == 1_002_500_000
    _validator(STATE_LATENCY).validate(latency)
    assert json.loads(schema_data(STATE_LATENCY))["title"] == "StateLatency"
    assert latency_topic("paper", "follower") == "formation/paper/robot/follower/latency"


def test_an_exported_scene_update_carries_the_trail_and_link(exported: tuple[Path, Path]
                                                             ) -> None:
    _, out = exported
    rows, _ = _read(out)
    scenes = [json.loads(r[-1]) for r in rows if r[0] == scene_topic("paper")]
    ids = {e["id"] for update in scenes for e in update["entities"]}
    assert {"leader/trail", "follower/trail", "follower/link"} <= ids
