"""One-way latency of a robot's state message, leader to follower, beside raw zenoh.

Run: ``python -m benchmarks.bench_latency [--rate-hz 50] [--duration-s 20] [--rounds 2]``.

Everything goes through one router process (``formation router``) on a free loopback
port, and every sample is received by a zenoh client in a separate process of ours.

* ``formation``: a real robot process (``formation robot --id leader`` of a one-robot
  scenario: the paper's leader, at ``--rate-hz``) started in real time by a StartMessage
  that this script publishes; the receiver decodes each state with
  ``bus.messages.decode(RobotState, ...)`` as a follower does and records
  ``time.time_ns() - state.stamp_ns``.
* ``raw zenoh``: a plain publisher process putting payloads of the same byte size at the
  same rate, its ``time.time_ns()`` inside; the receiver records the latency without
  decoding (``raw``) and after ``json.loads`` (``raw+json``, for reference).

The cases run back to back, ``--rounds`` times each, alternating; the first
``--warmup`` samples of every run are dropped. The router stamps every sample it forwards,
which splits each latency into sender -> router and router -> receiver.
Target (issue 7): p50 <= 1.3x raw, p99 <= 2x raw.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import select
import signal
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import zenoh

from benchmarks.common import die_with_parent, free_endpoint, kill_group, paced_ticks, script_main
from bus.keys import alive_key, start_key, state_key
from bus.messages import RobotState, StartMessage, decode
from bus.session import client_config, open_session
from robots.scenario import tick_count

__all__ = ["main"]

ROOT = Path(__file__).resolve().parents[1]
FLEET = "latency"
ROBOT = "leader"
RAW_KEY = "bench/latency/raw"
STOP_GRACE_S = 3.0
READY_TIMEOUT_S = 20.0
START_LEAD_S = 0.3
"""The robot's start instant is this far after the StartMessage is sent."""
TARGET_P50 = 1.3
TARGET_P99 = 2.0
_STAMP_PREFIX = b'{"stamp_ns":'
_STAMP = slice(len(_STAMP_PREFIX), len(_STAMP_PREFIX) + 19)


# -- child processes ----------------------------------------------------------------------


@dataclass
class _Children:
    """Every process this script started, each the leader of its own process group."""

    logs: Path
    procs: list[subprocess.Popen[str]] = field(default_factory=list)

    def spawn(self, name: str, args: list[str], *, pipe: bool = False) -> subprocess.Popen[str]:
        log = (self.logs / f"{name}.log").open("w")
        proc = subprocess.Popen(
            [sys.executable, "-u", *args], cwd=ROOT, stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE if pipe else log, stderr=log, text=True,
            start_new_session=True, preexec_fn=die_with_parent,
        )
        log.close()
        self.procs.append(proc)
        return proc

    def stop(self, proc: subprocess.Popen[str]) -> None:
        if proc.poll() is None:
            kill_group(proc.pid, signal.SIGTERM)
            with contextlib.suppress(subprocess.TimeoutExpired):
                proc.wait(STOP_GRACE_S)
        kill_group(proc.pid, signal.SIGKILL)
        proc.wait()
        if proc.stdout is not None:
            proc.stdout.close()

    def stop_all(self) -> None:
        for proc in reversed(self.procs):
            self.stop(proc)

    def tail(self, name: str) -> str:
        try:
            return (self.logs / f"{name}.log").read_text(errors="replace")[-2000:]
        except OSError:
            return ""


def _wait_ready(proc: subprocess.Popen[str], timeout_s: float) -> None:
    """Wait for the child's ``ready`` line on its stdout."""
    assert proc.stdout is not None
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        readable, _, _ = select.select([proc.stdout], [], [], 0.1)
        if readable:
            line = proc.stdout.readline()
            if line.strip() == "ready":
                return
            if not line:
                break
        elif proc.poll() is not None:
            break
    raise RuntimeError(f"receiver not ready after {timeout_s:.0f} s (exit {proc.poll()})")


# -- the receiver and the raw publisher (run in their own processes) ---------------------


