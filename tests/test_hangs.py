"""Hung processes (SIGSTOP, then SIGCONT) that are not robots: the launcher names a child
whose liveliness is gone while its process lives, within the lease, names it again when it
answers, and counts the time it was away in the summary; a hung supervisor does not take
the run down when it comes back."""

from __future__ import annotations

import os
import queue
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
        self._queue: queue.Queue[str] = queue.Queue()
        self._thread = threading.Thread(target=self._read, args=(stream,), daemon=True)
        self._thread.start()

    def _read(self, stream: object) -> None:
        for line in stream:  # type: ignore[attr-defined]
            self.seen.append(line)
            self._queue.put(line)

    def wait_for(self, text: str, timeout_s: float) -> float:
        """Seconds until a line holding ``text`` came (failing the test after ``timeout_s``)."""
        t0 = time.monotonic()
        while True:
            remaining = timeout_s - (time.monotonic() - t0)
            assert remaining > 0, f"no line with {text!r} within {timeout_s} s: {self.seen}"
            try:
                if text in self._queue.get(timeout=remaining):
                    return time.monotonic() - t0
            except queue.Empty:
                continue

    def rest(self) -> str:
        self._thread.join(timeout=30)
        return "".join(self.seen)


def _pid(endpoint: str, fragment: str) -> int:
    (line,) = [p for p in processes_mentioning(endpoint) if fragment in p and "python" in p]
    return int(line.split(":", 1)[0])


@pytest.mark.parametrize(
    ("role", "fragment"),
    [("recorder", "supervisor.cli record"), ("supervisor", "supervisor.cli supervisor")],
)
def test_a_hung_child_is_named_within_the_lease_and_its_time_away_is_counted(
    tmp_path: Path, write_scenario: Callable[[str, str], Path], role: str, fragment: str,
) -> None:
    name = f"hung{role}"
    scenario = write_scenario(FLEET.format(name=name, duration=11.0), name)
    endpoint = free_endpoint()
    run = start_fleet(scenario, tmp_path / f"{name}.mcap", endpoint)
    assert run.stdout is not None
    lines = _Lines(run.stdout)
    try:
        with FleetWatcher(endpoint, name) as watch:
            watch.wait_for(lambda s: s.robot_id == "f1" and s.sim_time_s >= 2.0, 60.0)
            pid = _pid(endpoint, fragment)
            os.kill(pid, signal.SIGSTOP)
            try:
                named_after_s = lines.wait_for(f"{role} '{role}' is not answering",
                                               NAMED_WITHIN_S + 1.0)
                assert named_after_s < NAMED_WITHIN_S
                threading.Event().wait(max(0.0, HUNG_S - named_after_s))  # the fault itself
            finally:
                os.kill(pid, signal.SIGCONT)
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
    assert f"away (hung, not answering): {role} '{role}'" in out
    assert "exited with" not in out
    assert not processes_mentioning(endpoint)
