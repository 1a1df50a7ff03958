"""Shared fixtures (scenario files written on the fly) and the ``fleet`` marker's check.

A test that starts a process or opens a zenoh session must be marked
``@pytest.mark.fleet``, so that ``pytest -m "not fleet"`` runs the pure tests alone. An
unmarked test that tries either fails at once, naming the marker. Timed fleet tests run
one at a time on one pytest-xdist worker; the pure tests, and the fleet tests marked
``untimed`` too, run beside them on the other, at the lowest priority.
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

from supervisor.live.command_cmd import REPLY_TIMEOUT_ENV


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


TIMED = "timed"
BACKGROUND = "background"
"""The two pytest-xdist groups: a real-time fleet's timing bounds are for one fleet on a
loaded machine, so the timed fleet tests run one at a time; everything else (pure tests,
and fleet tests marked ``untimed``: lockstep results, refusals, command-line contracts,
their waits bounded in tens of seconds) runs beside them, at the lowest priority."""


def _group(item: pytest.Item) -> str:
    timed = (item.get_closest_marker("fleet") is not None
             and item.get_closest_marker("untimed") is None)
    return TIMED if timed else BACKGROUND


@pytest.hookimpl(tryfirst=True)
def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Each test in its group: pytest-xdist's ``loadgroup`` runs a group on one worker, one
    test at a time. Two real-time fleets at once on two cores would each starve the other;
    the background worker runs at the lowest priority (``_yield_to_the_fleets``), so that
    it takes only the CPU the timed fleet leaves. An ``untimed`` test must also be a
    ``fleet`` one (the marker says where a fleet test runs, not that it is one)."""
    for item in items:
        if (item.get_closest_marker("untimed") is not None
                and item.get_closest_marker("fleet") is None):
            raise pytest.UsageError(f"{item.nodeid}: marked untimed but not fleet")
        item.add_marker(pytest.mark.xdist_group(_group(item)))


_NICE = 19
"""The background worker's niceness: CFS then gives a fleet's processes (niceness 0)
some 98 % of a contended core. The processes an untimed fleet test starts inherit it."""

_BACKGROUND_REPLY_TIMEOUT_S = "60"
"""How long ``formation command`` and the view wait for a supervisor in the background
(``FORMATION_REPLY_TIMEOUT_S``, which its processes inherit). At niceness 19 beside a timed
fleet that fills both cores, a supervisor, its router and the asking session get some
1.5 % of a core each: a 5 s wait ran out in CI (``test_view``'s bad set, session 7), and
with the two cores kept busy a whole test starved for minutes. A supervisor that never
answers still fails the test, a minute later."""


def _yield_to_the_fleets(item: pytest.Item) -> None:
    """Lower this process to the lowest priority before its first background test, when
    it is a pytest-xdist worker (which, by the groups above, then runs no timed test): a
    real-time fleet beside a busy core skipped ticks (CI: 136 of 301). Its waits for a
    supervisor's answer grow to match."""
    if _group(item) != BACKGROUND or "PYTEST_XDIST_WORKER" not in os.environ:
        return
    if os.getpriority(os.PRIO_PROCESS, 0) < _NICE:
        os.setpriority(os.PRIO_PROCESS, 0, _NICE)
    os.environ[REPLY_TIMEOUT_ENV] = _BACKGROUND_REPLY_TIMEOUT_S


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
