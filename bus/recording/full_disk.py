"""A file that refuses writes past a byte budget with ENOSPC: a full disk, on demand.

Used only by tests (through ``bus.recording.recorder.TEST_DISK_BYTES_ENV``), so that the
recorder's disk-full path can be exercised without mounting a small filesystem.
"""

from __future__ import annotations

import errno
import os
from pathlib import Path
from types import TracebackType
from typing import BinaryIO

__all__ = ["FullDiskFile"]


class FullDiskFile:
    """``path`` opened for writing, which takes ``budget_bytes`` bytes and then raises
    ``OSError(ENOSPC)`` on every write and flush, as a full disk does (a write that
    crosses the budget writes nothing). The parts of the binary-file interface the MCAP
    writer uses: ``write``, ``tell``, ``flush``, ``close``."""

    def __init__(self, path: str | Path, budget_bytes: int) -> None:
        if budget_bytes < 0:
            raise ValueError(f"budget_bytes: expected >= 0, got {budget_bytes}")
        self._file: BinaryIO = Path(path).open("wb")  # noqa: SIM115 - closed by close()
        self._budget_bytes = budget_bytes
        self._written = 0
        self._full = False

    def _refuse(self) -> OSError:
        self._full = True
        return OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    def write(self, data: bytes | bytearray | memoryview) -> int:
        size = len(data)
        if self._full or self._written + size > self._budget_bytes:
            raise self._refuse()
        self._written += size
        return self._file.write(data)

    def tell(self) -> int:
        return self._written

    def flush(self) -> None:
        if self._full:
            raise self._refuse()
        self._file.flush()

    @property
    def closed(self) -> bool:
        return self._file.closed

    def close(self) -> None:
        self._file.close()

    def __enter__(self) -> FullDiskFile:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()