def _receive(connect: str, key: str, mode: str, count: int, timeout_s: float,
             out: Path) -> int:
    """Record the latency of ``count`` samples on ``key`` (or until ``timeout_s``)."""
    first: list[int] = []
    second: list[int] = []
    routed: list[int | None] = []
    sizes: list[int] = []
    done = threading.Event()

    def on_sample(sample: zenoh.Sample) -> None:
        data = sample.payload.to_bytes()
        ts = sample.timestamp
        routed_ns = None if ts is None else ts.get_time_as_ntp64().as_nanos()
        if mode == "state":
            t_arrived = time.time_ns()
            state = decode(RobotState, data)
            t_decoded = time.time_ns()
            stamp = state.stamp_ns
            first.append(t_arrived - stamp)
            second.append(t_decoded - stamp)
        else:
            stamp = int(data[_STAMP])
            t_raw = time.time_ns()
            stamp = json.loads(data)["stamp_ns"]
            t_json = time.time_ns()
            first.append(t_raw - stamp)
            second.append(t_json - stamp)
        routed.append(None if routed_ns is None else routed_ns - stamp)
        sizes.append(len(data))
        if len(first) >= count:
            done.set()

    with open_session(client_config(connect)) as session:
        sub = session.declare_subscriber(key, on_sample)
        print("ready", flush=True)
        done.wait(timeout_s)
        sub.undeclare()
    out.write_text(json.dumps({"first_ns": first, "second_ns": second, "routed_ns": routed,
                                "sizes": sizes}))
    return 0


def _payload(stamp_ns: int, size: int) -> bytes:
    head = _STAMP_PREFIX + b"%019d" % stamp_ns + b',"pad":"'
    return head + b"x" * max(0, size - len(head) - 2) + b'"}'


def _publish(connect: str, key: str, rate_hz: float, count: int, size: int) -> int:
    """Put ``count`` payloads of ``size`` bytes at ``rate_hz``, paced as a robot paces its
    ticks (sleep to the deadline, then stamp and send)."""
    with open_session(client_config(connect)) as session:
        publisher = session.declare_publisher(key)
        start_ns = time.time_ns() + round(START_LEAD_S * 1e9)
        for _ in paced_ticks(start_ns, round(1e9 / rate_hz), count):
            publisher.put(_payload(time.time_ns(), size))
        publisher.undeclare()
    return 0


# -- the two cases -------------------------------------------------------------------------


@dataclass
class _Run:
    first_ns: list[int]
    second_ns: list[int]
    routed_ns: list[int | None]
    """Router timestamp (the router stamps every sample it forwards) minus sender stamp;
    None for a sample without one."""
    sizes: list[int]


