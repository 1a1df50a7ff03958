"""The recorder process's C heap: fixed glibc thresholds and a periodic trim, so that its
resident memory stays flat in a run of any length (glibc only; elsewhere nothing changes).

What grew (``BENCHMARKS.md``, bench_soak): with the memory in use flat (``mallinfo2``) and
the Python heap flat (tracemalloc), the malloc arenas' free space grew, and with it the
resident size, about 0.5 MB a minute with 10 robots. A recorder writes a chunk twice a
second, and each passes through buffers of some 100-300 KB (the chunk builder's, its
copy, the zstd context and output) between the bytes of the messages queued meanwhile.
glibc serves such blocks with ``mmap`` at first but raises its mmap threshold to each
one it frees (the *dynamic* threshold), so they come from the arenas from then on, where
short-lived messages placed above them pin the top and leave holes below: each load spike
(a writer behind for a moment) sets a new high-water mark that is never given back.

Two remedies: ``pin_malloc_thresholds`` fixes the thresholds (which turns the dynamic
adjustment off), so those buffers are mapped and unmapped whole and never fragment an
arena; ``release_free_memory`` (``malloc_trim``) gives the free pages inside every arena
back to the system, so a high-water mark does not stay resident.
"""

from __future__ import annotations

import ctypes
import logging
from typing import Any

__all__ = ["MMAP_THRESHOLD_BYTES", "TRIM_THRESHOLD_BYTES", "pin_malloc_thresholds",
           "release_free_memory"]

log = logging.getLogger("formation.record")

MMAP_THRESHOLD_BYTES = 64 * 1024
"""Blocks from this size up are mapped on their own, never carved out of an arena: well
above a message (a robot state is under 1 KB), below a chunk's buffers."""
TRIM_THRESHOLD_BYTES = 128 * 1024
"""Free space at the top of an arena beyond this is given back to the system at once."""

_LIBC: str | None = None
"""Where ``mallopt`` and ``malloc_trim`` are looked up: None, the symbols the process has
loaded already (its C library among them; no ``ldconfig`` run to find a file)."""
_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3
"""``mallopt`` parameter numbers, from glibc's ``malloc.h``."""


def _glibc() -> Any | None:
    """The C library when it is glibc (it has ``mallopt`` and ``malloc_trim``), else None."""
    try:
        libc = ctypes.CDLL(_LIBC)
        libc.mallopt.argtypes = (ctypes.c_int, ctypes.c_int)
        libc.malloc_trim.argtypes = (ctypes.c_size_t,)
    except (OSError, AttributeError, TypeError):
        return None
    return libc


def pin_malloc_thresholds() -> bool:
    """Set glibc's mmap and trim thresholds (``MMAP_THRESHOLD_BYTES``,
    ``TRIM_THRESHOLD_BYTES``) for this whole process; False, and nothing changed, where
    the C library is not glibc. Call it once, early in the process."""
    libc = _glibc()
    if libc is None:
        return False
    done = bool(libc.mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES) == 1
                and libc.mallopt(_M_TRIM_THRESHOLD, TRIM_THRESHOLD_BYTES) == 1)
    if not done:
        log.warning("could not pin the C heap's thresholds (mallopt refused): the "
                    "recorder's memory may creep up over a long run")
    return done


class _Trimmer:
    """``malloc_trim(0)`` of glibc, looked up once; a no-op elsewhere."""

    def __init__(self) -> None:
        self._libc: Any | None = None
        self._looked_up = False

    def __call__(self) -> None:
        if not self._looked_up:
            self._libc, self._looked_up = _glibc(), True
        if self._libc is not None:
            self._libc.malloc_trim(0)


release_free_memory = _Trimmer()
"""Give the free pages of every malloc arena back to the system (``malloc_trim(0)``, well
under a millisecond for a recorder's heap); a no-op where the C library is not glibc. The
recorder calls it after each flush."""
