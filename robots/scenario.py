"""Scenario files: the TOML description of a fleet, validated with pydantic.

Every key except a robot's ``id`` has a default, and the defaults are the seed paper's
Section 4 setup, so ``Scenario()`` is the built-in paper scenario.
"""

from __future__ import annotations

import math
import re
import reprlib
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import (
    AfterValidator,
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    model_validator,
)

from robots.endpoints import EndpointError, check_endpoint
from robots.errors import ScenarioError
from robots.ids import ID_PATTERN
from robots.reference import (
    WHEEL_MARGIN,
    FormationReference,
    ReferenceChange,
    first_infeasible_change,
)

__all__ = [
    "DEFAULT_MAX_ROBOTS",
    "LOCKSTEP_WINDOW_TICKS",
    "MAX_COMMANDS",
    "MAX_HOSTS",
    "MAX_NESTING",
    "MAX_SCENARIO_BYTES",
    "RECORD_MODES",
    "CircleTrajectory",
    "CommandConfig",
    "FigureEightTrajectory",
    "HostConfig",
    "InitialErrorConfig",
    "LineTrajectory",
    "NetworkConfig",
    "PoseConfig",
    "RecordMode",
    "RobotConfig",
    "RobotDefaults",
    "RouterConfig",
    "Scenario",
    "WaypointsTrajectory",
    "load_scenario",
    "parse_scenario",
    "tick_count",
]

Finite = Annotated[float, Field(allow_inf_nan=False)]
Positive = Annotated[float, Field(gt=0.0, allow_inf_nan=False)]
NonNegative = Annotated[float, Field(ge=0.0, allow_inf_nan=False)]
RobotId = Annotated[str, Field(pattern=ID_PATTERN)]

MAX_SCENARIO_BYTES = 1024 * 1024
"""Largest scenario file read (a 128-robot fleet with a command a second for an hour is
about 200 KB)."""
DEFAULT_MAX_ROBOTS = 128
"""Most robots ``formation run`` starts a process for unless told more (``--max-robots``):
each is an OS process of about 25 MB; 10,000 took 4.9 GB in 20 s."""
MAX_COMMANDS = 10_000
"""Most scheduled commands a scenario may hold (one every 0.36 s for an hour)."""
MAX_HOSTS = 1000
"""Most ``[[hosts]]`` a scenario may name."""
RecordMode = Literal["one", "per-host"]
"""How a run is recorded: ``one`` recorder beside the supervisor records everything;
``per-host``, a recorder beside every host's router records that host's own traffic to a
file of its own (``bus.recording.per_host`` says which messages are whose)."""
RECORD_MODES: tuple[RecordMode, ...] = ("one", "per-host")
MAX_NESTING = 64
"""Deepest a scenario's keys and values may nest (a dotted key's parts, tables, arrays):
a scenario needs 4; ``tomllib`` takes time and memory quadratic in a dotted key's
length (a key 30,000 parts long: 17 s, 3.5 GB), so it is checked before parsing."""


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


class PoseConfig(_Strict):
    """A world-frame pose of the axle centre."""

    x_m: Finite = 0.0
    y_m: Finite = 0.0
    theta_deg: Finite = 0.0


class InitialErrorConfig(_Strict):
    """Formation errors at t = 0, against the leader's initial pose and the reference."""

    ex_m: Finite = 0.0
    ey_m: Finite = 0.0
    etheta_deg: Annotated[float, Field(gt=-180.0, le=180.0, allow_inf_nan=False)] = 0.0


class LineTrajectory(_Strict):
    kind: Literal["line"]
    speed_mps: Finite = 0.05


class CircleTrajectory(_Strict):
    kind: Literal["circle"]
    speed_mps: Finite = 0.05
    radius_m: Finite = 0.5

    @model_validator(mode="after")
    def _radius_nonzero(self) -> CircleTrajectory:
        if self.radius_m == 0.0:
            raise ValueError("radius_m: expected a non-zero radius (positive turns left)")
        return self


class FigureEightTrajectory(_Strict):
    kind: Literal["figure_eight"]
    speed_mps: Annotated[float, Field(gt=0.0, allow_inf_nan=False)] = 0.05
    radius_m: Positive = 0.5


