"""The launcher's output a person reads: the progress line and the summary line."""

from __future__ import annotations

from supervisor.live.launcher import progress_line, summary_line


def test_the_progress_line_keeps_each_follower_in_its_column_as_errors_change() -> None:
    first = progress_line(1.0, 10.0, {"f2": 0.001, "f1": 0.002, "f3": 0.0005})
    second = progress_line(2.0, 10.0, {"f1": 0.0001, "f3": 0.004, "f2": 0.0002})
    assert first.index("f1") < first.index("f2") < first.index("f3")
    assert second.index("f1") < second.index("f2") < second.index("f3")
    assert "f1 2.00 mm" in first and "f3 4.00 mm" in second


def test_the_progress_line_counts_followers_past_its_columns_with_their_largest_error() -> None:
    errors = {f"f{k:02d}": 0.001 * k for k in range(1, 8)}
    line = progress_line(3.0, 30.0, errors)
    assert line.startswith("t =   3.00/30.00 s")
    assert "f04" in line and "f05" not in line
    assert "(+3 more, max 7.00 mm)" in line


def test_a_full_run_says_every_robot_sent_every_state() -> None:
    line = summary_line(3003, 0, {"leader": 1001, "f1": 1001, "f2": 1001}, 1001)
    assert line == ("3,003 messages recorded, 0 lost (gaps in seq); every robot sent all "
                    "1,001 states of a full run")


def test_an_interrupted_run_gives_each_robots_states_against_the_per_robot_figure() -> None:
    line = summary_line(5508, 0, {"leader": 1836, "f1": 1836, "f2": 1836}, 3001)
    assert "0 lost" in line
    assert "of the 3,001 per robot a full run has: f1 1,836, f2 1,836, leader 1,836" in line
    assert "(3,495 short in all)" in line
    assert "5508 robot states short" not in line
