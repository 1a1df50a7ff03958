"""The figures of ``formation analyze --plots``: closed form, changes, colours, files."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from supervisor.cli import main
from supervisor.offline.log_series import load_series
from supervisor.offline.plots import (
    change_times_s,
    closed_form_error_m,
    robot_colours,
    write_network_figures,
    write_paper_figures,
)

PNG = b"\x89PNG\r\n\x1a\n"

CHAIN = """
name = "chain"
duration_s = 4.0
[robot]
gains = [1.5, 1.0]
[[robots]]
id = "leader"
trajectory = { kind = "line", speed_mps = 0.05 }
[[robots]]
id = "f1"
leader = "leader"
l_m = 0.3
phi_deg = 150.0
gains = [2.0, 0.8]
[[robots]]
id = "f2"
leader = "f1"
l_m = 0.3
phi_deg = 180.0
[[commands]]
at_s = 2.0
robot = "f1"
l_m = 0.4
"""


def test_the_closed_form_is_the_initial_error_decaying_at_the_gain() -> None:
    t = np.array([1.0, 2.0, 3.0])
    e = closed_form_error_m(t, 1.0, 0.1, 2.0)
    assert e == pytest.approx([0.1, 0.1 * math.exp(-2.0), 0.1 * math.exp(-4.0)])


def test_each_robot_keeps_its_colour_whatever_else_is_in_the_figure() -> None:
    three = robot_colours(["leader", "f2", "f1"])
    assert len(set(three.values())) == 3
    assert robot_colours(["f1", "f2", "leader"]) == three


@pytest.fixture
def chain_log(tmp_path: Path) -> Path:
    scenario = tmp_path / "chain.toml"
    scenario.write_text(CHAIN, encoding="utf-8")
    log = tmp_path / "chain.mcap"
    assert main(["simulate", str(scenario), "--out", str(log)]) == 0
    return log


def test_a_formation_change_of_the_scenario_is_marked(chain_log: Path) -> None:
    assert change_times_s(load_series(chain_log)) == [2.0]


def test_the_paper_figures_are_written_with_e_theta_and_the_log_scale_error(
    chain_log: Path, tmp_path: Path
) -> None:
    written = write_paper_figures(load_series(chain_log), tmp_path / "figs")
    assert [p.name for p in written] == ["error_x.png", "error_y.png", "error_theta.png",
                                         "error_norm_log.png", "trajectories.png"]
    for path in written:
        assert path.read_bytes()[:8] == PNG


def test_a_simulated_log_gets_no_latency_figures_and_says_why(
    chain_log: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    capsys.readouterr()
    assert main(["analyze", str(chain_log), "--plots", str(tmp_path / "figs")]) == 0
    out = capsys.readouterr().out
    assert "no network in this log" in out
    assert "lat p50" not in out and "age p50" not in out
    assert not (tmp_path / "figs" / "latency_cdf.png").exists()
    assert not (tmp_path / "figs" / "leader_age.png").exists()


def test_the_network_figures_of_a_log_with_ages_are_written(chain_log: Path,
                                                            tmp_path: Path) -> None:
    log = load_series(chain_log)
    for series in log.robots.values():  # a network: every receipt 0.4 ms after its stamp
        topic = log.topics[series.topic]
        topic.log_time_ns = topic.publish_time_ns + 400_000
    written = write_network_figures(log, tmp_path / "net")
    assert [p.name for p in written] == ["latency_cdf.png", "leader_age.png"]
    assert all(p.read_bytes()[:8] == PNG for p in written)
