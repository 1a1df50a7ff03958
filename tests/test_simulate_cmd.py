"""``formation simulate`` and ``formation analyze`` end to end, and bad scenarios."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pytest

from supervisor.cli import main

REPO = Path(__file__).resolve().parents[1]


def test_simulate_then_analyze_reports_the_closed_form_settling_time(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "paper.mcap"
    assert main(["simulate", "--out", str(out)]) == 0
    report_path = tmp_path / "report.json"
    plots = tmp_path / "plots"
    assert main(["analyze", str(out), "--json", str(report_path), "--plots", str(plots)]) == 0
    report = json.loads(report_path.read_text())
    (follower,) = report["followers"]
    # |e(t)| = 0.1 sqrt(2) exp(-t) leaves the 1 cm band at t = ln(10 sqrt 2) = 2.649 s;
    # the first 50 Hz sample inside it is at 2.66 s.
    first_inside = math.ceil(math.log(10 * math.sqrt(2)) * 50) / 50
    assert follower["settle_time_s"] == pytest.approx(first_inside)
    assert follower["max_error_m"] == pytest.approx(0.1 * math.sqrt(2), abs=1e-12)
    assert follower["final_error_m"] < 1e-8
    assert not report["truncated"]
    for name in ("error_x.png", "error_y.png", "trajectories.png"):
        assert (plots / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "follower" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("toml", "field", "expected"),
    [
        ("bogus = 1", "bogus", "unknown key"),
        ("[[robots]]\nleader = 'x'", "robots[0].id", "missing"),
        ("duration_s = 'long'", "duration_s", "valid number"),
        ("duration_s = nan", "duration_s", "finite"),
        ("control_rate_hz = inf", "control_rate_hz", "finite"),
        ("[robot]\nlookahead_m = 0.0", "robot.lookahead_m", "greater than 0"),
        ("[[robots]]\nid = 'a'\nlookahead_m = -0.01", "robots[0].lookahead_m", "greater than 0"),
        ("[[robots]]\nid = 'a'\nleader = 'ghost'", "robots[0].leader", "not a robot"),
        ("[[robots]]\nid = 'a'\nleader = 'b'\n[[robots]]\nid = 'b'\nleader = 'a'",
         "robots[0].leader", "cycle"),
        ("[[robots]]\nid = 'a'\n[[robots]]\nid = 'a'", "robots[1].id", "duplicate"),
        ("[[commands]]\nat_s = 1.0\nrobot = 'leader'\nl_m = 0.4", "commands[0].robot",
         "expected a follower"),
        ("[[commands]]\nat_s = 1.0\nrobot = 'nobody'\nl_m = 0.4", "commands[0].robot",
         "not a robot"),
        ("name = [1, 2", "", "invalid TOML"),
    ],
)
def test_a_bad_scenario_exits_2_with_one_line_naming_file_and_field(
    write_scenario: Callable[[str], Path],
    capsys: pytest.CaptureFixture[str],
    toml: str,
    field: str,
    expected: str,
) -> None:
    path = write_scenario(toml)
    assert main(["simulate", str(path), "--out", str(path.with_suffix(".mcap"))]) == 2
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert str(path) in lines[0]
    assert f": {field}:" in lines[0] if field else True
    assert expected in lines[0]
    assert not path.with_suffix(".mcap").exists()


@pytest.mark.untimed
@pytest.mark.fleet
def test_the_installed_command_prints_no_traceback_for_a_missing_file(tmp_path: Path) -> None:
    result = subprocess.run(
        [sys.executable, "-m", "supervisor.cli", "simulate", str(tmp_path / "none.toml")],
        capture_output=True, text=True, cwd=tmp_path, timeout=60,
    )
    assert result.returncode == 2
    assert "Traceback" not in result.stderr
    assert "none.toml: no such file" in result.stderr


@pytest.mark.parametrize("name", sorted(p.name for p in (REPO / "scenarios").glob("*.toml")))
def test_every_shipped_scenario_simulates_without_saturating(name: str, tmp_path: Path) -> None:
    from robots.scenario import load_scenario
    from robots.simulation import simulate

    trace = simulate(load_scenario(REPO / "scenarios" / name))
    assert not trace.saturated.any()
    followers = [i for i, lead in enumerate(trace.leader_ids) if lead is not None]
    final = abs(trace.error[-1, followers, :2]).max()
    assert final < 1e-3


TOO_FAST = """
[robot]
max_wheel_speed_rad_s = 100.0
[[robots]]
id = "leader"
trajectory = {{ kind = "circle", speed_mps = 0.05, radius_m = 0.5 }}
[[robots]]
id = "follower"
leader = "leader"
[[commands]]
at_s = 2.0
robot = "follower"
l_m = 0.5
duration_s = 6.0
[[commands]]
at_s = 4.0
robot = "follower"
phi_deg = -60.0
duration_s = {duration}
"""


def test_an_infeasible_scheduled_change_exits_2_naming_it_and_a_duration_that_would_pass(
    write_scenario: Callable[[str], Path], capsys: pytest.CaptureFixture[str]
) -> None:
    path = write_scenario(TOO_FAST.format(duration=0.8))
    assert main(["simulate", str(path), "--out", str(path.with_suffix(".mcap"))]) == 2
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert f"{path}: commands[1].duration_s: the change of 'follower' at 4 s needs about" in line
    assert "rad/s at the wheels, above 90% of the 100 rad/s limit" in line
    assert not path.with_suffix(".mcap").exists()
    suggested = float(line.split("at least ")[1].split(" s")[0])
    # The suggestion passes, judged on the blend that runs from the first change's state,
    # and the simulated run then stays within the wheel limit.
    path = write_scenario(TOO_FAST.format(duration=suggested))
    assert main(["simulate", str(path), "--out", str(path.with_suffix(".mcap"))]) == 0
    from robots.scenario import load_scenario
    from robots.simulation import simulate

    trace = simulate(load_scenario(path))
    assert not trace.saturated.any()
    assert abs(trace.wheels).max() <= 0.9 * 100.0
