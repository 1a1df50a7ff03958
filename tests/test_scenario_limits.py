"""Scenario limits: a file too large, too many robots or commands, or nested too deeply
is refused quickly with the limit named (exit 2 on the command line), and every process
of a run has a log file of its own whatever its robots are called."""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any
from unittest import mock

import pytest

from robots.errors import ScenarioError
from robots.scenario import (
    DEFAULT_MAX_ROBOTS,
    MAX_COMMANDS,
    MAX_NESTING,
    MAX_SCENARIO_BYTES,
    Scenario,
    load_scenario,
    parse_scenario,
)
from supervisor.cli import build_parser, main
from supervisor.live import launcher

WriteScenario = Callable[[str, str], Path]


def _fleet_toml(robots: int) -> str:
    lines = ['[[robots]]\nid = "r0"\n']
    lines += [f'[[robots]]\nid = "r{i}"\nleader = "r{i - 1}"\n' for i in range(1, robots)]
    return "".join(lines)


def test_a_file_larger_than_the_limit_is_refused_before_it_is_parsed(
    write_scenario: WriteScenario,
) -> None:
    path = write_scenario("# " + "x" * MAX_SCENARIO_BYTES + "\n", "big")
    with pytest.raises(ScenarioError, match=f"limit of {MAX_SCENARIO_BYTES} bytes"):
        load_scenario(path)


def test_more_robots_than_the_cap_are_refused_unless_it_is_raised(
    write_scenario: WriteScenario,
) -> None:
    path = write_scenario(_fleet_toml(DEFAULT_MAX_ROBOTS + 1), "many")
    with pytest.raises(ScenarioError, match=rf"robots: {DEFAULT_MAX_ROBOTS + 1} robots, more "
                                            rf"than the limit of {DEFAULT_MAX_ROBOTS} "
                                            r"\(raise it with --max-robots\)"):
        load_scenario(path, max_robots=DEFAULT_MAX_ROBOTS)
    raised = load_scenario(path, max_robots=DEFAULT_MAX_ROBOTS + 1)
    assert len(raised.robots) == DEFAULT_MAX_ROBOTS + 1
    assert len(load_scenario(path).robots) == DEFAULT_MAX_ROBOTS + 1  # no cap asked for


def test_run_refuses_too_many_robots_with_exit_2_and_the_limit_named(
    write_scenario: WriteScenario, tmp_path: Path, capsys: pytest.CaptureFixture[str],
) -> None:
    path = write_scenario(_fleet_toml(5), "five")
    code = main(["run", str(path), "--max-robots", "4", "--record", str(tmp_path / "x.mcap")])
    err = capsys.readouterr().err
    assert code == 2
    assert err == f"formation run: {path}: robots: 5 robots, more than the limit of 4 " \
                  "(raise it with --max-robots)\n"
    with pytest.raises(SystemExit):
        main(["run", "--help"])
    assert f"robot processes (default {DEFAULT_MAX_ROBOTS})" in " ".join(
        capsys.readouterr().out.split())
    with pytest.raises(SystemExit):
        build_parser().parse_args(["run", "--max-robots", "0"])


def test_more_commands_than_the_limit_are_refused_before_validation() -> None:
    data: dict[str, Any] = {
        "robots": [{"id": "a"}, {"id": "b", "leader": "a"}],
        "commands": [{"at_s": 1.0, "robot": "b", "l_m": 0.5}] * (MAX_COMMANDS + 1),
    }
    with (mock.patch.object(Scenario, "model_validate", side_effect=AssertionError(
              "the commands were validated before they were counted")),
          pytest.raises(ScenarioError, match=f"more than the limit of {MAX_COMMANDS}")):
        parse_scenario(data)
    data["commands"] = data["commands"][:MAX_COMMANDS]
    assert len(parse_scenario(data).commands) == MAX_COMMANDS


@pytest.mark.parametrize("form", ["{} = 1\n", "[{}]\nx = 1\n", 'name = "x"\n{} = 1\n'],
                         ids=["dotted key", "table header", "on line 2"])
def test_a_dotted_key_100000_levels_deep_is_refused_at_once(
    write_scenario: WriteScenario, form: str,
) -> None:
    path = write_scenario(form.format(".".join(["a"] * 100_000)), "deep")
    started = time.process_time()
    with pytest.raises(ScenarioError, match=f"more than {MAX_NESTING} parts, beyond the "
                                            "nesting limit"):
        load_scenario(path)
    assert time.process_time() - started < 1.0  # tomllib would take minutes and gigabytes


@pytest.mark.parametrize("value", ['"{}"', "'{}'"], ids=["basic string", "literal string"])
def test_a_long_string_value_is_read_at_once(write_scenario: WriteScenario, value: str) -> None:
    """The nesting check starts a try only where a key can start: one per character of
    a 500 kB run of key characters took minutes (22 s at 100 kB), linear it takes 10 ms.
    The bound is on this process's CPU time, which a loaded machine does not stretch (the
    pure tests run at niceness 19, and wall time there waited seconds for a core)."""
    path = write_scenario(f"on_failure = {value.format('x' * 500_000)}\n", "long")
    started = time.process_time()
    with pytest.raises(ScenarioError, match="on_failure"):
        load_scenario(path)
    assert time.process_time() - started < 1.0


def test_a_key_at_the_nesting_limit_is_parsed_as_usual(write_scenario: WriteScenario) -> None:
    spaced = " . ".join(['"a"'] * MAX_NESTING)
    path = write_scenario(f"{spaced} = 1\n", "limit")
    with pytest.raises(ScenarioError, match="a: unknown key"):
        load_scenario(path)  # parsed, then refused as a key no scenario has


def test_values_nested_beyond_the_limit_are_refused_with_the_limit_named(
    write_scenario: WriteScenario,
) -> None:
    path = write_scenario("x = " + "[" * (MAX_NESTING + 1) + "]" * (MAX_NESTING + 1), "arr")
    with pytest.raises(ScenarioError, match=f"nested more than {MAX_NESTING} levels deep"):
        load_scenario(path)


class _Popen:
    def __init__(self, argv: list[str]) -> None:
        self.argv = argv

    def poll(self) -> int:
        return 0

    def wait(self, _timeout_s: float | None = None) -> int:
        return 0


def test_robots_named_like_processes_get_log_files_of_their_own(
    write_scenario: WriteScenario, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
) -> None:
    scenario = load_scenario(write_scenario(
        '[[robots]]\nid = "router"\n[[robots]]\nid = "supervisor"\nleader = "router"\n'
        '[[robots]]\nid = "recorder"\nleader = "router"\n', "named"))
    monkeypatch.setattr(launcher._Fleet, "_popen", staticmethod(lambda argv, _f: _Popen(argv)))
    record = tmp_path / "named.mcap"
    opts = launcher.LaunchOptions(recording_path=record)
    with launcher._Fleet(record) as fleet:
        for plan in launcher._child_plans(opts, scenario, record):
            fleet.spawn(plan, None)
        logs = [c.log_path.name for c in fleet.children]
    assert logs == ["named.router.log", "named.recorder.log", "named.supervisor.log",
                    "named.robot-router.log", "named.robot-supervisor.log",
                    "named.robot-recorder.log"]
