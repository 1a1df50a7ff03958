"""The fast state decoder of ``load_series`` against the RobotState model, field for field,
and the pure series helpers."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from pydantic import BaseModel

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
from bus.recording import LogWriter
from supervisor.offline.latency import sequence_gaps
from supervisor.offline.log_series import (
    NOT_LOADED,
    load_series,
    loaded_state_paths,
    model_leaf_paths,
)
from supervisor.offline.series import RobotSeries


def test_the_decoder_knows_every_field_of_robot_state() -> None:
    model = set(model_leaf_paths(RobotState))
    loaded = set(loaded_state_paths())
    skipped = {path for path in model if path[0] in NOT_LOADED}
    assert loaded.isdisjoint(skipped)
    assert loaded | skipped == model, (
        f"fields the decoder does not know: {sorted(model - loaded - skipped)}; "
        f"fields it expects that the model lacks: {sorted((loaded | skipped) - model)}")


class _Inner(BaseModel):
    a: float
    b: int


class _Outer(BaseModel):
    x: str
    inner: _Inner
    maybe: _Inner | None = None
    tags: list[str] = []


def test_leaf_paths_descend_into_models_and_optional_models_in_declaration_order() -> None:
    assert model_leaf_paths(_Outer) == [
        ("x",), ("inner", "a"), ("inner", "b"), ("maybe", "a"), ("maybe", "b"), ("tags",)]


_FULL = RobotState(
    robot_id="f1", seq=7, stamp_ns=123_456_789, sim_time_s=1.25, mode="tracking",
    pose=Pose2D(x_m=1.5, y_m=-2.5, theta_rad=0.75),
    twist=Twist2D(v_mps=0.1, omega_rad_s=0.2),
    wheels=WheelSpeeds(left_rad_s=3.0, right_rad_s=4.0),
    saturated=True,
    leader=LeaderStamp(id="lead", seq=5, stamp_ns=120_000_000),
    reference=ReferenceState(l_m=0.5, phi_rad=3.0, dl_mps=0.01, dphi_rad_s=-0.02),
    error=ErrorState(ex_m=0.03, ey_m=-0.04, etheta_rad=0.05),
    rejected_messages=2,
)


def _loaded(tmp_path: Path, state: RobotState) -> RobotSeries:
    path = tmp_path / "one.mcap"
    with LogWriter(path) as log:
        log.write(state_key("f", state.robot_id), state, log_time_ns=999)
    loaded = load_series(path)
    assert loaded.invalid_messages == 0
    return loaded.robots[state.robot_id]


def _columns(series: RobotSeries) -> dict[tuple[str, ...], object]:
    """Where each loaded field of the first state landed in the series."""
    found: dict[tuple[str, ...], object] = {
        ("robot_id",): series.robot_id, ("seq",): int(series.seq[0]),
        ("stamp_ns",): int(series.stamp_ns[0]), ("sim_time_s",): float(series.sim_time_s[0]),
        ("mode",): series.modes[0], ("leader", "id"): series.leaders[0],
        ("leader", "seq"): int(series.leader_seq[0]),
        ("leader", "stamp_ns"): int(series.leader_stamp_ns[0]),
    }
    for group, array, model in (("pose", series.pose, Pose2D), ("error", series.error, ErrorState),
                                ("reference", series.reference, ReferenceState)):
        assert array.shape == (1, len(model.model_fields))
        for i, name in enumerate(model.model_fields):
            found[(group, name)] = float(array[0, i])
    return found


def _value(state: RobotState, path: tuple[str, ...]) -> object:
    value: object = state
    for name in path:
        value = getattr(value, name)
    return value


def test_every_loaded_field_of_a_full_state_lands_in_its_column(tmp_path: Path) -> None:
    series = _loaded(tmp_path, _FULL)
    columns = _columns(series)
    assert set(columns) == set(loaded_state_paths())
    for path in loaded_state_paths():
        assert columns[path] == _value(_FULL, path), path
    assert int(series.log_time_ns[0]) == 999
    assert series.leader_id == "lead"


def test_a_state_without_leader_reference_or_error_loads_as_nan_minus_one_and_empty(
    tmp_path: Path,
) -> None:
    state = _FULL.model_copy(update={"leader": None, "reference": None, "error": None,
                                     "mode": "leading", "robot_id": "lead"})
    columns = _columns(_loaded(tmp_path, state))
    for path, value in columns.items():
        if path[0] in ("error", "reference"):
            assert math.isnan(value), path  # type: ignore[arg-type]
        elif path[0] == "leader":
            assert value == ("" if path[1] == "id" else -1), path
        else:
            assert value == _value(state, path), path


@pytest.mark.parametrize(("sequence", "gaps"), [
    ([], 0),
    ([5], 0),
    ([0, 1, 2, 3], 0),
    ([0, 2, 3, 7], 4),
    ([3, 1, 2, 2, 1], 0),
    ([10, 4], 5),
])
def test_sequence_gaps_count_the_numbers_missing_between_the_lowest_and_highest(
    sequence: list[int], gaps: int,
) -> None:
    assert sequence_gaps(np.asarray(sequence, dtype=np.int64)) == gaps