class WaypointsTrajectory(_Strict):
    kind: Literal["waypoints"]
    speed_mps: Positive = 0.05
    points: Annotated[list[tuple[Finite, Finite]], Field(min_length=1)]
    turn_rate_rad_s: Positive = 0.5
    repeat: bool = False


Trajectory = Annotated[
    LineTrajectory | CircleTrajectory | FigureEightTrajectory | WaypointsTrajectory,
    Field(discriminator="kind"),
]


class NetworkConfig(_Strict):
    """Impairment applied where each robot receives its leader's state (real-time runs)."""

    delay_ms: Annotated[float, Field(ge=0.0, le=60_000.0, allow_inf_nan=False)] = 0.0
    jitter_ms: Annotated[float, Field(ge=0.0, le=60_000.0, allow_inf_nan=False)] = 0.0
    loss: Annotated[float, Field(ge=0.0, le=1.0, allow_inf_nan=False)] = 0.0
    seed: int = 0


class RobotDefaults(_Strict):
    """Physical robot and gains shared by every robot unless a robot overrides them."""

    wheel_radius_m: Positive = 0.01
    half_axle_m: Positive = 0.03
    lookahead_m: Positive = 0.04
    max_wheel_speed_rad_s: Positive = 100.0
    gains: tuple[Positive, Positive] = (1.0, 1.0)


class RobotConfig(_Strict):
    """One robot. With ``leader`` it is a follower keeping (l_m, phi_deg) to that robot."""

    id: RobotId
    leader: RobotId | None = None
    pose: PoseConfig | None = None
    initial_error: InitialErrorConfig | None = None
    l_m: Positive = 0.30
    phi_deg: Finite = 120.0
    trajectory: Trajectory | None = None
    wheel_radius_m: Positive | None = None
    half_axle_m: Positive | None = None
    lookahead_m: Positive | None = None
    max_wheel_speed_rad_s: Positive | None = None
    gains: tuple[Positive, Positive] | None = None
    restart: Literal["never", "on-failure"] = "never"
    """What ``formation run`` does when this robot's process dies: a restarted robot
    rejoins from the state it last published."""
    max_restarts: Annotated[int, Field(ge=0, le=1000)] = 3
    host: RobotId | None = None
    """The ``[[hosts]]`` entry this robot runs on; default the first host."""

    @model_validator(mode="after")
    def _consistent(self) -> RobotConfig:
        if self.pose is not None and self.initial_error is not None:
            raise ValueError("pose, initial_error: expected at most one of them")
        if self.leader is None and self.initial_error is not None:
            raise ValueError("initial_error: only a robot with a leader has formation errors")
        if self.leader is not None and self.trajectory is not None:
            raise ValueError("trajectory: a follower is driven by its leader, not by a plan")
        if self.leader == self.id:
            raise ValueError(f"leader: robot {self.id!r} cannot be its own leader")
        return self

    def physical(self, defaults: RobotDefaults) -> RobotDefaults:
        """This robot's geometry and gains: its own values over the fleet defaults."""
        own = {k: getattr(self, k) for k in type(defaults).model_fields}
        return defaults.model_copy(update={k: v for k, v in own.items() if v is not None})


class RouterConfig(_Strict):
    """What ``formation run`` does when its router dies: with ``restart = "on-failure"``
    it starts it again on the same endpoint, and every client reconnects by itself."""

    restart: Literal["never", "on-failure"] = "never"
    max_restarts: Annotated[int, Field(ge=0, le=1000)] = 3


def _endpoint(text: str) -> str:
    try:
        return check_endpoint(text)
    except EndpointError as exc:
        raise ValueError(f"not an endpoint: {exc}") from None


Endpoint = Annotated[str, AfterValidator(_endpoint)]


class HostConfig(_Strict):
    """One machine of the fleet: its router listens on ``listen`` and connects to the
    routers of other hosts at ``connect``; the host's own processes are its router's
    clients."""

    name: RobotId
    listen: Endpoint
    """Where this host's router listens, e.g. ``tcp/0.0.0.0:7447``."""
    connect: Annotated[list[Endpoint], Field(max_length=MAX_HOSTS)] = Field(
        default_factory=list)
    """Routers of other hosts this one connects to, as this host reaches them."""


