"""Progress lines on stderr for long work, shown only once the work has taken a while."""

from __future__ import annotations

import sys
import time
from typing import TextIO

__all__ = ["Progress"]


class Progress:
    """Reports ``done/total`` of a task on ``stream`` once it has run for ``delay_s``.

    On a terminal the line is redrawn in place; otherwise a line is written at most every
    ``interval_s`` so that CI logs stay short.
    """

    def __init__(
        self,
        label: str,
        *,
        unit: str = "",
        delay_s: float = 2.0,
        interval_s: float = 5.0,
        stream: TextIO | None = None,
    ) -> None:
        self._label = label
        self._unit = unit
        self._delay_s = delay_s
        self._stream = stream if stream is not None else sys.stderr
        self._tty = self._stream.isatty()
        self._interval_s = 0.2 if self._tty else interval_s
        self._t0 = time.monotonic()
        self._last = 0.0
        self._shown = False

    def update(self, done: float, total: float, extra: str = "") -> None:
        now = time.monotonic()
        elapsed = now - self._t0
        if elapsed < self._delay_s or now - self._last < self._interval_s:
            return
        self._last = now
        pct = 100.0 * done / total if total > 0 else 100.0
        line = (
            f"{self._label}: {done:,.1f}/{total:,.1f}{self._unit} ({pct:3.0f}%)"
            f"  {elapsed:.1f} s{('  ' + extra) if extra else ''}"
        )
        self._shown = True
        if self._tty:
            self._stream.write("\r\x1b[2K" + line)
        else:
            self._stream.write(line + "\n")
        self._stream.flush()

    def close(self) -> None:
        """End the progress line, if one was shown."""
        if self._shown and self._tty:
            self._stream.write("\n")
            self._stream.flush()
