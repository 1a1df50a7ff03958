"""The robot's own state encoder (``bus.messages.encode_state``) writes byte for byte what
the RobotState model writes, and refuses what the model refuses."""

from __future__ import annotations

import math
import sys

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydantic import ValidationError

from bus.messages import MessageError, RobotState, decode, encode_state, make_state
from robots.decision import Decision, LeaderRef
from robots.reference import ReferenceSample

EDGE_FLOATS = [0.0, -0.0, 5e-324, -5e-324, sys.float_info.min, sys.float_info.max,
               -sys.float_info.max, 1e16, 1e-7, 1e-5, 0.1, 1 / 3, 123456789.0, 2.0**53,
               2.0**53 + 2, math.pi, -math.pi, math.nextafter(1.0, 2.0)]
finite = st.floats(allow_nan=False, allow_infinity=False) | st.sampled_from(EDGE_FLOATS)
count = st.integers(0, 2**63 - 1)
ids = st.from_regex(r"\A[A-Za-z0-9_][A-Za-z0-9_.-]{0,63}\Z")


@st.composite
def decisions(draw: st.DrawFn) -> Decision:
    follower = draw(st.booleans())
    return Decision(
        draw(st.sampled_from(["waiting", "leading", "tracking", "holding", "stopped"])),
        draw(finite), draw(finite), draw(finite), draw(finite), draw(st.booleans()),
        leader=(LeaderRef(draw(ids), draw(count), draw(count))
                if follower and draw(st.booleans()) else None),
        reference=(ReferenceSample(*(draw(finite) for _ in range(6))) if follower else None),
        error=(draw(finite), draw(finite), draw(finite)) if follower else None,
    )


@settings(max_examples=500)
@given(ids, count, count, finite, st.tuples(finite, finite, finite), decisions(),
       st.integers(0, 2**64))
def test_encode_state_writes_the_bytes_the_model_writes(
        robot_id: str, seq: int, stamp_ns: int, t_s: float,
        pose: tuple[float, float, float], decision: Decision, rejected: int) -> None:
    want = make_state(robot_id, seq, stamp_ns, t_s, pose, decision, rejected)
    got = encode_state(robot_id, seq, stamp_ns, t_s, pose, decision, rejected)
    assert got == want.model_dump_json().encode()
    assert decode(RobotState, got) == want


def test_encode_state_writes_an_int_where_the_model_wants_a_float_as_the_model_does() -> None:
    decision = Decision("tracking", 1, 0, 2, -3, False, reference=ReferenceSample(1, 0, 0, 0),
                        error=(0, 1, 0))
    assert (encode_state("r1", 0, 0, 2, (0, 1, 2), decision)
            == make_state("r1", 0, 0, 2, (0, 1, 2), decision).model_dump_json().encode())


_GOOD = Decision("tracking", 0.1, 0.0, 1.0, 1.0, False,
                 leader=LeaderRef("r0", 3, 10), reference=ReferenceSample(0.3, 2.0, 0, 0),
                 error=(0.0, 0.0, 0.0))


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
@pytest.mark.parametrize("where", ["t_s", "pose", "v_mps", "left_rad_s", "reference", "error"])
def test_encode_state_refuses_a_non_finite_value_and_names_it(bad: float, where: str) -> None:
    t_s, pose, decision = 1.0, (0.0, 0.0, 0.0), _GOOD
    if where == "t_s":
        t_s = bad
    elif where == "pose":
        pose = (0.0, bad, 0.0)
    elif where == "reference":
        decision = Decision("tracking", 0.1, 0.0, 1.0, 1.0, False,
                            reference=ReferenceSample(0.3, 2.0, 0, bad), error=(0.0, 0.0, 0.0))
    elif where == "error":
        decision = Decision("tracking", 0.1, 0.0, 1.0, 1.0, False,
                            reference=ReferenceSample(0.3, 2.0, 0, 0), error=(0.0, 0.0, bad))
    else:
        v, w, left, right = (bad if n == where else 1.0 for n in
                             ("v_mps", "omega_rad_s", "left_rad_s", "right_rad_s"))
        decision = Decision("tracking", v, w, left, right, False)
    with pytest.raises(ValidationError):
        make_state("r1", 0, 0, t_s, pose, decision)
    with pytest.raises(MessageError, match=r"expected a finite number") as info:
        encode_state("r1", 0, 0, t_s, pose, decision)
    assert repr(bad) in str(info.value)
    assert "\n" not in str(info.value)


@pytest.mark.parametrize(("robot_id", "seq", "stamp_ns", "rejected", "decision", "what"), [
    ("bad id", 0, 0, 0, _GOOD, "robot_id"),
    ("r1\n", 0, 0, 0, _GOOD, "robot_id"),
    ("r1", -1, 0, 0, _GOOD, "seq"),
    ("r1", 2**63, 0, 0, _GOOD, "seq"),
    ("r1", 0, 2**63, 0, _GOOD, "stamp_ns"),
    ("r1", 0, 0, -1, _GOOD, "rejected_messages"),
    ("r1", 0, 0, 0, Decision("flying", 0, 0, 0, 0, False), "mode"),  # type: ignore[arg-type]
    ("r1", 0, 0, 0, Decision("tracking", 0, 0, 0, 0, False, leader=LeaderRef("a/b", 0, 0)),
     "leader.id"),
    ("r1", 0, 0, 0, Decision("tracking", 0, 0, 0, 0, False, leader=LeaderRef("r0", -2, 0)),
     "leader.seq"),
])
def test_encode_state_refuses_what_the_model_refuses_naming_the_field(
        robot_id: str, seq: int, stamp_ns: int, rejected: int, decision: Decision,
        what: str) -> None:
    with pytest.raises(ValidationError):
        make_state(robot_id, seq, stamp_ns, 0.0, (0.0, 0.0, 0.0), decision, rejected)
    with pytest.raises(MessageError, match=f"RobotState: {what} "):
        encode_state(robot_id, seq, stamp_ns, 0.0, (0.0, 0.0, 0.0), decision, rejected)


@pytest.mark.parametrize(("seq", "decision", "what"), [
    (True, _GOOD, "seq"),
    (0, Decision("leading", 0, 0, 0, 0, 1), "saturated"),  # type: ignore[arg-type]
])
def test_encode_state_refuses_a_bool_for_an_int_and_back_which_the_model_would_coerce(
        seq: int, decision: Decision, what: str) -> None:
    # The model writes 1 for True (and true for 1); the encoder would write what it was
    # given, so it refuses instead of writing other bytes.
    make_state("r1", seq, 0, 0.0, (0.0, 0.0, 0.0), decision)
    with pytest.raises(MessageError, match=f"RobotState: {what} "):
        encode_state("r1", seq, 0, 0.0, (0.0, 0.0, 0.0), decision)