class CommandConfig(_Strict):
    """A scheduled formation change; a value left out is not touched."""

    at_s: NonNegative
    robot: RobotId
    l_m: Positive | None = None
    phi_deg: Finite | None = None
    duration_s: Annotated[float, Field(ge=0.0, le=3600.0, allow_inf_nan=False)] = 5.0

    @model_validator(mode="after")
    def _changes_something(self) -> CommandConfig:
        if self.l_m is None and self.phi_deg is None:
            raise ValueError("l_m, phi_deg: expected at least one value to change")
        return self


def _paper_robots() -> list[RobotConfig]:
    return [
        RobotConfig(id="leader", trajectory=LineTrajectory(kind="line", speed_mps=0.05)),
        RobotConfig(
            id="follower",
            leader="leader",
            initial_error=InitialErrorConfig(ex_m=0.10, ey_m=0.10, etheta_deg=30.0),
        ),
    ]


class Scenario(_Strict):
    """A whole run: the fleet, its timing and its scheduled formation changes."""

    name: Annotated[str, Field(pattern=ID_PATTERN)] = "paper"
    duration_s: Annotated[float, Field(gt=0.0, le=86400.0, allow_inf_nan=False)] = 20.0
    control_rate_hz: Annotated[float, Field(gt=0.0, le=10000.0, allow_inf_nan=False)] = 50.0
    predict_leader: bool = True
    leader_timeout_s: Annotated[float, Field(gt=0.0, le=60.0, allow_inf_nan=False)] | None = None
    on_failure: Literal["stop", "continue"] = "stop"
    startup_timeout_s: Annotated[float, Field(gt=0.0, le=3600.0, allow_inf_nan=False)] = 60.0
    """How long the supervisor waits for every robot of every host to be alive before it
    starts the fleet (then it ends the run, or with ``on_failure = "continue"`` starts
    without the missing ones), and a host without the supervisor waits to see it."""
    min_separation_m: Positive | None = None
    network: NetworkConfig = NetworkConfig()
    router: RouterConfig = RouterConfig()
    secure: bool = False
    """Launch with access control (as ``formation run --secure``)."""
    robot: RobotDefaults = RobotDefaults()
    hosts: Annotated[list[HostConfig], Field(max_length=MAX_HOSTS)] = Field(default_factory=list)
    """The machines of the fleet, each with its own router; none: one host, as
    ``formation run --listen`` says."""
    supervisor_host: RobotId | None = None
    """The host whose launcher runs the supervisor and the recorder; default the first."""
    record: RecordMode = "one"
    """``one`` recorder beside the supervisor, or a recorder ``per-host`` (needs
    ``[[hosts]]``)."""
    robots: Annotated[list[RobotConfig], Field(min_length=1)] = Field(
        default_factory=_paper_robots
    )
    commands: list[CommandConfig] = Field(default_factory=list)

    @model_validator(mode="after")
    def _fleet_is_a_forest(self) -> Scenario:
        index: dict[str, int] = {}
        for i, r in enumerate(self.robots):
            if r.id in index:
                raise ValueError(
                    f"robots[{i}].id: duplicate id {r.id!r} (also robots[{index[r.id]}])"
                )
            index[r.id] = i
        for i, r in enumerate(self.robots):
            if r.leader is not None and r.leader not in index:
                raise ValueError(
                    f"robots[{i}].leader: {r.leader!r} is not a robot; "
                    f"expected one of {', '.join(sorted(index))}"
                )
        for i, r in enumerate(self.robots):
            seen = {r.id}
            lead = r.leader
            while lead is not None:
                if lead in seen:
                    raise ValueError(f"robots[{i}].leader: cycle of leaders through {r.id!r}")
                seen.add(lead)
                lead = self.robots[index[lead]].leader
        for i, c in enumerate(self.commands):
            if c.robot not in index:
                raise ValueError(f"commands[{i}].robot: {c.robot!r} is not a robot")
            if self.robots[index[c.robot]].leader is None:
                raise ValueError(
                    f"commands[{i}].robot: {c.robot!r} has no leader; expected a follower"
                )
        return self

    @model_validator(mode="after")
    def _hosts_are_known(self) -> Scenario:
        names: dict[str, int] = {}
        for i, h in enumerate(self.hosts):
            if h.name in names:
                raise ValueError(
                    f"hosts[{i}].name: duplicate host {h.name!r} (also hosts[{names[h.name]}])")
            names[h.name] = i

        def known(field: str, name: str) -> None:
            if not names:
                raise ValueError(f"{field}: {name!r} is not a host; the file has no [[hosts]]")
            if name not in names:
                raise ValueError(f"{field}: {name!r} is not a host; expected one of "
                                 f"{', '.join(sorted(names))}")

        if self.supervisor_host is not None:
            known("supervisor_host", self.supervisor_host)
        if self.record == "per-host" and not names:
            raise ValueError("record: 'per-host' needs [[hosts]] (a recorder beside each "
                             "host's router); the file has none")
        for i, r in enumerate(self.robots):
            if r.host is not None:
                known(f"robots[{i}].host", r.host)
        return self

    def host_names(self) -> list[str]:
        """The hosts in file order; empty for a file without ``[[hosts]]``."""
        return [h.name for h in self.hosts]

    def host_by_name(self, name: str) -> HostConfig:
        for h in self.hosts:
            if h.name == name:
                return h
        raise KeyError(name)

    def host_of(self, robot_id: str) -> str | None:
        """The host ``robot_id`` runs on (its ``host``, else the first host); None for a
        file without ``[[hosts]]``."""
        if not self.hosts:
            return None
        return self.robot_by_id(robot_id).host or self.hosts[0].name

    def robots_on(self, host: str) -> list[str]:
        """The ids of the robots of ``host``, in file order."""
        return [r.id for r in self.robots if self.host_of(r.id) == host]

    def effective_supervisor_host(self) -> str | None:
        """The host of the supervisor and recorder: ``supervisor_host``, else the first
        host; None for a file without ``[[hosts]]``."""
        if not self.hosts:
            return None
        return self.supervisor_host or self.hosts[0].name

    def recorder_hosts(self) -> list[str | None]:
        """The hosts that run a recorder: every host with ``record = "per-host"``, else
        the supervisor's alone (None for a file without ``[[hosts]]``)."""
        if self.record == "per-host":
            return list(self.host_names())
        return [self.effective_supervisor_host()]

    def robot_by_id(self, robot_id: str) -> RobotConfig:
        for r in self.robots:
            if r.id == robot_id:
                return r
        raise KeyError(robot_id)

    def effective_leader_timeout_s(self) -> float:
        """Age (s) after which a leader state is stale: ``leader_timeout_s``, or 5 periods."""
        if self.leader_timeout_s is not None:
            return self.leader_timeout_s
        return 5.0 / self.control_rate_hz

    def effective_min_separation_m(self) -> float:
        """Smallest l* (m) a command may ask for: ``min_separation_m``, or by default
        2 (D + r) + d of the largest robot, so that with |p_j - p_i| >= l* - d two robot
        bodies of radius D + r cannot touch wherever the look-ahead point sits."""
        if self.min_separation_m is not None:
            return self.min_separation_m
        sizes = [r.physical(self.robot) for r in self.robots]
        return max(2.0 * (p.half_axle_m + p.wheel_radius_m) + p.lookahead_m for p in sizes)

    def tick_s(self) -> float:
        return 1.0 / self.control_rate_hz

    def tick_count(self) -> int:
        """Number of control periods in the run (the last state is at tick_count)."""
        return tick_count(self.duration_s, self.control_rate_hz)


