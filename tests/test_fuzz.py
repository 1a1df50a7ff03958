"""Property-based fuzzing of every decoder and validator: hostile input raises only the
project's own error for it, and whatever is accepted is clean.

Tests marked ``# regression`` pin a failing example that a property found; they fail until the
project code is fixed.
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import re
import sys
import time
from collections.abc import Callable, Iterator
from itertools import count
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st
from pydantic import BaseModel

from bus import keys
from bus.keys import KeyInfo, command_key, parse_key, state_key
from bus.messages import (
    MESSAGE_TYPES,
    CommandReply,
    ErrorState,
    FleetStatus,
    FormationCommand,
    LeaderStamp,
    MessageError,
    Pose2D,
    ReferenceState,
    RequestEnvelope,
    ResumeInfo,
    RobotState,
    RobotStatus,
    ScenarioMessage,
    SetRequest,
    ShapeRequest,
    StartMessage,
    TickMessage,
    Twist2D,
    WheelSpeeds,
    decode,
)
from bus.recording import LoggedMessage, LogReader, LogWriter
from bus.recording.replay import ReplayError, ReplayPlan, TopicFilter
from fleet_helpers import StandInSample, isolated_robot_node
from robots.errors import LogError, ScenarioError
from robots.node.robot import RobotNode
from robots.rules import why_from_the_future
from robots.scenario import Scenario, load_scenario, parse_scenario
from supervisor.live.coordinator import formation_commands, requested_change
from supervisor.live.validation import (
    MAX_DURATION_S,
    FleetView,
    RequestRejectedError,
    RobotView,
    plan_request,
)
from supervisor.offline.log_series import load_series

Json = Any

_FUZZ = settings(
    max_examples=60, deadline=None,
    # No shrinking: a failure is reported as found (and replayed from the example database
    # on the next run), so a run stays within seconds; the # regression tests are the minimal cases.
    phases=[Phase.explicit, Phase.reuse, Phase.generate],
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
_FEW = settings(_FUZZ, max_examples=25)

_NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.-]{0,63}")
"""The wire's name rule (bus.messages.Name), matched as a whole string."""
_SOURCE = "fuzz-source.toml"
_MAGIC = b"\x89MCAP0\r\n"

# -- hostile values ------------------------------------------------------------------------

_SPECIAL_FLOATS = [
    math.nan, math.inf, -math.inf, 1e308, -1e308, sys.float_info.max, 5e-324, -0.0, 0.0,
]
_SPECIAL_INTS = [2**63 - 1, 2**63, 2**64, -(2**63) - 1, -1, 0, 10**30]
_HUGE_STRING = "x" * 100_000
_ODD_STRINGS = [
    "", " ", "ロボット", "é", "\U0001f916", "a\u0000b", "a\n", "\na", "a/b", "*", "**", "$*",
    "a" * 64, "a" * 65, "\u202e", "NaN", "Infinity", "-1", "1e308", "leader", "follower",
]
_RAW_FRAGMENTS = [
    "NaN", "Infinity", "-Infinity", "1e400", "-1e400", "1e308", "-1e-400", "9" * 5000,
    "18446744073709551616", "-9223372036854775809", "[" * 5000 + "]" * 5000,
    '{"a":' * 3000 + "1" + "}" * 3000, "[" * 60 + "]" * 60, '"\\ud800"', '"\\u0000"',
]
"""JSON text spliced in verbatim where a value goes: tokens Python's json emits for
non-finite floats, out-of-range numbers, deep nesting, escapes of invalid code points."""
_RAW_MARK = "\u0000raw:"

_scalars = st.one_of(
    st.none(), st.booleans(), st.integers(), st.floats(),
    st.sampled_from(_SPECIAL_FLOATS), st.sampled_from(_SPECIAL_INTS),
    st.text(max_size=12), st.sampled_from(_ODD_STRINGS), st.just(_HUGE_STRING),
)
_json_values = st.recursive(
    _scalars,
    lambda inner: st.lists(inner, max_size=4)
    | st.dictionaries(st.text(max_size=8) | st.sampled_from(["seq", "kind", "id"]), inner,
                      max_size=4),
    max_leaves=16,
)
"""Python values that a JSON or TOML document can hold (nesting kept shallow; deep
nesting is tested on its own, because even repr() of it overflows the stack)."""
_hostile = st.one_of(
    _json_values, st.sampled_from([f"{_RAW_MARK}{i}" for i in range(len(_RAW_FRAGMENTS))]),
)
"""A value for a JSON document, including verbatim fragments (see ``_to_json``)."""


def _to_json(doc: Json, *, ensure_ascii: bool = True) -> str:
    """JSON text of ``doc`` with NaN/Infinity tokens and raw fragments spliced in."""
    text = json.dumps(doc, allow_nan=True, ensure_ascii=ensure_ascii)
    for i, raw in enumerate(_RAW_FRAGMENTS):
        text = text.replace(json.dumps(f"{_RAW_MARK}{i}", ensure_ascii=ensure_ascii), raw)
    return text


def _paths(node: Json, prefix: tuple[str | int, ...] = ()) -> Iterator[tuple[str | int, ...]]:
    yield prefix
    if isinstance(node, dict):
        for k, v in node.items():
            yield from _paths(v, (*prefix, k))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            yield from _paths(v, (*prefix, i))


def _edit(node: Json, path: tuple[str | int, ...], op: str, value: Json,
          extra_key: str = "unexpected_key") -> Json:
    """A copy of ``node`` with the node at ``path`` replaced, dropped or given an extra key."""
    if not path:
        if op == "extra" and isinstance(node, dict):
            return {**node, extra_key: value}
        return value
    head, rest = path[0], path[1:]
    if isinstance(node, dict):
        out = dict(node)
        if op == "drop" and not rest:
            del out[head]
        else:
            out[head] = _edit(node[head], rest, op, value, extra_key)
        return out
    assert isinstance(node, list) and isinstance(head, int)
    items = list(node)
    if op == "drop" and not rest:
        del items[head]
    else:
        items[head] = _edit(node[head], rest, op, value, extra_key)
    return items


@st.composite
def _mutated(draw: st.DrawFn, doc: Json, values: st.SearchStrategy[Json] = _hostile) -> Json:
    """``doc`` with one node (usually a leaf) replaced by a hostile value, dropped, or
    given an unexpected key."""
    path = draw(st.sampled_from([p for p in _paths(doc) if p]))
    op = draw(st.sampled_from(["replace", "replace", "replace", "drop", "extra"]))
    extra_key = draw(st.sampled_from(["unexpected_key", "seq", "a\nb"]) | st.text(max_size=8))
    return _edit(doc, path, op, draw(values), extra_key)


