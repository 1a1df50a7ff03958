"""Shared fixtures (scenario files written on the fly) and the ``fleet`` marker's check.

A test that starts a process or opens a zenoh session must be marked
``@pytest.mark.fleet``, so that ``pytest -m "not fleet"`` runs the pure tests alone. An
unmarked test that tries either fails at once, naming the marker.
"""

from __future__ import annotations

import subprocess
from collections.abc import Callable, Generator
from contextlib import ExitStack
from pathlib import Path
from typing import Any, NoReturn
from unittest import mock

import pytest
import zenoh


class UnmarkedFleetTestError(RuntimeError):
    """An unmarked test started a process or a session."""


def _refuse(*_args: Any, **_kwargs: Any) -> NoReturn:
    raise UnmarkedFleetTestError(
        "this test starts a process or opens a zenoh session: mark it @pytest.mark.fleet")


def _guarded(item: pytest.Item) -> ExitStack:
    stack = ExitStack()
    if item.get_closest_marker("fleet") is None:
        stack.enter_context(mock.patch.object(zenoh, "open", _refuse))
        stack.enter_context(mock.patch.object(subprocess.Popen, "__init__", _refuse))
    return stack


@pytest.hookimpl(wrapper=True)
def pytest_runtest_setup(item: pytest.Item) -> Generator[None, object, object]:
    with _guarded(item):
        return (yield)


@pytest.hookimpl(wrapper=True)
def pytest_runtest_call(item: pytest.Item) -> Generator[None, object, object]:
    with _guarded(item):
        return (yield)


@pytest.fixture
def write_scenario(tmp_path: Path) -> Callable[[str, str], Path]:
    """Write TOML text to ``tmp_path/<name>.toml`` and return its path."""

    def write(text: str, name: str = "scenario") -> Path:
        path = tmp_path / f"{name}.toml"
        path.write_text(text, encoding="utf-8")
        return path

    return write
