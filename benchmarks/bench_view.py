"""What watching a fleet in Foxglove costs it: ``formation run --foxglove`` at 10 robots.

Run: ``python -m benchmarks.bench_view [--robots 10] [--duration-s 10]``.

Four runs of the same real-time wedge (``benchmarks.fleets.wedge_fleet_toml``), one
after the other on free loopback ports:

* ``no view``: ``formation run`` alone, the baseline of this run;
* ``view``: with ``--foxglove``, no client connected (the view receives and drops);
* ``client``: a WebSocket client subscribed to every channel, reading all of it (the
  view converts every state to a transform, a scene update and a latency);
* ``stuck``: the same client, but one that never reads after subscribing.

For each: robot CPU (s per s, from /proc, 1 s after the start to 0.5 s before the end),
its ratio to the baseline's, the share of late states (stamped more than a quarter
period after the tick's deadline, as ``bench_realtime`` counts) beside the baseline's,
states recorded, the view's own CPU (s per s, and µs per sample it received), and the
messages the client got.
"""

from __future__ import annotations

import argparse
import json
import re
import socket
import tempfile
import threading
from dataclasses import dataclass
from pathlib import Path

from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

from benchmarks.common import CpuSamples, free_endpoint, run_formation, script_main
from benchmarks.fleets import wedge_fleet, wedge_fleet_toml
from bus.keys import parse_key
from bus.messages import StartMessage, decode
from bus.recording import LogReader
from robots.fleet import build_fleet, tick_phases

__all__ = ["main"]

RATE_HZ = 50.0
LATE_FRACTION = 0.25
SETTLE_S = 1.0
END_MARGIN_S = 0.5
CASES = ("no view", "view", "client", "stuck")
_SERVED = re.compile(r"served (\d+) messages from (\d+) samples \((\d+) dropped behind")


class _Client:
    """A Foxglove WebSocket client on its own thread: connects once the view is up,
    subscribes to every channel advertised, then reads all (or, ``stuck``, nothing)."""

    def __init__(self, port: int, stuck: bool) -> None:
        self.port = port
        self.stuck = stuck
        self.received = 0
        self.stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self.stop.is_set():
            try:
                ws = connect(f"ws://127.0.0.1:{self.port}",
                             subprotocols=["foxglove.sdk.v1"],  # type: ignore[list-item]
                             max_size=None, open_timeout=2).__enter__()
                break
            except OSError:
                self.stop.wait(0.1)  # the view is not up yet
        else:
            return
        if self.stuck:
            ws.socket.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        subscribed: set[int] = set()
        try:
            while not self.stop.is_set():
                try:
                    frame = ws.recv(timeout=0.5)
                except TimeoutError:
                    continue
                if isinstance(frame, str):
                    msg = json.loads(frame)
                    if msg["op"] == "advertise":
                        new = [c["id"] for c in msg["channels"] if c["id"] not in subscribed]
                        subscribed.update(new)
                        ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                            {"id": c, "channelId": c} for c in new]}))
                        if self.stuck and len(subscribed) > 4:
                            self.stop.wait()  # subscribed to the fleet: read no more
                else:
                    self.received += 1
        except ConnectionClosed:
            pass
        finally:
            ws.close()

    def close(self) -> int:
        self.stop.set()
        self._thread.join(10.0)
        return self.received


@dataclass(frozen=True)
class _Case:
    robot_cpu: float
    late: int
    states: int
    view_cpu: float
    view_total_cpu_s: float
    """The view's CPU over the whole run, start-up included (its last /proc sample, up to
    a quarter second before it exited)."""
    samples: int
    dropped: int
    client_messages: int | None


def _late_states(record: Path, robots: int, duration_s: float) -> tuple[int, int, int]:
    """(states recorded, late ones, start instant ns) of a run of ``wedge_fleet``."""
    period_ns = round(1e9 / RATE_HZ)
    offset_ns = {rid: round(phase * period_ns) for rid, phase in
                 tick_phases(build_fleet(wedge_fleet(robots, duration_s, path="line"))).items()}
    start: StartMessage | None = None
    stamps: list[tuple[int, int]] = []
    for msg in LogReader(record).messages():
        info = parse_key(msg.topic)
        if info is not None and info.kind == "start":
            start = decode(StartMessage, msg.data)
        elif info is not None and info.kind == "state" and info.name in offset_ns:
            tick = round(float(json.loads(msg.data)["sim_time_s"]) * RATE_HZ)
            stamps.append((msg.publish_time_ns - offset_ns[info.name], tick))
    if start is None:
        raise RuntimeError(f"{record}: no StartMessage")
    late = sum(1 for stamp, k in stamps
               if stamp - (start.start_ns + k * period_ns) > LATE_FRACTION * period_ns)
    return len(stamps), late, start.start_ns


