"""``formation run``: the multi-process launcher, the project's main job.

Starts the router, the recorder, one process per robot and the supervisor, each its own
OS process with its output in a log file beside the recording; shows a live progress
line; stops them all in an order that loses nothing (robots and supervisor, then the
recorder finishes its file, then the router); prints a summary.
"""

from __future__ import annotations

import contextlib
import ctypes
import signal
import socket
import subprocess
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, TextIO

import zenoh

from bus.access import FleetIdentities, write_secure_configs
from bus.foxglove_server import app_link, check_address, ws_url
from bus.keys import alive_pattern, status_key
from bus.messages import FleetStatus, MessageError, decode
from bus.recording import default_log_path
from bus.session import (
    SessionError,
    ShutdownBeforeOpenError,
    ShutdownFlag,
    client_config,
    open_session,
)
from robots.errors import FormationError
from robots.scenario import Scenario, load_scenario

__all__ = ["LaunchError", "LaunchOptions", "run_fleet"]

STOP_GRACE_S = 3.0
"""How long a child may take to exit after SIGTERM/SIGINT before it is killed."""

ROUTER_TIMEOUT_S = 60.0
"""How long the launcher waits to reach its router before it gives up on the run."""

STATUS_TIMEOUT_S = 0.25
"""How long a question for the progress line stays open (the supervisor answers in
milliseconds); the launcher never waits for the answer."""


class LaunchError(FormationError, RuntimeError):
    """The fleet could not be launched (a port in use, a bad endpoint)."""


@dataclass(frozen=True)
class LaunchOptions:
    scenario_path: Path | None = None
    duration_s: float | None = None
    record: Path | None = None
    lockstep: bool = False
    listen: str = "tcp/127.0.0.1:7447"
    zenoh_config: Path | None = None
    quiet: bool = False
    secure: bool = False
    foxglove: str | None = None
    """``HOST:PORT`` of a live view for Foxglove to start as one more child, or None."""
    out: TextIO = field(default_factory=lambda: sys.stdout)


@dataclass
class _Child:
    name: str
    role: str
    process: subprocess.Popen[bytes]
    log_path: Path
    log_file: IO[bytes]
    command: list[str]
    reported: bool = False
    restarts: int = 0

    def tail(self, lines: int = 12) -> list[str]:
        self.log_file.flush()
        try:
            with self.log_path.open("r", encoding="utf-8", errors="replace") as f:
                return [line.rstrip("\n") for line in deque(f, maxlen=lines)]
        except OSError:
            return []


def _die_with_parent() -> None:
    """In the child before exec: get SIGTERM if the launcher itself dies (Linux)."""
    with contextlib.suppress(OSError, AttributeError):
        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        libc.prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG


def _check_listen(endpoint: str) -> None:
    proto, _, address = endpoint.partition("/")
    if proto != "tcp" or ":" not in address:
        return
    host, _, port_text = address.rpartition(":")
    try:
        port = int(port_text)
    except ValueError:
        raise LaunchError(f"--listen {endpoint!r}: expected tcp/<host>:<port>") from None
    with socket.socket(socket.AF_INET6 if ":" in host.strip("[]") else socket.AF_INET) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((host.strip("[]"), port))
        except OSError as exc:
            raise LaunchError(
                f"--listen {endpoint}: cannot listen there ({exc.strerror}); another fleet may "
                "be using this port: pick another with --listen tcp/127.0.0.1:<port>"
            ) from None


