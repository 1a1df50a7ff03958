"""The scenario's ``[[hosts]]``: validation, which robot runs where, each launcher's
layout of routers and clients, and the host column of ``formation command status``."""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any, cast

import pytest

from bus.messages import FleetStatus, RobotStatus, decode
from robots.errors import ScenarioError
from robots.scenario import Scenario, parse_scenario
from supervisor.live.command_cmd import print_status
from supervisor.live.coordinator import missing_by_host, missing_reason
from supervisor.live.launcher import (
    LaunchError,
    _Child,
    _Fleet,
    _RemoteSupervisor,
    _Run,
    host_layout,
    local_endpoint,
    missing_hosts,
)

A = {"name": "a", "listen": "tcp/0.0.0.0:7447"}
B = {"name": "b", "listen": "tcp/0.0.0.0:7448", "connect": ["tcp/127.0.0.1:7447"]}
CHAIN = [{"id": "leader"}, {"id": "f1", "leader": "leader", "host": "b"},
         {"id": "f2", "leader": "f1"}]


def _scenario(**data: Any) -> Scenario:
    return parse_scenario({"robots": CHAIN, "hosts": [A, B], **data})


def _problem(data: dict[str, Any]) -> str:
    with pytest.raises(ScenarioError) as caught:
        parse_scenario(data)
    assert "\n" not in str(caught.value)
    return str(caught.value)


def test_a_file_without_hosts_is_one_host_as_before() -> None:
    scenario = parse_scenario({"robots": [{"id": "leader"}]})
    assert scenario.hosts == []
    assert scenario.host_of("leader") is None
    assert scenario.effective_supervisor_host() is None


def test_a_robot_runs_on_its_own_host_else_on_the_first() -> None:
    scenario = _scenario()
    assert [scenario.host_of(r) for r in ("leader", "f1", "f2")] == ["a", "b", "a"]
    assert scenario.robots_on("a") == ["leader", "f2"]
    assert scenario.robots_on("b") == ["f1"]


def test_the_supervisor_runs_on_the_first_host_unless_named() -> None:
    assert _scenario().effective_supervisor_host() == "a"
    assert _scenario(supervisor_host="b").effective_supervisor_host() == "b"


def test_a_host_with_no_robots_is_fine() -> None:
    scenario = parse_scenario({"robots": [{"id": "leader"}], "hosts": [A, B]})
    assert scenario.robots_on("b") == []


@pytest.mark.parametrize(("data", "expected"), [
    ({"robots": CHAIN}, "robots[1].host: 'b' is not a host; the file has no [[hosts]]"),
    ({"robots": CHAIN, "hosts": [A]}, "robots[1].host: 'b' is not a host; expected one of a"),
    ({"robots": CHAIN, "hosts": [A, B, {**A, "listen": "tcp/0.0.0.0:1"}]},
     "hosts[2].name: duplicate host 'a' (also hosts[0])"),
    ({"robots": CHAIN, "hosts": [A, B], "supervisor_host": "c"},
     "supervisor_host: 'c' is not a host; expected one of a, b"),
    ({"robots": [{"id": "leader"}], "supervisor_host": "a"},
     "supervisor_host: 'a' is not a host; the file has no [[hosts]]"),
    ({"robots": CHAIN, "hosts": [A, {**B, "listen": "tcp/0.0.0.0"}]},
     "hosts[1].listen: not an endpoint: 'tcp/0.0.0.0': no port"),
    ({"robots": CHAIN, "hosts": [A, {**B, "connect": ["tcp/h:1", "carrier/h:1"]}]},
     "hosts[1].connect[1]: not an endpoint: 'carrier/h:1': unknown protocol 'carrier'"),
    ({"robots": CHAIN, "hosts": [A, {**B, "listen": "tcp/999.1.1.1:7447"}]},
     "hosts[1].listen: not an endpoint: 'tcp/999.1.1.1:7447': '999.1.1.1' is not an IPv4"),
    ({"robots": CHAIN, "hosts": [A, {"name": "b"}]}, "hosts[1].listen: missing value"),
    ({"robots": CHAIN, "hosts": [A, {**B, "port": 1}]}, "hosts[1].port: unknown key"),
    ({"robots": CHAIN, "hosts": [A, {**B, "name": "b c"}]}, "hosts[1].name: string should"),
])
def test_a_bad_host_is_named_on_one_line(data: dict[str, Any], expected: str) -> None:
    assert expected in _problem(data)


@pytest.mark.parametrize(("listen", "local"), [
    ("tcp/0.0.0.0:7447", "tcp/127.0.0.1:7447"),
    ("tcp/[::]:7447", "tcp/[::1]:7447"),
    ("tcp/192.168.1.5:7447", "tcp/192.168.1.5:7447"),
    ("tls/host-a:7447", "tls/host-a:7447"),
])
def test_a_process_reaches_its_own_router_on_loopback_when_it_listens_everywhere(
    listen: str, local: str,
) -> None:
    assert local_endpoint(listen) == local


