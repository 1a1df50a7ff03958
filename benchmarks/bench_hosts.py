"""Leader-to-follower latency across two linked routers (a router per host, issue 17)
against one router, both measured on the same samples in the same run.

Run: ``python -m benchmarks.bench_hosts [--rate-hz 50] [--duration-s 5] [--rounds 2]``.

Two ``formation router`` processes on free loopback ports: router ``a``, and router
``b`` connected to it as ``[[hosts]]`` link them. A leader process of ours, a client of
``a``, puts a leader's RobotState (encoded as a robot encodes it, ``stamp_ns`` taken just
before) at ``--rate-hz``, paced as a robot paces its ticks. Two follower processes
receive every sample and decode it with ``bus.messages.decode(RobotState, ...)``, as a
follower does, recording ``time.time_ns() - stamp_ns``: one a client of ``a`` (leader
and follower on one host: one router), one a client of ``b`` (the follower on another
host: two routers and the link between them). Both see the same samples at the same
time, so load from elsewhere falls on both; the ratio is two routers over one. The first
``--warmup`` samples of every round are dropped. One machine: the link is loopback, so
the figure is the cost of the second router's hop, not of a network.
"""

from __future__ import annotations

import argparse
import json
import select
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import zenoh

from benchmarks.common import (
    die_with_parent,
    free_endpoint,
    paced_ticks,
    script_main,
)
from bus.keys import state_key
from bus.messages import RobotState, decode, make_state
from bus.session import client_config, open_session
from robots.decision import decide
from robots.fleet import build_fleet

__all__ = ["leader_state", "main"]

ROOT = Path(__file__).resolve().parents[1]
FLEET = "hosts-bench"
KEY = state_key(FLEET, "leader")
READY_TIMEOUT_S = 30.0
START_LEAD_S = 0.5
"""The leader's first put is this far after it is started: time for router b to learn of
the follower's subscription from router a's side (milliseconds on loopback)."""
STOP_GRACE_S = 3.0


def leader_state(seq: int, stamp_ns: int) -> RobotState:
    """A leader's state as a leader robot publishes it (the paper's leader at 12.34 s)."""
    from benchmarks.fleets import wedge_fleet

    leader = build_fleet(wedge_fleet(3, 1.0))["r0"]
    pose = (1.2345678901234567, -0.123456789012345, 0.7853981633974483)
    decision = decide(leader, pose, 12.34, reference=None, leader=None, predict=True)
    return make_state("r0", seq, stamp_ns, 12.34, pose, decision)


# -- the leader and a follower (each its own process) -------------------------------------


def _lead(connect: str, rate_hz: float, count: int) -> int:
    template = leader_state(0, 0)
    with open_session(client_config(connect)) as session:
        publisher = session.declare_publisher(KEY)
        start_ns = time.time_ns() + round(START_LEAD_S * 1e9)
        for k, _, _ in paced_ticks(start_ns, round(1e9 / rate_hz), count):
            state = template.model_copy(update={"seq": k, "stamp_ns": time.time_ns()})
            publisher.put(state.model_dump_json())
        publisher.undeclare()
    return 0


def _follow(connect: str, count: int, timeout_s: float, out: Path) -> int:
    latencies: list[int] = []
    done = threading.Event()

    def on_sample(sample: zenoh.Sample) -> None:
        state = decode(RobotState, sample.payload.to_bytes())
        latencies.append(time.time_ns() - state.stamp_ns)
        if len(latencies) >= count:
            done.set()

    with open_session(client_config(connect)) as session:
        sub = session.declare_subscriber(KEY, on_sample)
        print("ready", flush=True)
        done.wait(timeout_s)
        sub.undeclare()
    out.write_text(json.dumps(latencies))
    return 0


# -- the benchmark --------------------------------------------------------------------------


def _spawn(args: list[str], log: Path, *, pipe: bool = False) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-u", *args], cwd=ROOT, stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE if pipe else log.open("w"), stderr=log.open("a"), text=True,
        start_new_session=True, preexec_fn=die_with_parent)


def _wait_ready(proc: subprocess.Popen[str], timeout_s: float) -> None:
    assert proc.stdout is not None
    readable, _, _ = select.select([proc.stdout], [], [], timeout_s)
    if not readable or proc.stdout.readline().strip() != "ready":
        raise RuntimeError(f"follower not ready within {timeout_s:g} s (exit {proc.poll()})")


