"""``formation analyze`` on live recordings: figures against an independent computation,
files cut short, and what injected network delay costs."""

from __future__ import annotations

import json
import subprocess
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from fleet_helpers import free_endpoint, start_fleet
from supervisor.cli import main

pytestmark = pytest.mark.fleet

LIVE = """
name = "{name}"
duration_s = 4.0
predict_leader = false
leader_timeout_s = 0.5
[robot]
gains = [1.5, 1.5]
[network]
delay_ms = {delay}
jitter_ms = {jitter}
seed = 7
[[robots]]
id = "leader"
trajectory = {{ kind = "circle", speed_mps = 0.05, radius_m = 0.5 }}
[[robots]]
id = "follower"
leader = "leader"
[[robots]]
id = "tail"
leader = "follower"
l_m = 0.25
phi_deg = 180.0
"""


def _start(write_scenario: Callable[[str, str], Path], tmp: Path, name: str, delay: float,
           jitter: float = 0.0) -> tuple[subprocess.Popen[str], Path]:
    scenario = write_scenario(LIVE.format(name=name, delay=delay, jitter=jitter), name)
    record = tmp / f"{name}.mcap"
    return start_fleet(scenario, record, free_endpoint()), record


def _analyze(path: Path, tmp: Path, *extra: str) -> dict:  # type: ignore[type-arg]
    out = tmp / f"{path.stem}.json"
    assert main(["analyze", str(path), "--json", str(out), *extra]) == 0
    report: dict = json.loads(out.read_text())  # type: ignore[type-arg]
    return report


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    tmp = tmp_path_factory.mktemp("net")

    def write(text: str, name: str) -> Path:
        p = tmp / f"{name}.toml"
        p.write_text(text)
        return p

    # Side by side: the 100 ms of injected delay is what tells them apart, not the load.
    started = {"clean": _start(write, tmp, "clean", 0.0),
               "delayed": _start(write, tmp, "delayed", 100.0, 10.0)}
    try:
        for run, _ in started.values():
            out, _ = run.communicate(timeout=120)
            assert run.returncode == 0, out
    finally:
        for run, _ in started.values():
            if run.poll() is None:
                run.kill()
                run.wait()
    return {name: record for name, (_, record) in started.items()}


def test_analyze_figures_equal_an_independent_computation_from_the_raw_mcap_fields(
    runs: dict[str, Path], tmp_path: Path
) -> None:
    report = _analyze(runs["clean"], tmp_path)
    raw: dict[str, list[tuple[int, int, int]]] = {}
    with runs["clean"].open("rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            assert schema is not None
            raw.setdefault(channel.topic, []).append(
                (message.log_time, message.publish_time, message.sequence))
    topics = {t["topic"]: t for t in report["topics"]}
    assert set(topics) == set(raw)
    for topic, rows in raw.items():
        log_t = np.array([r[0] for r in rows])
        pub_t = np.array([r[1] for r in rows])
        seqs = sorted({r[2] for r in rows})
        latency_ms = (log_t - pub_t) / 1e6
        got = topics[topic]
        assert got["count"] == len(rows)
        assert got["lost"] == seqs[-1] - seqs[0] + 1 - len(seqs)
        for q in (50, 90, 99):
            assert got[f"latency_ms_p{q}"] == pytest.approx(np.percentile(latency_ms, q))
        assert got["latency_ms_max"] == pytest.approx(latency_ms.max())
        if len(rows) > 1:
            span_s = (log_t.max() - log_t.min()) / 1e9
            assert got["rate_hz"] == pytest.approx((len(rows) - 1) / span_s)
    # Age of the leader state used: own stamp minus the stamp of the leader state named.
    with runs["clean"].open("rb") as f:
        ages = [
            (d["stamp_ns"] - d["leader"]["stamp_ns"]) / 1e6
            for _, channel, message in make_reader(f).iter_messages()
            if channel.topic.endswith("/follower/state")
            and (d := json.loads(message.data))["mode"] == "tracking"
        ]
    (follower,) = [f for f in report["followers"] if f["robot_id"] == "follower"]
    assert follower["leader_age"]["age_ms_p50"] == pytest.approx(np.percentile(ages, 50))
    assert follower["leader_age"]["age_ms_p99"] == pytest.approx(np.percentile(ages, 99))
    assert topics["formation/clean/robot/follower/state"]["lost"] == 0


def test_injected_delay_raises_the_measured_age_and_the_error_against_the_ideal(
    runs: dict[str, Path], tmp_path: Path
) -> None:
    clean = _analyze(runs["clean"], tmp_path, "--against-ideal")
    delayed = _analyze(runs["delayed"], tmp_path, "--against-ideal")
    for rid in ("follower", "tail"):
        c = next(f for f in clean["followers"] if f["robot_id"] == rid)
        d = next(f for f in delayed["followers"] if f["robot_id"] == rid)
        assert d["leader_age"]["age_ms_p50"] > c["leader_age"]["age_ms_p50"] + 80.0
        assert d["against_ideal"]["rms_difference_m"] > 2 * c["against_ideal"]["rms_difference_m"]
        assert d["against_ideal"]["rms_difference_m"] > 1e-3


def test_analyze_of_a_file_cut_at_an_arbitrary_byte_says_so_and_uses_the_complete_part(
    runs: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    data = runs["clean"].read_bytes()
    rng = np.random.default_rng(3)
    for cut_at in rng.integers(len(data) // 3, len(data) - 1, size=3):
        cut = tmp_path / f"cut{cut_at}.mcap"
        cut.write_bytes(data[:cut_at])
        report = _analyze(cut, tmp_path)
        assert report["truncated"] is True
        assert report["problem"]
        err = capsys.readouterr().err
        assert "cut short" in err and "Traceback" not in err
        assert report["messages"] > 0
