"""The capacity model's inputs, measured (issue 17): a robot state's size on the wire, the
CPU one router spends per message forwarded, and from them and the recorder's and a
robot's measured costs, the robots one host, one router and one recorder carry at 50 Hz
and what 1,000 robots need.

Run: ``python -m benchmarks.bench_wire [--burst 20000] [--paced 500]
[--recorder-msg-s 20000] [--robot-cpu-ms-s 28]``.

* **Size**: a leader's and a tracking follower's RobotState as robots encode them, and
  the key they go on.
* **On the wire**: a client puts ``--paced`` follower states at 1 kHz (each alone in its
  TCP segment, as a 50 Hz robot's are) through a ``formation router`` process to one
  client, then to three; the router's own sockets' TCP counters (``ss -ti``: ``bytes_received``,
  ``bytes_sent``, ``data_segs_in``) give the bytes per state into and out of the router:
  payload, key and zenoh's framing, keep-alives included. TCP/IP headers are not in
  them: ``IP_TCP_HEADER_B`` per segment is added for a network.
* **Forwarding**: the router's CPU time (``/proc/PID/task/*/schedstat``, its idle share
  taken off) per state, with one subscriber and with three (a robot's state goes to its
  follower, the recorder and the supervisor), gives its cost per state in and per
  delivery out, hence the robots one router core forwards. The paced cases are the
  model's (a robot's puts arrive one by one); ``--burst`` states put as fast as one
  Python client puts them (``CongestionControl.BLOCK``: none dropped) show what batching
  saves.
* **Recorder and robot**: not measured here (each has a benchmark of its own):
  ``--recorder-msg-s`` is ``bench_recorder``'s highest lossless rate, ``--robot-cpu-ms-s``
  a robot process's CPU per second at 50 Hz (``bench_realtime``, BENCHMARKS.md).
"""

from __future__ import annotations

import argparse
import contextlib
import math
import re
import select
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import zenoh

from benchmarks.bench_hosts import leader_state
from benchmarks.common import (
    die_with_parent,
    free_endpoint,
    paced_ticks,
    script_main,
)
from bus.keys import state_key
from bus.messages import make_state
from bus.session import client_config, open_session
from robots.decision import decide
from robots.fleet import build_fleet

__all__ = ["main"]

ROOT = Path(__file__).resolve().parents[1]
FLEET = "wire"
RATE_HZ = 50.0
"""A robot's state rate in the model."""
FAN_OUT = 3
"""Deliveries of one robot's state: its follower (a tree has about one per robot), the
recorder and the supervisor."""
IP_TCP_HEADER_B = 66
"""Ethernet (14) + IPv4 (20) + TCP with timestamps (32) bytes per segment on a network."""
UTILISATION = 0.7
"""Share of a resource the model plans to use: the rest is headroom for bursts."""
PACED_HZ = 1000.0
"""Fast enough for a short case, slow enough that each put leaves alone (its segments
count says so)."""
IDLE_S = 1.0
"""The router's own CPU while idle is measured this long and taken off the paced cases."""
ROUTER_READY_S = 20.0
DRAIN_TIMEOUT_S = 60.0
_COUNTER = re.compile(r"\b(bytes_sent|bytes_received|data_segs_in|data_segs_out):(\d+)")


def _follower_state() -> bytes:
    """A tracking follower's state, as a follower robot encodes it (its largest kind)."""
    from benchmarks.fleets import wedge_fleet

    specs = build_fleet(wedge_fleet(3, 1.0))
    follower = specs["r1"]
    assert follower.reference is not None
    lead = leader_state(1, time.time_ns())
    decision = decide(follower, tuple(follower.initial_pose.tolist()), 12.34,
                      reference=follower.reference, leader=lead.leader_sample(), predict=True)
    state = make_state("r1", 123456, time.time_ns(), 12.34, follower.initial_pose.tolist(),
                       decision)
    return state.model_dump_json().encode()


def _router_counters(port: int) -> dict[str, int]:
    """Sums of the TCP counters of the router's own sockets (local port ``port``)."""
    out = subprocess.run(["ss", "-tinH", "state", "established", f"( sport = :{port} )"],
                         capture_output=True, text=True, check=True).stdout
    totals = dict.fromkeys(("bytes_sent", "bytes_received", "data_segs_in", "data_segs_out"), 0)
    for name, value in _COUNTER.findall(out):
        totals[name] += int(value)
    return totals