LOCKSTEP_WINDOW_TICKS = 16
"""Most lockstep ticks in flight at once: the supervisor's clock runs at most this far
ahead of the slowest robot, so a robot keeps this many of its last states to send again
after a loss (``robots.node.lockstep``)."""


def tick_count(duration_s: float, control_rate_hz: float) -> int:
    """Control periods in a run of ``duration_s`` at ``control_rate_hz``: at least one, and a
    duration a rounding error short of a whole period still counts it. A run has
    ``tick_count + 1`` states per robot, at ticks 0 to ``tick_count``."""
    return max(1, math.floor(duration_s * control_rate_hz + 1e-9))


def _field_path(loc: tuple[int | str, ...]) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        elif part in {"line", "circle", "figure_eight", "waypoints"} and out.endswith("trajectory"):
            continue  # pydantic names the union branch; users know the field only
        else:
            out += f".{part}" if out else str(part)
    return out


def _describe(error: Mapping[str, Any]) -> tuple[str, str]:
    loc = _field_path(tuple(error.get("loc", ())))
    msg = str(error.get("msg", "invalid value"))
    kind = error.get("type", "")
    if msg.startswith("Value error, "):
        msg = msg.removeprefix("Value error, ")
        head, sep, rest = msg.partition(": ")
        if sep and " " not in head.replace(", ", ","):
            loc = f"{loc}.{head}" if loc else head
            msg = rest
        return loc, msg
    if kind == "extra_forbidden":
        return loc, "unknown key"
    if kind == "missing":
        return loc, "missing value"
    got = error.get("input")
    shown = reprlib.repr(got)
    return loc, f"{msg[0].lower()}{msg[1:]} (got {shown})"


