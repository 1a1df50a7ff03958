"""Hung processes (SIGSTOP, then SIGCONT) that are not robots: the launcher names each child
whose liveliness is gone while its process lives, within the lease, names it again when it
answers, and counts the time it was away in the summary; a hung supervisor does not take
the run down when it comes back."""

from __future__ import annotations

import os
import signal
import threading
import time
from collections.abc import Callable
from pathlib import Path

import pytest

from bus.session import DEFAULT_LEASE_MS
from fleet_helpers import FleetWatcher, free_endpoint, processes_mentioning, start_fleet

pytestmark = pytest.mark.fleet

HUNG_S = 5.0
"""How long the process stays stopped: the fault itself, longer than the 3 s lease."""
NAMED_WITHIN_S = DEFAULT_LEASE_MS / 1000 + 2.0
"""The lease, then the launcher's half-second grace and a loaded machine's slack."""

FLEET = """
name = "{name}"
duration_s = {duration}
leader_timeout_s = 0.3
[[robots]]
id = "leader"
trajectory = {{ kind = "line", speed_mps = 0.05 }}
[[robots]]
id = "f1"
leader = "leader"
"""


class _Lines:
    """The launcher's output, line by line, as it comes (read on a thread of its own)."""

    def __init__(self, stream: object) -> None:
        self.seen: list[str] = []
        self._changed = threading.Condition()
        self._thread = threading.Thread(target=self._read, args=(stream,), daemon=True)
        self._thread.start()

    def _read(self, stream: object) -> None:
        for line in stream:  # type: ignore[attr-defined]
            with self._changed:
                self.seen.append(line)
                self._changed.notify_all()

    def wait_for(self, text: str, timeout_s: float) -> None:
        """Until a line holding ``text`` has come, in any order with others (failing the
        test after ``timeout_s``)."""
        with self._changed:
            if not self._changed.wait_for(lambda: any(text in line for line in self.seen),
                                          timeout=timeout_s):
                raise AssertionError(f"no line with {text!r} within {timeout_s} s: {self.seen}")

    def rest(self) -> str:
        self._thread.join(timeout=30)
        return "".join(self.seen)


def _pid(endpoint: str, fragment: str) -> int:
    (line,) = [p for p in processes_mentioning(endpoint) if fragment in p and "python" in p]
    return int(line.split(":", 1)[0])


HUNG = {"recorder": "supervisor.cli record", "supervisor": "supervisor.cli supervisor"}
"""The children hung at once (role: what their command line holds): each is named, each
answers again, and each one's time away is counted, in one run."""


def test_hung_children_are_named_within_the_lease_and_their_time_away_is_counted(
    tmp_path: Path, write_scenario: Callable[[str, str], Path],
) -> None:
    name = "hung"
    scenario = write_scenario(FLEET.format(name=name, duration=11.0), name)
    endpoint = free_endpoint()
    run = start_fleet(scenario, tmp_path / f"{name}.mcap", endpoint)
    assert run.stdout is not None
    lines = _Lines(run.stdout)
    try:
        with FleetWatcher(endpoint, name) as watch:
            watch.wait_for(lambda s: s.robot_id == "f1" and s.sim_time_s >= 2.0, 60.0)
            pids = [_pid(endpoint, fragment) for fragment in HUNG.values()]
            for pid in pids:
                os.kill(pid, signal.SIGSTOP)
            t0 = time.monotonic()
            try:
                for role in HUNG:
                    lines.wait_for(f"{role} '{role}' is not answering", NAMED_WITHIN_S + 1.0)
                    assert time.monotonic() - t0 < NAMED_WITHIN_S, role
                # the fault itself
                threading.Event().wait(max(0.0, HUNG_S - (time.monotonic() - t0)))
            finally:
                for pid in pids:
                    os.kill(pid, signal.SIGCONT)
            for role in HUNG:
                lines.wait_for(f"{role} '{role}' answers again after", 30.0)
        code = run.wait(timeout=120)
    finally:
        if run.poll() is None:
            run.kill()
            run.wait()
    out = lines.rest()
    # The run went to its end: a supervisor back from a hang carried on instead of
    # taking its own lost link for every robot's death.
    assert code == 0, out
    away = next(line for line in out.splitlines() if line.startswith("away (hung"))
    for role in HUNG:
        assert f"{role} '{role}'" in away, away
    assert "exited with" not in out
    assert not processes_mentioning(endpoint)
