"""Progress lines: counts as whole numbers, amounts to a tenth."""

from __future__ import annotations

import io

from supervisor.offline.progress import Progress


def test_a_count_of_messages_shows_as_whole_numbers_with_thousands_separators() -> None:
    bar = Progress("replay", unit=" msgs", stream=io.StringIO())
    assert bar.line(201, 2005, 1.25).startswith("replay: 201/2,005 msgs ( 10%)")


def test_an_amount_of_seconds_shows_to_a_tenth() -> None:
    bar = Progress("simulate", unit=" s", stream=io.StringIO())
    assert bar.line(1.25, 30.0, 0.5).startswith("simulate: 1.2/30.0 s (  4%)")


def test_a_shown_line_goes_to_the_stream_once_the_delay_has_passed() -> None:
    stream = io.StringIO()
    bar = Progress("replay", unit=" msgs", delay_s=0.0, interval_s=0.0, stream=stream)
    bar.update(3, 4)
    assert stream.getvalue().startswith("replay: 3/4 msgs ( 75%)")
