"""The recorder's C-heap settings: applied on glibc, a quiet no-op where there is none."""

from __future__ import annotations

import platform

import pytest

from bus.recording import heap


@pytest.mark.skipif(platform.libc_ver()[0] != "glibc", reason="glibc only")
def test_the_thresholds_are_pinned_and_free_memory_released_on_glibc() -> None:
    assert heap.pin_malloc_thresholds() is True
    trim = heap._Trimmer()
    trim()
    assert trim._libc is not None


def test_without_glibc_nothing_changes_and_nothing_raises(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setattr(heap, "_LIBC", "/no/such/libc.so.6")
    assert heap.pin_malloc_thresholds() is False
    trim = heap._Trimmer()
    trim()
    assert trim._looked_up and trim._libc is None