def _floats_in(value: Any) -> Iterator[float]:
    if isinstance(value, float):
        yield value
    elif isinstance(value, dict):
        for v in value.values():
            yield from _floats_in(v)
    elif isinstance(value, list | tuple):
        for v in value:
            yield from _floats_in(v)


# -- valid instances of every wire model ---------------------------------------------------

_SCENARIO_DOC: dict[str, Json] = {
    "name": "fuzz", "duration_s": 10.0, "control_rate_hz": 20.0, "predict_leader": False,
    "leader_timeout_s": 0.5, "on_failure": "continue", "min_separation_m": 0.1,
    "network": {"delay_ms": 1.0, "jitter_ms": 0.5, "loss": 0.1, "seed": 3},
    "robot": {"wheel_radius_m": 0.01, "half_axle_m": 0.03, "lookahead_m": 0.04,
              "max_wheel_speed_rad_s": 100.0, "gains": [1.0, 2.0]},
    "robots": [
        {"id": "lead", "pose": {"x_m": 0.0, "y_m": 0.0, "theta_deg": 0.0},
         "trajectory": {"kind": "waypoints", "points": [[0.0, 0.0], [1.0, 1.0]],
                        "speed_mps": 0.05, "turn_rate_rad_s": 0.5, "repeat": True}},
        {"id": "f1", "leader": "lead", "l_m": 0.3, "phi_deg": 120.0,
         "initial_error": {"ex_m": 0.1, "ey_m": 0.1, "etheta_deg": 30.0},
         "wheel_radius_m": 0.01, "half_axle_m": 0.03, "lookahead_m": 0.04,
         "max_wheel_speed_rad_s": 90.0, "gains": [1.0, 1.0]},
        {"id": "f2", "leader": "f1", "pose": {"x_m": -0.5, "y_m": 0.2, "theta_deg": 10.0}},
        {"id": "circler", "trajectory": {"kind": "circle", "radius_m": -0.5, "speed_mps": 0.05}},
        {"id": "eight", "trajectory": {"kind": "figure_eight", "radius_m": 0.5,
                                       "speed_mps": 0.05}},
        {"id": "liner", "trajectory": {"kind": "line", "speed_mps": 0.05}},
    ],
    "commands": [{"at_s": 1.0, "robot": "f1", "l_m": 0.4, "phi_deg": 90.0, "duration_s": 2.0}],
}
_SCENARIO = Scenario.model_validate(_SCENARIO_DOC)
_SCENARIO_TOML = """\
name = "fuzz"
duration_s = 10.0
control_rate_hz = 20.0
predict_leader = false
leader_timeout_s = 0.5
on_failure = "continue"
min_separation_m = 0.1

[network]
delay_ms = 1.0
jitter_ms = 0.5
loss = 0.1
seed = 3

[robot]
wheel_radius_m = 0.01
gains = [1.0, 2.0]

[[robots]]
id = "lead"
pose = { x_m = 0.0, y_m = 0.0, theta_deg = 0.0 }
trajectory = { kind = "waypoints", points = [[0.0, 0.0], [1.0, 1.0]], repeat = true }

[[robots]]
id = "f1"
leader = "lead"
l_m = 0.3
phi_deg = 120.0
initial_error = { ex_m = 0.1, ey_m = 0.1, etheta_deg = 30.0 }

[[robots]]
id = "c"
trajectory = { kind = "circle", radius_m = 0.5 }

[[commands]]
at_s = 1.0
robot = "f1"
l_m = 0.4
duration_s = 2.0
"""

_LEADER_STAMP = LeaderStamp(id="leader", seq=3, stamp_ns=1_000)
_REFERENCE = ReferenceState(l_m=0.3, phi_rad=2.0, dl_mps=0.01, dphi_rad_s=-0.02)
_FOLLOWER_STATE = RobotState(
    robot_id="follower", seq=4, stamp_ns=2_000, sim_time_s=0.08, mode="tracking",
    pose=Pose2D(x_m=-0.3, y_m=0.1, theta_rad=0.2), twist=Twist2D(v_mps=0.05, omega_rad_s=0.1),
    wheels=WheelSpeeds(left_rad_s=4.0, right_rad_s=6.0), saturated=True, leader=_LEADER_STAMP,
    reference=_REFERENCE, error=ErrorState(ex_m=0.01, ey_m=-0.02, etheta_rad=0.1),
    rejected_messages=2,
)
_LEADER_STATE = RobotState(
    robot_id="leader", seq=4, stamp_ns=2_000, sim_time_s=0.08, mode="leading",
    pose=Pose2D(x_m=0.0, y_m=0.0, theta_rad=0.0), twist=Twist2D(v_mps=0.05, omega_rad_s=0.0),
    wheels=WheelSpeeds(left_rad_s=5.0, right_rad_s=5.0),
)
_COMMAND = FormationCommand(seq=1, stamp_ns=5, robot_id="follower", start_s=1.0,
                            duration_s=2.0, l_m=0.4, phi_rad=1.5, leader="leader")
_SET = SetRequest(robot="follower", l_m=0.4, phi_rad=1.0, duration_s=3.0, leader="leader")
_SHAPE = ShapeRequest(shape="wedge", spacing_m=0.3, duration_s=4.0, root="leader")

_VALID: list[BaseModel] = [
    _FOLLOWER_STATE, _LEADER_STATE, _COMMAND,
    ScenarioMessage(seq=0, stamp_ns=0, fleet="fuzz", scenario=_SCENARIO),
    StartMessage(seq=0, stamp_ns=1, start_ns=2, lockstep=True, duration_s=20.0),
    TickMessage(seq=7, stamp_ns=8, tick=7),
    CommandReply(seq=1, stamp_ns=2, accepted=True, reason="ok", start_s=1.0, request=_SET,
                 raw_request="{}", commands=[_COMMAND]),
    CommandReply(seq=2, stamp_ns=3, accepted=False, reason="no", request=_SHAPE),
    RequestEnvelope(request=_SET),
    RequestEnvelope(request=_SHAPE),
    ResumeInfo(seq=1, stamp_ns=2, last_state=_FOLLOWER_STATE, commands=[_COMMAND],
               leader="leader"),
    FleetStatus(seq=1, stamp_ns=2, fleet="fuzz", started=True, lockstep=False, sim_time_s=3.0,
                robots=[RobotStatus(robot_id="follower", alive=True, mode="tracking",
                                    leader="leader", sim_time_s=3.0, reference=_REFERENCE,
                                    position_error_m=0.01, rejected_messages=1, age_s=0.02),
                        RobotStatus(robot_id="leader", alive=False)]),
]
"""A fully populated instance of every decoded model (every optional field set once)."""
_MODELS: list[type[BaseModel]] = [
    *MESSAGE_TYPES.values(), RequestEnvelope, ResumeInfo, FleetStatus,
]
_DOCS: list[tuple[type[BaseModel], Json]] = [(type(m), m.model_dump(mode="json")) for m in _VALID]


