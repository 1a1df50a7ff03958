"""What zenoh itself does with a real-time fleet's traffic: the baseline of bench_realtime.

``run_raw_fleet(n, duration_s, ...)`` starts a ``formation router`` and, as separate
processes, one plain zenoh client per robot of ``wedge_fleet(n)`` and one subscriber to
every state (the recorder's share of the traffic). Each robot process does only what the
bus part of a robot's tick does: at the same rate and the same phase of the period as a
robot (``robots.fleet.tick_phases``) it takes what arrived from its leader's key out of a
ring channel and puts a payload of a robot state's size on its own key. There is no
control law, no plant and no message validation, so whatever the formation fleet costs
beyond this is the project's own.

Each process reports its own CPU (all its threads) between ``settle_s`` after the start
and ``end_margin_s`` before the end, and its late ticks, by the rule of bench_realtime (a
put more than ``late_fraction`` of a period after its tick is due).

Run one directly: ``python -m benchmarks.raw_fleet --robots 25 --duration-s 10``.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import zenoh

from benchmarks.common import die_with_parent, free_endpoint, kill_group, paced_ticks, script_main
from benchmarks.fleets import wedge_fleet
from bus.session import client_config, open_session
from robots.fleet import build_fleet, tick_phases

__all__ = ["RawFleet", "run_raw_fleet"]

ROOT = Path(__file__).resolve().parents[1]
KEY = "bench/raw/{}"
READY_TIMEOUT_S = 120.0


@dataclass(frozen=True)
class RawFleet:
    robots: int
    robot_cpu_s_per_s: float
    """CPU seconds per second of all robot processes together, in the window."""
    sink_cpu_s_per_s: float
    ticks: int
    late: int
    received: int
    """States the all-states subscriber got, of ``ticks``."""
    ready_s: float
    """From starting the first process to every one of them having its session open and
    declared (plain interpreters importing zenoh: the start-up baseline)."""


def _cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def _child_robot(args: argparse.Namespace) -> int:
    with open_session(client_config(args.connect)) as session:
        ring = None
        if args.leader:
            ring = session.declare_subscriber(KEY.format(args.leader),
                                              zenoh.handlers.RingChannel(32))
        pub = session.declare_publisher(KEY.format(args.id),
                                        congestion_control=zenoh.CongestionControl.DROP)
        print("ready", flush=True)
        start_ns = int(sys.stdin.readline())
        period_ns = round(1e9 / args.rate_hz)
        first_ns = start_ns + round(args.phase * period_ns)
        ticks = int(args.duration_s * args.rate_hz) + 1
        window = (start_ns + round(args.settle_s * 1e9),
                  start_ns + round((args.duration_s - args.end_margin_s) * 1e9))
        payload = b"x" * args.size
        cpu_from: float | None = None
        cpu_to: float | None = None
        late = got = 0
        for _, due_ns, woke_ns in paced_ticks(first_ns, period_ns, ticks):
            if cpu_from is None and woke_ns >= window[0]:
                cpu_from = _cpu_s()
            if cpu_to is None and woke_ns >= window[1]:
                cpu_to = _cpu_s()
            if ring is not None:
                while ring.try_recv() is not None:
                    got += 1
            pub.put(payload)
            if time.time_ns() - due_ns > args.late_fraction * period_ns:
                late += 1
        if cpu_from is None or cpu_to is None:
            raise RuntimeError("the run ended before its CPU window did")
        window_s = (window[1] - window[0]) / 1e9
        print(json.dumps({"cpu_s_per_s": (cpu_to - cpu_from) / window_s,
                          "ticks": ticks, "late": late, "got": got}), flush=True)
    return 0


def _child_sink(args: argparse.Namespace) -> int:
    count = [0]
    lock = threading.Lock()

    def on_sample(_sample: zenoh.Sample) -> None:
        with lock:
            count[0] += 1

    with open_session(client_config(args.connect)) as session:
        session.declare_subscriber(KEY.format("*"), on_sample)
        print("ready", flush=True)
        start_ns = int(sys.stdin.readline())
        window = (start_ns + round(args.settle_s * 1e9),
                  start_ns + round((args.duration_s - args.end_margin_s) * 1e9))
        time.sleep(max(0.0, (window[0] - time.time_ns()) / 1e9))
        c0 = _cpu_s()
        time.sleep(max(0.0, (window[1] - time.time_ns()) / 1e9))
        c1 = _cpu_s()
        sys.stdin.readline()  # the parent's word that every robot has reported
        with lock:
            received = count[0]
        print(json.dumps({"cpu_s_per_s": (c1 - c0) / ((window[1] - window[0]) / 1e9),
                          "received": received}), flush=True)
    return 0


def _spawn(args: list[str]) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-u", *args], cwd=ROOT, stdin=subprocess.PIPE,
        stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
        start_new_session=True, preexec_fn=die_with_parent,
    )


def _read_line(proc: subprocess.Popen[str], what: str) -> str:
    assert proc.stdout is not None
    line = proc.stdout.readline()
    if not line:
        raise RuntimeError(f"raw fleet: {what} exited before answering (code {proc.wait()})")
    return line


def run_raw_fleet(robots: int, duration_s: float, *, rate_hz: float, size: int,
                  late_fraction: float, settle_s: float, end_margin_s: float) -> RawFleet:
    """Run the raw fleet described in the module docstring and collect its reports."""
    endpoint = free_endpoint()
    specs = build_fleet(wedge_fleet(robots, duration_s))
    phases = tick_phases(specs)
    common = ["--connect", endpoint, "--duration-s", str(duration_s), "--settle-s",
              str(settle_s), "--end-margin-s", str(end_margin_s)]
    router = subprocess.Popen(
        [sys.executable, "-m", "supervisor.cli", "router", "--listen", endpoint], cwd=ROOT,
        stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        start_new_session=True, preexec_fn=die_with_parent,
    )
    children: list[subprocess.Popen[str]] = []
    t0 = time.monotonic()
    try:
        children.append(_spawn(["-m", "benchmarks.raw_fleet", "sink", *common]))
        for rid, spec in specs.items():
            children.append(_spawn([
                "-m", "benchmarks.raw_fleet", "robot", *common, "--id", rid,
                "--leader", spec.leader_id or "", "--phase", repr(phases[rid]),
                "--rate-hz", str(rate_hz), "--size", str(size),
                "--late-fraction", str(late_fraction),
            ]))
        deadline = time.monotonic() + READY_TIMEOUT_S
        for proc in children:  # "ready" once each session is open and declared
            if _read_line(proc, "a raw process").strip() != "ready":
                raise RuntimeError("raw fleet: a process did not report ready")
            if time.monotonic() > deadline:
                raise RuntimeError(f"raw fleet: not ready after {READY_TIMEOUT_S:g} s")
        ready_s = time.monotonic() - t0
        start_ns = time.time_ns() + 500_000_000
        for proc in children:
            assert proc.stdin is not None
            proc.stdin.write(f"{start_ns}\n")
            proc.stdin.flush()
        sink, robot_procs = children[0], children[1:]
        bots = [json.loads(_read_line(proc, "a raw robot")) for proc in robot_procs]
        assert sink.stdin is not None
        sink.stdin.write("done\n")
        sink.stdin.flush()
        sunk = json.loads(_read_line(sink, "the raw sink"))
        for proc in children:
            proc.wait(timeout=30)
    finally:
        everyone: list[subprocess.Popen[Any]] = [*children, router]
        for child in everyone:
            if child.poll() is None:
                kill_group(child.pid, signal.SIGKILL)
                child.wait()
    return RawFleet(
        robots=robots,
        robot_cpu_s_per_s=sum(r["cpu_s_per_s"] for r in bots),
        sink_cpu_s_per_s=sunk["cpu_s_per_s"],
        ticks=sum(r["ticks"] for r in bots), late=sum(r["late"] for r in bots),
        received=sunk["received"], ready_s=ready_s,
    )


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="role")
    for role in ("robot", "sink"):
        p = sub.add_parser(role)
        p.add_argument("--connect", required=True)
        p.add_argument("--duration-s", type=float, required=True)
        p.add_argument("--settle-s", type=float, default=1.0)
        p.add_argument("--end-margin-s", type=float, default=0.5)
        if role == "robot":
            p.add_argument("--id", required=True)
            p.add_argument("--leader", default="")
            p.add_argument("--phase", type=float, default=0.0)
            p.add_argument("--rate-hz", type=float, default=50.0)
            p.add_argument("--size", type=int, default=400)
            p.add_argument("--late-fraction", type=float, default=0.25)
    parser.add_argument("--robots", type=int, default=10)
    parser.add_argument("--duration-s", type=float, default=10.0)
    args = parser.parse_args()
    if args.role == "robot":
        return _child_robot(args)
    if args.role == "sink":
        return _child_sink(args)
    r = run_raw_fleet(args.robots, args.duration_s, rate_hz=50.0, size=400,
                      late_fraction=0.25, settle_s=1.0, end_margin_s=0.5)
    print(f"raw zenoh, {r.robots} robots on {os.cpu_count()} cores: "
          f"{1000 * r.robot_cpu_s_per_s / r.robots:.1f} ms/s per robot, "
          f"{100 * r.late / r.ticks:.2f} % late, sink got {r.received}/{r.ticks}, "
          f"sink CPU {r.sink_cpu_s_per_s:.3f} s/s, all ready after {r.ready_s:.2f} s")
    return 0


if __name__ == "__main__":
    script_main(main)