class _Bench:
    def __init__(self, children: _Children, session: zenoh.Session, endpoint: str,
                 rate_hz: float, duration_s: float, warmup: int) -> None:
        self.children = children
        self.session = session
        self.endpoint = endpoint
        self.rate_hz = rate_hz
        self.duration_s = duration_s
        self.warmup = warmup
        self.scenario = children.logs / "latency.toml"
        self.scenario.write_text(
            f'name = "{FLEET}"\ncontrol_rate_hz = {rate_hz!r}\n\n[[robots]]\nid = "{ROBOT}"\n'
            'trajectory = { kind = "line", speed_mps = 0.05 }\n')
        self.start: StartMessage | None = None
        self.robot_alive = threading.Event()
        self._handles: list[zenoh.Subscriber[None] | zenoh.Queryable[None]] = [
            session.liveliness().declare_subscriber(
                alive_key(FLEET, "robot", ROBOT), self._on_alive, history=True),
            session.declare_queryable(start_key(FLEET), self._on_start_query),
        ]
        self.runs = 0

    def _on_alive(self, sample: zenoh.Sample) -> None:
        if sample.kind == zenoh.SampleKind.PUT:
            self.robot_alive.set()

    def _on_start_query(self, query: zenoh.Query) -> None:
        if self.start is not None:
            query.reply(start_key(FLEET), self.start.model_dump_json().encode())

    def close(self) -> None:
        for h in self._handles:
            h.undeclare()  # type: ignore[no-untyped-call]

    def _receiver(self, key: str, mode: str, count: int, out: Path) -> subprocess.Popen[str]:
        timeout_s = self.duration_s + 15.0
        proc = self.children.spawn(
            f"receiver-{self.runs}",
            ["-m", "benchmarks.bench_latency", "--role", "receive", "--connect", self.endpoint,
             "--key", key, "--mode", mode, "--count", str(count), "--timeout-s", str(timeout_s),
             "--out", str(out)],
            pipe=True,
        )
        _wait_ready(proc, READY_TIMEOUT_S)
        return proc

    def _finish(self, receiver: subprocess.Popen[str], out: Path, name: str) -> _Run:
        try:
            receiver.wait(self.duration_s + 20.0)
        finally:
            self.children.stop(receiver)
        if not out.is_file():
            raise RuntimeError(f"{name}: the receiver wrote no results:\n"
                               f"{self.children.tail(f'receiver-{self.runs}')}")
        data = json.loads(out.read_text())
        w = self.warmup
        return _Run(data["first_ns"][w:], data["second_ns"][w:], data["routed_ns"][w:],
                    data["sizes"][w:])

    def formation(self) -> _Run:
        self.runs += 1
        ticks = tick_count(self.duration_s, self.rate_hz)
        out = self.children.logs / f"formation-{self.runs}.json"
        receiver = self._receiver(state_key(FLEET, ROBOT), "state", ticks + 1, out)
        self.robot_alive.clear()
        self.start = None
        robot = self.children.spawn(
            f"robot-{self.runs}",
            ["-m", "supervisor.cli", "robot", str(self.scenario), "--id", ROBOT,
             "--connect", self.endpoint])
        try:
            if not self.robot_alive.wait(READY_TIMEOUT_S):
                raise RuntimeError(f"robot not alive after {READY_TIMEOUT_S:.0f} s:\n"
                                   f"{self.children.tail(f'robot-{self.runs}')}")
            now = time.time_ns()
            self.start = StartMessage(seq=0, stamp_ns=now,
                                      start_ns=now + round(START_LEAD_S * 1e9),
                                      lockstep=False, duration_s=self.duration_s)
            self.session.put(start_key(FLEET), self.start.model_dump_json().encode())
            robot.wait(self.duration_s + 20.0)
        finally:
            self.children.stop(robot)
        return self._finish(receiver, out, "formation")

    def raw(self, size: int) -> _Run:
        self.runs += 1
        count = tick_count(self.duration_s, self.rate_hz) + 1
        out = self.children.logs / f"raw-{self.runs}.json"
        receiver = self._receiver(RAW_KEY, "raw", count, out)
        publisher = self.children.spawn(
            f"publisher-{self.runs}",
            ["-m", "benchmarks.bench_latency", "--role", "publish", "--connect", self.endpoint,
             "--key", RAW_KEY, "--rate-hz", str(self.rate_hz), "--count", str(count),
             "--size", str(size)])
        try:
            publisher.wait(self.duration_s + 20.0)
        finally:
            self.children.stop(publisher)
        return self._finish(receiver, out, "raw")


# -- report ----------------------------------------------------------------------------


def _stats_us(samples_ns: list[int]) -> tuple[int, float, float, float]:
    a = np.asarray(samples_ns, dtype=np.float64) / 1e3
    if a.size == 0:
        return 0, float("nan"), float("nan"), float("nan")
    return (int(a.size), float(np.percentile(a, 50)), float(np.percentile(a, 99)),
            float(a.max()))


def _row(label: str, samples_ns: list[int], base: tuple[int, float, float, float] | None
         ) -> tuple[int, float, float, float]:
    s = _stats_us(samples_ns)
    ratio = "" if base is None else f"{s[1] / base[1]:>9.2f} {s[2] / base[2]:>9.2f}"
    print(f"{label:<34} {s[0]:>6} {s[1]:>9.0f} {s[2]:>9.0f} {s[3]:>9.0f} {ratio}")
    return s


def _verdict(ratio: float, target: float) -> str:
    return "meets" if ratio <= target else "misses"


