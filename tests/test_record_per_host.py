"""``record = "per-host"`` in a real run of two hosts (a launcher each, their routers
linked on loopback): each host's recorder keeps its own traffic, and the hosts' files
together hold exactly what one recorder of everything holds, in the same run."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
from collections import Counter
from pathlib import Path

import pytest
import zenoh
from mcap.reader import make_reader

from bus.keys import alive_key
from bus.session import client_config
from fleet_helpers import free_endpoint, two_hosts_chain, wait_alive
from supervisor.cli import main

pytestmark = [pytest.mark.fleet, pytest.mark.untimed]

RUN_TIMEOUT_S = 120.0
"""Bound on one launcher's whole run (a 2 s lockstep run takes about 6 s here; a loaded
2-core machine may take several times that to start and stop its processes)."""
ALIVE_TIMEOUT_S = 60.0
"""Bound on the extra recorder coming up (it connects within 0.5 s of its router being
up: its retry period; the router is launcher a's first child)."""


def _scenario(tmp_path: Path) -> tuple[Path, str]:
    """A chain leader (a) -> f1 (b) -> f2 (a), recorded per host."""
    a, b = free_endpoint(), free_endpoint()
    path = tmp_path / "hosts.toml"
    path.write_text(two_hosts_chain(a, b, supervisor_host="a", record="per-host"),
                    encoding="utf-8")
    return path, a


def _popen(*args: str) -> subprocess.Popen[str]:
    return subprocess.Popen([sys.executable, "-m", "supervisor.cli", *args],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def _messages(path: Path) -> list[tuple[str, bytes, int]]:
    """(topic, payload, log time) of every message, in file order, by the official reader."""
    with path.open("rb") as f:
        return [(channel.topic, bytes(message.data), message.log_time)
                for _, channel, message in make_reader(f).iter_messages(log_time_order=False)]


def _analysis(capsys: pytest.CaptureFixture[str], *logs: Path) -> dict[str, object]:
    assert main(["analyze", *map(str, logs), "--json", "-"]) == 0
    report: dict[str, object] = json.loads(capsys.readouterr().out)
    report.pop("path")  # names the input(s)
    return report


def test_per_host_recordings_merged_hold_what_one_recorder_of_everything_holds(
    tmp_path: Path, capsys: pytest.CaptureFixture[str],
) -> None:
    scenario, a = _scenario(tmp_path)
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    everything = tmp_path / "everything.mcap"
    launch = ["run", str(scenario), "--lockstep", "--quiet"]
    host_a = _popen(*launch, "--record", str(tmp_path / "a" / "run.mcap"), "--host", "a")
    extra: subprocess.Popen[str] | None = None
    host_b: subprocess.Popen[str] | None = None
    try:
        # The extra recorder, on host a's router, is up before host b's launcher starts:
        # the supervisor waits for f1 and host b's recorder, so it misses nothing.
        extra = _popen("record", str(everything), "--fleet", "hosts", "--connect", a)
        with zenoh.open(client_config(a)) as session:
            wait_alive(session, alive_key("hosts", "recorder", "recorder"), ALIVE_TIMEOUT_S)
        host_b = _popen(*launch, "--record", str(tmp_path / "b" / "run.mcap"), "--host", "b")
        out_b, _ = host_b.communicate(timeout=RUN_TIMEOUT_S)
        out_a, _ = host_a.communicate(timeout=RUN_TIMEOUT_S)
        extra.send_signal(signal.SIGINT)
        extra.communicate(timeout=RUN_TIMEOUT_S)
    finally:
        for p in (host_a, host_b, extra):
            if p is not None and p.poll() is None:
                p.kill()
                p.wait()
    assert host_a.returncode == 0, out_a
    assert host_b.returncode == 0, out_b
    assert extra.returncode == 0
    file_a, file_b = tmp_path / "a" / "run.a.mcap", tmp_path / "b" / "run.b.mcap"
    assert f"recording per host: recorder-a {file_a}" in out_a
    assert "the summary is of host 'a''s own recording only" in out_a
    assert f"its recording: {file_b}" in out_b
    assert not (tmp_path / "a" / "run.mcap").exists()

    # Each host kept its own traffic: b its robot's states, a all the rest.
    in_a, in_b, in_all = _messages(file_a), _messages(file_b), _messages(everything)
    assert {t for t, _, _ in in_b} == {"formation/hosts/robot/f1/state"}
    assert "formation/hosts/robot/f1/state" not in {t for t, _, _ in in_a}
    # Together they hold every message exactly once: the same multiset as one recorder.
    assert len(in_all) > 300  # 3 robots x 101 states, plus the clock
    assert (Counter((t, d) for t, d, _ in in_a + in_b)
            == Counter((t, d) for t, d, _ in in_all))

    merged = tmp_path / "merged.mcap"
    assert main(["merge", str(file_a), str(file_b), str(merged)]) == 0
    assert "merged 2 recordings (a (" in capsys.readouterr().out
    in_merged = _messages(merged)
    times = [t for _, _, t in in_merged]
    assert times == sorted(times)
    assert Counter((t, d) for t, d, _ in in_merged) == Counter((t, d) for t, d, _ in in_all)
    with merged.open("rb") as f:
        summary = make_reader(f).get_summary()
        metadata = {m.name: dict(m.metadata) for m in make_reader(f).iter_metadata()}
    assert summary is not None
    channels = [(c.topic, c.schema_id) for c in summary.channels.values()]
    assert len(channels) == len(set(channels))  # one channel per topic and schema
    assert metadata["formation.clock/a"]["host"] == "a"
    assert metadata["formation.clock/b"]["host"] == "b"

    # analyze of the set is analyze of the merge, figure for figure.
    of_set = _analysis(capsys, file_a, file_b)
    assert of_set == _analysis(capsys, merged)
    followers = of_set["followers"]
    assert isinstance(followers, list)
    assert [f["robot_id"] for f in followers] == ["f1", "f2"]