def _decodes_cleanly_or_raises_message_error(model: type[BaseModel], data: bytes | str) -> None:
    try:
        result = decode(model, data)
    except MessageError:
        return
    dumped = result.model_dump()
    assert all(math.isfinite(x) for x in _floats_in(dumped)), dumped
    assert decode(model, result.model_dump_json()) == result


# -- bus.messages.decode -------------------------------------------------------------------


def test_every_valid_example_decodes_and_round_trips() -> None:
    assert {type(m) for m in _VALID} == set(_MODELS)
    for message in _VALID:
        assert decode(type(message), message.model_dump_json()) == message


@_FUZZ
@given(model=st.sampled_from(_MODELS), data=st.binary(max_size=300))
def test_decode_of_random_bytes_raises_only_message_error(
    model: type[BaseModel], data: bytes
) -> None:
    _decodes_cleanly_or_raises_message_error(model, data)


@_FUZZ
@given(model=st.sampled_from(_MODELS), doc=_hostile, ascii_only=st.booleans())
def test_decode_of_random_json_raises_only_message_error(
    model: type[BaseModel], doc: Json, ascii_only: bool
) -> None:
    text = _to_json(doc, ensure_ascii=ascii_only)
    _decodes_cleanly_or_raises_message_error(model, text)
    _decodes_cleanly_or_raises_message_error(model, text.encode("utf-8", "surrogatepass"))


@settings(_FUZZ, max_examples=300)
@given(data=st.data(), ascii_only=st.booleans(), as_bytes=st.booleans())
def test_decode_of_a_valid_message_with_one_field_mutated_raises_only_message_error(
    data: st.DataObject, ascii_only: bool, as_bytes: bool
) -> None:
    model, doc = data.draw(st.sampled_from(_DOCS))
    text = _to_json(data.draw(_mutated(doc)), ensure_ascii=ascii_only)
    _decodes_cleanly_or_raises_message_error(
        model, text.encode("utf-8", "surrogatepass") if as_bytes else text)


@pytest.mark.parametrize("model", _MODELS, ids=lambda m: m.__name__)
@pytest.mark.parametrize("fragment", _RAW_FRAGMENTS, ids=lambda f: f[:12])
def test_decode_of_every_field_replaced_by_a_hostile_token_raises_only_message_error(
    model: type[BaseModel], fragment: str
) -> None:
    doc = next(d for m, d in _DOCS if m is model)
    marker = f"{_RAW_MARK}{_RAW_FRAGMENTS.index(fragment)}"
    for path in [p for p in _paths(doc) if p]:
        _decodes_cleanly_or_raises_message_error(model, _to_json(_edit(doc, path, "replace",
                                                                       marker)))


@pytest.mark.parametrize(
    "text",
    [
        "", "null", "[]", '"x"', "1", "{", "{}" * 2, '{"seq": 0}\x00', "\ufeff{}",
        "[" * 100_000, '{"a":' * 100_000, '"' + _HUGE_STRING + '"',
        '{"' + _HUGE_STRING + '": 1}', '{"seq": 1e308, "stamp_ns": -9223372036854775809}',
    ],
    ids=lambda t: repr(t[:16]),
)
@pytest.mark.parametrize("model", _MODELS, ids=lambda m: m.__name__)
def test_decode_of_degenerate_documents_raises_message_error(
    model: type[BaseModel], text: str
) -> None:
    with pytest.raises(MessageError):
        decode(model, text)


@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf, 1e400])
def test_decode_rejects_non_finite_floats_written_as_json_tokens(value: float) -> None:
    doc = _FOLLOWER_STATE.model_dump(mode="json")
    doc["pose"]["x_m"] = value
    with pytest.raises(MessageError, match=r"pose\.x_m"):
        decode(RobotState, json.dumps(doc, allow_nan=True))


@pytest.mark.parametrize("wrap", [bytes, bytearray, memoryview, lambda b: b.decode()])
def test_decode_accepts_every_buffer_type_it_declares(wrap: Callable[[bytes], Any]) -> None:
    data = _COMMAND.model_dump_json().encode()
    assert decode(FormationCommand, wrap(data)) == _COMMAND
    with pytest.raises(MessageError):
        decode(FormationCommand, wrap(b"x" + data))


# -- robots.scenario -----------------------------------------------------------------------


def _assert_one_line_scenario_error(exc: ScenarioError, source: str = _SOURCE) -> None:
    text = str(exc)
    assert "\n" not in text and "\r" not in text, text
    assert text.startswith(source), text


def _parse_cleanly(data: Any) -> None:
    try:
        parse_scenario(data, _SOURCE)
    except ScenarioError as exc:
        _assert_one_line_scenario_error(exc)


_scenario_keys = st.sampled_from(sorted(Scenario.model_fields)) | st.text(max_size=10)


@_FUZZ
@given(data=st.dictionaries(_scenario_keys, _json_values, max_size=6) | _json_values)
def test_parse_scenario_of_random_data_raises_only_a_one_line_scenario_error(data: Any) -> None:
    _parse_cleanly(data)


@settings(_FUZZ, max_examples=300)
@given(data=_mutated(_SCENARIO_DOC, _json_values))
def test_parse_scenario_of_a_valid_scenario_with_one_field_mutated_raises_only_scenario_error(
    data: Json,
) -> None:
    _parse_cleanly(data)


