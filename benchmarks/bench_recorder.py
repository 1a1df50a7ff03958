"""Recorder throughput: robot states per second that ``formation record`` writes to MCAP
with none lost, beside a plain zenoh subscriber that only counts them.

Run: ``python -m benchmarks.bench_recorder [--rates 10000,20000,30000,40000]
[--duration-s 10] [--robots 20] [--publishers 2]``.

Everything goes through one router process (``formation router``) on a free loopback
port. For every rate of the ramp, two cases run back to back, each with a fresh sink:

* ``recorder``: a real ``formation record OUT --fleet bench`` process. Once its
  liveliness token is up, ``--publishers`` processes of ours put pre-encoded, valid
  RobotState JSON (a follower's state, about 615 B) on ``--robots`` state keys, ``seq``
  counting up per key, paced to the rate in total, with ``CongestionControl.BLOCK`` so
  that no publisher drops a sample. Then the recorder is given time to drain its queue
  (until it, the router and the publishers all fall idle; the publishers keep their
  sessions open until then, as closing one drops the puts it still has queued), stopped
  with SIGINT, and its file read back with the official reader
  (``mcap.reader.make_reader``): messages per key against those sent, and breaks in
  each key's ``sequence``.
* ``zenoh`` (the baseline): the same publishers into a subscriber process that only
  takes each payload's bytes and counts it per key: what a Python zenoh client receives
  through the same router.

Figures per case: publish rate achieved, received, lost (sent minus received), lag (last
put to all falling idle: a sink that keeps up drains at once), the sink's CPU share
while publishing and its CPU per message (from /proc, the drain included), and the
sink's peak RSS. Ratios are recorder over baseline. The highest rate of the ramp with
nothing lost and a lag under ``LAG_OK_S`` is the recorder's lossless rate.
Target (issue 7): >= 20,000 msg/s sustained, none lost.
"""

from __future__ import annotations

import argparse
import contextlib
import itertools
import json
import os
import select
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import zenoh
from mcap.reader import make_reader

from benchmarks.common import CLOCK_TICK_S, die_with_parent, free_endpoint, kill_group, script_main
from bus.keys import alive_key, alive_pattern, fleet_pattern, state_key
from bus.messages import (
    ErrorState,
    LeaderStamp,
    Pose2D,
    ReferenceState,
    RobotState,
    Twist2D,
    WheelSpeeds,
    decode,
)
from bus.recording import LogWriter, message_type_for_topic
from bus.session import ShutdownFlag, client_config, open_session

__all__ = ["main"]

ROOT = Path(__file__).resolve().parents[1]
FLEET = "bench"
TARGET_RATE = 20_000.0
READY_TIMEOUT_S = 20.0
"""Longest wait for a sink's liveliness token or a publisher's ``ready``."""
GO_LEAD_S = 0.2
"""Publishers start this long after they are told to, all at the same instant."""
SAMPLE_S = 0.1
"""How often the sink's CPU and RSS are read from /proc."""
IDLE_WINDOW_S = 0.3
IDLE_SHARE = 0.1
"""The sink has drained when it used less than this share of a core over the window."""
LAG_TIMEOUT_S = 30.0
"""Longest wait for the sink to fall idle after the last put."""
LAG_OK_S = 1.0
"""A sink that falls idle within this long after the last put kept up with the rate."""
STOP_GRACE_S = 20.0
"""How long a sink gets to finish after SIGINT (the recorder writes its summary)."""
WRITE_PATH_MESSAGES = 50_000
"""Messages of the in-process timing of the recorder's write path."""
_PAGE_B = os.sysconf("SC_PAGE_SIZE")


# -- child processes ----------------------------------------------------------------------


