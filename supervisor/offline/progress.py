"""Progress lines on stderr for long work, shown only once the work has taken a while."""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Mapping
from types import TracebackType
from typing import TextIO

from bus.recording import SCENARIO_METADATA, LogReader

__all__ = ["Progress", "ScanProgress"]

_SCAN_EVERY = 1000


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

    def update(self, done: float, total: float | None, extra: str = "") -> None:
        now = time.monotonic()
        elapsed = now - self._t0
        if elapsed < self._delay_s or now - self._last < self._interval_s:
            return
        self._last = now
        self._shown = True
        self._write(self.line(done, total, elapsed, extra))

    def line(self, done: float, total: float | None, elapsed_s: float, extra: str = "") -> str:
        """The progress text: counts (ints) as whole numbers, amounts (floats) to 0.1; with
        no ``total`` (not known), ``done`` alone."""
        if total is None:
            shown = f"{done:,}" if isinstance(done, int) else f"{done:,.1f}"
            return (f"{self._label}: {shown}{self._unit}"
                    f"  {elapsed_s:.1f} s{('  ' + extra) if extra else ''}")
        pct = 100.0 * done / total if total > 0 else 100.0
        counts = isinstance(done, int) and isinstance(total, int)
        shown = f"{done:,}/{total:,}" if counts else f"{done:,.1f}/{total:,.1f}"
        return (f"{self._label}: {shown}{self._unit} ({pct:3.0f}%)"
                f"  {elapsed_s:.1f} s{('  ' + extra) if extra else ''}")

    def _write(self, line: str) -> None:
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

    def __enter__(self) -> Progress:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


class ScanProgress:
    """A progress line for a front-to-back read of a recording: seconds of log time read,
    against the scenario's duration once its metadata record has been seen."""

    def __init__(self, label: str, reader: LogReader, *, enabled: bool = True) -> None:
        self._bar = Progress(label, unit=" s") if enabled else None
        self._reader = reader
        self._count = 0
        self._first_ns: int | None = None
        self._total_s: float | None = None

    def seen(self, log_time_ns: int) -> None:
        """Count one message read, logged at ``log_time_ns``."""
        self._count += 1
        if self._first_ns is None:
            self._first_ns = log_time_ns
        if self._bar is None or self._count % _SCAN_EVERY:
            return
        if self._total_s is None:
            self._total_s = _scenario_duration_s(self._reader.metadata)
        done_s = max(0.0, (log_time_ns - self._first_ns) / 1e9)
        total_s = max(done_s, self._total_s or 0.0)
        self._bar.update(done_s, total_s, f"{self._count:,} messages")

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()

    def __enter__(self) -> ScanProgress:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


def _scenario_duration_s(metadata: Mapping[str, Mapping[str, str]]) -> float | None:
    meta = metadata.get(SCENARIO_METADATA)
    if meta is None:
        return None
    try:
        value = json.loads(meta.get("scenario", ""))["duration_s"]
    except (ValueError, TypeError, KeyError):
        return None
    return float(value) if isinstance(value, int | float) else None