@pytest.mark.parametrize("data", [
    {"bad\nkey": 1},
    {"robots": [{"id": "a", "trajectory": {"kind": "x\ny"}}]},
], ids=["unknown-key", "trajectory-kind"])
def test_parse_scenario_error_stays_on_one_line_when_the_input_has_a_newline(data: Json) -> None:
    # regression: robots/scenario.py _describe/_field_path put an unknown key and a discriminator
    # tag into the message verbatim, so the "one line" ScenarioError spans two lines.
    with pytest.raises(ScenarioError) as caught:
        parse_scenario(data, _SOURCE)
    _assert_one_line_scenario_error(caught.value)


def test_parse_scenario_of_a_deeply_nested_value_raises_scenario_error() -> None:
    # regression: robots/scenario.py _describe calls repr() on the whole offending input, which
    # raises RecursionError for a value nested ~1000 deep (reachable from JSON/TOML input).
    deep: list[Any] = []
    for _ in range(2_000):
        deep = [deep]
    with pytest.raises(ScenarioError):
        parse_scenario({"duration_s": deep}, _SOURCE)


def _load_cleanly(path: Path, data: bytes) -> None:
    path.write_bytes(data)
    try:
        load_scenario(path)
    except ScenarioError as exc:
        _assert_one_line_scenario_error(exc, str(path))


@pytest.fixture(scope="module")
def fuzz_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("fuzz")


_toml_values = st.sampled_from([
    "nan", "+inf", "-inf", "1e308", "-1e308", "1e400", "99999999999999999999999",
    "-9223372036854775809", '"' + _HUGE_STRING + '"', '"ロボット"', '"a\\nb"', '"a\\u0000"',
    "[[[[]]]]", "{}", "[]", "true", "1979-05-27T07:32:00Z", "07:32:00", "0x7fffffffffffffff",
    "{ kind = \"circle\", radius_m = 0.0 }", "[1, \"a\", 2.5]", "\"\"", "-0.0", "0",
    "{ \"bad\\nkey\" = 1 }",
])


@st.composite
def _mutated_toml(draw: st.DrawFn) -> bytes:
    lines = _SCENARIO_TOML.splitlines()
    i = draw(st.integers(0, len(lines) - 1))
    how = draw(st.sampled_from(["value", "value", "line", "insert", "bytes"]))
    if how == "value" and " = " in lines[i]:
        lines[i] = lines[i].split(" = ", 1)[0] + " = " + draw(_toml_values)
    elif how == "line":
        lines[i] = draw(st.text(max_size=30))
    elif how == "insert":
        lines.insert(i, draw(st.sampled_from(["[robots]", "[[robots]]", "x = 1", "[network]",
                                              "robots = 5", '"a\\nb" = 1', "= 1"])))
    text = "\n".join(lines).encode("utf-8", "surrogatepass")
    if how == "bytes":
        at = draw(st.integers(0, len(text)))
        text = text[:at] + draw(st.binary(min_size=1, max_size=4)) + text[at:]
    return text


@_FUZZ
@given(data=st.binary(max_size=300) | st.text(max_size=100).map(
    lambda t: t.encode("utf-8", "surrogatepass")))
def test_load_scenario_of_random_bytes_raises_only_a_one_line_scenario_error(
    fuzz_dir: Path, data: bytes
) -> None:
    _load_cleanly(fuzz_dir / "random.toml", data)


@settings(_FUZZ, max_examples=200)
@given(data=_mutated_toml())
def test_load_scenario_of_a_mutated_scenario_file_raises_only_a_one_line_scenario_error(
    fuzz_dir: Path, data: bytes
) -> None:
    _load_cleanly(fuzz_dir / "mutated.toml", data)


def test_load_scenario_of_the_unmutated_fuzz_file_succeeds(fuzz_dir: Path) -> None:
    path = fuzz_dir / "valid.toml"
    path.write_text(_SCENARIO_TOML, encoding="utf-8")
    assert load_scenario(path).name == "fuzz"


def test_load_scenario_of_deeply_nested_arrays_raises_scenario_error(fuzz_dir: Path) -> None:
    # regression: robots/scenario.py load_scenario catches only TOMLDecodeError from tomllib.loads,
    # which raises RecursionError for arrays nested ~500 deep (a 1 kB file).
    path = fuzz_dir / "deep.toml"
    path.write_text("duration_s = " + "[" * 1_000 + "]" * 1_000 + "\n", encoding="utf-8")
    with pytest.raises(ScenarioError):
        load_scenario(path)


def test_load_scenario_of_a_directory_or_missing_file_raises_scenario_error(
    fuzz_dir: Path
) -> None:
    for path in (fuzz_dir, fuzz_dir / "missing.toml"):
        with pytest.raises(ScenarioError) as caught:
            load_scenario(path)
        _assert_one_line_scenario_error(caught.value, str(path))


# -- supervisor.live.validation.plan_request -----------------------------------------------

_coord = st.floats(-5.0, 5.0)
_angle = st.floats(-math.pi, math.pi)
_hostile_float = st.one_of(
    st.sampled_from([*_SPECIAL_FLOATS, 600.0, 600.000001, 1e-300, -1.0, 2.0**64,
                     float(-(2**63) - 1)]),
    st.floats(), st.floats(0.05, 3.0), st.sampled_from([2**64, -(2**63) - 1, 2**53 + 1]),
)
"""Numbers for request fields that pydantic would have rejected or never produced."""


@st.composite
def _fleets(draw: st.DrawFn) -> FleetView:
    """A small forest of robots (r0 always a root) as the supervisor would see it."""
    ids = [f"r{i}" for i in range(draw(st.integers(1, 6)))]
    robots = {}
    for i, rid in enumerate(ids):
        leader = None if i == 0 else draw(st.none() | st.sampled_from(ids[:i]))
        robots[rid] = RobotView(
            robot_id=rid, leader=leader,
            wheel_radius_m=draw(st.floats(0.005, 0.05)),
            lookahead_m=draw(st.floats(0.01, 0.1)),
            max_wheel_speed_rad_s=draw(st.floats(1.0, 500.0)),
            pose=draw(st.tuples(_coord, _coord, _angle) | st.none()),
            twist=draw(st.tuples(st.floats(-0.5, 0.5), st.floats(-2.0, 2.0)) | st.none()),
            target=None if leader is None else draw(
                st.tuples(st.floats(0.05, 2.0), _angle) | st.none()),
        )
    return FleetView(robots, min_separation_m=draw(st.floats(0.01, 0.5)))


def _names(view: FleetView) -> st.SearchStrategy[str]:
    return st.sampled_from([*view.robots, "ghost", "", "a\n", "ロボット"])


