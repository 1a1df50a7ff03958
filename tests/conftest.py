"""Shared fixtures (scenario files written on the fly) and the ``fleet`` marker's check.

A test that starts a process or opens a zenoh session must be marked
``@pytest.mark.fleet``, so that ``pytest -m "not fleet"`` runs the pure tests alone. An
unmarked test that tries either fails at once, naming the marker. Fleet tests run one at
a time on one pytest-xdist worker; the pure tests run beside them on the other, at the
lowest priority.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from collections.abc import Callable, Generator, Iterator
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


@pytest.hookimpl(tryfirst=True)
def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Every fleet test in one group and every pure test in another: pytest-xdist's
    ``loadgroup`` runs each group on one worker, one test at a time. Two fleets at once on
    two cores would each starve the other (their timing bounds are for one fleet on a
    loaded machine), and the pure tests' worker runs at the lowest priority
    (``_yield_to_the_fleets``), so that it takes only the CPU the fleets leave."""
    for item in items:
        fleet = item.get_closest_marker("fleet") is not None
        item.add_marker(pytest.mark.xdist_group("fleet" if fleet else "pure"))


_NICE = 19
"""The pure tests' worker's niceness: CFS then gives a fleet's processes (niceness 0)
some 98 % of a contended core."""


def _yield_to_the_fleets(item: pytest.Item) -> None:
    """Lower this process to the lowest priority before its first pure test, when it is
    a pytest-xdist worker (which, by the groups above, then runs no fleet test): a
    real-time fleet beside a busy core skipped ticks (CI: 136 of 301)."""
    if (item.get_closest_marker("fleet") is None and "PYTEST_XDIST_WORKER" in os.environ
            and os.getpriority(os.PRIO_PROCESS, 0) < _NICE):
        os.setpriority(os.PRIO_PROCESS, 0, _NICE)


@pytest.hookimpl(wrapper=True)
def pytest_runtest_setup(item: pytest.Item) -> Generator[None, object, object]:
    _yield_to_the_fleets(item)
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


@pytest.fixture(scope="module")
def router() -> Iterator[str]:
    """A real router on a free loopback endpoint for a module's tests; its endpoint. The
    tests that use it start processes, so they are marked ``fleet``."""
    from bus.session import client_config, open_session
    from fleet_helpers import free_endpoint

    endpoint = free_endpoint()
    proc = subprocess.Popen([sys.executable, "-m", "supervisor.cli", "router", "--listen",
                             endpoint], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        with open_session(client_config(endpoint)):
            pass  # the router is up
        yield endpoint
    finally:
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=30)
