"""What a recording notes about its recorder's clock (metadata record
``formation.clock``), so that a reader of files from several hosts can judge their skew.

Log times are the recorder's wall clock (``time.time_ns``, CLOCK_REALTIME). The record
holds the host, the machine's hostname, the wall and monotonic clocks read together at
the start, and what the kernel says of the wall clock's synchronisation (``adjtimex``:
whether NTP/PTP disciplines it, and its maximum and estimated error). Files of two hosts
compare in real time only as far as their clocks are synchronised.
"""

from __future__ import annotations

import ctypes
import socket
import time

__all__ = ["CLOCK_METADATA", "clock_metadata"]

CLOCK_METADATA = "formation.clock"
"""Name of the metadata record a recorder writes as it opens its file."""

_TIME_ERROR = 5
"""``adjtimex``'s answer for a clock that is not synchronised."""
_TIMEX_BYTES = 512
"""Room for ``struct timex`` (208 bytes on x86-64 and arm64)."""


def _synchronisation() -> dict[str, str]:
    """``clock_synchronised`` (``yes``, ``no`` or ``unknown``) and, when the kernel says,
    ``clock_max_error_us`` and ``clock_est_error_us``."""
    try:
        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        buf = ctypes.create_string_buffer(_TIMEX_BYTES)  # modes = 0: read only
        state = libc.adjtimex(buf)
    except (OSError, AttributeError):
        return {"clock_synchronised": "unknown"}
    if state < 0:
        return {"clock_synchronised": "unknown"}
    # struct timex: unsigned modes (padded to 8), long offset, freq, maxerror, esterror.
    long_size = ctypes.sizeof(ctypes.c_long)
    max_error = ctypes.c_long.from_buffer_copy(buf.raw, 8 + 2 * long_size).value
    est_error = ctypes.c_long.from_buffer_copy(buf.raw, 8 + 3 * long_size).value
    return {"clock_synchronised": "no" if state == _TIME_ERROR else "yes",
            "clock_max_error_us": str(max_error), "clock_est_error_us": str(est_error)}


def clock_metadata(host: str | None) -> dict[str, str]:
    """The ``formation.clock`` record of a recorder of ``host`` (None: the one recorder
    of a run), its clocks read now."""
    monotonic_ns = time.monotonic_ns()
    wall_ns = time.time_ns()
    return {
        "host": host or "",
        "hostname": socket.gethostname(),
        "log_time_clock": "CLOCK_REALTIME (time.time_ns)",
        "wall_ns_at_start": str(wall_ns),
        "monotonic_ns_at_start": str(monotonic_ns),
        **_synchronisation(),
    }