@st.composite
def _requests(draw: st.DrawFn, view: FleetView) -> SetRequest | ShapeRequest:
    """Requests built past pydantic, so that hostile values reach the validator."""
    names = _names(view)
    if draw(st.booleans()):
        return SetRequest.model_construct(
            kind="set", robot=draw(names), l_m=draw(st.none() | _hostile_float),
            phi_rad=draw(st.none() | _hostile_float | _angle),
            duration_s=draw(_hostile_float | st.floats(0.5, 600.0)),
            leader=draw(st.none() | names),
        )
    return ShapeRequest.model_construct(
        kind="shape", shape=draw(st.sampled_from(["line", "column", "wedge", "diamond"])),
        spacing_m=draw(_hostile_float), duration_s=draw(_hostile_float | st.floats(0.5, 600.0)),
        root=draw(st.none() | names),
    )


def _check_plan(view: FleetView, request: SetRequest | ShapeRequest) -> None:
    handed_out: list[str] = []
    seqs = count()

    def next_seq(robot_id: str) -> int:
        handed_out.append(robot_id)
        return next(seqs)

    try:
        commands = formation_commands(plan_request(view, requested_change(request),
                                                   start_s=2.5), 2.5, 123, next_seq)
    except RequestRejectedError:
        assert handed_out == [], "sequence numbers handed out for a rejected request"
        return
    leaders = {rid: r.leader for rid, r in view.robots.items()}
    for cmd in commands:
        values = [cmd.start_s, cmd.duration_s, cmd.l_m, cmd.phi_rad]
        assert all(math.isfinite(v) for v in values if v is not None), cmd
        assert cmd.l_m is None or cmd.l_m >= view.min_separation_m, cmd
        assert 0.0 < cmd.duration_s <= MAX_DURATION_S, cmd
        assert view.robots[cmd.robot_id].leader is not None, cmd
        if cmd.leader is not None:
            assert cmd.leader in view.robots, cmd
            leaders[cmd.robot_id] = cmd.leader
    assert sorted(handed_out) == sorted(c.robot_id for c in commands)
    for rid in leaders:
        seen = {rid}
        walk = leaders[rid]
        while walk is not None:
            assert walk not in seen, f"cycle of leaders through {rid!r}: {leaders}"
            seen.add(walk)
            walk = leaders[walk]


@settings(_FUZZ, max_examples=300)
@given(data=st.data())
def test_plan_request_raises_only_rejection_and_plans_only_safe_commands(
    data: st.DataObject,
) -> None:
    view = data.draw(_fleets())
    _check_plan(view, data.draw(_requests(view)))


@settings(_FUZZ, max_examples=150)
@given(data=st.data())
def test_plan_request_of_pydantic_valid_requests_raises_only_rejection(
    data: st.DataObject,
) -> None:
    view = data.draw(_fleets())
    finite = st.floats(allow_nan=False, allow_infinity=False)
    names = st.sampled_from(list(view.robots))
    if data.draw(st.booleans()):
        request: SetRequest | ShapeRequest = SetRequest(
            robot=data.draw(names), l_m=data.draw(st.none() | finite | st.floats(0.05, 3.0)),
            phi_rad=data.draw(st.none() | finite | _angle),
            duration_s=data.draw(finite | st.floats(0.5, 600.0)),
            leader=data.draw(st.none() | names))
    else:
        request = ShapeRequest(
            shape=data.draw(st.sampled_from(["line", "column", "wedge", "diamond"])),
            spacing_m=data.draw(finite | st.floats(0.05, 3.0) | st.sampled_from([1e308])),
            duration_s=data.draw(finite | st.floats(0.5, 600.0)))
    _check_plan(view, request)


def _plan(request: SetRequest | ShapeRequest) -> list[FormationCommand]:
    planned = plan_request(_chain_view(), requested_change(request), start_s=2.5)
    return formation_commands(planned, 2.5, 123, lambda _rid: 0)


def _chain_view() -> FleetView:
    def robot(rid: str, leader: str | None, x: float) -> RobotView:
        return RobotView(robot_id=rid, leader=leader, wheel_radius_m=0.01, lookahead_m=0.04,
                         max_wheel_speed_rad_s=100.0, pose=(x, 0.0, 0.0), twist=(0.05, 0.0),
                         target=None if leader is None else (0.3, math.pi))
    return FleetView({"lead": robot("lead", None, 0.0), "a": robot("a", "lead", -0.34),
                      "b": robot("b", "a", -0.68), "c": robot("c", "b", -1.02)},
                     min_separation_m=0.12)


@pytest.mark.parametrize("request_", [
    ShapeRequest(shape="line", spacing_m=1e308),
    ShapeRequest(shape="diamond", spacing_m=1.5e308),
], ids=["line", "diamond"])
def test_plan_request_rejects_a_shape_whose_slots_overflow(
    request_: ShapeRequest,
) -> None:
    # regression: supervisor/validation.py _shape_sets builds SetRequest(l_m=rank * spacing_m)
    # (line) or spacing_m * sqrt(2) (diamond); with a finite spacing near 1e308 that is inf
    # and pydantic's ValidationError escapes plan_request (the coordinator's _on_request
    # then never replies). Check each slot's l_m with math.isfinite before building it.
    with pytest.raises(RequestRejectedError):
        _plan(request_)


def test_plan_request_rejects_a_huge_distance_with_a_reason() -> None:
    # regression: supervisor/validation.py _check_set: for l_m=1e308 the wheel check fails and the
    # hint computes math.ceil(shortest * 10) with shortest = inf: OverflowError escapes.
    # Only give the hint when math.isfinite(shortest).
    with pytest.raises(RequestRejectedError):
        _plan(SetRequest(robot="a", l_m=1e308))


@pytest.mark.parametrize("duration_s", [math.nan, math.inf, -math.inf])
def test_plan_request_rejects_a_non_finite_shape_duration(duration_s: float) -> None:
    # regression: supervisor/validation.py _shape_sets never checks duration_s and passes it to
    # SetRequest(...), whose ValidationError escapes instead of RequestRejectedError (only
    # reachable past pydantic, e.g. model_construct; cheap to guard with _finite()).
    request = ShapeRequest.model_construct(kind="shape", shape="line", spacing_m=0.3,
                                           duration_s=duration_s, root=None)
    with pytest.raises(RequestRejectedError):
        _plan(request)


# -- bus.keys ------------------------------------------------------------------------------