def _cpu_s(pid: int) -> float:
    """CPU seconds ``pid`` has used, all its threads, to the nanosecond (schedstat): the
    ticks of /proc/PID/stat (10 ms) are too coarse for a router's microseconds."""
    total_ns = 0
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            total_ns += int((task / "schedstat").read_text().split()[0])
        except (OSError, ValueError, IndexError):  # a thread that just ended
            continue
    return total_ns / 1e9


@dataclass(frozen=True)
class _Case:
    """One case: ``states`` put (paced or as a burst) to ``subscribers`` sessions."""

    subscribers: int
    states: int
    rate: float
    """States per second through the router."""
    router_us: float
    """Router CPU per state (in once, out to every subscriber)."""
    in_b: float
    """Bytes into the router per state (TCP payload: zenoh frames)."""
    out_b: float
    """Bytes out of the router per state, to all subscribers."""
    segs_in: float


class _Bench:
    def __init__(self, endpoint: str, router_pid: int, payload: bytes) -> None:
        self.endpoint, self.router_pid, self.payload = endpoint, router_pid, payload
        self.port = int(endpoint.rpartition(":")[2])
        self.key = state_key(FLEET, "r1")

    def _run(self, subscribers: int, count: int, paced_hz: float | None
             ) -> tuple[float, float, dict[str, int], dict[str, int]]:
        """Put ``count`` states (paced, or as fast as possible) to ``subscribers`` sessions
        of a sink process; returns (seconds from first put to last delivery, router CPU
        seconds meanwhile, router counters before, after)."""
        sink = subprocess.Popen(
            [sys.executable, "-u", "-m", "benchmarks.bench_wire", "--role", "sink",
             "--connect", self.endpoint, "--count", str(count),
             "--subscribers", str(subscribers)],
            cwd=ROOT, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
            start_new_session=True, preexec_fn=die_with_parent)
        try:
            assert sink.stdout is not None and sink.stdin is not None
            if sink.stdout.readline().strip() != "ready":
                raise RuntimeError(f"the sink did not start (exit {sink.wait()})")
            with zenoh.open(client_config(self.endpoint)) as session:
                publisher = session.declare_publisher(
                    self.key, congestion_control=zenoh.CongestionControl.BLOCK)
                time.sleep(0.5)  # the subscriptions reach the router (milliseconds here)
                before, cpu0 = _router_counters(self.port), _cpu_s(self.router_pid)
                t0 = time.time_ns()
                if paced_hz is None:
                    for _ in range(count):
                        publisher.put(self.payload)
                else:
                    for _ in paced_ticks(t0, round(1e9 / paced_hz), count):
                        publisher.put(self.payload)
                readable, _, _ = select.select([sink.stdout], [], [], DRAIN_TIMEOUT_S)
                answer = sink.stdout.readline().split() if readable else []
                cpu = _cpu_s(self.router_pid) - cpu0
                after = _router_counters(self.port)
                publisher.undeclare()
            if answer[:1] != ["done"]:
                raise RuntimeError(f"the sink had not all {count} states after "
                                   f"{DRAIN_TIMEOUT_S:g} s")
        finally:
            if sink.stdin is not None:  # its sessions stay open until the counters are read
                sink.stdin.close()
            try:
                sink.wait(10)
            except subprocess.TimeoutExpired:
                sink.kill()
                sink.wait()
        return (int(answer[1]) - t0) / 1e9, cpu, before, after

    def idle_cpu_s_per_s(self) -> float:
        """The router's CPU per second with its clients connected and silent."""
        with zenoh.open(client_config(self.endpoint)), zenoh.open(client_config(self.endpoint)):
            cpu0, t0 = _cpu_s(self.router_pid), time.perf_counter()
            time.sleep(IDLE_S)  # the measurement window itself
            return (_cpu_s(self.router_pid) - cpu0) / (time.perf_counter() - t0)

    def case(self, subscribers: int, count: int, paced_hz: float | None,
             idle_cpu_s_per_s: float = 0.0) -> _Case:
        elapsed_s, cpu_s, before, after = self._run(subscribers, count, paced_hz)
        cpu_s = max(0.0, cpu_s - idle_cpu_s_per_s * elapsed_s)
        delta = {k: after[k] - before[k] for k in after}
        return _Case(subscribers, count, count / elapsed_s, cpu_s * 1e6 / count,
                     delta["bytes_received"] / count, delta["bytes_sent"] / count,
                     delta["data_segs_in"] / count)