@dataclass
class _Children:
    """Every process this script started, each the leader of its own process group."""

    logs: Path
    procs: list[subprocess.Popen[str]] = field(default_factory=list)

    def spawn(self, name: str, args: list[str], *, pipes: bool = False
              ) -> subprocess.Popen[str]:
        log = (self.logs / f"{name}.log").open("w")
        proc = subprocess.Popen(
            [sys.executable, "-u", *args], cwd=ROOT,
            stdin=subprocess.PIPE if pipes else subprocess.DEVNULL,
            stdout=subprocess.PIPE if pipes else log, stderr=log, text=True,
            start_new_session=True, preexec_fn=die_with_parent,
        )
        log.close()
        self.procs.append(proc)
        return proc

    def stop(self, proc: subprocess.Popen[str], sig: signal.Signals = signal.SIGTERM) -> None:
        if proc.poll() is None:
            kill_group(proc.pid, sig)
            with contextlib.suppress(subprocess.TimeoutExpired):
                proc.wait(STOP_GRACE_S)
        kill_group(proc.pid, signal.SIGKILL)
        proc.wait()
        for pipe in (proc.stdin, proc.stdout):
            if pipe is not None:
                with contextlib.suppress(OSError):
                    pipe.close()

    def stop_all(self) -> None:
        for proc in reversed(self.procs):
            self.stop(proc)

    def tail(self, name: str) -> str:
        try:
            return (self.logs / f"{name}.log").read_text(errors="replace")[-2000:]
        except OSError:
            return ""


def _wait_line(proc: subprocess.Popen[str], word: str, timeout_s: float,
               between: Callable[[], None] | None = None) -> None:
    """Wait for the child to print the line ``word`` on its stdout; ``between()`` is called
    every ``SAMPLE_S`` meanwhile."""
    assert proc.stdout is not None
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        readable, _, _ = select.select([proc.stdout], [], [], SAMPLE_S)
        if between is not None:
            between()
        if readable:
            line = proc.stdout.readline()
            if line.strip() == word:
                return
            if not line:
                break
        elif proc.poll() is not None:
            break
    raise RuntimeError(f"publisher did not say {word!r} within {timeout_s:.0f} s "
                       f"(exit {proc.poll()})")


def _host_busy() -> tuple[int, int]:
    """(busy, total) jiffies of all cores so far, from /proc/stat."""
    # user nice system idle iowait irq softirq steal; guest time is already within user.
    values = [int(v) for v in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:9]]
    idle = values[3] + (values[4] if len(values) > 4 else 0)  # idle + iowait
    return sum(values) - idle, sum(values)


def _cpu_rss(pid: int) -> tuple[float, int] | None:
    """(CPU seconds so far, resident bytes) of ``pid``, or None once it is gone."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = stat.rpartition(")")[2].split()
    return (int(fields[11]) + int(fields[12])) * CLOCK_TICK_S, int(fields[21]) * _PAGE_B


# -- the publishers and the counting subscriber (run in their own processes) -------------


def robot_ids(count: int) -> list[str]:
    return [f"r{k}" for k in range(count)]


def state_template(robot_id: str) -> bytes:
    """A follower's RobotState as JSON with ``%d`` in place of its ``seq`` and ``stamp_ns``."""
    state = RobotState(
        robot_id=robot_id, seq=0, stamp_ns=0, sim_time_s=123.46, mode="tracking",
        pose=Pose2D(x_m=1.2345678901234567, y_m=-0.9876543210123456,
                    theta_rad=0.7853981633974483),
        twist=Twist2D(v_mps=0.05123456789012345, omega_rad_s=0.025678901234567),
        wheels=WheelSpeeds(left_rad_s=1.2345678901234567, right_rad_s=1.3456789012345678),
        leader=LeaderStamp(id="r0", seq=6172, stamp_ns=1_765_000_000_123_456_789),
        reference=ReferenceState(l_m=0.3, phi_rad=2.443460952792061, dl_mps=0.0,
                                 dphi_rad_s=0.0),
        error=ErrorState(ex_m=0.0012345678901234, ey_m=-0.0009876543210987,
                         etheta_rad=0.012345678901234),
    )
    text = state.model_dump_json().replace('"seq":0,"stamp_ns":0,', '"seq":%d,"stamp_ns":%d,', 1)
    template = text.encode()
    probe = decode(RobotState, template % (7, 1_765_000_000_000_000_000))
    if probe.seq != 7 or probe.robot_id != robot_id:
        raise RuntimeError(f"state template does not carry seq as expected: {text}")
    return template