def _stop(proc: subprocess.Popen[str]) -> None:
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(STOP_GRACE_S)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def _round(a: str, b: str, rate_hz: float, count: int, tmp: Path, k: int
           ) -> tuple[list[int], list[int]]:
    """One round: the leader on ``a``, a follower on ``a`` and one on ``b``."""
    me = ["-m", "benchmarks.bench_hosts"]
    timeout_s = count / rate_hz + 30.0
    followers = []
    try:
        for name, endpoint in (("one", a), ("two", b)):
            followers.append(_spawn([*me, "--role", "follow", "--connect", endpoint,
                                     "--count", str(count), "--timeout-s", str(timeout_s),
                                     "--out", str(tmp / f"{name}{k}.json")],
                                    tmp / f"{name}{k}.log", pipe=True))
        for f in followers:
            _wait_ready(f, READY_TIMEOUT_S)
        leader = _spawn([*me, "--role", "lead", "--connect", a, "--rate-hz", str(rate_hz),
                         "--count", str(count)], tmp / f"leader{k}.log")
        leader.wait(timeout_s)
        for f in followers:
            f.wait(timeout_s)
    finally:
        for p in followers:
            _stop(p)
    one, two = (json.loads((tmp / f"{n}{k}.json").read_text()) for n in ("one", "two"))
    return one, two


def _stats_us(samples_ns: list[int]) -> tuple[int, float, float, float]:
    us = np.asarray(samples_ns, dtype=float) / 1e3
    return len(us), float(np.percentile(us, 50)), float(np.percentile(us, 99)), float(us.max())


def _bench(args: argparse.Namespace) -> int:
    count = round(args.duration_s * args.rate_hz)
    with tempfile.TemporaryDirectory(prefix="bench-hosts-") as tmp_name:
        tmp = Path(tmp_name)
        a, b = free_endpoint(), free_endpoint()
        routers = [
            _spawn(["-m", "supervisor.cli", "router", "--listen", a], tmp / "router-a.log"),
            _spawn(["-m", "supervisor.cli", "router", "--listen", b, "--connect", a],
                   tmp / "router-b.log"),
        ]
        one: list[int] = []
        two: list[int] = []
        try:
            for k in range(args.rounds):
                r_one, r_two = _round(a, b, args.rate_hz, count, tmp, k)
                one += r_one[args.warmup:]
                two += r_two[args.warmup:]
        finally:
            for r in routers:
                _stop(r)
    size = len(leader_state(0, time.time_ns()).model_dump_json().encode())
    print(f"{args.rounds} rounds of {args.duration_s:g} s at {args.rate_hz:g} Hz, both "
          f"followers on the same samples; first {args.warmup} of each round dropped; "
          f"payload {size} B (a leader's RobotState)")
    print(f"{'one-way latency, leader -> follower, µs':44} {'n':>6} {'p50':>8} {'p99':>8} "
          f"{'max':>8}")
    rows = {"one router (follower on the leader's host)": one,
            "two routers (follower on another host)": two}
    stats = {}
    for label, samples in rows.items():
        if not samples:
            print(f"{label:44} no samples (see the followers' logs)")
            return 1
        stats[label] = n, p50, p99, top = _stats_us(samples)
        print(f"{label:44} {n:6d} {p50:8.0f} {p99:8.0f} {top:8.0f}")
    (_, p50_1, p99_1, _), (_, p50_2, p99_2, _) = stats.values()
    print(f"two routers over one: p50 {p50_2 / p50_1:.2f} x (+{p50_2 - p50_1:.0f} µs), "
          f"p99 {p99_2 / p99_1:.2f} x")
    return 0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--rate-hz", type=float, default=50.0)
    parser.add_argument("--duration-s", type=float, default=5.0, help="per round")
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--warmup", type=int, default=10, help="samples dropped per round")
    parser.add_argument("--role", choices=("lead", "follow"), help=argparse.SUPPRESS)
    parser.add_argument("--connect", help=argparse.SUPPRESS)
    parser.add_argument("--count", type=int, help=argparse.SUPPRESS)
    parser.add_argument("--timeout-s", type=float, help=argparse.SUPPRESS)
    parser.add_argument("--out", type=Path, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.role == "lead":
        return _lead(args.connect, args.rate_hz, args.count)
    if args.role == "follow":
        return _follow(args.connect, args.count, args.timeout_s, args.out)
    if args.rate_hz <= 0 or args.duration_s <= 0 or args.rounds < 1:
        parser.error("--rate-hz and --duration-s must be above 0, --rounds at least 1")
    return _bench(args)


if __name__ == "__main__":
    script_main(main)