_segments = st.sampled_from([
    "formation", "f", "fleet-1", "robot", "state", "command", "scenario", "clock", "start",
    "tick", "alive", "supervisor", "replies", "request", "", "r1", "a\n", "é", "*", "**", " ",
]) | st.text(max_size=8)
_keys = st.lists(_segments, min_size=0, max_size=6).map("/".join) | st.text()


@settings(_FUZZ, max_examples=400)
@given(key=_keys)
def test_parse_key_of_a_random_string_returns_none_or_key_info(key: str) -> None:
    info = parse_key(key)
    assert info is None or isinstance(info, KeyInfo)
    if info is not None:
        assert info.kind in {*MESSAGE_TYPES, *keys.KEY_KINDS}


def _valid_name(name: str) -> bool:
    return _NAME.fullmatch(name) is not None


@settings(_FUZZ, max_examples=400)
@given(key=_keys)
def test_parse_key_returns_only_names_the_wire_accepts(key: str) -> None:
    info = parse_key(key)
    if info is not None:
        assert _valid_name(info.fleet), info
        assert info.name is None or _valid_name(info.name), info


_BUILDERS_1 = [keys.fleet_pattern, keys.scenario_key, keys.start_key, keys.tick_key,
               keys.replies_key, keys.request_key, keys.status_key, keys.state_pattern,
               keys.resume_pattern, keys.alive_pattern]
_BUILDERS_2 = [keys.state_key, keys.command_key, keys.resume_key]
_names_for_keys = st.sampled_from(_ODD_STRINGS) | st.text(max_size=10) | st.from_regex(
    _NAME, fullmatch=True)


@_FUZZ
@given(fleet=_names_for_keys, robot=_names_for_keys, role=_names_for_keys)
def test_key_builders_raise_value_error_or_accept_only_valid_names(
    fleet: str, robot: str, role: str
) -> None:
    calls: list[tuple[Callable[..., str], tuple[str, ...]]] = [
        *[(b, (fleet,)) for b in _BUILDERS_1], *[(b, (fleet, robot)) for b in _BUILDERS_2],
        (keys.alive_key, (fleet, role, robot)),
    ]
    for builder, args in calls:
        try:
            key = builder(*args)
        except ValueError:
            continue
        assert all(_valid_name(a) for a in args), (builder.__name__, args, key)
        # Every key a builder makes parses back to what it was built from; patterns do not.
        expected = {
            keys.state_key: KeyInfo(fleet, "state", robot),
            keys.command_key: KeyInfo(fleet, "command", robot),
            keys.resume_key: KeyInfo(fleet, "resume", robot),
            keys.scenario_key: KeyInfo(fleet, "scenario"),
            keys.start_key: KeyInfo(fleet, "start"),
            keys.tick_key: KeyInfo(fleet, "tick"),
            keys.replies_key: KeyInfo(fleet, "reply"),
            keys.request_key: KeyInfo(fleet, "request"),
            keys.status_key: KeyInfo(fleet, "status"),
            keys.alive_key: KeyInfo(fleet, "alive", robot, role),
        }.get(builder)
        assert parse_key(key) == expected, (builder.__name__, args, key)


@pytest.mark.parametrize("builder", [state_key, command_key], ids=lambda b: b.__name__)
def test_key_builders_reject_a_name_with_a_trailing_newline(
    builder: Callable[[str, str], str],
) -> None:
    # regression: bus/keys.py _NAME is matched with re.match and ends in '$', which also matches
    # before a trailing '\n': state_key("f", "a\n") builds 'formation/f/robot/a\n/state'
    # although the wire's Name rejects "a\n". Use _NAME.fullmatch (or '\Z').
    with pytest.raises(ValueError):
        builder("f", "a\n")
    with pytest.raises(ValueError):
        builder("f\n", "a")


@pytest.mark.parametrize("key", [
    "formation/f\n/scenario", "formation/f/robot/a\n/state", "formation/f/alive/robot/",
    "formation/f/alive/robot/not a name",
])
def test_parse_key_returns_none_for_a_key_with_an_invalid_name(key: str) -> None:
    # regression: bus/keys.py parse_key: '$' in _NAME matches before a trailing newline, and the
    # name of an alive/<role>/<name> key (and its role) is not checked at all.
    assert parse_key(key) is None


# -- bus.recording.replay ------------------------------------------------------------------

_patterns = _keys | st.sampled_from(["**", "*", "$*", "a/**/**", "a/*b", "a/$*b", "#", "?",
                                     "a\ud800", "\x00", "formation/*/robot/*/state"])


@settings(_FUZZ, max_examples=200)
@given(patterns=st.lists(_patterns, max_size=3), topics=st.lists(_keys, max_size=4))
def test_topic_filter_raises_only_replay_error_and_its_test_never_raises(
    patterns: list[str], topics: list[str]
) -> None:
    try:
        keep = TopicFilter(patterns)
    except ReplayError:
        return
    for topic in topics:
        assert keep(topic) in (True, False)


def _logged(topic: str, log_time_ns: int) -> LoggedMessage:
    return LoggedMessage(topic=topic, schema_name="formation.TickMessage", channel_id=1,
                         log_time_ns=log_time_ns, publish_time_ns=0, sequence=0, data=b"{}")


@_FUZZ
@given(
    rate=_hostile_float, start_offset_s=_hostile_float,
    patterns=st.lists(_patterns, max_size=2),
    times=st.lists(st.integers(0, 2**64 - 1), max_size=4),
    fleet=st.none() | _names_for_keys,
)
def test_replay_plan_build_raises_only_replay_error(
    rate: float, start_offset_s: float, patterns: list[str], times: list[int], fleet: str | None,
) -> None:
    messages = [_logged("formation/f/clock/tick", t) for t in times]
    try:
        plan = ReplayPlan.build(messages, rate=rate, topics=patterns,
                                start_offset_s=start_offset_s, fleet=fleet)
    except ReplayError:
        return
    assert math.isfinite(plan.rate) and plan.rate >= 0.0


@pytest.mark.parametrize("start_offset_s", [math.inf, 1e300])
def test_replay_plan_build_rejects_an_offset_too_large_to_count_in_nanoseconds(
    start_offset_s: float,
) -> None:
    # regression: bus/replay.py ReplayPlan.build checks only `start_offset_s >= 0.0`, then
    # round(start_offset_s * 1e9) raises OverflowError for inf (e.g. --start-offset-s inf)
    # or anything above ~1.8e299. Require math.isfinite(start_offset_s * 1e9).
    with pytest.raises(ReplayError):
        ReplayPlan.build([_logged("formation/f/clock/tick", 0)], start_offset_s=start_offset_s)


