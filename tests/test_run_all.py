"""``benchmarks.run_all``'s table of issue 18's targets, from the lines the scripts print,
and ``bench_capacity``'s bisection over fleet sizes."""

from __future__ import annotations

import pytest

from benchmarks.bench_capacity import _Search
from benchmarks.run_all import NOT_MEASURED, _Result, targets_table


def _result(*lines: str) -> _Result:
    return _Result("bench_x", "python -m benchmarks.bench_x", 0, 1.0, "\n".join(lines))


def _row(rows: list[str], what: str) -> list[str]:
    (row,) = [r for r in rows if r.startswith(f"| {what}")]
    return [cell.strip() for cell in row.strip("|").split("|")]


def test_every_target_gets_its_figure_beside_the_baseline_and_a_verdict() -> None:
    rows = targets_table([
        _result('issue18 cpu {"robots": 10, "robot_ms_s": 26.0, "raw_ms_s": 20.0}',
                'issue18 cpu {"robots": 25, "robot_ms_s": 30.0, "raw_ms_s": 20.0}',
                'issue18 alive {"robots": 50, "robot_s": 3.5, "raw_s": 2.0}'),
        _result('issue18 largest {"robots": 32, "raw": 40}'),
        _result('issue18 pss {"robots": 20, "robot_mb": 16.5, "raw_mb": 13.7}'),
        _result('issue18 lockstep {"robots": 50, "ticks_s": 151.0, "simulate_ticks_s": 3900.0,'
                ' "alive_s": 3.0}'),
    ])
    cpu = _row(rows, "robot CPU")
    assert "1.30 ×" in cpu[1] and "1.50 ×" in cpu[1] and cpu[3] == "misses"
    largest = _row(rows, "largest fleet")
    assert "32 robots vs raw 40 = 0.80 ×" in largest[1] and largest[3] == "meets"
    alive = _row(rows, "50 robots")
    assert "3.50 s" in alive[1] and "2.00 s" in alive[1] and alive[3] == "meets"
    pss = _row(rows, "memory")
    assert "16.5 MB" in pss[1] and "13.7 MB" in pss[1] and pss[3] == "misses"
    lock = _row(rows, "lockstep")
    assert "151.0 ticks/s" in lock[1] and lock[3] == "meets"


def test_a_target_no_script_measured_says_so_instead_of_a_verdict() -> None:
    rows = targets_table([_result("nothing here", 'issue18 cpu {"robots": 10, "robot_ms_s": 1,'
                                  ' "raw_ms_s": 1}', "issue18 cpu not json")])
    for what in ("robot CPU", "largest fleet", "50 robots", "memory", "lockstep"):
        row = _row(rows, what)
        assert NOT_MEASURED in row[1] and row[3] == "—"


@pytest.mark.parametrize(("capacity", "want"), [(0, 0), (4, 0), (5, 5), (23, 20), (37, 35),
                                                 (1000, 60)])
def test_the_search_finds_the_largest_size_that_passes_when_the_share_is_monotonic(
        capacity: int, want: int) -> None:
    probed: list[int] = []

    def probe(n: int) -> float:
        probed.append(n)
        return 0.0 if n <= capacity else 0.5

    sizes = [5, 10, 15, 20, 25, 30, 35, 40, 50, 60]
    search = _Search("test", sizes, probe)
    while not search.done:
        search.step(0.01)
    assert search.largest == want
    assert len(probed) <= 4  # bisection: log2 of 10 sizes, rounded up