def test_a_rehearsal_starts_every_router_and_each_robot_joins_its_own_hosts() -> None:
    layout = host_layout(_scenario(), None, None)
    assert [(r.host, r.listen, r.connect) for r in layout.routers] == [
        ("a", "tcp/0.0.0.0:7447", ()), ("b", "tcp/0.0.0.0:7448", ("tcp/127.0.0.1:7447",))]
    assert layout.robot_endpoints == {"leader": "tcp/127.0.0.1:7447",
                                      "f1": "tcp/127.0.0.1:7448", "f2": "tcp/127.0.0.1:7447"}
    assert layout.supervisor_endpoint == layout.launcher_endpoint == "tcp/127.0.0.1:7447"


def test_one_host_starts_its_own_router_and_robots_only() -> None:
    layout = host_layout(_scenario(), "b", None)
    assert [r.host for r in layout.routers] == ["b"]
    assert layout.robot_endpoints == {"f1": "tcp/127.0.0.1:7448"}
    assert not layout.runs_supervisor
    assert layout.supervisor_host == "a"
    assert layout.launcher_endpoint == "tcp/127.0.0.1:7448"


def test_the_supervisor_host_runs_the_supervisor_on_its_own_router() -> None:
    layout = host_layout(_scenario(supervisor_host="b"), "b", None)
    assert layout.supervisor_endpoint == "tcp/127.0.0.1:7448"


def test_a_file_without_hosts_gets_one_router_on_the_listen_endpoint() -> None:
    layout = host_layout(parse_scenario({"robots": [{"id": "leader"}]}), None, "tcp/127.0.0.1:9")
    assert [(r.host, r.listen) for r in layout.routers] == [(None, "tcp/127.0.0.1:9")]
    assert layout.robot_endpoints == {"leader": "tcp/127.0.0.1:9"}
    assert layout.runs_supervisor


@pytest.mark.parametrize(("host", "listen", "data", "expected"), [
    ("c", None, {}, "--host 'c': not a host of the scenario; expected one of a, b"),
    (None, "tcp/127.0.0.1:9", {}, "--listen tcp/127.0.0.1:9: the scenario's [[hosts]] say"),
    (None, None, {"hosts": [A, {**B, "listen": "tcp/127.0.0.1:7447"}]},
     "hosts 'a' and 'b' both listen on tcp/127.0.0.1:7447: a rehearsal on one machine needs"),
])
def test_a_layout_that_cannot_run_is_named(host: str | None, listen: str | None,
                                           data: dict[str, Any], expected: str) -> None:
    with pytest.raises(LaunchError, match="^" + expected.replace("[", r"\[").replace("]", r"\]")):
        host_layout(_scenario(**data), host, listen)


def test_host_on_a_file_without_hosts_is_refused() -> None:
    with pytest.raises(LaunchError, match="--host 'a': the scenario has no"):
        host_layout(parse_scenario({"robots": [{"id": "leader"}]}), "a", None)


def _status(*robots: RobotStatus) -> FleetStatus:
    return FleetStatus(seq=1, stamp_ns=1, fleet="f", started=False, lockstep=True,
                       sim_time_s=0.0, robots=list(robots))


def test_status_shows_each_robots_host_in_a_column() -> None:
    out = io.StringIO()
    print_status(_status(RobotStatus(robot_id="leader", alive=True, host="a"),
                         RobotStatus(robot_id="f1", alive=False, host="far-b")), out)
    lines = out.getvalue().splitlines()
    assert lines[1].split()[:3] == ["robot", "host", "alive"]
    assert lines[2].split()[:3] == ["leader", "a", "yes"]
    assert lines[3].split()[:3] == ["f1", "far-b", "NO"]


def test_a_status_without_hosts_reads_and_prints_as_before() -> None:
    old = (b'{"seq":1,"stamp_ns":1,"fleet":"f","started":false,"lockstep":false,'
           b'"sim_time_s":0.0,"robots":[{"robot_id":"leader","alive":true}]}')
    status = decode(FleetStatus, old)
    assert status.robots[0].host is None
    out = io.StringIO()
    print_status(status, out)
    assert out.getvalue().splitlines()[1].split()[:2] == ["robot", "alive"]


