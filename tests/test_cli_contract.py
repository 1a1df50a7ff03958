"""The command line's contract with scripts and people: every subcommand answers
``--help``, and one bad argument each gets one line on stderr, exit 2, no traceback.

Run in this process through ``supervisor.cli.main`` with captured streams: the parser
and the argument checks run before any session or process, exactly as in a real one
(``test_cli_processes.py`` checks the same of a few real processes).
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from supervisor.cli import EXIT_BAD_INPUT, build_parser, main

SUBCOMMANDS = [
    ["simulate"], ["analyze"], ["info"], ["repair"], ["export"], ["run"], ["router"],
    ["robot"], ["supervisor"], ["command"], ["command", "set"], ["command", "shape"],
    ["command", "status"], ["replay"], ["record"], ["view"], ["merge"], ["secure"],
    ["secure", "init"],
]

BAD_ARGUMENTS: dict[str, list[str]] = {
    "no subcommand": [],
    "unknown subcommand": ["fly"],
    "simulate: a duration of 0": ["simulate", "--duration-s", "0"],
    "simulate: --out in a missing folder": ["simulate", "--out", "/nonexistent/x/paper.mcap"],
    "analyze: --plots is a file": ["analyze", "{log}", "--plots", "{file}"],
    "analyze: --json in a missing folder": ["analyze", "{log}", "--json", "/nonexistent/r.json"],
    "analyze: a log that is not MCAP": ["analyze", "{file}"],
    "info: a missing log": ["info", "/nonexistent/run.mcap"],
    "repair: output in a missing folder": ["repair", "{log}", "/nonexistent/out.mcap"],
    "repair: output is a folder": ["repair", "{log}", "{dir}"],
    "export: without --foxglove": ["export", "{log}"],
    "export: output in a missing folder": ["export", "{log}", "--foxglove", "/no/such/o.mcap"],
    "run: --listen garbage": ["run", "--listen", "garbage"],
    "run: a scenario with two problems": ["run", "{bad_scenario}"],
    "router: --listen with no port": ["router", "--listen", "tcp/127.0.0.1"],
    "secure init: no OUTDIR": ["secure", "init", "{file}"],
    "robot: without --id": ["robot"],
    "robot: --connect garbage": ["robot", "--id", "leader", "--connect", "garbage"],
    "supervisor: --connect with a bad port": ["supervisor", "--connect", "tcp/127.0.0.1:70000"],
    "command: no action": ["command"],
    "command set: nothing to change": ["command", "set", "f1"],
    "command set: a NaN": ["command", "set", "f1", "--l-m", "nan"],
    "command set: an infinite bearing": ["command", "set", "f1", "--phi-deg", "inf"],
    "command set: a negative duration": ["command", "set", "f1", "--l-m", "0.4",
                                         "--duration-s", "-2"],
    "command set: a word for a number": ["command", "set", "f1", "--l-m", "far"],
    "command shape: an unknown shape": ["command", "shape", "blob", "--spacing-m", "0.3"],
    "command shape: a spacing of 0": ["command", "shape", "line", "--spacing-m", "0"],
    "command status: --connect garbage": ["command", "status", "--connect", "garbage"],
    "replay: --connect an unknown protocol": ["replay", "{log}", "--connect", "ftp/h:1"],
    "record: --connect a bad host": ["record", "{dir}/x.mcap", "--connect", "tcp/a b:7447"],
    "record: --host without --scenario": ["record", "{dir}/x.mcap", "--host", "a"],
    "merge: output in a missing folder": ["merge", "{log}", "/nonexistent/out.mcap"],
    "merge: no output": ["merge", "{log}"],
    "view: --foxglove garbage": ["view", "--foxglove", "garbage"],
    "run: --foxglove with no port": ["run", "--foxglove", "127.0.0.1"],
    "replay: --foxglove a bad port": ["replay", "{log}", "--foxglove", "127.0.0.1:99999"],
}


@pytest.fixture
def places(tmp_path: Path) -> dict[str, str]:
    file = tmp_path / "notes.txt"
    file.write_text("not a folder, not MCAP\n", encoding="utf-8")
    log = tmp_path / "run.mcap"
    log.write_bytes(b"")
    scenario = tmp_path / "bad.toml"
    scenario.write_text("duration_s = 'long'\ncontrol_rate_hz = 'fast'\n", encoding="utf-8")
    return {"file": str(file), "log": str(log), "dir": str(tmp_path),
            "bad_scenario": str(scenario)}


def _run(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    try:
        code = main(argv)
    except SystemExit as exc:  # what argparse does for --help and usage errors
        code = exc.code if isinstance(exc.code, int) else 1
    out, err = capsys.readouterr()
    return code, out, err


@pytest.mark.parametrize("words", SUBCOMMANDS, ids=" ".join)
def test_every_subcommand_answers_help_on_stdout_with_exit_0(
    words: list[str], capsys: pytest.CaptureFixture[str]
) -> None:
    code, out, err = _run([*words, "--help"], capsys)
    assert code == 0
    assert out.startswith(f"usage: formation {' '.join(words)}")
    assert err == ""


def test_the_table_names_every_subcommand_the_parser_has() -> None:
    parser = build_parser()
    verbs = next(a for a in parser._actions if a.dest == "verb").choices
    assert verbs is not None
    assert {w[0] for w in SUBCOMMANDS} == set(verbs)
    covered = {args[0] for args in BAD_ARGUMENTS.values() if args}
    assert set(verbs) <= covered


@pytest.mark.parametrize("case", BAD_ARGUMENTS)
def test_one_bad_argument_gets_one_line_on_stderr_and_exit_2(
    case: str, places: dict[str, str], capsys: pytest.CaptureFixture[str]
) -> None:
    argv = [a.format(**places) for a in BAD_ARGUMENTS[case]]
    code, out, err = _run(argv, capsys)
    assert code == EXIT_BAD_INPUT, (argv, out, err)
    lines = err.splitlines()
    if case == "run: a scenario with two problems":
        assert len(lines) == 2  # every problem, one per line
    else:
        assert len(lines) == 1, err
    assert out == ""
    assert "Traceback" not in err and ".rs:" not in err
    assert all(line.startswith("formation") for line in lines)


def test_a_bad_endpoint_names_the_flag_and_what_was_expected(
    capsys: pytest.CaptureFixture[str],
) -> None:
    code, _, err = _run(["command", "status", "--connect", "garbage"], capsys)
    assert code == 2
    assert "--connect" in err and "'garbage'" in err and "<protocol>/<host>:<port>" in err
    assert "Json5Err" not in err


def test_a_bad_request_names_the_flag_not_the_request_field(
    capsys: pytest.CaptureFixture[str],
) -> None:
    code, _, err = _run(["command", "set", "f1", "--l-m", "nan"], capsys)
    assert code == 2
    assert "--l-m" in err and "finite" in err
    assert "request" not in err and "l_m" not in err
    code, _, err = _run(["command", "set", "f1"], capsys)
    assert code == 2 and "nothing to change" in err and "--leader" in err


def test_every_problem_of_a_scenario_file_is_listed_one_per_line(
    places: dict[str, str], capsys: pytest.CaptureFixture[str]
) -> None:
    code, _, err = _run(["simulate", places["bad_scenario"]], capsys)
    assert code == 2
    first, second = err.splitlines()
    assert "duration_s" in first and "control_rate_hz" in second
    assert "more problem" not in err


def test_version_prints_the_installed_version(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = _run(["--version"], capsys)
    assert code == 0
    assert out.startswith("formation ") and out.strip() != "formation"


def test_plots_into_a_missing_folder_whose_parent_exists_creates_it(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    log = tmp_path / "sim.mcap"
    assert main(["simulate", "--out", str(log), "--duration-s", "1"]) == 0
    plots = tmp_path / "figures"
    assert main(["analyze", str(log), "--plots", str(plots)]) == 0
    assert (plots / "error_x.png").is_file()
    capsys.readouterr()


def test_analyze_json_on_stdout_is_the_only_thing_there(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    log = tmp_path / "sim.mcap"
    assert main(["simulate", "--out", str(log), "--duration-s", "1"]) == 0
    capsys.readouterr()
    assert main(["analyze", str(log), "--json", "-"]) == 0
    out, err = capsys.readouterr()
    report = json.loads(out)  # the whole of stdout is one document
    assert report["followers"]
    assert "follower" in err  # the tables went to stderr


def test_info_json_on_stdout_is_the_only_thing_there(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    log = tmp_path / "sim.mcap"
    assert main(["simulate", "--out", str(log), "--duration-s", "1"]) == 0
    capsys.readouterr()
    assert main(["info", str(log), "--json"]) == 0
    out, _ = capsys.readouterr()
    assert json.loads(out)["status"] == "complete"
