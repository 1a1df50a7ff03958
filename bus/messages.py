"""Every message that crosses the bus or lands in a log, one pydantic model per kind.

All carry ``seq`` (per sender and key, from 0) and ``stamp_ns`` (the sender's clock,
integer ns; in ``simulate``, a fixed epoch plus sim time). Decoding is strict: unknown
fields, wrong types and non-finite numbers are rejected.
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from typing import Annotated, Any, Literal, TypeVar, get_args

import pydantic_core
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from robots.decision import Decision, LeaderRef, LeaderSample, RobotMode
from robots.errors import FormationError
from robots.ids import ID_PATTERN
from robots.reference import ReferenceSample
from robots.scenario import Scenario

__all__ = [
    "MESSAGE_TYPES",
    "SCHEMA_PREFIX",
    "CommandReply",
    "ErrorState",
    "FleetStatus",
    "FormationCommand",
    "LeaderStamp",
    "Message",
    "MessageError",
    "Pose2D",
    "ReferenceState",
    "Request",
    "RequestEnvelope",
    "ResumeInfo",
    "RobotMode",
    "RobotState",
    "RobotStatus",
    "ScenarioMessage",
    "SetRequest",
    "ShapeRequest",
    "StartMessage",
    "TickMessage",
    "Twist2D",
    "WheelSpeeds",
    "decode",
    "encode_state",
    "make_state",
    "schema_name",
    "stamp_encoded_state",
    "state_fields",
]

SCHEMA_PREFIX = "formation."
M = TypeVar("M", bound=BaseModel)
Finite = Annotated[float, Field(allow_inf_nan=False)]
Seq = Annotated[int, Field(ge=0, lt=2**63)]
StampNs = Annotated[int, Field(ge=0, lt=2**63)]
Name = Annotated[str, Field(pattern=ID_PATTERN)]


class MessageError(FormationError, ValueError):
    """Bytes that are not a valid message of the expected kind."""


class _Wire(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


class Pose2D(_Wire):
    """Axle-centre pose in the world frame; theta in (-pi, pi]."""

    x_m: Finite
    y_m: Finite
    theta_rad: Finite


class Twist2D(_Wire):
    v_mps: Finite
    omega_rad_s: Finite


class WheelSpeeds(_Wire):
    left_rad_s: Finite
    right_rad_s: Finite


class LeaderStamp(_Wire):
    """Which leader state a follower's command was computed from."""

    id: Name
    seq: Seq
    stamp_ns: StampNs


class ReferenceState(_Wire):
    """l*, phi*, their rates and their accelerations (0 in logs from before they were sent)."""

    l_m: Finite
    phi_rad: Finite
    dl_mps: Finite
    dphi_rad_s: Finite
    ddl_mps2: Finite = 0.0
    ddphi_rad_s2: Finite = 0.0

    def sample(self) -> ReferenceSample:
        """This state as the reference math takes it (``robots.reference``)."""
        return ReferenceSample(self.l_m, self.phi_rad, self.dl_mps, self.dphi_rad_s,
                               self.ddl_mps2, self.ddphi_rad_s2)


class ErrorState(_Wire):
    """Formation errors in the leader's body frame, e = l* - l; etheta = theta_j - theta_i."""

    ex_m: Finite
    ey_m: Finite
    etheta_rad: Finite


class RobotState(_Wire):
    """A robot's state at ``sim_time_s`` and the command it applies from then on.

    ``twist`` and ``wheels`` are after saturation; ``leader``, ``reference`` and
    ``error`` are null for a robot with no leader.
    """

    robot_id: Name
    seq: Seq
    stamp_ns: StampNs
    sim_time_s: Finite
    mode: RobotMode
    pose: Pose2D
    twist: Twist2D
    wheels: WheelSpeeds
    saturated: bool = False
    leader: LeaderStamp | None = None
    reference: ReferenceState | None = None
    error: ErrorState | None = None
    rejected_messages: Annotated[int, Field(ge=0)] = 0

    def leader_sample(self) -> LeaderSample:
        """This state as a follower's decision takes it (``robots.decision``)."""
        p, tw = self.pose, self.twist
        return LeaderSample(LeaderRef(self.robot_id, self.seq, self.stamp_ns), self.sim_time_s,
                            (p.x_m, p.y_m, p.theta_rad), tw.v_mps, tw.omega_rad_s)


