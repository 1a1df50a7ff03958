"""A fleet across hosts rehearsed on one machine: a router per host on loopback, the
routers linked as the scenario's ``[[hosts]]`` say, a robot chain whose links cross them."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh

from bus.presence import canonical_zid, token_holders
from bus.session import client_config, router_config
from fleet_helpers import fleet_toml, follower, formation, free_endpoint, two_hosts, two_hosts_chain
from robots.scenario import load_scenario
from robots.simulation import simulate
from supervisor.offline.log_series import load_series

pytestmark = pytest.mark.fleet

RUN_TIMEOUT_S = 120.0
"""Bound on one launcher's whole run (a 2 s lockstep run takes about 5 s here)."""


def _two_hosts(tmp_path: Path) -> tuple[Path, str, str]:
    """A chain leader (a) -> f1 (b) -> f2 (a); host b's router connects to host a's."""
    a, b = free_endpoint(), free_endpoint()
    path = tmp_path / "hosts.toml"
    path.write_text(two_hosts_chain(a, b, supervisor_host="a"), encoding="utf-8")
    return path, a, b


def _launch(scenario: Path, record: Path, *extra: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "supervisor.cli", "run", str(scenario), "--lockstep",
         "--record", str(record), "--quiet", *extra],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def _assert_equals_the_sampled_simulation(scenario: Path, record: Path) -> None:
    log = load_series(record)
    trace = simulate(load_scenario(scenario), sampled=True)
    assert sorted(log.robots) == sorted(trace.robot_ids)
    for i, rid in enumerate(trace.robot_ids):
        series = log.robots[rid]
        # A tick answered late is asked again, and a robot that has done it sends its last
        # states again (RELIABILITY.md): the recording may hold copies, under the same seq.
        seqs, first, where = np.unique(series.seq, return_index=True, return_inverse=True)
        assert seqs.tolist() == list(range(len(trace.time_s))), rid
        assert np.array_equal(series.pose, series.pose[first][where]), rid  # copies agree
        assert np.abs(series.pose[first, :2] - trace.pose[:, i, :2]).max() <= 1e-9, rid


@pytest.mark.untimed
def test_a_rehearsal_runs_every_host_with_its_own_router_and_equals_the_sampled_simulation(
    tmp_path: Path,
) -> None:
    scenario, a, b = _two_hosts(tmp_path)
    record = tmp_path / "run.mcap"
    result = formation("run", str(scenario), "--lockstep", "--record", str(record), "--quiet",
                       timeout_s=RUN_TIMEOUT_S)
    assert result.returncode == 0, result.stdout + result.stderr
    assert f"routers a {a}, b {b}" in result.stdout
    assert "all 3 robots alive" in result.stdout
    _assert_equals_the_sampled_simulation(scenario, record)


def _status_until(endpoint: str, wanted: list[str], timeout_s: float = 60.0) -> str:
    """``formation command status`` once every line of ``wanted`` is in it (bounded)."""
    deadline = time.monotonic() + timeout_s
    text = ""
    while time.monotonic() < deadline:
        result = formation("command", "status", "--fleet", "hosts", "--connect", endpoint,
                           timeout_s=30.0)
        text = result.stdout
        if result.returncode == 0 and all(w in text for w in wanted):
            return text
        time.sleep(0.2)  # between polls of a bounded wait
    raise AssertionError(f"status never showed {wanted} within {timeout_s} s:\n{text}")