def _sink(connect: str, count: int, subscribers: int) -> int:
    """Count the states each of ``subscribers`` sessions receives; print ``done LAST_NS``
    when every one has ``count``."""
    counts = [0] * subscribers
    lock = threading.Lock()
    done = threading.Event()
    last_ns = [0]

    def receiver(i: int) -> Callable[[zenoh.Sample], None]:
        def on_sample(_sample: zenoh.Sample) -> None:
            with lock:
                counts[i] += 1
                if counts[i] == count and all(c >= count for c in counts):
                    last_ns[0] = time.time_ns()
                    done.set()
        return on_sample

    with contextlib.ExitStack() as stack:
        for i in range(subscribers):
            session = stack.enter_context(zenoh.open(client_config(connect)))
            stack.enter_context(session.declare_subscriber(state_key(FLEET, "r1"), receiver(i)))
        print("ready", flush=True)
        if done.wait(DRAIN_TIMEOUT_S):
            print(f"done {last_ns[0]}", flush=True)
        sys.stdin.readline()  # until the benchmark has read the router's counters
    return 0


def _bench(args: argparse.Namespace) -> int:
    follower = _follower_state()
    leader = leader_state(1, time.time_ns()).model_dump_json().encode()
    key = state_key("fleet-name", "robot-id")
    with tempfile.TemporaryDirectory(prefix="bench-wire-") as tmp:
        endpoint = free_endpoint()
        router = subprocess.Popen(
            [sys.executable, "-u", "-m", "supervisor.cli", "router", "--listen", endpoint],
            cwd=ROOT, stdin=subprocess.DEVNULL, stdout=(Path(tmp) / "router.log").open("w"),
            stderr=subprocess.STDOUT, start_new_session=True, preexec_fn=die_with_parent)
        try:
            with open_session(client_config(endpoint)):  # waits for the router
                pass
            bench = _Bench(endpoint, router.pid, follower)
            idle = bench.idle_cpu_s_per_s()
            cases = [bench.case(n, args.paced, PACED_HZ, idle) for n in (1, FAN_OUT)]
            cases += [bench.case(n, args.burst, None) for n in (1, FAN_OUT)]
        finally:
            router.terminate()
            router.wait(10)
    _report(args, leader, follower, key, cases)
    return 0


def _split(one: _Case, many: _Case) -> tuple[float, float]:
    """Router CPU (µs) per state in and per delivery out, from one and ``FAN_OUT``
    subscribers."""
    per_delivery = max(0.0, (many.router_us - one.router_us) / (many.subscribers - 1))
    return max(0.0, one.router_us - per_delivery), per_delivery


def _report(args: argparse.Namespace, leader: bytes, follower: bytes, key: str,
            cases: list[_Case]) -> None:
    print(f"state size: leader {len(leader)} B, tracking follower {len(follower)} B (JSON); "
          f"key {len(key)} B ({key})")
    print("through one router (its TCP counters and CPU); paced: each state alone in its "
          f"segment, as a robot's at {RATE_HZ:g} Hz; burst: as fast as one Python client "
          "puts (BLOCK), batched")
    print(f"{'case':22} {'states':>7} {'states/s':>9} {'in B':>6} {'segs':>5} {'out B':>6} "
          f"{'router µs/state':>15}")
    for c in cases:
        kind = f"paced {PACED_HZ:g} Hz" if c.rate < 2 * PACED_HZ else "burst"
        print(f"{kind + f', {c.subscribers} sub':22} {c.states:7d} {c.rate:9,.0f} "
              f"{c.in_b:6.0f} {c.segs_in:5.2f} {c.out_b:6.0f} {c.router_us:15.1f}")
    paced_in, paced_out = _split(cases[0], cases[1])
    burst_in, burst_out = _split(cases[2], cases[3])
    print(f"on the wire per follower state: {cases[0].in_b:.0f} B into the router (zenoh "
          f"framing + key {cases[0].in_b - len(follower):.0f} B over the payload)")
    print(f"router CPU per state in + per delivery out: paced {paced_in:.1f} + "
          f"{paced_out:.1f} µs, burst {burst_in:.1f} + {burst_out:.1f} µs (the model takes "
          "the paced figures)")
    _model(args, cases[0], paced_in, paced_out, cases[3].router_us)