class _Watch:
    """The launcher's own view of the fleet, from a zenoh client session: who is alive
    (liveliness) and, for the progress line, the supervisor's status, asked for once a
    line. Subscribing to every state instead cost it about 0.05 s of CPU per second with
    25 robots, taken from the robots on a small machine."""

    def __init__(self, session: zenoh.Session, fleet: str, *, progress: bool) -> None:
        self.alive: set[str] = set()
        self.sim_time_s = 0.0
        self.errors_m: dict[str, float] = {}
        self.lock = threading.Lock()
        self._session = session
        self._status_key = status_key(fleet) if progress else None
        self._fresh = False
        self._handles = [
            session.liveliness().declare_subscriber(alive_pattern(fleet), self._on_alive,
                                                    history=True),
        ]

    def _on_alive(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        with self.lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self.alive.add(key)
            else:
                self.alive.discard(key)

    def ask_status(self) -> None:
        """Ask the supervisor for its status without waiting: the answer comes in on a
        zenoh thread (``_on_status``) and makes the next ``line``."""
        if self._status_key is not None:
            self._session.get(self._status_key, self._on_status, timeout=STATUS_TIMEOUT_S)

    def _on_status(self, reply: zenoh.Reply) -> None:
        if reply.ok is None:
            return
        try:
            status = decode(FleetStatus, reply.ok.payload.to_bytes())
        except MessageError:
            return
        times = [r.sim_time_s for r in status.robots if r.sim_time_s is not None]
        with self.lock:
            self.sim_time_s = max([self.sim_time_s, *times])
            self.errors_m.update({r.robot_id: r.position_error_m for r in status.robots
                                  if r.position_error_m is not None})
            self._fresh = True

    def line(self, duration_s: float) -> str | None:
        """The progress line from a status that came in since the last one, else None
        (the supervisor not up yet, busy, or done: no stale line is repeated)."""
        with self.lock:
            if not self._fresh:
                return None
            self._fresh = False
            errors = sorted(self.errors_m.items(), key=lambda kv: -kv[1])
            t = self.sim_time_s
        shown = "  ".join(f"{rid} {1000 * e:.2f} mm" for rid, e in errors[:4])
        more = f"  (+{len(errors) - 4} more)" if len(errors) > 4 else ""
        return f"t = {t:6.2f}/{duration_s:.2f} s  {shown}{more}"

    def close(self) -> None:
        for h in self._handles:
            h.undeclare()


class _Fleet:
    """The child processes of one run."""

    def __init__(self, record: Path, opts: LaunchOptions) -> None:
        self.record = record
        self.opts = opts
        self.children: list[_Child] = []

    def spawn(self, name: str, role: str, args: list[str], zenoh_config: Path | None) -> _Child:
        log_path = self.record.with_name(f"{self.record.stem}.{name}.log")
        log_file = log_path.open("wb")
        cmd = [sys.executable, "-u", "-m", "supervisor.cli", *args]
        if zenoh_config is not None:
            cmd += ["--zenoh-config", str(zenoh_config)]
        child = _Child(name, role, self._popen(cmd, log_file), log_path, log_file, cmd)
        self.children.append(child)
        return child

    @staticmethod
    def _popen(cmd: list[str], log_file: IO[bytes]) -> subprocess.Popen[bytes]:
        return subprocess.Popen(
            cmd, stdin=subprocess.DEVNULL, stdout=log_file, stderr=subprocess.STDOUT,
            start_new_session=True, preexec_fn=_die_with_parent,
        )

    def restart(self, child: _Child) -> None:
        """Start ``child``'s command again; its output goes on in the same log file."""
        child.log_file.write(f"--- restart {child.restarts + 1} ---\n".encode())
        child.log_file.flush()
        child.process = self._popen(child.command, child.log_file)
        child.restarts += 1
        child.reported = False

    def by_role(self, *roles: str) -> list[_Child]:
        return [c for c in self.children if c.role in roles]

    def stop(self, children: list[_Child], sig: signal.Signals) -> None:
        for c in children:
            if c.process.poll() is None:
                with contextlib.suppress(ProcessLookupError):
                    c.process.send_signal(sig)
        deadline = time.monotonic() + STOP_GRACE_S
        for c in children:
            remaining = max(0.0, deadline - time.monotonic())
            try:
                c.process.wait(remaining)
            except subprocess.TimeoutExpired:
                c.process.kill()
                c.process.wait()

    def stop_all(self) -> None:
        """Robots and supervisor first, then the recorder (so it has everything), then the
        router."""
        self.stop(self.by_role("robot", "supervisor", "view"), signal.SIGTERM)
        self.stop(self.by_role("recorder"), signal.SIGINT)
        self.stop(self.by_role("router"), signal.SIGTERM)
        for c in self.children:
            c.log_file.close()


def _report_death(child: _Child, out: TextIO) -> None:
    child.reported = True
    code = child.process.returncode
    how = f"signal {signal.Signals(-code).name}" if code < 0 else f"status {code}"
    print(f"\n{child.role} {child.name!r} exited with {how}; last lines of {child.log_path}:",
          file=out)
    for line in child.tail():
        print(f"  | {line}", file=out)


def _command_lines(opts: LaunchOptions, scenario: Scenario, record: Path) -> dict[str, list[str]]:
    scen = [str(opts.scenario_path)] if opts.scenario_path is not None else []
    connect = ["--connect", opts.listen]
    sup = ["supervisor", *scen, *connect, "--wait-for-recorder"]
    if opts.lockstep:
        sup.append("--lockstep")
    if opts.duration_s is not None:
        sup += ["--duration-s", repr(opts.duration_s)]
    lines = {
        "router": ["router", "--listen", opts.listen],
        "recorder": ["record", str(record), "--fleet", scenario.name, *connect],
        "supervisor": sup,
    }
    for r in scenario.robots:
        lines[f"robot-{r.id}"] = ["robot", *scen, "--id", r.id, *connect]
    if opts.foxglove is not None:
        lines["view"] = ["view", *scen, "--fleet", scenario.name, *connect,
                         "--foxglove", opts.foxglove]
        if opts.secure or scenario.secure:
            lines["view"].append("--receive-only")
    return lines


def run_fleet(opts: LaunchOptions) -> int:
    """Launch, run and stop a whole fleet; returns the exit code of ``formation run``."""
    out = opts.out
    scenario = load_scenario(opts.scenario_path)
    _check_listen(opts.listen)
    if opts.foxglove is not None:
        foxglove_host, foxglove_port = check_address(opts.foxglove)
    duration_s = opts.duration_s if opts.duration_s is not None else scenario.duration_s
    record = opts.record if opts.record is not None else default_log_path(scenario.name)
    record.parent.mkdir(parents=True, exist_ok=True)
    shutdown = ShutdownFlag()
    fleet = _Fleet(record, opts)
    lines = _command_lines(opts, scenario, record)
    configs: dict[str, Path] = {}
    secure = opts.secure or scenario.secure
    if secure:
        if opts.zenoh_config is not None:
            raise LaunchError("--secure and --zenoh-config together: put the ids and access "
                              "control in your own config files instead (see README)")
        ids = FleetIdentities.generate([r.id for r in scenario.robots])
        configs = write_secure_configs(record.with_name(f"{record.stem}.secure"),
                                       scenario.name, ids)
    t0 = time.monotonic()
    for name, args in lines.items():
        role = name.split("-", 1)[0]
        config = configs.get(name, opts.zenoh_config)
        fleet.spawn(name.removeprefix("robot-"), role, args, config)
    print(f"fleet {scenario.name!r}: {len(scenario.robots)} robots, "
          f"{'lockstep' if opts.lockstep else 'real time'}, {duration_s:g} s, router "
          f"{opts.listen}; logs beside {record}", file=out)
    if secure:
        print(f"secure: the router admits only this run's processes; operator commands need "
              f"--zenoh-config {configs['operator']}", file=out)
    if opts.foxglove is not None:
        print(f"foxglove: open {ws_url(foxglove_host, foxglove_port)} in Foxglove, or "
              f"{app_link(foxglove_host, foxglove_port)}", file=out)
    status = 0
    interrupted = False
    tty = out.isatty() and not opts.quiet
    try:
        watch_config = configs.get("launcher", opts.zenoh_config)
        router = fleet.by_role("router")[0]

        def router_gone() -> str | None:
            if router.process.poll() is not None:
                return "the router exited"
            if time.monotonic() - t0 > ROUTER_TIMEOUT_S:
                return f"no answer from the router at {opts.listen} after {ROUTER_TIMEOUT_S:g} s"
            return None

        with contextlib.ExitStack() as stack:
            try:
                session = stack.enter_context(open_session(
                    client_config(opts.listen, extra_config=watch_config), shutdown,
                    give_up=router_gone))
            except ShutdownBeforeOpenError:
                print(f"\n{shutdown.signal_name}: stopping the fleet", file=out)
                return 130
            except SessionError as exc:
                if router.process.poll() is not None:
                    _report_death(router, out)
                else:
                    print(f"formation run: {exc}; the router's log: {router.log_path}", file=out)
                return 1
            watch = _Watch(session, scenario.name, progress=not opts.quiet)
            expected = len(scenario.robots) + 2  # robots, recorder, supervisor
            all_alive_at: float | None = None
            last_line = 0.0
            supervisor = fleet.by_role("supervisor")[0]
            try:
                while True:
                    if shutdown.wait(0.05):
                        interrupted = True
                        print(f"\n{shutdown.signal_name}: stopping the fleet", file=out)
                        break
                    with watch.lock:
                        alive = len(watch.alive)
                    if all_alive_at is None and alive >= expected:
                        all_alive_at = time.monotonic() - t0
                        print(f"all {len(scenario.robots)} robots alive after "
                              f"{all_alive_at:.2f} s", file=out)
                    failed = [c for c in fleet.children if not c.reported
                              and c.process.poll() is not None
                              and (c.process.returncode != 0 or c.role in ("router", "recorder"))]
                    fatal = False
                    for c in failed:
                        _report_death(c, out)
                        if c.role == "view":
                            print("the live view is gone; the run carries on without it",
                                  file=out)
                            continue
                        if c.role != "robot":
                            fatal = True  # router, recorder or supervisor: the run cannot go on
                            continue
                        cfg = scenario.robot_by_id(c.name)
                        if cfg.restart == "on-failure" and c.restarts < cfg.max_restarts:
                            print(f"restarting robot {c.name!r} "
                                  f"({c.restarts + 1} of {cfg.max_restarts})", file=out)
                            fleet.restart(c)
                        elif scenario.on_failure != "continue":
                            fatal = True
                    if fatal:
                        status = 1
                        break
                    if supervisor.process.poll() is not None:
                        status = 0 if supervisor.process.returncode == 0 else 1
                        if status and not supervisor.reported:
                            _report_death(supervisor, out)
                        break
                    now = time.monotonic()
                    if not opts.quiet and now - last_line >= (0.2 if tty else 2.0):
                        last_line = now
                        watch.ask_status()
                    if (text := watch.line(duration_s)) is not None:
                        print(("\r\x1b[2K" + text) if tty else text,
                              end="" if tty else "\n", file=out, flush=True)
            finally:
                watch.close()
    finally:
        if tty:
            print(file=out)
        fleet.stop_all()
    for c in fleet.children:
        if c.role == "recorder" and c.process.returncode not in (0, None) and not c.reported:
            _report_death(c, out)
    _print_summary(record, scenario, duration_s, out)
    if interrupted:
        return 130
    return status


def _print_summary(record: Path, scenario: Scenario, duration_s: float, out: TextIO) -> None:
    from supervisor.offline.analysis import analyze_series, load_series
    from supervisor.offline.report import print_follower_table

    try:
        log = load_series(record)
    except FormationError as exc:
        print(f"no usable recording: {exc}", file=out)
        return
    report = analyze_series(record, log)
    print_follower_table(report.followers, out)
    expected = max(1, int(duration_s * scenario.control_rate_hz + 1e-9)) + 1
    gaps = 0
    short = 0
    for series in log.robots.values():
        seqs = sorted(set(series.seq.tolist()))
        if seqs:
            gaps += (seqs[-1] - seqs[0] + 1) - len(seqs)
            short += max(0, expected - len(seqs))
    cut = " (file cut short: " + str(log.problem) + ")" if log.truncated else ""
    print(f"{log.message_count} messages recorded, {gaps} lost (gaps in seq), "
          f"{short} robot states short of the {expected} per robot a full run has{cut}",
          file=out)
    print(f"recording: {record}", file=out)