class FormationCommand(_Wire):
    """A formation change for one follower, starting at sim time ``start_s``.

    A value left null is not touched.
    """

    seq: Seq
    stamp_ns: StampNs
    robot_id: Name
    start_s: Finite
    duration_s: Annotated[float, Field(ge=0.0, le=3600.0, allow_inf_nan=False)]
    l_m: Annotated[float, Field(gt=0.0, allow_inf_nan=False)] | None = None
    phi_rad: Finite | None = None
    leader: Name | None = None
    """A new leader from ``start_s`` on: the reference then blends from where the robot
    is relative to it to the targets (or to the current values, where none is given)."""


class SetRequest(_Wire):
    """Change one follower's l*, phi* and/or its leader."""

    kind: Literal["set"] = "set"
    robot: Name
    l_m: Finite | None = None
    phi_rad: Finite | None = None
    duration_s: Finite = 5.0
    leader: Name | None = None


class ShapeRequest(_Wire):
    """Put every follower of a fleet leader into a named shape."""

    kind: Literal["shape"] = "shape"
    shape: Literal["line", "column", "wedge", "diamond"]
    spacing_m: Finite
    duration_s: Finite = 5.0
    root: Name | None = None


Request = Annotated[SetRequest | ShapeRequest, Field(discriminator="kind")]


class RequestEnvelope(_Wire):
    """What ``formation command`` sends as the payload of a request query."""

    request: Request


class CommandReply(_Wire):
    """The supervisor's answer to a request: accepted from ``start_s``, or rejected."""

    seq: Seq
    stamp_ns: StampNs
    accepted: bool
    reason: str | None = None
    start_s: Finite | None = None
    request: Request | None = None
    raw_request: str | None = None
    """The request as received, when it did not even decode."""
    commands: list[FormationCommand] = Field(default_factory=list)


class RobotStatus(_Wire):
    robot_id: Name
    alive: bool
    mode: RobotMode | None = None
    leader: Name | None = None
    sim_time_s: Finite | None = None
    reference: ReferenceState | None = None
    position_error_m: Finite | None = None
    rejected_messages: Annotated[int, Field(ge=0)] = 0
    age_s: Finite | None = None
    """Wall-clock age of the newest state the supervisor has from this robot."""
    lost_states: Annotated[int, Field(ge=0)] = 0
    """Real time: states of this robot the supervisor never received (gaps in ``seq``),
    e.g. while its host was cut off or its router restarted."""
    host: Name | None = None
    """The scenario's host this robot runs on (None: a fleet of one host, or a status
    from before hosts)."""


class FleetStatus(_Wire):
    seq: Seq
    stamp_ns: StampNs
    fleet: Name
    started: bool
    lockstep: bool
    sim_time_s: Finite
    robots: list[RobotStatus]
    supervisor_rejected: Annotated[int, Field(ge=0)] = 0
    """Messages that reached the supervisor and did not validate."""


class ResumeInfo(_Wire):
    """What a robot that (re)joins a running fleet needs: its last published state, the
    formation commands sent to it so far, and its current leader."""

    seq: Seq
    stamp_ns: StampNs
    last_state: RobotState | None = None
    commands: list[FormationCommand] = Field(default_factory=list)
    leader: Name | None = None


class ScenarioMessage(_Wire):
    """The scenario of the run, so that every log describes itself."""

    seq: Seq
    stamp_ns: StampNs
    fleet: Name
    scenario: Scenario