def _main_bench(args: argparse.Namespace) -> int:
    rate_hz: float = args.rate_hz
    duration_s = args.duration_s / args.rounds
    print(f"machine: {os.cpu_count()} cores; {args.rounds} rounds of {duration_s:g} s per "
          f"case at {rate_hz:g} Hz; first {args.warmup} samples of each run dropped")
    formation: list[_Run] = []
    raw: list[_Run] = []
    with tempfile.TemporaryDirectory(prefix="bench-latency-") as tmp:
        children = _Children(Path(tmp))
        endpoint = free_endpoint()
        try:
            children.spawn("router", ["-m", "supervisor.cli", "router", "--listen", endpoint])
            with open_session(client_config(endpoint)) as session:
                bench = _Bench(children, session, endpoint, rate_hz, duration_s, args.warmup)
                try:
                    for _ in range(args.rounds):
                        formation.append(bench.formation())
                        size = int(np.median(formation[0].sizes)) if formation[0].sizes else 300
                        raw.append(bench.raw(size))
                finally:
                    bench.close()
        finally:
            children.stop_all()
    a_arrived = [x for r in formation for x in r.first_ns]
    a_decoded = [x for r in formation for x in r.second_ns]
    b_raw = [x for r in raw for x in r.first_ns]
    b_json = [x for r in raw for x in r.second_ns]
    a_routed = [x for r in formation for x in r.routed_ns]
    b_routed = [x for r in raw for x in r.routed_ns]
    sizes = [x for r in formation for x in r.sizes]
    print(f"payload: {int(np.median(sizes)) if sizes else 0} B (median RobotState of the "
          f"leader; the raw payload is padded to it); router {endpoint}")
    print(f"{'one-way latency, µs':<34} {'n':>6} {'p50':>9} {'p99':>9} {'max':>9} "
          f"{'p50 x raw':>9} {'p99 x raw':>9}")
    base = _row("raw zenoh (baseline)", b_raw, None)
    _row("raw zenoh + json.loads", b_json, base)
    _row("formation: received, not decoded", a_arrived, base)
    main = _row("formation: decoded RobotState", a_decoded, base)
    p50, p99 = main[1] / base[1], main[2] / base[2]
    print(f"target (issue 7): p50 <= {TARGET_P50}x raw: {p50:.2f}x, "
          f"{_verdict(p50, TARGET_P50)}; p99 <= {TARGET_P99}x raw: {p99:.2f}x, "
          f"{_verdict(p99, TARGET_P99)}")
    print("split at the router's timestamp of each sample (same clock), µs:")
    print(f"{'':<34} {'n':>6} {'p50':>9} {'p99':>9} {'max':>9} {'p50 x raw':>9} {'p99 x raw':>9}")
    hop = _row("raw zenoh: stamp -> router", [p for p in b_routed if p is not None], None)
    _row("formation: stamp -> router", [p for p in a_routed if p is not None], hop)
    hop = _row("raw zenoh: router -> received", _minus(b_raw, b_routed), None)
    _row("formation: router -> received", _minus(a_arrived, a_routed), hop)
    return 0


def _minus(total_ns: list[int], part_ns: list[int | None]) -> list[int]:
    return [t - p for t, p in zip(total_ns, part_ns, strict=True) if p is not None]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--duration-s", type=float, default=20.0,
                        help="total time per case, split over the rounds (default 20)")
    parser.add_argument("--rate-hz", type=float, default=50.0,
                        help="robot control rate and raw publisher rate (default 50)")
    parser.add_argument("--rounds", type=int, default=2,
                        help="alternations of the two cases (default 2)")
    parser.add_argument("--warmup", type=int, default=5,
                        help="samples dropped at the start of every run (default 5)")
    hidden = argparse.SUPPRESS
    parser.add_argument("--role", choices=["bench", "receive", "publish"], default="bench",
                        help=hidden)
    parser.add_argument("--connect", help=hidden)
    parser.add_argument("--key", help=hidden)
    parser.add_argument("--mode", choices=["state", "raw"], help=hidden)
    parser.add_argument("--count", type=int, help=hidden)
    parser.add_argument("--size", type=int, help=hidden)
    parser.add_argument("--timeout-s", type=float, help=hidden)
    parser.add_argument("--out", type=Path, help=hidden)
    args = parser.parse_args()
    if args.role == "receive":
        return _receive(args.connect, args.key, args.mode, args.count, args.timeout_s, args.out)
    if args.role == "publish":
        return _publish(args.connect, args.key, args.rate_hz, args.count, args.size)
    if args.rounds < 1 or args.duration_s <= 0 or args.rate_hz <= 0:
        parser.error("--rounds, --duration-s and --rate-hz must be positive")
    return _main_bench(args)


if __name__ == "__main__":
    script_main(main)