def _publish(connect: str, ids: list[str], rate_hz: float, duration_s: float, out: Path) -> int:
    """Put ``rate_hz * duration_s`` states round-robin on the keys of ``ids``, paced to
    ``rate_hz``, starting at the instant read from stdin (``go START_NS``)."""
    templates = [state_template(rid) for rid in ids]
    total = round(rate_hz * duration_s)
    pause = threading.Event()
    with open_session(client_config(connect)) as session:
        publishers = [session.declare_publisher(state_key(FLEET, rid),
                                                congestion_control=zenoh.CongestionControl.BLOCK)
                      for rid in ids]
        deadline = time.monotonic() + READY_TIMEOUT_S
        # Each key's subscriber must be known here first, or the first puts go nowhere.
        while not all(getattr(p.matching_status, "matching", p.matching_status)
                      for p in publishers):
            if time.monotonic() > deadline:
                raise RuntimeError(f"no subscriber matched after {READY_TIMEOUT_S:.0f} s")
            pause.wait(0.01)
        print("ready", flush=True)
        words = sys.stdin.readline().split()
        if len(words) != 2 or words[0] != "go":
            return 1
        start_ns = int(words[1])
        period_ns = 1e9 / rate_hz
        keys = len(publishers)
        first_ns = last_ns = 0
        k = 0
        while k < total:
            now = time.time_ns()
            due = min(total, int((now - start_ns) / period_ns) + 1) if now >= start_ns else 0
            if due <= k:
                pause.wait(max(0.0002, min(0.002, (start_ns + k * period_ns - now) / 1e9)))
                continue
            if k == 0:
                first_ns = now
            while k < due:
                i = k % keys
                publishers[i].put(templates[i] % (k // keys, time.time_ns()))
                k += 1
            last_ns = time.time_ns()
        sent = {state_key(FLEET, rid): total // keys + (1 if i < total % keys else 0)
                for i, rid in enumerate(ids)}
        out.write_text(json.dumps({"sent": sent, "first_ns": first_ns, "last_ns": last_ns}))
        # Puts still queued here would be dropped by closing the session: stay until the
        # bench has seen the sink drain and closes our stdin.
        print("done", flush=True)
        sys.stdin.readline()
        for p in publishers:
            p.undeclare()
    return 0


def _count(connect: str, out: Path) -> int:
    """Count every sample of the fleet per key until SIGINT/SIGTERM."""
    shutdown = ShutdownFlag()
    counts: dict[str, int] = {}

    def on_sample(sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        sample.payload.to_bytes()  # as the recorder does
        counts[key] = counts.get(key, 0) + 1

    with open_session(client_config(connect), shutdown) as session:
        subscriber = session.declare_subscriber(fleet_pattern(FLEET), on_sample)
        token = session.liveliness().declare_token(alive_key(FLEET, "counter", "counter"))
        while not shutdown.wait(1.0):
            pass
        token.undeclare()
        subscriber.undeclare()
    out.write_text(json.dumps(counts))
    return 0


# -- one case ------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Case:
    sink: str
    rate_hz: float
    sent: int
    publish_rate: float
    received: int
    lost: int
    gaps: int
    """Breaks in the sequence of the keys, summed (a run of lost messages is one)."""
    lag_s: float | None
    """Last put to the sink falling idle; None if it did not within ``LAG_TIMEOUT_S``."""
    cpu_share: float
    """Sink CPU per wall second while the publishers ran (1.0 = one core)."""
    cpu_us_per_msg: float
    rss_max_b: int
    problem: str | None = None
    host_share: float = 0.0
    """Share of all the machine's cores busy while the publishers ran (every process)."""

    @property
    def kept_up(self) -> bool:
        return self.lost == 0 and self.lag_s is not None and self.lag_s <= LAG_OK_S


def _recorded(path: Path) -> tuple[dict[str, list[int]], str | None]:
    """Sequence numbers per topic in the file, read with the official MCAP reader."""
    seqs: dict[str, list[int]] = {}
    try:
        with path.open("rb") as f:
            for _schema, channel, message in make_reader(f).iter_messages(log_time_order=False):
                seqs.setdefault(channel.topic, []).append(message.sequence)
    except Exception as exc:  # a file without summary, or none at all: report it
        return seqs, f"{type(exc).__name__}: {exc}"
    return seqs, None


def _gaps(seqs: list[int], sent: int) -> int:
    """Runs of sequence numbers in ``range(sent)`` missing from ``seqs``."""
    ordered = sorted(set(seqs))
    if not ordered:
        return 1 if sent else 0
    head = 1 if ordered[0] != 0 else 0
    tail = 1 if ordered[-1] < sent - 1 else 0
    return head + tail + sum(1 for a, b in itertools.pairwise(ordered) if b != a + 1)


class _Bench:
    def __init__(self, children: _Children, session: zenoh.Session, endpoint: str,
                 router_pid: int, args: argparse.Namespace) -> None:
        self.children = children
        self.router_pid = router_pid
        self.endpoint = endpoint
        self.robots: int = args.robots
        self.publishers: int = args.publishers
        self.duration_s: float = args.duration_s
        self.runs = 0
        self._alive: dict[str, threading.Event] = {
            alive_key(FLEET, "recorder", "recorder"): threading.Event(),
            alive_key(FLEET, "counter", "counter"): threading.Event(),
        }
        self._token_subscriber = session.liveliness().declare_subscriber(
            alive_pattern(FLEET), self._on_alive, history=True)

    def _on_alive(self, sample: zenoh.Sample) -> None:
        event = self._alive.get(str(sample.key_expr))
        if event is not None:
            if sample.kind == zenoh.SampleKind.PUT:
                event.set()
            else:
                event.clear()

    def close(self) -> None:
        self._token_subscriber.undeclare()

    def _spawn_sink(self, sink: str, out: Path) -> subprocess.Popen[str]:
        if sink == "recorder":
            token = alive_key(FLEET, "recorder", "recorder")
            args = ["-m", "supervisor.cli", "record", str(out), "--fleet", FLEET,
                    "--connect", self.endpoint]
        else:
            token = alive_key(FLEET, "counter", "counter")
            args = ["-m", "benchmarks.bench_recorder", "--role", "count",
                    "--connect", self.endpoint, "--out", str(out)]
        name = f"{sink}-{self.runs}"
        proc = self.children.spawn(name, args)
        if not self._alive[token].wait(READY_TIMEOUT_S):
            raise RuntimeError(f"{sink} not alive after {READY_TIMEOUT_S:.0f} s:\n"
                               f"{self.children.tail(name)}")
        return proc

    def _spawn_publishers(self, rate_hz: float) -> list[tuple[subprocess.Popen[str], Path]]:
        ids = robot_ids(self.robots)
        started = []
        for p in range(self.publishers):
            mine = ids[p::self.publishers]
            out = self.children.logs / f"publisher-{self.runs}-{p}.json"
            proc = self.children.spawn(
                f"publisher-{self.runs}-{p}",
                ["-m", "benchmarks.bench_recorder", "--role", "publish",
                 "--connect", self.endpoint, "--ids", ",".join(mine),
                 "--rates", str(rate_hz * len(mine) / len(ids)),
                 "--duration-s", str(self.duration_s), "--out", str(out)],
                pipes=True)
            started.append((proc, out))
        for proc, _ in started:
            _wait_line(proc, "ready", READY_TIMEOUT_S)
        return started

    def case(self, sink: str, rate_hz: float) -> _Case:
        self.runs += 1
        out = self.children.logs / f"{sink}-{self.runs}.{'mcap' if sink == 'recorder' else 'json'}"
        proc = self._spawn_sink(sink, out)
        samples: list[tuple[int, float, int]] = []  # (wall ns, CPU s, RSS B) of the sink

        def sample() -> None:
            now = _cpu_rss(proc.pid)
            if now is not None:
                samples.append((time.time_ns(), *now))

        try:
            publishers = self._spawn_publishers(rate_hz)
            try:
                sample()
                host0 = _host_busy()
                go_ns = time.time_ns() + round(GO_LEAD_S * 1e9)
                for p, _ in publishers:
                    assert p.stdin is not None
                    p.stdin.write(f"go {go_ns}\n")
                    p.stdin.flush()
                t_end = time.monotonic() + GO_LEAD_S + self.duration_s + READY_TIMEOUT_S
                for p, _ in publishers:
                    _wait_line(p, "done", max(0.0, t_end - time.monotonic()), sample)
                sample()
                host1 = _host_busy()
                published_index = len(samples) - 1
                results = [json.loads(path.read_text()) for _, path in publishers]
                last_put_ns = max(r["last_ns"] for r in results)
                idle_ns = self._wait_idle(
                    sample, [proc.pid, self.router_pid, *(p.pid for p, _ in publishers)],
                    last_put_ns)
            finally:
                for p, _ in publishers:
                    self.children.stop(p)
        finally:
            self.children.stop(proc, signal.SIGINT)
        if proc.returncode != 0:
            raise RuntimeError(f"{sink} exited {proc.returncode}:\n"
                               f"{self.children.tail(f'{sink}-{self.runs}')}")
        sent = {k: v for r in results for k, v in r["sent"].items()}
        first_ns = min(r["first_ns"] for r in results)
        problem = None
        if sink == "recorder":
            seqs, problem = _recorded(out)
            received_per_key = {k: len(set(v)) for k, v in seqs.items()}
            gaps = sum(_gaps(seqs.get(k, []), n) for k, n in sent.items())
            out.unlink(missing_ok=True)
            if gaps and problem is None:
                problem = self._diagnose(seqs, sent, rate_hz)
        else:
            received_per_key = json.loads(out.read_text())
            gaps = 0
        received = sum(received_per_key.get(k, 0) for k in sent)
        total_sent = sum(sent.values())
        t_go, cpu_go, _ = samples[0]
        t_pub, cpu_pub, _ = samples[published_index]
        end = next((s for s in samples if s[0] >= idle_ns), samples[-1])
        span_s = (last_put_ns - first_ns) / 1e9
        return _Case(
            sink=sink, rate_hz=rate_hz, sent=total_sent,
            publish_rate=(total_sent - 1) / span_s if span_s > 0 else 0.0,
            received=received, lost=total_sent - received, gaps=gaps,
            lag_s=None if idle_ns < 0 else max(0.0, (idle_ns - last_put_ns) / 1e9),
            cpu_share=(cpu_pub - cpu_go) / ((t_pub - t_go) / 1e9) if t_pub > t_go else 0.0,
            cpu_us_per_msg=1e6 * (end[1] - cpu_go) / max(1, received),
            rss_max_b=max(s[2] for s in samples), problem=problem,
            host_share=(host1[0] - host0[0]) / (host1[1] - host0[1]) if host1[1] > host0[1]
            else 0.0,
        )

    def _diagnose(self, seqs: dict[str, list[int]], sent: dict[str, int], rate_hz: float
                  ) -> str:
        """Where the first key with a loss lost it, and what the processes logged."""
        topic = next(k for k, n in sent.items() if _gaps(seqs.get(k, []), n))
        have = sorted(set(seqs.get(topic, [])))
        missing = sorted(set(range(sent[topic])) - set(have))
        runs: list[tuple[int, int]] = []
        for k in missing:
            if runs and runs[-1][1] == k - 1:
                runs[-1] = (runs[-1][0], k)
            else:
                runs.append((k, k))
        # Message k of a key left about k * keys / rate seconds after the start.
        at = ", ".join(f"seq {a}-{b} (~{a * len(sent) / rate_hz:.1f} s in)" for a, b in runs[:3])
        logged = [f"{name}: {line.strip()}"
                  for name in (f"recorder-{self.runs}", "router",
                               *(f"publisher-{self.runs}-{p}" for p in range(self.publishers)))
                  for line in self.children.tail(name).splitlines()
                  if "WARN" in line or "ERROR" in line][-6:]
        return "\n         ".join([f"{topic}: missing {at}", *logged])

    @staticmethod
    def _wait_idle(sample: Callable[[], None], pids: list[int], after_ns: int) -> int:
        """Wall ns from which every process of ``pids`` (sink, router, publishers) stayed
        idle for ``IDLE_WINDOW_S``, after ``after_ns``; -1 if that did not happen within
        ``LAG_TIMEOUT_S``. A publisher or router still busy has samples in flight."""
        window = max(1, round(IDLE_WINDOW_S / SAMPLE_S))
        history: list[tuple[int, list[float]]] = []
        deadline = time.monotonic() + LAG_TIMEOUT_S
        while time.monotonic() < deadline:
            now_ns = time.time_ns()
            # A process already gone counts as idle.
            cpu = [c[0] if (c := _cpu_rss(pid)) is not None else 0.0 for pid in pids]
            history.append((now_ns, cpu))
            if len(history) > window:
                (t0, a), (t1, b) = history[-1 - window], history[-1]
                span_s = (t1 - t0) / 1e9
                if t0 >= after_ns and span_s > 0 and all(
                        (y - x) / span_s < IDLE_SHARE for x, y in zip(a, b, strict=True)):
                    return t0
            time.sleep(SAMPLE_S)
            sample()
        return -1


def _write_path_us(path: Path, robots: int, count: int) -> tuple[float, float, float]:
    """µs per message of the recorder's writer thread alone, in this process: (topic
    lookup, decode with pydantic, ``LogWriter.write_raw`` with zstd chunks)."""
    ids = robot_ids(robots)
    templates = [state_template(rid) for rid in ids]
    topics = [state_key(FLEET, rid) for rid in ids]
    items = [(topics[k % robots], templates[k % robots] % (k // robots, time.time_ns()))
             for k in range(count)]
    spent = [0.0, 0.0, 0.0]
    clock = time.perf_counter
    with LogWriter(path) as writer:
        for topic, data in items:  # one at a time, as the writer thread does
            t0 = clock()
            model = message_type_for_topic(topic)
            t1 = clock()
            if model is not RobotState:
                raise RuntimeError(f"{topic}: expected a RobotState key")
            message = decode(RobotState, data)
            t2 = clock()
            writer.write_raw(topic, RobotState, data, log_time_ns=message.stamp_ns,
                             publish_time_ns=message.stamp_ns, sequence=message.seq)
            t3 = clock()
            spent[0] += t1 - t0
            spent[1] += t2 - t1
            spent[2] += t3 - t2
    path.unlink(missing_ok=True)
    return spent[0] * 1e6 / count, spent[1] * 1e6 / count, spent[2] * 1e6 / count


# -- report --------------------------------------------------------------------------------


def _row(c: _Case, base: _Case | None) -> None:
    lag = "-" if c.lag_s is None else f"{c.lag_s:.2f}"
    ratio = "" if base is None else (
        f" {c.received / max(1, base.received):>8.3f} "
        f"{c.cpu_us_per_msg / base.cpu_us_per_msg if base.cpu_us_per_msg else 0.0:>8.2f}")
    print(f"{c.rate_hz:>8.0f} {c.sink:<9} {c.publish_rate:>9.0f} {c.sent:>8} {c.received:>8} "
          f"{c.lost:>6} {c.gaps:>5} {lag:>6} {100 * c.cpu_share:>6.0f} {c.cpu_us_per_msg:>7.1f} "
          f"{c.rss_max_b / 2**20:>7.1f} {100 * c.host_share:>6.0f}{ratio}", flush=True)
    if c.problem:
        print(f"         reading the recording: {c.problem}")


def _rates(text: str) -> list[float]:
    try:
        rates = [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected e.g. 10000,20000, got {text!r}") from None
    if not rates or min(rates) <= 0:
        raise argparse.ArgumentTypeError(f"expected rates > 0, got {text!r}")
    return rates


def _main_bench(args: argparse.Namespace) -> int:
    payload = len(state_template("r10") % (12345, time.time_ns()))
    print(f"machine: {os.cpu_count()} cores; {args.duration_s:g} s per case, {args.robots} "
          f"state keys, {args.publishers} publisher processes (BLOCK), {payload} B payloads")
    print("lag: last put to sink idle; cpu%: sink while publishing (100 = one core); us/msg: "
          "sink CPU per message received, drain included; host%: all cores busy while "
          "publishing; x: received and us/msg over the zenoh baseline")
    print(f"{'rate/s':>8} {'sink':<9} {'pub/s':>9} {'sent':>8} {'received':>8} {'lost':>6} "
          f"{'gaps':>5} {'lag s':>6} {'cpu%':>6} {'us/msg':>7} {'rss MB':>7} {'host%':>6} "
          f"{'recv x':>8} {'cpu x':>8}")
    cases: list[tuple[_Case, _Case]] = []
    with tempfile.TemporaryDirectory(prefix="bench-recorder-") as tmp:
        children = _Children(Path(tmp))
        endpoint = free_endpoint()
        try:
            router = children.spawn("router",
                                    ["-m", "supervisor.cli", "router", "--listen", endpoint])
            with open_session(client_config(endpoint)) as session:
                bench = _Bench(children, session, endpoint, router.pid, args)
                try:
                    for rate in args.rates:
                        try:
                            base = bench.case("zenoh", rate)
                            _row(base, None)
                            rec = bench.case("recorder", rate)
                            _row(rec, base)
                        except RuntimeError as exc:
                            print(f"{rate:>8.0f} FAILED: {exc}", flush=True)
                            continue
                        cases.append((base, rec))
                finally:
                    bench.close()
        finally:
            children.stop_all()
        lookup, parse, write = _write_path_us(Path(tmp) / "writer.mcap", args.robots,
                                              WRITE_PATH_MESSAGES)
    total = lookup + parse + write
    print(f"recorder writer thread alone, in this process ({WRITE_PATH_MESSAGES} messages): "
          f"{total:.1f} us/msg = topic lookup {lookup:.1f} + pydantic decode {parse:.1f} + "
          f"LogWriter.write_raw {write:.1f}; at most {1e6 / total:,.0f} msg/s on one core")
    if not cases:
        return 1
    lossless = [rec for _, rec in cases if rec.kept_up]
    best = max(lossless, key=lambda c: c.publish_rate, default=None)
    if best is None:
        print("recorder: nothing lost at none of the rates tried")
    else:
        print(f"recorder: highest rate of the ramp with nothing lost and lag <= {LAG_OK_S:g} s: "
              f"{best.rate_hz:.0f}/s (published {best.publish_rate:.0f}/s, sink CPU "
              f"{100 * best.cpu_share:.0f}% of a core)")
    meets = best is not None and best.publish_rate >= 0.98 * TARGET_RATE
    print(f"target (issue 7): >= {TARGET_RATE:,.0f} msg/s sustained, none lost: "
          f"{'meets' if meets else 'misses'}")
    return 0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--rates", type=_rates, default=[10_000.0, 20_000.0, 30_000.0, 40_000.0],
                        help="total publish rates to ramp through, msg/s, comma-separated "
                             "(default 10000,20000,30000,40000)")
    parser.add_argument("--duration-s", type=float, default=10.0,
                        help="publishing time per case (default 10)")
    parser.add_argument("--robots", type=int, default=20, help="state keys (default 20)")
    parser.add_argument("--publishers", type=int, default=2,
                        help="publisher processes sharing the keys (default 2)")
    hidden = argparse.SUPPRESS
    parser.add_argument("--role", choices=["bench", "publish", "count"], default="bench",
                        help=hidden)
    parser.add_argument("--connect", help=hidden)
    parser.add_argument("--ids", help=hidden)
    parser.add_argument("--out", type=Path, help=hidden)
    args = parser.parse_args()
    if args.role == "publish":
        return _publish(args.connect, args.ids.split(","), args.rates[0], args.duration_s,
                        args.out)
    if args.role == "count":
        return _count(args.connect, args.out)
    if args.duration_s <= 0 or args.robots < 1 or not 1 <= args.publishers <= args.robots:
        parser.error("expected --duration-s > 0 and 1 <= --publishers <= --robots")
    return _main_bench(args)


if __name__ == "__main__":
    script_main(main)
