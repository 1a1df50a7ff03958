"""Each process on its own: waiting for a router that is not up yet, and clean exits.

"Ends within a second" is measured by the process itself: it logs, as the last thing
its interpreter does, how long after the signal it ended (``bus.session.STOPPED_NOTICE``,
after every non-daemon thread was joined), so a loaded machine that is slow to deliver
the signal or to reap the child does not fail the test. The wait from outside is still
bounded, at ``HANG_BOUND_S``: a shutdown that really hangs never ends at all.
"""

from __future__ import annotations

import queue
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import zenoh
from mcap.reader import make_reader

from bus.keys import alive_key, settle_key, state_key
from bus.messages import Pose2D, RobotState, Twist2D, WheelSpeeds
from bus.session import client_config, settle
from fleet_helpers import free_endpoint, wait_alive

pytestmark = pytest.mark.fleet

HANG_BOUND_S = 10.0
"""Longest a process may take to exit seen from outside: ten times the second it has by
its own clock. What lies outside that clock (the signal's delivery, the interpreter's
last teardown, the reap) costs a loaded machine a fraction of a second; a hang costs
for ever."""
_STOPPED = re.compile(r"ended (\d+\.\d+) s after (SIGTERM|SIGINT)")


def _own_stop_time_s(stderr: str) -> float:
    """How long the process took to end after its signal, by its own clock."""
    found = _STOPPED.findall(stderr)
    assert found, f"the process never said when it ended:\n{stderr}"
    return float(found[-1][0])


def _spawn(*args: str) -> subprocess.Popen[bytes]:
    return subprocess.Popen([sys.executable, "-m", "supervisor.cli", *args],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)


def test_a_recorder_started_before_its_router_waits_and_then_records(tmp_path: Path) -> None:
    endpoint = free_endpoint()
    out = tmp_path / "early.mcap"
    recorder = _spawn("record", str(out), "--fleet", "early", "--connect", endpoint)
    router = None
    try:
        assert recorder.poll() is None  # no router yet: it waits instead of failing
        router = _spawn("router", "--listen", endpoint)
        with zenoh.open(client_config(endpoint)) as session:
            wait_alive(session, alive_key("early", "recorder", "recorder"))
            state = RobotState(
                robot_id="r", seq=0, stamp_ns=1, sim_time_s=0.0, mode="leading",
                pose=Pose2D(x_m=0, y_m=0, theta_rad=0), twist=Twist2D(v_mps=0, omega_rad_s=0),
                wheels=WheelSpeeds(left_rad_s=0, right_rad_s=0),
            )
            session.put(state_key("early", "r"), state.model_dump_json().encode())
            session.put(state_key("other", "r"), state.model_dump_json().encode())
            assert settle(session, settle_key("early"))  # what the processes do before closing
        recorder.send_signal(signal.SIGINT)
        assert recorder.wait(timeout=10) == 0
    finally:
        for p in (recorder, router):
            if p is not None and p.poll() is None:
                p.kill()
                p.wait()
    with out.open("rb") as f:
        messages = [(c.topic, m.data) for _, c, m in make_reader(f).iter_messages()]
    assert messages == [(state_key("early", "r"), state.model_dump_json().encode())]


@pytest.mark.parametrize(
    "args",
    [
        ["router", "--listen", "{ep}"],
        ["robot", "--id", "follower", "--connect", "{ep}"],
        ["supervisor", "--connect", "{ep}"],
        ["record", "{out}", "--connect", "{ep}"],
    ],
    ids=["router", "robot", "supervisor", "recorder"],
)
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_every_process_ends_cleanly_within_a_second_of_sigterm_or_sigint(
    tmp_path: Path, args: list[str], sig: signal.Signals
) -> None:
    endpoint = free_endpoint()
    router = None if args[0] == "router" else _spawn("router", "--listen", endpoint)
    out = tmp_path / "r.mcap"
    proc = _spawn(*[a.format(ep=endpoint, out=out) for a in args])
    try:
        with zenoh.open(client_config(endpoint)) as session:
            if args[0] != "router":
                role = {"robot": "robot", "supervisor": "supervisor", "record": "recorder"}[args[0]]
                name = {"robot": "follower", "supervisor": "supervisor",
                        "record": "recorder"}[args[0]]
                wait_alive(session, alive_key("paper", role, name))
        t0 = time.monotonic()
        proc.send_signal(sig)
        code = proc.wait(timeout=HANG_BOUND_S)
        elapsed = time.monotonic() - t0
    finally:
        for p in (proc, router):
            if p is not None and p.poll() is None:
                p.kill()
                p.wait()
    stderr = proc.stderr.read().decode(errors="replace") if proc.stderr else ""
    assert code == 0, stderr
    assert elapsed < HANG_BOUND_S
    assert _own_stop_time_s(stderr) < 1.0
    if args[0] == "record":
        with out.open("rb") as f:
            assert make_reader(f).get_summary() is not None  # the file was finished


@pytest.mark.parametrize("verb", ["record", "robot", "supervisor"])
def test_a_process_still_waiting_for_its_router_ends_at_once_on_sigterm(
    tmp_path: Path, verb: str
) -> None:
    args = {"record": ["record", str(tmp_path / "x.mcap")], "robot": ["robot", "--id", "leader"],
            "supervisor": ["supervisor"]}[verb]
    # Nothing listens on this endpoint; the process waits for a router that never comes.
    endpoint = free_endpoint()
    proc = subprocess.Popen(
        [sys.executable, "-m", "supervisor.cli", *args, "--connect", endpoint],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
    )
    try:
        # It says, after a second, that it is waiting and for which router.
        assert proc.stderr is not None
        stderr = proc.stderr
        lines: queue.Queue[str] = queue.Queue()
        seen: list[str] = []

        def read() -> None:
            for line in stderr:
                seen.append(line)
                lines.put(line)

        reader = threading.Thread(target=read, daemon=True)
        reader.start()
        notice = ""
        while "waiting for the router at" not in notice:
            notice = lines.get(timeout=30)
        assert endpoint in notice
        t0 = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        code = proc.wait(timeout=HANG_BOUND_S)
        elapsed = time.monotonic() - t0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    reader.join(timeout=10)
    assert code == 0
    assert elapsed < HANG_BOUND_S
    assert _own_stop_time_s("".join(seen)) < 1.0
    assert "while waiting for the router" in "".join(seen)