class StartMessage(_Wire):
    """The common start instant: sim time 0 is wall time ``start_ns`` (Unix epoch ns)."""

    seq: Seq
    stamp_ns: StampNs
    start_ns: StampNs
    lockstep: bool
    duration_s: Annotated[float, Field(gt=0.0, allow_inf_nan=False)]


class TickMessage(_Wire):
    """Lockstep clock: every robot steps once to tick ``tick`` (sim time tick/rate)."""

    seq: Seq
    stamp_ns: StampNs
    tick: Annotated[int, Field(ge=0)]


Message = (
    RobotState | FormationCommand | ScenarioMessage | StartMessage | TickMessage | CommandReply
)

MESSAGE_TYPES: dict[str, type[Message]] = {
    "state": RobotState,
    "command": FormationCommand,
    "scenario": ScenarioMessage,
    "start": StartMessage,
    "tick": TickMessage,
    "reply": CommandReply,
}
"""Message model by key kind (see ``bus.keys.parse_key``)."""


def schema_name(model: type[BaseModel]) -> str:
    """The schema name a message type is logged under, e.g. ``formation.RobotState``."""
    return SCHEMA_PREFIX + model.__name__


def decode(model: type[M], data: bytes | bytearray | memoryview | str) -> M:
    """Decode JSON ``data`` as ``model``; raises ``MessageError`` naming the first problem."""
    try:
        return model.model_validate_json(bytes(data) if not isinstance(data, str) else data)
    except ValidationError as exc:
        err = exc.errors()[0]
        where = ".".join(str(p) for p in err.get("loc", ())) or "message"
        raise MessageError(f"{model.__name__}: {where}: {err.get('msg', 'invalid')}") from None


_UNSTAMPED = b'"stamp_ns":0,'


def stamp_encoded_state(data: bytes, stamp_ns: int) -> bytes:
    """``data``, the JSON of a RobotState made with ``stamp_ns`` 0, with ``stamp_ns`` written
    in: a sender serialises first and stamps last, so the stamp is the instant the message
    leaves (ids cannot contain the quote, so the first match is the field itself)."""
    if not 0 <= stamp_ns < 2**63:
        raise ValueError(f"stamp_ns {stamp_ns} out of range")
    if _UNSTAMPED not in data:
        raise ValueError("not the JSON of an unstamped RobotState")
    return data.replace(_UNSTAMPED, b'"stamp_ns":%d,' % stamp_ns, 1)


def state_fields(
    robot_id: str,
    seq: int,
    stamp_ns: int,
    t_s: float,
    pose: Sequence[float],
    decision: Decision,
    rejected_messages: int = 0,
) -> dict[str, Any]:
    """The fields of the RobotState for ``pose`` (x, y, theta) at ``t_s`` and the decision
    taken, as plain Python values in the message's layout (not yet validated)."""
    ref = decision.reference
    err = decision.error
    lead = decision.leader
    # float() throughout: the model coerces an int to a float, and an encoder of these
    # plain values writes what it is given.
    return {
        "robot_id": robot_id,
        "seq": seq,
        "stamp_ns": stamp_ns,
        "sim_time_s": float(t_s),
        "mode": decision.mode,
        "pose": {"x_m": float(pose[0]), "y_m": float(pose[1]), "theta_rad": float(pose[2])},
        "twist": {"v_mps": float(decision.v_mps), "omega_rad_s": float(decision.omega_rad_s)},
        "wheels": {"left_rad_s": float(decision.left_rad_s),
                   "right_rad_s": float(decision.right_rad_s)},
        "saturated": decision.saturated,
        "leader": None if lead is None else {"id": lead.id, "seq": lead.seq,
                                             "stamp_ns": lead.stamp_ns},
        "reference": None if ref is None else {
            "l_m": float(ref.l_m), "phi_rad": math.remainder(float(ref.phi_rad), math.tau),
            "dl_mps": float(ref.dl_mps), "dphi_rad_s": float(ref.dphi_rad_s),
            "ddl_mps2": float(ref.ddl_mps2), "ddphi_rad_s2": float(ref.ddphi_rad_s2)},
        "error": None if err is None else {"ex_m": float(err[0]), "ey_m": float(err[1]),
                                           "etheta_rad": float(err[2])},
        "rejected_messages": rejected_messages,
    }