# -- bus.recording.LogReader and supervisor.offline.log_series.load_series -----------------


def _recording() -> bytes:
    """A small but complete formation log: every kind of message, metadata, a raw one."""
    out = io.BytesIO()
    with LogWriter(out, chunk_size=512) as log:
        log.add_scenario("fuzz", Scenario())
        log.write("formation/fuzz/scenario",
                  ScenarioMessage(seq=0, stamp_ns=0, fleet="fuzz", scenario=Scenario()),
                  log_time_ns=1)
        log.write("formation/fuzz/clock/start", StartMessage(
            seq=0, stamp_ns=0, start_ns=0, lockstep=True, duration_s=1.0), log_time_ns=2)
        for k in range(3):
            log.write("formation/fuzz/clock/tick", TickMessage(seq=k, stamp_ns=k, tick=k),
                      log_time_ns=10 + k)
            log.write("formation/fuzz/robot/leader/state",
                      _LEADER_STATE.model_copy(update={"seq": k, "sim_time_s": 0.02 * k}),
                      log_time_ns=10 + k)
            log.write("formation/fuzz/robot/follower/state",
                      _FOLLOWER_STATE.model_copy(update={"seq": k, "sim_time_s": 0.02 * k}),
                      log_time_ns=10 + k)
        log.write("formation/fuzz/robot/follower/command", _COMMAND, log_time_ns=20)
        log.write_unparsed("formation/fuzz/robot/follower/command", b"junk", log_time_ns=21)
    return out.getvalue()


_RECORDING = _recording()


def _read_cleanly(path: Path) -> None:
    try:
        reader = LogReader(path)
    except LogError:
        return
    for msg in reader.messages():
        assert isinstance(msg, LoggedMessage)
    assert reader.problem is None or isinstance(reader.problem, str)
    assert not reader.truncated or reader.problem is not None
    with contextlib.suppress(LogError):
        load_series(path)


def test_the_fuzz_recording_loads_completely(fuzz_dir: Path) -> None:
    path = fuzz_dir / "valid.mcap"
    path.write_bytes(_RECORDING)
    loaded = load_series(path)
    assert not loaded.truncated and loaded.problem is None
    assert set(loaded.robots) == {"leader", "follower"}
    assert len(loaded.commands) == 1 and loaded.invalid_messages == 1


@_FUZZ
@given(data=st.binary(max_size=400), magic=st.booleans())
def test_log_reader_of_random_bytes_raises_only_log_error_and_messages_never_raises(
    fuzz_dir: Path, data: bytes, magic: bool
) -> None:
    path = fuzz_dir / "random.mcap"
    path.write_bytes(_MAGIC + data if magic else data)
    if not (magic or data.startswith(_MAGIC)):
        with pytest.raises(LogError):
            LogReader(path)
    _read_cleanly(path)


@st.composite
def _damaged_recordings(draw: st.DrawFn) -> bytes:
    data = bytearray(_RECORDING)
    for _ in range(draw(st.integers(1, 3))):
        at = draw(st.integers(0, len(data) - 1))
        how = draw(st.sampled_from(["flip", "cut", "insert", "ff"]))
        if how == "flip":
            data[at] ^= draw(st.integers(1, 255))
        elif how == "cut":
            del data[at:]
            break
        elif how == "insert":
            data[at:at] = draw(st.binary(min_size=1, max_size=8))
        else:
            data[at:at + 8] = b"\xff" * 8
    return bytes(data)


@settings(_FUZZ, max_examples=150)
@given(data=_damaged_recordings())
def test_log_reader_and_load_series_of_a_damaged_recording_raise_only_log_error(
    fuzz_dir: Path, data: bytes
) -> None:
    path = fuzz_dir / "damaged.mcap"
    path.write_bytes(data)
    _read_cleanly(path)


def test_log_reader_of_a_missing_file_or_a_directory_raises_log_error(fuzz_dir: Path) -> None:
    for path in (fuzz_dir / "missing.mcap", fuzz_dir):
        with pytest.raises(LogError):
            LogReader(path)
        with pytest.raises(LogError):
            load_series(path)


_STATE_TOPIC = "formation/fuzz/robot/follower/state"
_TOPIC_DOCS: list[tuple[str, type[BaseModel], Json]] = [
    (_STATE_TOPIC, RobotState, _FOLLOWER_STATE.model_dump(mode="json")),
    ("formation/fuzz/robot/follower/command", FormationCommand, _COMMAND.model_dump(mode="json")),
    ("formation/fuzz/clock/start", StartMessage,
     StartMessage(seq=0, stamp_ns=0, start_ns=0, lockstep=True, duration_s=1.0).model_dump()),
    ("formation/fuzz/clock/tick", TickMessage, TickMessage(seq=0, stamp_ns=0, tick=0).model_dump()),
]
_uint64 = st.integers(0, 2**64 - 1) | st.sampled_from([0, 2**63 - 1, 2**63, 2**64 - 1])


def _write_log(path: Path, topic: str, model: type[BaseModel], data: bytes, log_time_ns: int,
               publish_time_ns: int = 0) -> None:
    with LogWriter(path) as log:
        log.add_scenario("fuzz", Scenario())
        log.write("formation/fuzz/robot/leader/state", _LEADER_STATE, log_time_ns=0)
        log.write_raw(topic, model, data, log_time_ns=log_time_ns,
                      publish_time_ns=publish_time_ns, sequence=0)


@settings(_FUZZ, max_examples=150)
@given(data=st.data(), log_time_ns=_uint64, publish_time_ns=_uint64)
def test_load_series_of_hostile_payloads_and_times_raises_only_log_error(
    fuzz_dir: Path, data: st.DataObject, log_time_ns: int, publish_time_ns: int
) -> None:
    topic, model, doc = data.draw(st.sampled_from(_TOPIC_DOCS))
    payload = _to_json(data.draw(_mutated(doc) | _hostile)).encode("utf-8", "surrogatepass")
    path = fuzz_dir / "hostile.mcap"
    _write_log(path, topic, model, payload, log_time_ns, publish_time_ns)
    with contextlib.suppress(LogError):
        load_series(path)