def test_a_host_whose_robots_are_not_alive_is_named_with_them() -> None:
    scenario = parse_scenario({"name": "f", "robots": [*CHAIN, {"id": "f3", "host": "b"}],
                               "hosts": [A, B, {"name": "c", "listen": "tcp/h:1"}]})
    alive = {"formation/f/alive/robot/leader", "formation/f/alive/robot/f2"}
    assert missing_hosts(scenario, alive.__contains__) == [
        "host 'b' did not come up: robots f1, f3 not alive"]
    assert missing_hosts(parse_scenario({"robots": CHAIN[:1]}), alive.__contains__) == []


def test_a_missing_robot_ends_the_run_unless_continue_lets_a_real_time_run_go_on() -> None:
    stop, go_on = _scenario(), _scenario(on_failure="continue")
    assert missing_by_host(stop, ["f1"]) == ["host 'b' did not come up: robot f1 not alive"]
    assert "the run ends" in str(missing_reason(stop, ["f1"], lockstep=False))
    assert missing_reason(go_on, ["f1"], lockstep=False) is None
    assert "lockstep" in str(missing_reason(go_on, ["f1"], lockstep=True))
    assert "recorder" in str(missing_reason(go_on, ["f1", "(recorder)"], lockstep=False))
    assert "no robot" in str(missing_reason(go_on, ["leader", "f1", "f2"], lockstep=False))


def test_the_startup_timeout_is_a_scenario_key_of_positive_seconds() -> None:
    assert _scenario().startup_timeout_s == 60.0
    assert _scenario(startup_timeout_s=2.5).startup_timeout_s == 2.5
    assert "startup_timeout_s" in _problem({"startup_timeout_s": 0})


class _FakeWatch:
    """What ``_RemoteSupervisor`` asks of the launcher's view: set by the test."""

    def __init__(self) -> None:
        self.supervisor = True
        self.routers = 2

    def is_alive(self, key: str) -> bool:
        return self.supervisor and key.endswith("/supervisor/supervisor")

    def linked(self) -> bool:
        return True

    def routers_answering(self, timeout_s: float) -> int:
        return self.routers


class _Running:
    pid = 1
    returncode = None

    def poll(self) -> int | None:
        return None

    def wait(self, timeout: float | None = None) -> int:
        raise AssertionError("not waited for")

    def send_signal(self, sig: int) -> None:
        raise AssertionError("not signalled")

    def kill(self) -> None:
        raise AssertionError("not killed")


def _host_b(tmp_path: Path) -> tuple[_FakeWatch, _RemoteSupervisor, _Fleet]:
    """Host b's view of a run of ``_scenario()`` (10 s) whose robot f1 still runs."""
    scenario = _scenario(duration_s=10.0)
    run = _Run(scenario, 10.0, tmp_path / "run.mcap", {}, host_layout(scenario, "b", None))
    watch = _FakeWatch()
    fleet = _Fleet(tmp_path / "run.mcap")
    log = io.BytesIO()
    fleet.children.append(_Child("f1", "robot", _Running(), tmp_path / "f1.log", log, []))
    return watch, _RemoteSupervisor(cast(Any, watch), run, 0.0), fleet


def test_a_supervisor_gone_while_every_host_answers_stops_the_host_5_s_later(
    tmp_path: Path,
) -> None:
    watch, remote, fleet = _host_b(tmp_path)
    out = io.StringIO()
    assert remote.ended(fleet, out, 1.0) is None
    watch.supervisor = False
    assert remote.ended(fleet, out, 2.0) is None
    watch.routers = 1  # the supervisor's host stops its router after the supervisor
    assert remote.ended(fleet, out, 6.5) is None
    ended = remote.ended(fleet, out, 7.5)
    assert ended is not None and ended.exit_code == 1
    assert "cut off" not in out.getvalue()
    assert "the supervisor on host 'a' is gone and f1 still runs 5 s later" in out.getvalue()


def test_a_host_cut_off_waits_for_the_link_and_says_when_it_rejoins(tmp_path: Path) -> None:
    watch, remote, fleet = _host_b(tmp_path)
    out = io.StringIO()
    assert remote.ended(fleet, out, 1.0) is None
    watch.supervisor, watch.routers = False, 1
    for now in (2.0, 8.0, 30.0):  # well past SUPERVISOR_GONE_S
        assert remote.ended(fleet, out, now) is None
    assert "host 'b' is cut off" in out.getvalue()
    assert "1 of 2 hosts' routers answer" in out.getvalue()
    watch.supervisor, watch.routers = True, 2
    assert remote.ended(fleet, out, 31.0) is None
    assert "host 'b' rejoined" in out.getvalue()
    watch.supervisor, watch.routers = False, 1
    assert remote.ended(fleet, out, 40.0) is None  # cut off again
    ended = remote.ended(fleet, out, 10.0 + 60.0 + 1.0)
    assert ended is not None and ended.exit_code == 1
    assert "still cut off from host 'a' 60 s past the run's duration" in out.getvalue()
