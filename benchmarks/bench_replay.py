"""How soon ``formation replay`` puts its first message out, and how much memory it takes,
on a recording ten times longer than another: a streaming replay costs the same for both.

Run: ``python -m benchmarks.bench_replay [--messages 400000] [--rounds 3]``.

Two recordings of robot states (4 robots, 50 Hz each) are written first, of ``--messages``
and a tenth of it. For each, ``--rounds`` times: a router is up, a subscriber on the
fleet's keys listens in this process, and ``formation replay FILE --rate 0`` starts; the
figures are the time from its start to the first message the subscriber gets, its whole
run's wall time, and its peak resident memory (its own, from ``wait4``). The baseline,
measured in the same run, is the short recording: a replay that read the whole file
before sending (as it did before it streamed) has a first-message time and a peak memory
that grow with the file (13 s and 321 MB at 400,000 states, against 90 MB at 40,000);
one that streams has ratios near 1 for both, and only its total time grows.
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from statistics import median

import zenoh
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import CompressionType, Writer

from benchmarks.common import ROOT, free_endpoint, kill_group, script_main
from bus.keys import fleet_pattern, state_key
from bus.messages import Pose2D, RobotState, Twist2D, WheelSpeeds
from bus.session import client_config

__all__ = ["main"]

FLEET = "bench"
ROBOTS = 4
EPOCH_NS = 1_765_000_000_000_000_000
FIRST_WITHIN_S = 120.0
"""How long the subscriber waits for a first message before the round is given up."""


def _write(path: Path, messages: int) -> None:
    """``messages`` states of ``ROBOTS`` robots, 20 ms apart per robot, zstd chunks."""
    states = [RobotState(robot_id=f"r{i}", seq=0, stamp_ns=EPOCH_NS, sim_time_s=0.0,
                         mode="leading", pose=Pose2D(x_m=0.0, y_m=0.0, theta_rad=0.0),
                         twist=Twist2D(v_mps=0.05, omega_rad_s=0.0),
                         wheels=WheelSpeeds(left_rad_s=1.0, right_rad_s=1.0)
                         ).model_dump_json().encode() for i in range(ROBOTS)]
    with path.open("wb") as f:
        writer = Writer(f, compression=CompressionType.ZSTD)
        writer.start(profile="", library="bench_replay")
        schema = writer.register_schema("formation.RobotState", SchemaEncoding.JSONSchema,
                                        b'{"type": "object"}')
        channels = [writer.register_channel(state_key(FLEET, f"r{i}"), MessageEncoding.JSON,
                                            schema) for i in range(ROBOTS)]
        for k in range(messages):
            t = EPOCH_NS + k * (20_000_000 // ROBOTS)
            writer.add_message(channels[k % ROBOTS], log_time=t, publish_time=t,
                               sequence=k // ROBOTS, data=states[k % ROBOTS])
        writer.finish()


@dataclass(frozen=True)
class _Round:
    first_s: float
    total_s: float
    peak_mb: float
    received: int


def _replay(path: Path, endpoint: str) -> _Round:
    """One ``formation replay --rate 0`` of ``path``, heard by a subscriber here."""
    first = threading.Event()
    received = 0

    def on_sample(_sample: zenoh.Sample) -> None:
        nonlocal received
        received += 1
        first.set()

    with zenoh.open(client_config(endpoint)) as session:
        sub = session.declare_subscriber(fleet_pattern(FLEET), on_sample)
        t0 = time.monotonic()
        proc = subprocess.Popen(
            [sys.executable, "-m", "supervisor.cli", "replay", str(path), "--rate", "0",
             "--connect", endpoint], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
            cwd=ROOT)
        try:
            if not first.wait(FIRST_WITHIN_S):
                raise RuntimeError(f"no message from the replay of {path} within "
                                   f"{FIRST_WITHIN_S} s")
            first_s = time.monotonic() - t0
            _, status, usage = os.wait4(proc.pid, 0)
            proc.returncode = os.waitstatus_to_exitcode(status)
        finally:
            if proc.returncode is None:
                proc.kill()
                proc.wait()
        total_s = time.monotonic() - t0
        sub.undeclare()
    if proc.returncode != 0:
        raise RuntimeError(f"formation replay {path} exited {proc.returncode}")
    return _Round(first_s, total_s, usage.ru_maxrss / 1024.0, received)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--messages", type=int, default=400_000)
    parser.add_argument("--rounds", type=int, default=3)
    args = parser.parse_args()
    sizes = {"short": max(ROBOTS, args.messages // 10), "long": args.messages}
    with tempfile.TemporaryDirectory(prefix="bench_replay-") as tmp:
        files = {}
        for name, n in sizes.items():
            files[name] = Path(tmp) / f"{name}.mcap"
            t = time.monotonic()
            _write(files[name], n)
            print(f"wrote {n:,} states to {name}.mcap ({files[name].stat().st_size / 2**20:.1f}"
                  f" MiB) in {time.monotonic() - t:.1f} s", flush=True)
        endpoint = free_endpoint()
        router = subprocess.Popen(
            [sys.executable, "-m", "supervisor.cli", "router", "--listen", endpoint],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=ROOT,
            start_new_session=True)
        try:
            rounds: dict[str, list[_Round]] = {name: [] for name in files}
            for k in range(args.rounds):
                for name, path in files.items():  # interleaved: the machine's drift on both
                    r = _replay(path, endpoint)
                    rounds[name].append(r)
                    print(f"round {k + 1} {name:5s}: first message {r.first_s * 1000:7.0f} ms,"
                          f" all {r.total_s:6.2f} s, peak {r.peak_mb:5.0f} MB, "
                          f"{r.received:,} heard", flush=True)
        finally:
            kill_group(router.pid, signal.SIGTERM)
            router.wait(timeout=30)
    med = {name: {"first": median([r.first_s for r in rs]),
                  "total": median([r.total_s for r in rs]),
                  "peak": median([r.peak_mb for r in rs])} for name, rs in rounds.items()}
    print(f"\nmedians of {args.rounds} rounds, {sizes['long']:,} states against "
          f"{sizes['short']:,} (the baseline):")
    for what, unit, scale in (("first", "ms", 1000.0), ("total", "s", 1.0),
                              ("peak", "MB", 1.0)):
        short, long = med["short"][what] * scale, med["long"][what] * scale
        print(f"  {what:5s}  {long:9.1f} {unit:2s} vs {short:9.1f} {unit:2s}  "
              f"ratio {long / short:5.2f}")
    return 0


if __name__ == "__main__":
    script_main(main)