def _model(args: argparse.Namespace, wire: _Case, per_in_us: float, per_delivery_us: float,
           batched_us: float) -> None:
    """The capacity model's figures from the measured inputs (assumptions in the text);
    ``batched_us`` is the router's CPU per state fanned out in a burst (its best case)."""
    per_robot_us_s = RATE_HZ * (per_in_us + FAN_OUT * per_delivery_us)
    router_robots = UTILISATION * 1e6 / per_robot_us_s
    batched_robots = UTILISATION * 1e6 / (RATE_HZ * max(batched_us, 1e-3))
    recorder_robots = UTILISATION * args.recorder_msg_s / RATE_HZ
    cores = args.host_cores
    host_robots = UTILISATION * cores * 1000.0 / (args.robot_cpu_ms_s + per_robot_us_s / 1e3)
    net_b = wire.in_b + IP_TCP_HEADER_B  # one state alone in its segment (the worst case)
    robot_bps = RATE_HZ * net_b * 8
    print(f"model ({RATE_HZ:g} Hz, fan-out {FAN_OUT}, planned at {UTILISATION:.0%} of each "
          f"resource; recorder {args.recorder_msg_s:,.0f} msg/s and robot "
          f"{args.robot_cpu_ms_s:g} ms/s of CPU as given):")
    print(f"  per robot: {RATE_HZ * wire.in_b / 1e3:.1f} kB/s into its router "
          f"({RATE_HZ * wire.out_b * FAN_OUT / 1e3:.1f} kB/s out to {FAN_OUT}); on a network "
          f"{robot_bps / 1e3:.0f} kbit/s per link it crosses (headers added, one state a "
          "segment)")
    print(f"  one router core: {router_robots:,.0f} robots when every state arrives alone "
          f"({per_robot_us_s / 1e3:.2f} ms of router CPU per robot-second), up to "
          f"{batched_robots:,.0f} when they arrive batched")
    print(f"  one recorder: {recorder_robots:,.0f} robots")
    print(f"  one host of {cores} cores: {host_robots:,.0f} robots (robot processes and "
          "their router's share)")
    fleet = 1000
    hosts = math.ceil(fleet / host_robots)
    recorders = math.ceil(fleet / recorder_robots)
    # The supervisor's host takes every state in (the supervisor watches all of them, and
    # a single recorder would too): over the routers' links, where they come batched.
    states_s = fleet * RATE_HZ
    into_supervisor_mbps = states_s * net_b * 8 / 1e6
    print(f"  1,000 robots: {hosts} hosts of {cores} cores and {hosts} routers (one a host); "
          f"{states_s:,.0f} states/s to record, {recorders} recorders' worth: one a host "
          f"(record = \"per-host\") covers it, one for all does not; "
          f"{into_supervisor_mbps:.0f} Mbit/s into the supervisor's host, whose router "
          f"forwards them to the supervisor with {states_s * batched_us / 1e6:.2f} cores "
          f"batched (up to {states_s * (per_in_us + 2 * per_delivery_us) / 1e6:.2f} if each "
          "came alone)")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--burst", type=int, default=20000, help="states per forwarding case")
    parser.add_argument("--paced", type=int, default=2000, help="states per paced case")
    parser.add_argument("--recorder-msg-s", type=float, default=20000.0,
                        help="one recorder's lossless rate (bench_recorder)")
    parser.add_argument("--robot-cpu-ms-s", type=float, default=28.0,
                        help="a robot process's CPU per second at 50 Hz (bench_realtime)")
    parser.add_argument("--host-cores", type=int, default=2, help="cores of a host")
    parser.add_argument("--role", choices=("sink",), help=argparse.SUPPRESS)
    parser.add_argument("--connect", help=argparse.SUPPRESS)
    parser.add_argument("--count", type=int, help=argparse.SUPPRESS)
    parser.add_argument("--subscribers", type=int, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.role == "sink":
        return _sink(args.connect, args.count, args.subscribers)
    if min(args.burst, args.paced, args.host_cores) < 1 or min(
            args.recorder_msg_s, args.robot_cpu_ms_s) <= 0:
        parser.error("every figure must be above 0")
    return _bench(args)


if __name__ == "__main__":
    script_main(main)
