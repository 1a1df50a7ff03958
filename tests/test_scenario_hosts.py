"""The scenario's ``[[hosts]]``: validation, which robot runs where, each launcher's
layout of routers and clients, and the host column of ``formation command status``."""

from __future__ import annotations

import io
from typing import Any

import pytest

from bus.messages import FleetStatus, RobotStatus, decode
from robots.errors import ScenarioError
from robots.scenario import Scenario, parse_scenario
from supervisor.live.command_cmd import print_status
from supervisor.live.launcher import LaunchError, host_layout, local_endpoint, missing_hosts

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