def make_state(
    robot_id: str,
    seq: int,
    stamp_ns: int,
    t_s: float,
    pose: Sequence[float],
    decision: Decision,
    rejected_messages: int = 0,
) -> RobotState:
    """The RobotState message for ``pose`` (x, y, theta) at ``t_s`` and the decision taken."""
    # One validation of the whole nested message: pydantic-core does it in a single pass,
    # about twice as fast as building each nested model.
    return RobotState.model_validate(
        state_fields(robot_id, seq, stamp_ns, t_s, pose, decision, rejected_messages))


_ID = re.compile(ID_PATTERN)
_MODES = frozenset(get_args(RobotMode))
_MAX_INT = 2**63


def encode_state(
    robot_id: str,
    seq: int,
    stamp_ns: int,
    t_s: float,
    pose: Sequence[float],
    decision: Decision,
    rejected_messages: int = 0,
) -> bytes:
    """The JSON of ``make_state(...)`` with the same arguments, byte for byte, without
    building the model: the values are checked against the RobotState's rules (finite
    floats, ids by ``ID_PATTERN``, seq and stamp in range, a known mode) and encoded by
    pydantic-core from the message's layout (``state_fields``). Raises ``MessageError``
    naming the first value that breaks a rule."""
    fields = state_fields(robot_id, seq, stamp_ns, t_s, pose, decision, rejected_messages)
    floats = [fields["sim_time_s"], *fields["pose"].values(), *fields["twist"].values(),
              *fields["wheels"].values()]
    for part in ("reference", "error"):
        if fields[part] is not None:
            floats += fields[part].values()
    if not all(map(math.isfinite, floats)):
        raise MessageError(f"RobotState: {_first_non_finite(fields)}: expected a finite number")
    _check_id("robot_id", robot_id)
    _check_count("seq", seq, _MAX_INT)
    _check_count("stamp_ns", stamp_ns, _MAX_INT)
    _check_count("rejected_messages", rejected_messages, None)
    if decision.mode not in _MODES:
        raise MessageError(f"RobotState: mode {decision.mode!r} is not one of {sorted(_MODES)}")
    if type(decision.saturated) is not bool:
        raise MessageError(f"RobotState: saturated {decision.saturated!r} is not a bool")
    lead = decision.leader
    if lead is not None:
        _check_id("leader.id", lead.id)
        _check_count("leader.seq", lead.seq, _MAX_INT)
        _check_count("leader.stamp_ns", lead.stamp_ns, _MAX_INT)
    return pydantic_core.to_json(fields)


def _first_non_finite(fields: dict[str, Any], where: str = "") -> str:
    """Where the first non-finite float of ``fields`` is, and its value (``pose.x_m = nan``)."""
    for name, value in fields.items():
        if isinstance(value, dict):
            if found := _first_non_finite(value, f"{where}{name}."):
                return found
        elif isinstance(value, float) and not math.isfinite(value):
            return f"{where}{name} = {value!r}"
    return ""


def _check_id(name: str, value: object) -> None:
    if not isinstance(value, str) or _ID.fullmatch(value) is None:
        raise MessageError(f"RobotState: {name} {value!r} does not match {ID_PATTERN}")


def _check_count(name: str, value: object, below: int | None) -> None:
    if (type(value) is not int or value < 0  # not bool, which is an int to isinstance
            or (below is not None and value >= below)):
        raise MessageError(f"RobotState: {name} {value!r} is not an integer in "
                           f"[0, {'inf' if below is None else below})")
