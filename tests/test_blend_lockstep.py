"""Overlapping live changes in a lockstep run equal ``simulate --sampled`` with the same
changes scheduled: every robot rebuilds each blend from its reference's full state, as the
one-process simulation does (issue 12)."""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import zenoh

from bus.keys import request_key, status_key
from bus.messages import CommandReply, FleetStatus, RequestEnvelope, SetRequest, decode
from bus.session import client_config
from fleet_helpers import free_endpoint, processes_mentioning, start_fleet
from robots.scenario import CommandConfig, load_scenario
from robots.simulation import simulate
from supervisor.offline.log_series import load_series

pytestmark = [pytest.mark.fleet, pytest.mark.untimed]

SCENARIO = """
name = "blends"
duration_s = 24.0
[robot]
gains = [1.5, 1.2]
[[robots]]
id = "leader"
trajectory = { kind = "circle", speed_mps = 0.05, radius_m = 0.5 }
[[robots]]
id = "f1"
leader = "leader"
initial_error = { ex_m = 0.05, ey_m = 0.05, etheta_deg = 10.0 }
[[robots]]
id = "f2"
leader = "f1"
l_m = 0.3
phi_deg = -150.0
"""

# (wait until f1 is this long past the previous change's start, robot, l_m, phi_deg, T)
CHANGES = [
    (1.0, "f1", 0.45, -150.0, 8.0),
    (2.0, "f1", 0.35, -170.0, 5.0),   # interrupts the first, l* and phi* both moving
    (1.5, "f1", None, 160.0, 5.0),    # phi* only: l* goes on with the second's blend
    (0.5, "f2", 0.4, -120.0, 4.0),    # f2 changes while its leader's change runs
]


def _wait_sim_time(session: zenoh.Session, t_s: float, timeout_s: float = 60.0) -> None:
    """Until the supervisor's sim time is at least ``t_s``, asking its status (a round
    trip of about a millisecond, so the wait ends within a few lockstep ticks of ``t_s``
    however far behind a subscriber decoding every state would be on a loaded machine)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        for reply in session.get(status_key("blends"), timeout=5.0):
            if reply.ok is not None and \
                    decode(FleetStatus, reply.ok.payload.to_bytes()).sim_time_s >= t_s:
                return
    raise AssertionError(f"sim time {t_s} s not reached in {timeout_s:g} s")


def _ask(session: zenoh.Session, request: SetRequest) -> CommandReply:
    payload = RequestEnvelope(request=request).model_dump_json().encode()
    replies = [r.ok for r in session.get(request_key("blends"), payload=payload, timeout=10.0)]
    (answer,) = [decode(CommandReply, r.payload.to_bytes()) for r in replies if r is not None]
    return answer


def test_a_lockstep_run_with_overlapping_live_changes_equals_the_sampled_simulation(
    tmp_path: Path, write_scenario: Callable[[str, str], Path]
) -> None:
    scenario_path = write_scenario(SCENARIO, "blends")
    record = tmp_path / "blends.mcap"
    endpoint = free_endpoint()
    run = start_fleet(scenario_path, record, endpoint, "--lockstep")
    accepted: list[CommandConfig] = []
    try:
        with zenoh.open(client_config(endpoint)) as session:
            since = 0.0
            for wait_s, robot, l_m, phi_deg, duration_s in CHANGES:
                _wait_sim_time(session, since + wait_s)
                reply = _ask(session, SetRequest(
                    robot=robot, l_m=l_m, duration_s=duration_s,
                    phi_rad=None if phi_deg is None else math.radians(phi_deg)))
                assert reply.accepted, reply.reason
                assert reply.start_s is not None
                since = reply.start_s
                accepted.append(CommandConfig(at_s=reply.start_s, robot=robot, l_m=l_m,
                                              phi_deg=phi_deg, duration_s=duration_s))
        out, _ = run.communicate(timeout=120)
    finally:
        if run.poll() is None:
            run.kill()
            run.communicate()
    assert run.returncode == 0, out
    assert not processes_mentioning(endpoint), "processes left behind"
    # The changes overlapped: each of f1's started while the one before was blending.
    f1_changes = [c for c in accepted if c.robot == "f1"]
    for before, after in itertools.pairwise(f1_changes):
        assert before.at_s < after.at_s < before.at_s + before.duration_s

    scenario = load_scenario(scenario_path)
    trace = simulate(scenario.model_copy(update={"commands": accepted}), sampled=True)
    log = load_series(record)
    for i, rid in enumerate(trace.robot_ids):
        series = log.robots[rid]
        order = np.argsort(series.seq)
        assert series.seq[order].tolist() == list(range(len(trace.time_s)))
        np.testing.assert_allclose(series.sim_time_s[order], trace.time_s, atol=1e-12)
        assert np.abs(series.pose[order, :2] - trace.pose[:, i, :2]).max() <= 1e-9, rid
        if trace.leader_ids[i] is not None:
            logged, simulated = series.reference[order], trace.reference[:, i]
            np.testing.assert_allclose(logged[:, [0, 2, 3]], simulated[:, [0, 2, 3]],
                                       rtol=0.0, atol=1e-12)
            phi_gap = np.remainder(logged[:, 1] - simulated[:, 1] + math.pi, 2 * math.pi)
            assert np.abs(phi_gap - math.pi).max() <= 1e-12  # the log wraps phi*
    f1 = trace.robot_ids.index("f1")
    assert np.abs(trace.reference[:, f1, 2:]).max() > 0.0  # the changes did run
    assert not trace.saturated.any()


