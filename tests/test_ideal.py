"""``analyze --against-ideal`` refuses, in one line and before it allocates anything, an
ideal run that would take more memory than its bound."""

from __future__ import annotations

import time
from pathlib import Path

import pytest

from bus.keys import state_key
from bus.messages import Pose2D, RobotState, Twist2D, WheelSpeeds
from bus.recording import LogWriter
from robots.scenario import Scenario
from supervisor.cli import main
from supervisor.offline.ideal import MAX_IDEAL_BYTES, ideal_run_bytes


def _state(robot_id: str, seq: int, sim_time_s: float) -> RobotState:
    return RobotState(robot_id=robot_id, seq=seq, stamp_ns=1, sim_time_s=sim_time_s,
                      mode="leading", pose=Pose2D(x_m=0.0, y_m=0.0, theta_rad=0.0),
                      twist=Twist2D(v_mps=0.0, omega_rad_s=0.0),
                      wheels=WheelSpeeds(left_rad_s=0.0, right_rad_s=0.0))


def test_the_bound_admits_the_paper_run_and_not_a_spoofed_million_seconds() -> None:
    assert ideal_run_bytes(20.0, 50.0, 2) < 1_000_000  # 1001 ticks of 2 robots
    assert ideal_run_bytes(1e6, 10_000.0, 2) > 70 * 2**30 > MAX_IDEAL_BYTES
    assert ideal_run_bytes(1.0, 1.0, 3) == 2 * (3 * 113 + 8)


def test_a_log_whose_ideal_run_exceeds_the_bound_is_refused_in_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str],
) -> None:
    path = tmp_path / "spoofed.mcap"
    with LogWriter(path) as writer:
        writer.add_scenario("paper", Scenario(control_rate_hz=10_000.0))
        for seq, t_s in enumerate([0.0, 0.0001, 1e6]):  # the last one a spoof "from the future"
            writer.write(state_key("paper", "leader"), _state("leader", seq, t_s),
                         log_time_ns=seq + 1)
    started = time.process_time()  # CPU time: the pure tests run at niceness 19
    code = main(["analyze", str(path), "--against-ideal"])
    err = capsys.readouterr().err.splitlines()
    assert time.process_time() - started < 5.0
    assert code == 2
    assert err[-1].startswith("formation analyze: --against-ideal: the ideal run of 2 robots "
                              "to the log's newest state at 1e+06 s, at 10000 Hz, would take "
                              "2179.3 GiB, more than the bound of 1 GiB"), err
    assert not any(line.startswith("Traceback") for line in err)