def _one_line(text: str) -> str:
    return text.replace("\r", "\\r").replace("\n", "\\n")


def _depth(value: Any) -> int:
    """How deep ``value`` nests (a scalar is 0), without recursion."""
    deepest = 0
    stack: list[tuple[Any, int]] = [(value, 0)]
    while stack:
        item, depth = stack.pop()
        children = (item.values() if isinstance(item, Mapping)
                    else item if isinstance(item, list | tuple) else None)
        if children is None:
            continue
        deepest = max(deepest, depth + 1)
        if deepest > MAX_NESTING:
            break
        stack.extend((child, depth + 1) for child in children)
    return deepest


def _check_counts(data: Mapping[str, Any], source: str, max_robots: int | None) -> None:
    if _depth(data) > MAX_NESTING:
        raise ScenarioError(source, "", f"nested more than {MAX_NESTING} levels deep")
    if not isinstance(data, Mapping):
        return  # model validation says what was expected
    robots = data.get("robots")
    if max_robots is not None and isinstance(robots, list) and len(robots) > max_robots:
        raise ScenarioError(source, "robots", f"{len(robots)} robots, more than the limit of "
                            f"{max_robots} (raise it with --max-robots)")
    commands = data.get("commands")
    if isinstance(commands, list) and len(commands) > MAX_COMMANDS:
        raise ScenarioError(source, "commands", f"{len(commands)} commands, more than the "
                            f"limit of {MAX_COMMANDS}")


def parse_scenario(data: Mapping[str, Any], source: str = "<scenario>", *,
                   max_robots: int | None = None) -> Scenario:
    """Validate a decoded scenario mapping; raises ``ScenarioError`` naming the field, or
    the limit it is beyond (``MAX_NESTING``, ``MAX_COMMANDS``, ``max_robots`` robots when
    given).

    A scheduled change whose blend would need more than ``WHEEL_MARGIN`` of its
    follower's wheel limit is bad input too (a recorded scenario, decoded as a model, is
    not checked again).
    """
    _check_counts(data, source, max_robots)
    try:
        scenario = Scenario.model_validate(data)
    except RecursionError:
        raise ScenarioError(source, "", "nested too deeply to be a scenario") from None
    except ValidationError as exc:
        found = tuple(tuple(_one_line(t) for t in _describe(e)) for e in exc.errors())
        field, problem = found[0]
        more = len(found) - 1
        if more:
            problem += f" (and {more} more problem{'s' if more > 1 else ''})"
        raise ScenarioError(source, field, problem,
                            tuple((f, p) for f, p in found)) from None
    _check_scheduled_changes(scenario, source)
    return scenario