def _case(name: str, robots: int, duration_s: float, tmp: Path, timeout_s: float) -> _Case:
    scenario = tmp / f"{name.replace(' ', '-')}.toml"
    scenario.write_text(wedge_fleet_toml(robots, duration_s, path="line"))
    record = tmp / f"{name.replace(' ', '-')}.mcap"
    port = int(free_endpoint().rsplit(":", 1)[1])
    args = [str(scenario), "--record", str(record), "--quiet"]
    if name != "no view":
        args += ["--foxglove", f"127.0.0.1:{port}"]
    client = _Client(port, stuck=name == "stuck") if name in ("client", "stuck") else None
    cpu = CpuSamples()
    try:
        result = run_formation(args, endpoint=free_endpoint(), log=tmp / f"{name}.out",
                               timeout_s=timeout_s, poll=cpu, poll_s=0.25)
    finally:
        received = None if client is None else client.close()
    if result.returncode != 0:
        raise RuntimeError(f"{name}: formation run exited {result.returncode}:\n"
                           + result.output[-2000:])
    states, late, start_ns = _late_states(record, robots, duration_s)
    wall_s, by_role = cpu.window(start_ns + round(SETTLE_S * 1e9),
                                 start_ns + round((duration_s - END_MARGIN_S) * 1e9))
    samples = dropped = 0
    view_log = record.with_name(f"{record.stem}.view.log")
    if view_log.exists() and (m := _SERVED.search(view_log.read_text(errors="replace"))):
        samples, dropped = int(m.group(2)), int(m.group(3))
    view_pids = [pid for pid, role in cpu.roles.items() if role == "view"]
    view_total = sum(max((snap.get(pid, 0.0) for snap in cpu.snapshots), default=0.0)
                     for pid in view_pids)
    return _Case(robot_cpu=by_role.get("robot", 0.0) / wall_s, late=late, states=states,
                 view_cpu=by_role.get("view", 0.0) / wall_s, view_total_cpu_s=view_total,
                 samples=samples,
                 dropped=dropped, client_messages=received)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--robots", type=int, default=10, help="fleet size (default 10)")
    parser.add_argument("--duration-s", type=float, default=10.0,
                        help="length of each run (default 10)")
    parser.add_argument("--timeout-s", type=float, default=120.0,
                        help="longest a single run may take (default 120)")
    args = parser.parse_args()
    if args.duration_s <= SETTLE_S + END_MARGIN_S:
        parser.error(f"--duration-s: expected more than {SETTLE_S + END_MARGIN_S:g}")
    n = args.robots
    print(f"{n} robots at {RATE_HZ:g} Hz, {args.duration_s:g} s runs; late = stamped > "
          f"{LATE_FRACTION * 1000 / RATE_HZ:g} ms after the deadline; CPU from {SETTLE_S:g} s "
          f"after the start to {END_MARGIN_S:g} s before the end")
    print(f"{'case':<8} {'robot CPU s/s':>13} {'x no view':>9} {'late %':>7} {'no view %':>9} "
          f"{'states':>11} {'view CPU s/s':>12} {'µs/sample':>9} {'view run CPU s':>14} "
          f"{'client msgs':>11} {'µs/msg':>7}")
    expected = n * (round(args.duration_s * RATE_HZ) + 1)
    base: _Case | None = None
    with tempfile.TemporaryDirectory(prefix="bench-view-") as tmp:
        for name in CASES:
            try:
                c = _case(name, n, args.duration_s, Path(tmp), args.timeout_s)
            except RuntimeError as exc:
                print(f"{name:<8} FAILED: {exc}", flush=True)
                continue
            base = base if base is not None else c
            # Steady state: the view's CPU per second over the samples it got per second.
            per_sample = 1e6 * c.view_cpu * args.duration_s / c.samples if c.samples else 0.0
            per_message = (1e6 * c.view_cpu * args.duration_s / c.client_messages
                           if c.client_messages else 0.0)
            print(f"{name:<8} {c.robot_cpu:>13.3f} {c.robot_cpu / base.robot_cpu:>9.2f} "
                  f"{100 * c.late / max(1, c.states):>7.2f} "
                  f"{100 * base.late / max(1, base.states):>9.2f} "
                  f"{f'{c.states}/{expected}':>11} {c.view_cpu:>12.3f} {per_sample:>9.1f} "
                  f"{c.view_total_cpu_s:>14.2f} "
                  f"{'-' if c.client_messages is None else c.client_messages:>11} "
                  f"{per_message:>7.1f}", flush=True)
            if c.dropped:
                print(f"  the view fell behind and dropped {c.dropped} samples", flush=True)
    print("µs/sample: the view's CPU per second over the samples it received per second "
          "(the fleet's whole traffic); µs/msg: the same over the messages the client got; "
          "view run CPU s: the whole run, start-up included")
    return 0


if __name__ == "__main__":
    script_main(main)