def _state_text(**changes: str) -> bytes:
    doc = _to_json(_FOLLOWER_STATE.model_dump(mode="json"))
    for name, token in changes.items():
        doc = re.sub(rf'"{name}": [^,}}]+', f'"{name}": {token}', doc, count=1)
    return doc.encode()


@pytest.mark.parametrize(("payload", "log_time_ns"), [
    (_state_text(seq="Infinity"), 1),
    (_state_text(seq="1e400"), 1),
    (_state_text(stamp_ns=str(2**64)), 1),
    (_state_text(), 2**63),
], ids=["seq-Infinity", "seq-1e400", "stamp-2**64", "log-time-2**63"])
def test_load_series_counts_a_state_with_out_of_range_integers_as_invalid(
    fuzz_dir: Path, payload: bytes, log_time_ns: int
) -> None:
    # regression: supervisor/log_series.py load_series: int(d["seq"]) of Infinity/1e400 raises
    # OverflowError, which the `except (ValueError, KeyError, TypeError)` misses; integers
    # of 2**63 and more (in the JSON, or an MCAP log_time, a uint64) pass that try and then
    # np.asarray(..., dtype=np.int64) raises OverflowError. Catch OverflowError in the row
    # try and range-check the integers (and MCAP times) before they go into int64 columns,
    # counting such states as invalid (or raising LogError for the times).
    path = fuzz_dir / "overflow.mcap"
    _write_log(path, _STATE_TOPIC, RobotState, payload, log_time_ns)
    try:
        loaded = load_series(path)
    except LogError:
        return
    assert loaded.invalid_messages == 1 or log_time_ns >= 2**63


def test_load_series_counts_a_deeply_nested_state_as_invalid(fuzz_dir: Path) -> None:
    # regression: supervisor/log_series.py load_series: json.loads(msg.data) raises RecursionError
    # for a state payload nested ~5000 deep, which `except (ValueError, KeyError,
    # TypeError)` misses. Catch RecursionError there too (or decode with decode()).
    path = fuzz_dir / "deep.mcap"
    _write_log(path, _STATE_TOPIC, RobotState, b"[" * 5_000 + b"]" * 5_000, 1)
    assert load_series(path).invalid_messages == 1


# -- robots.node callbacks (robots.node.inbox) ---------------------------------------------




@pytest.fixture(scope="module")
def follower_node() -> Iterator[RobotNode]:
    with isolated_robot_node("follower", "fuzz") as node:
        yield node


def _fed(node: RobotNode, callback: Callable[[Any], None], data: bytes, key: str) -> int:
    """How many rejections feeding ``data`` to ``callback`` added."""
    before = node.inbox.rejected
    callback(StandInSample(data, key))
    return node.inbox.rejected - before


_HOSTILE_PAYLOADS = [
    b"", b"\xff\xfe", b"null", b"[]", b"{}", b"NaN", b"[" * 100_000,
    b'{"' + _HUGE_STRING.encode() + b'": 1}', json.dumps({"seq": 2**64}).encode(),
    _to_json({**_COMMAND.model_dump(mode="json"), "duration_s": math.nan}).encode(),
    _to_json({**_COMMAND.model_dump(mode="json"), "l_m": math.inf}).encode(),
    _to_json({**_LEADER_STATE.model_dump(mode="json"), "sim_time_s": -math.inf}).encode(),
]


@pytest.mark.untimed
@pytest.mark.fleet
def test_robot_node_callbacks_count_every_hostile_payload_as_rejected(
    follower_node: RobotNode,
) -> None:
    node = follower_node
    callbacks = [
        (node.inbox.on_command, command_key("fuzz", "follower")),
        (node.inbox.on_leader, state_key("fuzz", "leader")),
        (node.inbox.on_start, keys.start_key("fuzz")),
        (node.inbox.on_tick, keys.tick_key("fuzz")),
    ]
    for callback, key in callbacks:
        for payload in _HOSTILE_PAYLOADS:
            assert _fed(node, callback, payload, key) == 1, (callback.__name__, payload[:40])
    wrong = [
        (node.inbox.on_command, _COMMAND.model_copy(update={"robot_id": "leader"})),
        (node.inbox.on_command, _COMMAND.model_copy(update={"leader": "follower"})),
        (node.inbox.on_leader, _LEADER_STATE.model_copy(update={"robot_id": "follower"})),
    ]
    for callback, message in wrong:
        key = (command_key("fuzz", "follower") if callback == node.inbox.on_command
               else state_key("fuzz", "leader"))
        assert _fed(node, callback, message.model_dump_json().encode(), key) == 1


@pytest.mark.untimed
@pytest.mark.fleet
def test_robot_node_callbacks_accept_valid_messages_without_a_rejection(
    follower_node: RobotNode,
) -> None:
    node = follower_node
    assert _fed(node, node.inbox.on_command, _COMMAND.model_dump_json().encode(),
                command_key("fuzz", "follower")) == 0
    assert _fed(node, node.inbox.on_leader, _LEADER_STATE.model_dump_json().encode(),
                state_key("fuzz", "leader")) == 0
    assert node.inbox.latest["leader"] == _LEADER_STATE


@pytest.mark.untimed
@pytest.mark.fleet
@_FEW
@given(data=st.data())
def test_robot_node_rejects_exactly_the_commands_and_leader_states_that_do_not_decode(
    follower_node: RobotNode, data: st.DataObject
) -> None:
    node = follower_node
    payload = data.draw(
        st.binary(max_size=200)
        | _mutated(_COMMAND.model_dump(mode="json")).map(lambda d: _to_json(d).encode())
        | _mutated(_LEADER_STATE.model_dump(mode="json")).map(lambda d: _to_json(d).encode()))
    try:
        cmd = decode(FormationCommand, payload)
        command_ok = cmd.robot_id == "follower" and cmd.leader != "follower"
    except MessageError:
        command_ok = False
    # A leader state that decodes is still refused when stamped in the future; judged here
    # as the link's first state (no clock offset learnt from earlier examples).
    node.inbox.clocks.clear()
    try:
        state = decode(RobotState, payload)
        leader_ok = state.robot_id == "leader" and why_from_the_future(
            state.stamp_ns, state.sim_time_s, time.time_ns(), None, None) is None
    except MessageError:
        leader_ok = False
    assert _fed(node, node.inbox.on_command, payload, command_key("fuzz", "follower")) == (
        0 if command_ok else 1)
    assert _fed(node, node.inbox.on_leader, payload, state_key("fuzz", "leader")) == (
        0 if leader_ok else 1)