def _check_scheduled_changes(scenario: Scenario, source: str) -> None:
    """Each follower's scheduled changes, in start order, each judged on the blend that
    will run from the state the earlier ones leave (``robots.reference``)."""
    for robot in scenario.robots:
        mine = [(i, c) for i, c in enumerate(scenario.commands) if c.robot == robot.id]
        if not mine:
            continue
        phys = robot.physical(scenario.robot)
        changes = [ReferenceChange(c.at_s, c.duration_s, c.l_m,
                                   None if c.phi_deg is None else math.radians(c.phi_deg))
                   for _, c in mine]
        found = first_infeasible_change(
            FormationReference.constant(robot.l_m, math.radians(robot.phi_deg)), changes,
            _leader_twists(scenario, robot),
            WHEEL_MARGIN * phys.max_wheel_speed_rad_s * phys.wheel_radius_m, 3600.0)
        if found is not None:
            k, need_mps, shortest = found
            i, c = mine[k]
            hint = "" if shortest is None else f"; a duration_s of at least {shortest:g} s would do"
            raise ScenarioError(
                source, f"commands[{i}].duration_s",
                f"the change of {c.robot!r} at {c.at_s:g} s needs about "
                f"{need_mps / phys.wheel_radius_m:.0f} rad/s at the wheels, above "
                f"{WHEEL_MARGIN:.0%} of the {phys.max_wheel_speed_rad_s:g} rad/s limit{hint}")


def _leader_twists(scenario: Scenario, follower: RobotConfig) -> list[tuple[float, float]]:
    """The twists ``follower``'s leader may drive with, estimated like the live check:
    its root's planned twists, and further down a chain those carried out to the
    chain's reach from the root (each link's largest l* plus look-ahead)."""
    configs = {r.id: r for r in scenario.robots}
    reach = 0.0
    lead = configs[str(follower.leader)]
    while lead.leader is not None:
        targets = [c.l_m for c in scenario.commands if c.robot == lead.id and c.l_m is not None]
        reach += max([lead.l_m, *targets]) + lead.physical(scenario.robot).lookahead_m
        lead = configs[lead.leader]
    traj = lead.trajectory
    if traj is None:
        planned = [(0.0, 0.0)]
    elif isinstance(traj, LineTrajectory):
        planned = [(traj.speed_mps, 0.0)]
    elif isinstance(traj, CircleTrajectory | FigureEightTrajectory):
        planned = [(traj.speed_mps, traj.speed_mps / traj.radius_m)]
    else:
        planned = [(traj.speed_mps, 0.0), (0.0, traj.turn_rate_rad_s)]
    return [(abs(v) + abs(w) * reach, w) for v, w in planned]


_KEY_PART = r"""(?:[A-Za-z0-9_-]++|"(?:[^"\\\n]|\\.)*+"|'[^'\n]*+')"""
_DEEP_KEY = re.compile(
    rf"(?<![A-Za-z0-9_-]){_KEY_PART}(?:[ \t]*+\.[ \t]*+{_KEY_PART}){{{MAX_NESTING},}}")
"""A dotted key of more than ``MAX_NESTING`` parts (possessive, so it never backtracks;
starting only where a bare key can, so a long run of key characters, a 100 kB string
value, is one try, not one per character: that took 22 s)."""


def _read_text(path: Path, source: str) -> str:
    try:
        with path.open("rb") as f:
            raw = f.read(MAX_SCENARIO_BYTES + 1)
    except FileNotFoundError:
        raise ScenarioError(source, "", "no such file") from None
    except OSError as exc:
        raise ScenarioError(source, "", f"cannot read: {exc}") from None
    if len(raw) > MAX_SCENARIO_BYTES:
        raise ScenarioError(source, "", f"larger than the limit of {MAX_SCENARIO_BYTES} bytes "
                            "for a scenario file")
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ScenarioError(source, "", f"cannot read: {exc}") from None


def load_scenario(path: str | Path | None, *, max_robots: int | None = None) -> Scenario:
    """Read and validate a TOML scenario file; ``None`` gives the built-in paper scenario.

    Beyond a limit (``MAX_SCENARIO_BYTES``, ``MAX_NESTING``, ``MAX_COMMANDS``, and
    ``max_robots`` robots when given) it raises ``ScenarioError`` naming the limit.
    """
    if path is None:
        return Scenario()
    source = str(path)
    text = _read_text(Path(path), source)
    if (deep := _DEEP_KEY.search(text)) is not None:
        line = text.count("\n", 0, deep.start()) + 1
        raise ScenarioError(source, "", f"line {line}: a dotted key of more than "
                            f"{MAX_NESTING} parts, beyond the nesting limit")
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(source, "", _one_line(f"invalid TOML: {exc}")) from None
    except RecursionError:
        raise ScenarioError(source, "", "invalid TOML: nested too deeply") from None
    return parse_scenario(data, source, max_robots=max_robots)
