"""A recorder per host: the ``record`` key, whose recorder keeps which message, the file
and process names, and the children a launcher starts for it (no process started)."""

from __future__ import annotations

import io
from pathlib import Path

import pytest

from bus.keys import (
    command_key,
    fleet_pattern,
    replies_key,
    scenario_key,
    start_key,
    state_key,
    tick_key,
)
from bus.recording.per_host import OwnTraffic, host_recording_path, recorder_names
from robots.errors import ScenarioError
from robots.scenario import Scenario, parse_scenario
from supervisor.live import launcher

HOSTS = {
    "record": "per-host", "supervisor_host": "a",
    "hosts": [{"name": "a", "listen": "tcp/127.0.0.1:7447"},
              {"name": "b", "listen": "tcp/127.0.0.1:7448", "connect": ["tcp/127.0.0.1:7447"]},
              {"name": "c", "listen": "tcp/127.0.0.1:7449", "connect": ["tcp/127.0.0.1:7447"]}],
    "robots": [{"id": "leader"}, {"id": "f1", "leader": "leader", "host": "b"},
               {"id": "f2", "leader": "f1"}],
}


@pytest.fixture
def scenario() -> Scenario:
    return parse_scenario(HOSTS)


def test_the_record_key_defaults_to_one_and_refuses_anything_else_in_one_line() -> None:
    assert Scenario().record == "one"
    with pytest.raises(ScenarioError) as caught:
        parse_scenario({"record": "every-host"}, "x.toml")
    assert str(caught.value) == ("x.toml: record: input should be 'one' or 'per-host' "
                                 "(got 'every-host')")
    with pytest.raises(ScenarioError, match="record: 'per-host' needs \\[\\[hosts\\]\\]"):
        parse_scenario({"record": "per-host"}, "x.toml")


def test_every_message_of_the_fleet_is_exactly_one_hosts(scenario: Scenario) -> None:
    hosts = {h: OwnTraffic.of(scenario, h, "fl") for h in ("a", "b", "c")}
    owners = {
        state_key("fl", "leader"): "a", state_key("fl", "f2"): "a",
        state_key("fl", "f1"): "b", state_key("fl", "stranger"): "a",
        command_key("fl", "f1"): "a", scenario_key("fl"): "a", start_key("fl"): "a",
        tick_key("fl"): "a", replies_key("fl"): "a", "formation/fl/made/up": "a",
    }
    for topic, owner in owners.items():
        keepers = [h for h, traffic in hosts.items() if traffic.keeper()(topic)]
        assert keepers == [owner], topic


def test_a_host_subscribes_to_its_robots_states_and_the_supervisors_to_everything(
    scenario: Scenario,
) -> None:
    assert OwnTraffic.of(scenario, "a", "fl").subscriptions() == [fleet_pattern("fl")]
    assert OwnTraffic.of(scenario, "b", "fl").subscriptions() == [state_key("fl", "f1")]
    assert OwnTraffic.of(scenario, "c", "fl").subscriptions() == []
    with pytest.raises(ValueError, match="--host 'd': not a host of the scenario"):
        OwnTraffic.of(scenario, "d", "fl")


def test_each_hosts_file_and_recorder_are_named_after_it(scenario: Scenario) -> None:
    assert host_recording_path(Path("logs/run.mcap"), "b") == Path("logs/run.b.mcap")
    assert recorder_names(scenario) == ["recorder-a", "recorder-b", "recorder-c"]
    assert recorder_names(Scenario()) == ["recorder"]


@pytest.mark.parametrize(("host", "recorders"), [
    (None, {"recorder-a": ("a", "7447"), "recorder-b": ("b", "7448"),
            "recorder-c": ("c", "7449")}),
    ("b", {"recorder-b": ("b", "7448")}),
])
def test_a_launcher_starts_a_recorder_beside_each_of_its_routers(
    tmp_path: Path, host: str | None, recorders: dict[str, tuple[str, str]],
) -> None:
    scenario = parse_scenario(HOSTS)
    path = tmp_path / "fleet.toml"
    record = tmp_path / "run.mcap"
    opts = launcher.LaunchOptions(scenario_path=path, recording_path=record, host=host,
                                  out=io.StringIO())
    plans = [p for p in launcher._child_plans(opts, scenario, record) if p.role == "recorder"]
    assert {p.name: (p.args[p.args.index("--host") + 1],
                     p.args[-1].rpartition(":")[2]) for p in plans} == recorders
    for p in plans:
        h = p.name.removeprefix("recorder-")
        assert p.output == tmp_path / f"run.{h}.mcap" and p.args[1] == str(p.output)
        assert p.args[p.args.index("--scenario") + 1] == str(path)