@pytest.mark.untimed
def test_one_launcher_per_host_waits_for_the_other_host_then_completes_the_same_run(
    tmp_path: Path,
) -> None:
    scenario, a, _b = _two_hosts(tmp_path)
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    record = tmp_path / "a" / "run.mcap"
    host_a = _launch(scenario, record, "--host", "a")
    host_b: subprocess.Popen[str] | None = None
    try:
        # Host a's supervisor waits for f1, whose host is not up yet; its status says so.
        status = _status_until(a, ["leader  a     yes", "f2      a     yes"])
        assert "not started" in status
        assert "f1      b     NO" in status
        host_b = _launch(scenario, tmp_path / "b" / "run.mcap", "--host", "b")
        out_b, _ = host_b.communicate(timeout=RUN_TIMEOUT_S)
        out_a, _ = host_a.communicate(timeout=RUN_TIMEOUT_S)
    finally:
        for p in (host_a, host_b):
            if p is not None and p.poll() is None:
                p.kill()
                p.wait()
    assert host_b.returncode == 0, out_b
    assert host_a.returncode == 0, out_a
    assert "the supervisor and recorder run on host 'a'" in out_b
    assert "host 'b': its robots are done" in out_b
    assert "all 3 robots alive" in out_a
    assert not (tmp_path / "b" / "run.mcap").exists()  # host b records nothing
    assert (tmp_path / "b" / "run.robot-f1.log").exists()
    assert not (tmp_path / "a" / "run.robot-f1.log").exists()
    _assert_equals_the_sampled_simulation(scenario, record)


@pytest.mark.untimed
def test_the_holder_of_a_token_behind_another_hosts_router_is_found_through_it() -> None:
    # An operator on host b asks its own router who holds the supervisor's token: that
    # router lists host a's router, which is asked in turn and names the session.
    a, b = free_endpoint(), free_endpoint()
    key = "formation/hosts/alive/supervisor/supervisor"
    with zenoh.open(router_config(a)), zenoh.open(router_config(b, connect=[a])), \
            zenoh.open(client_config(a)) as holder, zenoh.open(client_config(b)) as operator:
        token = holder.liveliness().declare_token(key)
        try:
            deadline = time.monotonic() + 30.0
            found = token_holders(operator, key)
            while found != {canonical_zid(holder.zid())} and time.monotonic() < deadline:
                time.sleep(0.1)  # between polls of a bounded wait for the routers' link
                found = token_holders(operator, key)
            assert found == {canonical_zid(holder.zid())}
        finally:
            token.undeclare()


STARTUP_TIMEOUT_S = 3.0
"""The scenario's wait for every robot, short for the test: host b is never started."""


@pytest.mark.parametrize("on_failure", ["stop", "continue"])
def test_a_host_that_never_comes_up_is_named_and_the_run_ends_or_goes_on_without_it(
    on_failure: str, tmp_path: Path,
) -> None:
    a, b = free_endpoint(), free_endpoint()
    scenario = tmp_path / "hosts.toml"
    scenario.write_text(fleet_toml(
        "hosts", 1.0, follower("f1"), follower("f2", "f1", host="b"), leader={"id": "leader"},
        startup_timeout_s=STARTUP_TIMEOUT_S, on_failure=on_failure, hosts=two_hosts(a, b)),
        encoding="utf-8")
    record = tmp_path / "run.mcap"
    result = formation("run", str(scenario), "--host", "a", "--record", str(record),
                       "--quiet", timeout_s=RUN_TIMEOUT_S)
    out = result.stdout
    assert "host 'b' did not come up: robot f2 not alive" in out, out
    supervisor_log = (tmp_path / "run.supervisor.log").read_text()
    assert "host 'b' did not come up: robot f2 not alive" in supervisor_log
    if on_failure == "stop":
        assert result.returncode == 1, out
        assert "the run ends" in supervisor_log
        assert "the run went on without them" not in out
        return
    assert result.returncode == 0, out
    assert 'the run went on without them (on_failure = "continue")' in out
    log = load_series(record)
    assert sorted(log.robots) == ["f1", "leader"]
    full = list(range(51))  # 1 s at 50 Hz, ticks 0 to 50
    for rid in ("leader", "f1"):
        assert sorted(set(log.robots[rid].seq.tolist())) == full, rid
    assert log.robots["f1"].modes[-1] == "tracking"
