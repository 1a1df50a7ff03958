"""``formation run``: the multi-process launcher, the project's main job.

Starts the router, the recorder, one process per robot and the supervisor, each its own
OS process with its output in a log file beside the recording; shows a live progress
line; stops them all in an order that loses nothing (robots and supervisor, then the
recorder finishes its file, then the router); prints a summary. What to do when a
process ends is ``supervisor.live.policy``'s to decide.

It watches every child twice: its process (has it ended?) and its liveliness token (does
it still answer?). A child whose token is gone while its process lives is hung (stopped,
starved): the launcher names it as soon as the lease has run out, names it again when it
answers, and the summary counts the time it was away. While the launcher's own session
has no router (the router died and is being restarted) nobody's token is judged.
"""

from __future__ import annotations

import contextlib
import ctypes
import json
import math
import os
import select
import signal
import socket
import subprocess
import sys
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Protocol, TextIO

import zenoh

from bus.access import (
    ADMIN_ROUTERS,
    ROUTER_CONFIG,
    AccessError,
    FleetIdentities,
    HostFolders,
    SecureFolder,
    read_host_folder,
    write_host_folders,
    write_secure_configs,
)
from bus.foxglove_server import app_link, check_address, parse_address, ws_url
from bus.keys import alive_key, alive_pattern, status_key
from bus.messages import FleetStatus, MessageError, decode
from bus.recording import default_log_path
from bus.recording.per_host import host_recording_path, recorder_name, recorder_names
from bus.session import (
    SessionError,
    ShutdownBeforeOpenError,
    ShutdownFlag,
    client_config,
    has_router,
    insecure_endpoint_reason,
    open_session,
    tls_settings,
)
from robots.errors import FormationError
from robots.scenario import DEFAULT_MAX_ROBOTS, Scenario, load_scenario, tick_count
from supervisor.live.coordinator import missing_by_host
from supervisor.live.policy import (
    EXIT_FAILED,
    EXIT_INTERRUPTED,
    EXIT_OK,
    Action,
    EndedChild,
    RestartRule,
    Role,
    decide,
    decide_router,
    run_exit_code,
)

__all__ = ["HostLayout", "LaunchError", "LaunchOptions", "RouterPlan", "host_layout",
           "local_endpoint", "missing_hosts", "progress_line", "run_fleet", "summary_line"]

STOP_GRACE_S = 3.0
"""How long a child may take to exit after SIGTERM/SIGINT before it is killed."""

DRAIN_PROGRESS_S = 1.0
"""A recorder still writing its backlog when ``STOP_GRACE_S`` runs out gets this much
more time, again and again, as long as its file grew in the last such period (it flushes
twice a second while it drains)..."""
DRAIN_LIMIT_S = 120.0
"""...up to this long in all after the stop signal."""

AWAY_GRACE_S = 0.5
"""A child's token must stay gone this long, its process still running, before the
launcher calls it hung: a child that dies drops its token a moment before its exit is
seen, and a restarted router hands every token back within about 0.3 s."""

ROUTER_TIMEOUT_S = 60.0
"""How long the launcher waits to reach its router before it gives up on the run."""

STATUS_TIMEOUT_S = 0.25
"""How long a question for the progress line stays open (the supervisor answers in
milliseconds); the launcher never waits for the answer."""

POLL_S = 0.05
"""How often the launcher looks at its children (and at SIGINT/SIGTERM)."""

PROGRESS_PERIOD_TTY_S = 0.2
PROGRESS_PERIOD_S = 2.0
"""How often the progress line is asked for: on a terminal (redrawn in place), or else
(one line each time, for a log)."""


class LaunchError(FormationError, RuntimeError):
    """The fleet could not be launched (a port in use, a bad endpoint)."""


@dataclass(frozen=True)
class LaunchOptions:
    scenario_path: Path | None = None
    duration_s: float | None = None
    recording_path: Path | None = None
    lockstep: bool = False
    listen: str | None = None
    """The router's endpoint for a scenario without ``[[hosts]]`` (None:
    ``tcp/127.0.0.1:7447``); with hosts the file says where each router listens."""
    host: str | None = None
    """Run only this host of the scenario's ``[[hosts]]`` (None: every host, here)."""
    zenoh_config: Path | None = None
    quiet: bool = False
    secure: bool = False
    secure_dir: Path | None = None
    """With ``--host``: the host's folder ``formation secure init`` wrote (implies
    ``secure``); None: a rehearsal writes every host's folder for the run."""
    foxglove: str | None = None
    """``HOST:PORT`` of a live view for Foxglove to start as one more child, or None."""
    max_robots: int = DEFAULT_MAX_ROBOTS
    out: TextIO = field(default_factory=lambda: sys.stdout)


DEFAULT_LISTEN = "tcp/127.0.0.1:7447"
"""The router's endpoint of a fleet of one host unless ``--listen`` says otherwise."""

CUT_PAST_END_S = 60.0
"""A host cut off from the supervisor's stops itself once it has been so this long past
the run's duration (its real-time robots end by themselves at the duration)."""
CUT_CHECK_S = 1.0
"""How often a launcher whose supervisor is out of reach asks which routers answer."""
CUT_QUERY_TIMEOUT_S = 0.5
"""How long routers may take to answer that (each answers in about a millisecond; one
out of reach never does, so this is the cost of each look while cut off)."""

SUPERVISOR_GONE_S = 5.0
"""How long robots of a host without the supervisor may run on once it is gone (at the
end of a run they finish within a tick or two)."""


@dataclass(frozen=True)
class RouterPlan:
    """One router this launcher starts: its host (None for a fleet of one host), where it
    listens, the other hosts' routers it links to, and the endpoint its host's own
    processes connect to."""

    host: str | None
    listen: str
    connect: tuple[str, ...]
    local: str


@dataclass(frozen=True)
class HostLayout:
    """Where one launcher's processes go: the routers it starts, the router each of its
    robots is a client of (by robot id, its own robots only), the router of the
    supervisor and recorder (None: they run on another host's launcher), and the router
    its own session watches the fleet through."""

    routers: tuple[RouterPlan, ...]
    robot_endpoints: dict[str, str]
    supervisor_endpoint: str | None
    launcher_endpoint: str
    supervisor_host: str | None = None

    @property
    def runs_supervisor(self) -> bool:
        return self.supervisor_endpoint is not None


def local_endpoint(listen: str) -> str:
    """The endpoint a process on the same machine connects to for a router listening on
    ``listen``: a wildcard address (``0.0.0.0``, ``[::]``) becomes the loopback one."""
    proto, _, address = listen.partition("/")
    host, colon, port = address.rpartition(":")
    loopback = {"0.0.0.0": "127.0.0.1", "[::]": "[::1]"}.get(host)
    return f"{proto}/{loopback}:{port}" if colon and loopback is not None else listen


def host_layout(scenario: Scenario, host: str | None, listen: str | None) -> HostLayout:
    """The layout of a launcher of ``scenario`` running ``host`` (None: every host on this
    machine, a rehearsal of the deployment); ``listen`` is ``--listen``, for a scenario
    without ``[[hosts]]`` only. Raises ``LaunchError`` naming what does not fit."""
    if not scenario.hosts:
        if host is not None:
            raise LaunchError(f"--host {host!r}: the scenario has no [[hosts]]")
        endpoint = listen or DEFAULT_LISTEN
        router = RouterPlan(None, endpoint, (), endpoint)
        return HostLayout((router,), {r.id: endpoint for r in scenario.robots}, endpoint,
                          endpoint)
    if listen is not None:
        raise LaunchError(f"--listen {listen}: the scenario's [[hosts]] say where each router "
                          "listens; leave --listen out")
    names = scenario.host_names()
    if host is not None and host not in names:
        raise LaunchError(f"--host {host!r}: not a host of the scenario; expected one of "
                          f"{', '.join(names)}")
    here = [host] if host is not None else names
    routers = tuple(RouterPlan(h.name, h.listen, tuple(h.connect), local_endpoint(h.listen))
                    for h in scenario.hosts if h.name in here)
    _check_ports_apart(routers)
    local = {r.host: r.local for r in routers}
    sup_host = scenario.effective_supervisor_host()
    robots = {r.id: local[h] for r in scenario.robots
              if (h := scenario.host_of(r.id)) in local}
    sup = local.get(sup_host)
    return HostLayout(routers, robots, sup, sup if sup is not None else routers[0].local,
                      sup_host)


def _check_ports_apart(routers: tuple[RouterPlan, ...]) -> None:
    """Routers started on one machine need an endpoint each."""
    seen: dict[str, str | None] = {}
    for r in routers:
        proto, _, address = r.local.partition("/")
        port = f"{proto}/{address.rpartition(':')[2]}"
        if port in seen:
            raise LaunchError(
                f"hosts {seen[port]!r} and {r.host!r} both listen on {r.listen}: a rehearsal "
                "on one machine needs a port each (or run one host with --host NAME)")
        seen[port] = r.host


@dataclass(frozen=True)
class _Run:
    """What one run was resolved to from its options: scenario, duration, recording, and
    the zenoh config file of each process (by process name: ``router``, ``recorder``,
    ``supervisor``, ``launcher``, ``operator``, ``robot-<id>``; none without ``--secure``)
    in the folder that holds them."""

    scenario: Scenario
    duration_s: float
    recording_path: Path
    secure_configs: dict[str, Path]
    layout: HostLayout
    secure_folder: SecureFolder | HostFolders | None = None
    """The credentials written for this run alone, removed at its end."""

    def zenoh_config(self, process_name: str, default: Path | None) -> Path | None:
        return self.secure_configs.get(process_name, default)


@dataclass(frozen=True)
class _ChildPlan:
    """One child to start: its role, its name (the robot id, else the role), its process
    name as ``bus.access`` knows it (``robot-<id>`` for a robot, else the role) and its
    ``formation`` arguments."""

    role: Role
    name: str
    process_name: str
    args: list[str]
    output: Path | None = None
    """The file a recorder writes."""


CMDLINE_ROOM = 8192
"""Spaces after the fork server's arguments: the room a forked robot's command line is
written in (``supervisor.forkserver``)."""
FORK_SERVER_READY_S = 30.0
"""How long the fork server may take to import the robot code and say it is ready."""
_PR_SET_CHILD_SUBREAPER = 36


class _Process(Protocol):
    """What the launcher needs of a child process: ``subprocess.Popen``'s own methods."""

    pid: int

    @property
    def returncode(self) -> int | None: ...

    def poll(self) -> int | None: ...

    def wait(self, timeout: float | None = None) -> int: ...

    def send_signal(self, sig: int) -> None: ...

    def kill(self) -> None: ...


class _ForkedRobot:
    """A robot process the fork server forked and the launcher adopted (it is the
    launcher's child through ``PR_SET_CHILD_SUBREAPER``): waited for and signalled by pid,
    as ``subprocess.Popen`` does."""

    def __init__(self, pid: int, argv: list[str]) -> None:
        self.pid = pid
        self.args = argv
        self._returncode: int | None = None
        self._pidfd = os.pidfd_open(pid)

    @property
    def returncode(self) -> int | None:
        return self._returncode

    def poll(self) -> int | None:
        if self._returncode is None:
            try:
                pid, status = os.waitpid(self.pid, os.WNOHANG)
            except ChildProcessError:  # reaped elsewhere: nothing more to learn
                pid, status = self.pid, 255 << 8
            if pid == self.pid:
                self._returncode = os.waitstatus_to_exitcode(status)
                os.close(self._pidfd)
        return self._returncode

    def wait(self, timeout: float | None = None) -> int:
        deadline = None if timeout is None else time.monotonic() + timeout
        while (code := self.poll()) is None:
            left = None if deadline is None else deadline - time.monotonic()
            if left is not None and left <= 0:
                raise subprocess.TimeoutExpired(self.args, timeout or 0.0)
            select.select([self._pidfd], [], [], left)  # readable once it has ended
        return code

    def send_signal(self, sig: int) -> None:
        if self.poll() is None:
            signal.pidfd_send_signal(self._pidfd, sig)

    def kill(self) -> None:
        self.send_signal(signal.SIGKILL)


class ForkServerError(FormationError, RuntimeError):
    """The fork server could not start or fork a robot."""


class _ForkServer:
    """``supervisor.forkserver`` as the launcher sees it: started with ``start``, asked
    for one robot process at a time with ``fork``; ``close`` ends it (its robots run on)."""

    def __init__(self, command: list[str] | None = None) -> None:
        self._command = command or [sys.executable, "-m", "supervisor.forkserver"]
        self._sock: socket.socket | None = None
        self._process: subprocess.Popen[bytes] | None = None
        self._ready = False

    def start(self) -> None:
        """Start the server without waiting for it (``fork`` waits for its ``ready``)."""
        ours, theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        # The robots ask for no BLAS threads, and the server must fork with one thread.
        env = {**os.environ, "OPENBLAS_NUM_THREADS": "1"}
        with theirs:
            self._process = subprocess.Popen(
                [*self._command, str(theirs.fileno()), " " * CMDLINE_ROOM],
                pass_fds=(theirs.fileno(),),
                stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                start_new_session=True, preexec_fn=_die_with_parent, env=env)
        self._sock = ours
        # The robots it forks become this process's children when their parent leaves.
        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        if libc.prctl(_PR_SET_CHILD_SUBREAPER, 1) != 0:
            self.close()
            raise ForkServerError("prctl(PR_SET_CHILD_SUBREAPER) failed: "
                                  f"{os.strerror(ctypes.get_errno())}")

    def _reply(self, timeout_s: float) -> str:
        sock = self._sock
        if sock is None:
            raise ForkServerError("not started")
        ready, _, _ = select.select([sock], [], [], timeout_s)
        data = sock.recv(4096) if ready else None
        if not data:
            raise ForkServerError(self._why_gone(
                f"no answer within {timeout_s:g} s" if data is None else "it ended"))
        return data.decode(errors="replace")

    def _why_gone(self, what: str) -> str:
        proc = self._process
        if proc is not None and proc.poll() is not None and proc.stderr is not None:
            last = proc.stderr.read().decode(errors="replace").strip().splitlines()
            return f"{what} (exit {proc.returncode}{': ' + last[-1] if last else ''})"
        return what

    def fork(self, args: list[str], log_file: IO[bytes]) -> _ForkedRobot:
        """A new robot process as ``args`` (``python -u -m supervisor.cli robot ...``) would
        start it, writing to ``log_file``."""
        if not self._ready:
            if (answer := self._reply(FORK_SERVER_READY_S)) != "ready":
                raise ForkServerError(answer)
            self._ready = True
        assert self._sock is not None
        try:
            socket.send_fds(self._sock, [json.dumps(args).encode()], [log_file.fileno()])
        except OSError as exc:
            raise ForkServerError(self._why_gone(f"request not sent: {exc}")) from None
        answer = self._reply(FORK_SERVER_READY_S)
        kind, _, rest = answer.partition(" ")
        if kind != "pid":
            raise ForkServerError(answer)
        return _ForkedRobot(int(rest), args)

    def close(self) -> None:
        """End the server (closing its socket is its signal to leave)."""
        if self._sock is not None:
            self._sock.close()
            self._sock = None
        proc = self._process
        if proc is not None:
            try:
                proc.wait(STOP_GRACE_S)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
            if proc.stderr is not None:
                proc.stderr.close()
            self._process = None


@dataclass
class _Child:
    name: str
    role: Role
    process: _Process
    log_path: Path
    log_file: IO[bytes]
    argv: list[str]
    output: Path | None = None
    """The file a recorder writes."""
    reported: bool = False
    restarts: int = 0
    seen_alive: bool = False
    """Whether its liveliness token has been up since it was (re)started."""
    away_since: float | None = None
    """Since when (monotonic) its token has been gone while its process runs."""
    said_away: bool = False
    away_s: float = 0.0
    """Time it was away (hung) in all, counted once it is back or the run is over."""

    def tail(self, max_lines: int = 12) -> list[str]:
        """The last lines of its log, whatever state the log file is in (closed already
        when a child's death is reported after the run, or on a full disk)."""
        with contextlib.suppress(ValueError, OSError):
            self.log_file.flush()
        try:
            with self.log_path.open("r", encoding="utf-8", errors="replace") as f:
                return [line.rstrip("\n") for line in deque(f, maxlen=max_lines)]
        except OSError:
            return []

    def ended(self) -> EndedChild | None:
        """How the child ended, once it has; None while it runs."""
        code = self.process.poll()
        return None if code is None else EndedChild(self.role, code, self.restarts)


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
    25 robots, taken from the robots on a small machine.

    A context manager: its subscriber is undeclared on leaving the ``with`` block.
    """

    def __init__(self, session: zenoh.Session, fleet: str, *, progress: bool) -> None:
        self._alive: set[str] = set()
        self._seen: set[str] = set()
        self._sim_time_s = 0.0
        self._errors_m: dict[str, float] = {}
        self._lock = threading.Lock()
        self._session = session
        self._status_key = status_key(fleet) if progress else None
        self._fresh = False
        with contextlib.ExitStack() as stack:
            stack.enter_context(session.liveliness().declare_subscriber(
                alive_pattern(fleet), self._on_alive, history=True))
            self._declarations = stack.pop_all()

    def __enter__(self) -> _Watch:
        return self

    def __exit__(self, *_exc: object) -> None:
        self._declarations.close()

    def _on_alive(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        with self._lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self._alive.add(key)
                self._seen.add(key)
            else:
                self._alive.discard(key)

    def seen_count(self) -> int:
        """How many of the fleet's tokens have been up at any time since the watch began:
        a short run's first robot can be done and gone before the last one is up, or
        before the launcher next looks."""
        with self._lock:
            return len(self._seen)

    def is_alive(self, key: str) -> bool:
        with self._lock:
            return key in self._alive

    def was_seen(self, key: str) -> bool:
        """Whether the token ``key`` has been up at any time since the watch began."""
        with self._lock:
            return key in self._seen

    def linked(self) -> bool:
        """Whether the launcher's own session has its router (without it zenoh reports
        every token gone: its own link's loss, not the children's)."""
        return has_router(self._session)

    def routers_answering(self, timeout_s: float) -> int:
        """How many routers (this host's among them) answer on their admin space within
        ``timeout_s``: the hosts this launcher reaches."""
        zids = set()
        for reply in self._session.get(ADMIN_ROUTERS, timeout=timeout_s):
            if reply.ok is not None:
                zids.add(str(reply.ok.key_expr).split("/")[1])
        return len(zids)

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
        with self._lock:
            self._sim_time_s = max([self._sim_time_s, *times])
            self._errors_m.update({r.robot_id: r.position_error_m for r in status.robots
                                   if r.position_error_m is not None})
            self._fresh = True

    def line(self, duration_s: float) -> str | None:
        """The progress line from a status that came in since the last one, else None
        (the supervisor not up yet, busy, or done: no stale line is repeated)."""
        with self._lock:
            if not self._fresh:
                return None
            self._fresh = False
            errors = dict(self._errors_m)
            t = self._sim_time_s
        return progress_line(t, duration_s, errors)


PROGRESS_COLUMNS = 4
"""Followers shown by name on the progress line; the rest are counted."""


def progress_line(sim_time_s: float, duration_s: float, errors_m: dict[str, float]) -> str:
    """The launcher's progress line: sim time and each follower's position error (mm),
    the followers in the order of their ids so that a column keeps its robot from one
    line to the next, the largest error of the others after them."""
    ids = sorted(errors_m)
    shown = "  ".join(f"{rid} {1000 * errors_m[rid]:.2f} mm" for rid in ids[:PROGRESS_COLUMNS])
    rest = [errors_m[rid] for rid in ids[PROGRESS_COLUMNS:]]
    more = (f"  (+{len(rest)} more, max {1000 * max(rest):.2f} mm)" if rest else "")
    return f"t = {sim_time_s:6.2f}/{duration_s:.2f} s  {shown}{more}"


class _Fleet:
    """The child processes of one run, each with its log file beside the recording.

    A context manager: on leaving the ``with`` block every child still running is
    stopped (``stop_all``) and every log file closed, whatever ended the block.
    """

    def __init__(self, recording_path: Path, out: TextIO | None = None,
                 fork_server: _ForkServer | None = None) -> None:
        self.recording_path = recording_path
        self.children: list[_Child] = []
        self._log_files = contextlib.ExitStack()
        self._out = sys.stdout if out is None else out
        self._fork_server = fork_server
        """Forks the robots (``supervisor.forkserver``); None: each robot is started as an
        interpreter of its own, as every other child is."""

    def __enter__(self) -> _Fleet:
        if self._fork_server is not None:
            self._log_files.callback(self._close_fork_server)
            try:
                self._fork_server.start()
            except (OSError, ForkServerError) as exc:
                self._fork_server_failed(exc)
        return self

    def __exit__(self, *_exc: object) -> None:
        with self._log_files:
            self.stop_all()

    def _close_fork_server(self) -> None:
        if self._fork_server is not None:
            self._fork_server.close()

    def _fork_server_failed(self, exc: BaseException) -> None:
        print(f"fork server failed ({exc}); starting each robot as an interpreter of its own",
              file=self._out)
        self._close_fork_server()
        self._fork_server = None

    def spawn(self, plan: _ChildPlan, zenoh_config: Path | None) -> _Child:
        path = self.recording_path
        # By process name (robot-<id>), so a robot called "router" has a log of its own.
        log_path = path.with_name(f"{path.stem}.{plan.process_name}.log")
        log_file = self._log_files.enter_context(log_path.open("wb"))
        argv = [sys.executable, "-u", "-m", "supervisor.cli", *plan.args]
        if zenoh_config is not None:
            argv += ["--zenoh-config", str(zenoh_config)]
        child = _Child(plan.name, plan.role, self._process(plan.role, argv, log_file),
                       log_path, log_file, argv, plan.output)
        self.children.append(child)
        return child

    def _process(self, role: Role, argv: list[str], log_file: IO[bytes]) -> _Process:
        """A robot from the fork server, or any child as a new interpreter of ``argv``."""
        if role == "robot" and self._fork_server is not None:
            try:
                return self._fork_server.fork(argv, log_file)
            except (OSError, ForkServerError) as exc:
                self._fork_server_failed(exc)
        return self._popen(argv, log_file)

    @staticmethod
    def _popen(argv: list[str], log_file: IO[bytes]) -> subprocess.Popen[bytes]:
        return subprocess.Popen(
            argv, stdin=subprocess.DEVNULL, stdout=log_file, stderr=subprocess.STDOUT,
            start_new_session=True, preexec_fn=_die_with_parent,
        )

    def restart(self, child: _Child) -> None:
        """Start ``child``'s ``argv`` again; its output goes on in the same log file."""
        with contextlib.suppress(OSError, ValueError):  # a full disk must not stop a restart
            child.log_file.write(f"--- restart {child.restarts + 1} ---\n".encode())
            child.log_file.flush()
        child.process = self._process(child.role, child.argv, child.log_file)
        child.restarts += 1
        child.reported = False
        child.seen_alive = False
        child.away_since = None
        child.said_away = False

    def by_role(self, *roles: Role) -> list[_Child]:
        return [c for c in self.children if c.role in roles]

    def stop(self, children: list[_Child], sig: signal.Signals) -> None:
        for c in children:
            if c.process.poll() is None:
                with contextlib.suppress(ProcessLookupError):
                    c.process.send_signal(sig)
        signalled = time.monotonic()
        deadline = signalled + STOP_GRACE_S
        for c in children:
            remaining = max(0.0, deadline - time.monotonic())
            try:
                c.process.wait(remaining)
            except subprocess.TimeoutExpired:
                if c.role == "recorder" and self._drains(c, signalled):
                    continue
                c.process.kill()
                c.process.wait()

    def _drains(self, recorder: _Child, signalled: float) -> bool:
        """Give a recorder that is still writing its backlog time while its file grows;
        True if it ended meanwhile."""
        def size() -> int:
            try:
                return (recorder.output or self.recording_path).stat().st_size
            except OSError:
                return -1

        before = size()
        while time.monotonic() - signalled < DRAIN_LIMIT_S:
            try:
                recorder.process.wait(DRAIN_PROGRESS_S)
                return True
            except subprocess.TimeoutExpired:
                now = size()
                if now <= before:
                    return False
                before = now
        return False

    def stop_all(self) -> None:
        """Robots and supervisor first, then the recorder (so it has everything), then the
        router."""
        self.stop(self.by_role("robot", "supervisor", "view"), signal.SIGTERM)
        self.stop(self.by_role("recorder"), signal.SIGINT)
        self.stop(self.by_role("router"), signal.SIGTERM)


def _report_death(child: _Child, out: TextIO) -> None:
    child.reported = True
    code = child.process.returncode
    if code is None:
        return
    try:
        how = f"signal {signal.Signals(-code).name}" if code < 0 else f"status {code}"
    except ValueError:
        how = f"signal {-code}"
    print(f"\n{child.role} {child.name!r} exited with {how}; last lines of {child.log_path}:",
          file=out)
    for line in child.tail():
        print(f"  | {line}", file=out)


def _child_plans(opts: LaunchOptions, scenario: Scenario, recording_path: Path,
                 layout: HostLayout | None = None) -> list[_ChildPlan]:
    """Every child of this launcher, in the order they start: its routers, the recorder
    (on the supervisor's host; with ``record = "per-host"`` one beside each of its
    routers, writing ``<recording>.<host>.mcap``) and the supervisor (on its host), then
    its robots; ``layout`` defaults to the one ``opts`` ask for."""
    if layout is None:
        layout = host_layout(scenario, opts.host, opts.listen)
    scen = [str(opts.scenario_path)] if opts.scenario_path is not None else []
    plans = []
    for router in layout.routers:
        name = "router" if router.host is None else f"router-{router.host}"
        links = [arg for c in router.connect for arg in ("--connect", c)]
        plans.append(_ChildPlan("router", router.host or "router", name,
                                ["router", "--listen", router.listen, *links]))
    sup: list[str] = []
    if layout.supervisor_endpoint is not None:
        connect = ["--connect", layout.supervisor_endpoint]
        sup = ["supervisor", *scen, *connect, "--wait-for-recorder"]
        if opts.lockstep:
            sup.append("--lockstep")
        if opts.duration_s is not None:
            sup += ["--duration-s", repr(opts.duration_s)]
        if scenario.record == "one":
            name = recorder_name(None)
            plans.append(_ChildPlan(
                "recorder", name, name,
                ["record", str(recording_path), "--fleet", scenario.name, *connect],
                recording_path))
    if scenario.record == "per-host":  # beside every router of this launcher
        for router in layout.routers:
            assert router.host is not None  # per-host needs [[hosts]]
            name = recorder_name(router.host)
            out = host_recording_path(recording_path, router.host)
            plans.append(_ChildPlan(
                "recorder", name, name,
                ["record", str(out), "--fleet", scenario.name, "--scenario",
                 str(opts.scenario_path), "--host", router.host, "--connect", router.local],
                out))
    if layout.supervisor_endpoint is not None:
        plans.append(_ChildPlan("supervisor", "supervisor", "supervisor", sup))
    for r in scenario.robots:
        if (endpoint := layout.robot_endpoints.get(r.id)) is not None:
            plans.append(_ChildPlan("robot", r.id, f"robot-{r.id}",
                                    ["robot", *scen, "--id", r.id, "--connect", endpoint]))
    if opts.foxglove is not None and layout.supervisor_endpoint is not None:
        view = ["view", *scen, "--fleet", scenario.name,
                "--connect", layout.supervisor_endpoint, "--foxglove", opts.foxglove]
        if opts.secure or scenario.secure:
            view.append("--receive-only")
        plans.append(_ChildPlan("view", "view", "view", view))
    return plans


def _resolve(opts: LaunchOptions) -> _Run:
    """The run ``opts`` ask for; writes the ``--secure`` config files, if asked."""
    scenario = load_scenario(opts.scenario_path, max_robots=opts.max_robots)
    layout = host_layout(scenario, opts.host, opts.listen)
    secure = opts.secure or scenario.secure or opts.secure_dir is not None
    _check_secure_dir(opts, secure)
    # With --secure, --zenoh-config gives only the TLS settings every process shares (a
    # host's folder has them in its router's config).
    tls_file = opts.zenoh_config
    if opts.secure_dir is not None and (opts.secure_dir / f"{ROUTER_CONFIG}.json5").is_file():
        tls_file = opts.secure_dir / f"{ROUTER_CONFIG}.json5"
    tls = tls_settings(tls_file) if secure and tls_file is not None else {}
    if secure:
        for router in layout.routers:
            for endpoint in (router.listen, *router.connect):
                if (why := insecure_endpoint_reason(endpoint, tls=bool(tls))) is not None:
                    raise LaunchError(f"--secure: {why}; listen on 127.0.0.1, or use a tls/ "
                                      "endpoint with TLS settings in --zenoh-config")
    for router in layout.routers:
        _check_listen(router.listen)
    if opts.foxglove is not None:
        if not layout.runs_supervisor:
            raise LaunchError(f"--foxglove: the live view runs beside the supervisor, on host "
                              f"{layout.supervisor_host!r}")
        check_address(opts.foxglove)
    duration_s = opts.duration_s if opts.duration_s is not None else scenario.duration_s
    recording_path = (opts.recording_path if opts.recording_path is not None
                      else default_log_path(scenario.name))
    recording_path.parent.mkdir(parents=True, exist_ok=True)
    if not secure:
        return _Run(scenario, duration_s, recording_path, {}, layout)
    if scenario.hosts:
        return _secure_hosts_run(opts, scenario, duration_s, recording_path, layout, tls)
    ids = FleetIdentities.generate([r.id for r in scenario.robots])
    folder = SecureFolder(recording_path.with_name(f"{recording_path.stem}.secure"))
    try:
        configs = write_secure_configs(folder, scenario.name, ids,
                                       {"transport": {"link": {"tls": tls}}} if tls else None)
    except BaseException:
        folder.remove()
        raise
    return _Run(scenario, duration_s, recording_path, configs, layout, folder)


def _check_secure_dir(opts: LaunchOptions, secure: bool) -> None:
    """``--secure-dir`` is one host's folder: for ``--host`` of a scenario with hosts."""
    if opts.secure_dir is not None and opts.host is None:
        raise LaunchError(f"--secure-dir {opts.secure_dir}: one host's folder, for --host "
                          "NAME; a rehearsal of every host writes its own folders")
    if secure and opts.host is not None and opts.secure_dir is None:
        raise LaunchError(f"--host {opts.host} of a secure run (--secure, or secure = true in "
                          "the scenario): the hosts' launchers must share the run's "
                          "credentials: write them once with formation secure init FLEET.toml "
                          f"OUTDIR, then give --secure-dir OUTDIR/{opts.host}")
    if opts.secure_dir is not None and opts.zenoh_config is not None:
        raise LaunchError("--zenoh-config with --secure-dir: the folder's configs already "
                          "hold the TLS settings given to formation secure init")


def _secure_hosts_run(opts: LaunchOptions, scenario: Scenario, duration_s: float,
                      recording_path: Path, layout: HostLayout, tls: dict[str, object]
                      ) -> _Run:
    """A secure run across hosts: every host's folder written for a rehearsal (removed at
    its end), or the one host's folder ``--secure-dir`` names. The launcher's own config
    is the one of the host whose router it watches through."""
    host_of_launcher = next(r.host for r in layout.routers if r.local == layout.launcher_endpoint)
    written: HostFolders | None = None
    if opts.secure_dir is not None:
        assert opts.host is not None  # _check_secure_dir
        try:
            configs = read_host_folder(opts.secure_dir, scenario, opts.host)
        except AccessError as exc:
            raise LaunchError(f"--secure-dir: {exc}") from None
    else:
        ids = FleetIdentities.for_scenario(scenario)
        written = write_host_folders(recording_path.with_name(f"{recording_path.stem}.secure"),
                                     scenario, ids,
                                     {"transport": {"link": {"tls": tls}}} if tls else None)
        configs = {user: path for host in written.configs.values()
                   for user, path in host.items()}
    configs["launcher"] = configs[f"launcher-{host_of_launcher}"]
    return _Run(scenario, duration_s, recording_path, configs, layout, written)


def _start(fleet: _Fleet, run: _Run, opts: LaunchOptions) -> None:
    """Start every child and say what was started."""
    layout = run.layout
    for plan in _child_plans(opts, run.scenario, run.recording_path, layout):
        fleet.spawn(plan, run.zenoh_config(plan.process_name, opts.zenoh_config))
    routers = ", ".join(r.listen if r.host is None else f"{r.host} {r.listen}"
                        for r in layout.routers)
    here = ("" if opts.host is None else
            f"host {opts.host!r} ({len(layout.robot_endpoints)} of them here), ")
    print(f"fleet {run.scenario.name!r}: {len(run.scenario.robots)} robots, {here}"
          f"{'lockstep' if opts.lockstep else 'real time'}, {run.duration_s:g} s, "
          f"router{'s' if len(layout.routers) > 1 else ''} {routers}; logs beside "
          f"{run.recording_path}", file=opts.out)
    if run.scenario.record == "per-host":
        files = ", ".join(f"{c.name} {c.output}" for c in fleet.by_role("recorder"))
        print(f"recording per host: {files}", file=opts.out)
    if not layout.runs_supervisor:
        who = ("the supervisor runs" if run.scenario.record == "per-host"
               else "the supervisor and recorder run")
        print(f"{who} on host {layout.supervisor_host!r}", file=opts.out)
    if run.secure_configs:
        operator = run.secure_configs.get("operator")
        routers_ = "the routers admit" if len(layout.routers) > 1 else "the router admits"
        print(f"secure: {routers_} only this run's processes"
              + (f"; operator commands need --zenoh-config {operator}" if operator else ""),
              file=opts.out)
    if opts.foxglove is not None:
        host, port = parse_address(opts.foxglove)  # checked free in _resolve
        print(f"foxglove: open {ws_url(host, port)} in Foxglove, or {app_link(host, port)}",
              file=opts.out)


class _StartWatch:
    """What the launcher asks while its own session waits for the router: the policy for
    every child that ended meanwhile (a router killed then is restarted under its rule,
    as later: the fleet may already be running), and whether waiting is pointless."""

    def __init__(self, fleet: _Fleet, scenario: Scenario, listen: str, t0: float,
                 out: TextIO) -> None:
        self._fleet, self._scenario, self._listen = fleet, scenario, listen
        self._t0, self._out = t0, out
        self.exit_code: int | None = None
        """The run's exit code once the policy ended it while waiting."""

    def why_give_up(self) -> str | None:
        self.exit_code = _look_at_children(self._fleet, self._scenario, self._out)
        if self.exit_code is not None:
            return "the run ended while waiting for the router"
        if time.monotonic() - self._t0 > ROUTER_TIMEOUT_S:
            return f"no answer from the router at {self._listen} after {ROUTER_TIMEOUT_S:g} s"
        return None


@dataclass(frozen=True)
class _Outcome:
    """How the run ended: its exit code, and whether it got far enough (the router
    reached) for a recording worth a summary."""

    exit_code: int
    summarise: bool = True
    never_up: tuple[str, ...] = ()
    """Robots never seen alive (a host that did not come up): the summary does not count
    them as followers that never had a usable leader state."""


def _look_at_children(fleet: _Fleet, scenario: Scenario, out: TextIO) -> int | None:
    """Apply the policy to every child that ended since the last look; the run's exit
    code once it must end, else None."""
    decisions = []
    for child in fleet.children:
        if child.reported or (ended := child.ended()) is None:
            continue
        rule = None
        if child.role == "robot":
            robot = scenario.robot_by_id(child.name)
            rule = RestartRule(robot.restart, robot.max_restarts)
        if child.role == "router":
            rule = RestartRule(scenario.router.restart, scenario.router.max_restarts)
            decision = decide_router(ended, rule)
        else:
            decision = decide(ended, rule, scenario.on_failure)
        if decision.report:
            _report_death(child, out)
        if child.role == "view":
            print("the live view is gone; the run carries on without it", file=out)
        if decision.action is Action.RESTART and rule is not None:
            what = (f"robot {child.name!r}" if child.role == "robot" else "the router"
                    if child.name == "router" else f"the router of host {child.name!r}")
            print(f"restarting {what} ({child.restarts + 1} of {rule.max_restarts})", file=out)
            fleet.restart(child)
        decisions.append(decision)
    return run_exit_code(decisions)


def _look_at_liveliness(fleet: _Fleet, watch: _Watch, fleet_name: str, out: TextIO) -> None:
    """Name every child whose token went while its process runs (hung), and every one
    that answers again; judge nobody while the launcher itself has no router."""
    now = time.monotonic()
    linked = watch.linked()
    for child in fleet.children:
        if child.role == "router" or child.process.poll() is not None:
            continue
        alive = watch.is_alive(alive_key(fleet_name, child.role, child.name))
        if alive:
            child.seen_alive = True
            if child.away_since is not None:
                away = now - child.away_since
                if child.said_away:
                    child.away_s += away
                    print(f"{child.role} {child.name!r} answers again after {away:.1f} s",
                          file=out)
                child.away_since = None
                child.said_away = False
            continue
        if not child.seen_alive:
            continue
        if not linked:
            child.away_since = None  # everyone's token is gone with the router: no word
            continue
        if child.away_since is None:
            child.away_since = now
        elif not child.said_away and now - child.away_since >= AWAY_GRACE_S:
            child.said_away = True
            print(f"\n{child.role} {child.name!r} is not answering: its liveliness is gone "
                  f"while its process {child.process.pid} still runs (hung?)", file=out)


def _away_summary(fleet: _Fleet) -> str | None:
    """One line of the time each child was away (hung) during the run, or None."""
    now = time.monotonic()
    away = []
    for c in fleet.children:
        total = c.away_s + (now - c.away_since if c.said_away and c.away_since else 0.0)
        if total > 0.0:
            away.append(f"{c.role} {c.name!r} {total:.1f} s")
    if not away:
        return None
    return "away (hung, not answering): " + ", ".join(away)


@dataclass
class _Progress:
    """The live progress line: redrawn in place on a terminal, one line each time else."""

    out: TextIO
    tty: bool
    quiet: bool
    duration_s: float
    asked_at: float = 0.0

    def update(self, watch: _Watch) -> None:
        now = time.monotonic()
        period = PROGRESS_PERIOD_TTY_S if self.tty else PROGRESS_PERIOD_S
        if not self.quiet and now - self.asked_at >= period:
            self.asked_at = now
            watch.ask_status()
        if (text := watch.line(self.duration_s)) is not None:
            print(("\r\x1b[2K" + text) if self.tty else text,
                  end="" if self.tty else "\n", file=self.out, flush=True)


def _watch_run(fleet: _Fleet, watch: _Watch, run: _Run, progress: _Progress,
               shutdown: ShutdownFlag, t0: float) -> _Outcome:
    """Look at the fleet every ``POLL_S`` until the policy or a signal ends the run (on a
    host without the supervisor: until its robots are done, or the supervisor is gone)."""
    out = progress.out
    # robots, recorders, supervisor
    expected = len(run.scenario.robots) + len(recorder_names(run.scenario)) + 1
    all_alive = False
    remote = _RemoteSupervisor(watch, run, t0) if not run.layout.runs_supervisor else None
    while True:
        if shutdown.wait(POLL_S):
            print(f"\n{shutdown.signal_name}: stopping the fleet", file=out)
            return _Outcome(EXIT_INTERRUPTED)
        if not all_alive and watch.seen_count() >= expected:
            all_alive = True
            print(f"all {len(run.scenario.robots)} robots alive after "
                  f"{time.monotonic() - t0:.2f} s", file=out)
        if (exit_code := _look_at_children(fleet, run.scenario, out)) is not None:
            never_up: tuple[str, ...] = ()
            if not all_alive and run.layout.runs_supervisor:
                lines = missing_hosts(run.scenario, watch.was_seen)
                for line in lines:
                    print(line, file=out)
                if lines and exit_code == EXIT_OK:
                    print('the run went on without them (on_failure = "continue")', file=out)
                never_up = tuple(r.id for r in run.scenario.robots if not watch.was_seen(
                    alive_key(run.scenario.name, "robot", r.id)))
            return _Outcome(exit_code, never_up=never_up)
        if remote is not None and (ended := remote.ended(fleet, out, time.monotonic())
                                   ) is not None:
            return ended
        _look_at_liveliness(fleet, watch, run.scenario.name, out)
        progress.update(watch)


def missing_hosts(scenario: Scenario, is_alive: Callable[[str], bool]) -> list[str]:
    """A line for each host some of whose robots are not alive (``is_alive`` of a
    liveliness key), naming them; none for a fleet without ``[[hosts]]``."""
    return missing_by_host(scenario, [
        r.id for r in scenario.robots if not is_alive(alive_key(scenario.name, "robot", r.id))])


class _RemoteSupervisor:
    """The end of the run as a launcher of a host without the supervisor sees it: its own
    robots are all done (or, with none, the supervisor came and went), or the supervisor
    never came within the startup timeout, or it went and robots of this host still run
    ``SUPERVISOR_GONE_S`` later (it failed, or the run was stopped). The startup timeout
    is the scenario's ``startup_timeout_s``, the supervisor's own wait for every robot.

    A supervisor that goes while fewer routers answer than the scenario has hosts is cut
    off from this host, not gone: the host's robots go on as their leaders allow, and the
    launcher waits for the link (asking again every ``CUT_CHECK_S``), says when the
    supervisor answers again, and stops the host only if it is still cut off
    ``CUT_PAST_END_S`` after the run's duration. One that went while every router
    answered is gone for good, even once its host's router stops too (at the end of a run
    the supervisor's host stops its router last)."""

    def __init__(self, watch: _Watch, run: _Run, t0: float) -> None:
        self._watch, self._run, self._t0 = watch, run, t0
        self._key = alive_key(run.scenario.name, "supervisor", "supervisor")
        self._seen = False
        self._gone_since: float | None = None
        self._cut_since: float | None = None
        self._checked_at = -math.inf

    def ended(self, fleet: _Fleet, out: TextIO, now: float) -> _Outcome | None:
        """How this host's run ended, at monotonic time ``now``; None while it goes on."""
        alive = self._watch.is_alive(self._key)
        self._seen = self._seen or alive
        running = [c.name for c in fleet.by_role("robot") if c.process.poll() is None]
        if fleet.by_role("robot") and not running:
            return _Outcome(EXIT_OK)
        where = f"host {self._run.layout.supervisor_host!r}"
        if alive and self._cut_since is not None:
            print(f"{self._here()} rejoined: the supervisor on {where} answers again, "
                  f"{now - self._cut_since:.1f} s after this host found itself cut off",
                  file=out)
            self._cut_since = None
        # Without a router of its own, the launcher sees every token gone: no word.
        gone = self._seen and not alive and self._watch.linked()
        if not gone:
            self._gone_since = None
        elif not running:  # a host with no robots: the run is over
            return _Outcome(EXIT_OK)
        elif self._gone_since is None and self._cut_off(now, out):
            if now - self._t0 > self._run.duration_s + CUT_PAST_END_S:
                print(f"{self._here()} still cut off from {where} "
                      f"{CUT_PAST_END_S:g} s past the run's duration; stopping this "
                      "host", file=out)
                return _Outcome(EXIT_FAILED)
            return None
        elif self._gone_since is None:
            self._gone_since = now
        if self._gone_since is not None and now - self._gone_since > SUPERVISOR_GONE_S:
            print(f"the supervisor on {where} is gone and {', '.join(running)} still "
                  f"run{'s' if len(running) == 1 else ''} {SUPERVISOR_GONE_S:g} s later; "
                  "stopping this host", file=out)
            return _Outcome(EXIT_FAILED)
        timeout_s = self._run.scenario.startup_timeout_s
        if not self._seen and now - self._t0 > timeout_s:
            print(f"no supervisor from {where} after {timeout_s:g} s; stopping this host",
                  file=out)
            return _Outcome(EXIT_FAILED)
        return None

    def _here(self) -> str:
        return f"host {self._run.layout.routers[0].host!r}"

    def _cut_off(self, now: float, out: TextIO) -> bool:
        """Whether this host is cut off from some other host (fewer routers answer than
        the scenario has hosts), asked at most every ``CUT_CHECK_S``."""
        if now - self._checked_at < CUT_CHECK_S:
            return self._cut_since is not None
        self._checked_at = now
        hosts = len(self._run.scenario.hosts)
        answering = self._watch.routers_answering(CUT_QUERY_TIMEOUT_S)
        if answering >= hosts:
            return False
        if self._cut_since is None:
            self._cut_since = now
            print(f"{self._here()} is cut off: the supervisor on host "
                  f"{self._run.layout.supervisor_host!r} is out of reach, and {answering} of "
                  f"{hosts} hosts' routers answer; its robots go on as their leaders allow "
                  "until the link returns", file=out)
        return True


def _run_children(fleet: _Fleet, run: _Run, opts: LaunchOptions, shutdown: ShutdownFlag
                  ) -> _Outcome:
    """Start the children, wait for the router, watch the run; the ``with`` blocks close
    the launcher's own subscriber and session before the caller stops the fleet."""
    out = opts.out
    t0 = time.monotonic()
    _start(fleet, run, opts)
    progress = _Progress(out, tty=out.isatty() and not opts.quiet, quiet=opts.quiet,
                         duration_s=run.duration_s)
    try:
        endpoint = run.layout.launcher_endpoint
        router = next(c for c, r in zip(fleet.by_role("router"), run.layout.routers, strict=True)
                      if r.local == endpoint)
        config = client_config(endpoint,
                               extra_config=run.zenoh_config("launcher", opts.zenoh_config))
        starting = _StartWatch(fleet, run.scenario, endpoint, t0, out)
        with contextlib.ExitStack() as stack:
            try:
                session = stack.enter_context(open_session(
                    config, shutdown, give_up=starting.why_give_up))
            except ShutdownBeforeOpenError:
                print(f"\n{shutdown.signal_name}: stopping the fleet", file=out)
                return _Outcome(EXIT_INTERRUPTED, summarise=False)
            except SessionError as exc:
                if starting.exit_code is not None:  # the policy said why, child by child
                    return _Outcome(starting.exit_code, summarise=False)
                print(f"formation run: {exc}; the router's log: {router.log_path}", file=out)
                return _Outcome(EXIT_FAILED, summarise=False)
            watch = stack.enter_context(
                _Watch(session, run.scenario.name, progress=not opts.quiet))
            return _watch_run(fleet, watch, run, progress, shutdown, t0)
    finally:
        if progress.tty:
            print(file=out)


def run_fleet(opts: LaunchOptions) -> int:
    """Launch, run and stop a whole fleet; returns the exit code of ``formation run``."""
    run = _resolve(opts)
    shutdown = ShutdownFlag()
    try:
        with _Fleet(run.recording_path, opts.out, _ForkServer()) as fleet:
            outcome = _run_children(fleet, run, opts, shutdown)
    finally:
        if run.secure_folder is not None:  # the run's credentials die with it
            run.secure_folder.remove()
    recorders = fleet.by_role("recorder")
    files = [c.output or run.recording_path for c in recorders]
    if not run.layout.runs_supervisor:
        if outcome.exit_code == EXIT_OK:
            where = (f"its recording: {', '.join(map(str, files))}; the run's summary" if files
                     else "the run's recording")
            print(f"host {opts.host!r}: its robots are done; {where} is on host "
                  f"{run.layout.supervisor_host!r}", file=opts.out)
        return max(outcome.exit_code, _recorder_deaths(recorders, opts.out))
    if not outcome.summarise:
        return outcome.exit_code
    exit_code = max(outcome.exit_code, _recorder_deaths(recorders, opts.out))
    if (away := _away_summary(fleet)) is not None:
        print(away, file=opts.out)
    if run.scenario.record == "per-host" and opts.host is not None:
        print(f"the summary is of host {opts.host!r}'s own recording only: the other hosts' "
              "files are on their machines (formation merge them with this one)",
              file=opts.out)
    record: Path | list[Path] = files[0] if len(files) == 1 else files
    # The robots whose states the files hold: with a recorder per host, those of the
    # hosts whose recorders ran here.
    recorded = None if run.scenario.record == "one" else [
        rid for r in run.layout.routers if r.host is not None
        for rid in run.scenario.robots_on(r.host)]
    try:
        starved = _print_summary(record, run.scenario, run.duration_s, opts.out, recorded,
                                 never_up=outcome.never_up)
    except Exception as exc:  # whatever went wrong, the summary must not hide the path
        print(f"no summary: {type(exc).__name__}: {exc}", file=opts.out)
        print(f"recording: {', '.join(map(str, files))}", file=opts.out)
        return max(exit_code, EXIT_FAILED)
    if starved and exit_code == 0:
        exit_code = EXIT_FAILED
    return exit_code


def _recorder_deaths(recorders: list[_Child], out: TextIO) -> int:
    """Name every recorder that did not end well; the exit code that makes the run."""
    exit_code = EXIT_OK
    for c in recorders:
        if c.process.returncode not in (0, None):
            if not c.reported:
                _report_death(c, out)
            exit_code = EXIT_FAILED
    return exit_code


def _print_summary(record: Path | list[Path], scenario: Scenario, duration_s: float,
                   out: TextIO, recorded: list[str] | None = None,
                   never_up: tuple[str, ...] = ()) -> list[str]:
    """Print the run's summary (of its recording, or of the hosts' recordings read as
    one); returns the followers that never had a usable leader state (a run where one did
    not fails). ``recorded`` are the robots whose states the files hold (None: all);
    those in ``never_up`` (robots that never came up, named already) are not counted."""
    from bus.recording import LogReader
    from bus.recording.merge import LogSet
    from supervisor.offline.analysis import analyze_series, starved_followers
    from supervisor.offline.latency import sequence_gaps
    from supervisor.offline.log_series import load_series
    from supervisor.offline.report import print_follower_table, print_warnings

    names = str(record) if isinstance(record, Path) else ", ".join(map(str, record))
    label = "recording" if isinstance(record, Path) else "recordings"
    try:
        log = load_series(record)
    except (FormationError, OSError) as exc:
        print(f"no usable recording: {exc}", file=out)
        print(f"{label}: {names}", file=out)
        return []
    report = analyze_series(names, log)
    print_follower_table(report.followers, out)
    expected = tick_count(duration_s, scenario.control_rate_hz) + 1
    gaps = 0
    received: dict[str, int] = {}
    for rid, series in log.robots.items():
        gaps += sequence_gaps(series.seq)
        received[rid] = len(set(series.seq.tolist()))
    cut = " (file cut short: " + str(log.problem) + ")" if log.truncated else ""
    print(summary_line(log.message_count, gaps, received, expected) + cut, file=out)
    counts = (LogReader(record) if isinstance(record, Path) else LogSet(record)
              ).recorder_counts()
    if counts is not None and counts.dropped:
        who = ("the recorder", "it", "its queue was") if isinstance(record, Path) else (
            "the recorders", "they", "their queues were")
        print(f"{who[0]} dropped {counts.dropped} of the {counts.received} messages {who[1]} "
              f"received ({who[2]} full)", file=out)
    if counts is not None and (counts.invalid or counts.over_cap):
        print(f"the recorder kept {counts.invalid + counts.over_cap} messages on its raw "
              f"channel: {counts.invalid} invalid or off the fleet's keys, {counts.over_cap} "
              "valid past its channel cap (formation info shows them)", file=out)
    starved = [rid for rid in starved_followers(log, scenario)
               if (recorded is None or rid in recorded) and rid not in never_up]
    print_warnings(report.model_copy(update={"starved": starved}), out)
    print(f"{label}: {names}", file=out)
    return starved


def summary_line(messages: int, lost: int, received: dict[str, int], expected: int) -> str:
    """The run's counts: messages recorded, lost in transit (gaps in ``seq``), and robot
    states against a full run's ``expected`` per robot, per robot when some fall short
    (an interrupted run), never a total against a per-robot figure."""
    head = f"{messages:,} messages recorded, {lost:,} lost (gaps in seq)"
    short = {rid: n for rid, n in sorted(received.items()) if n < expected}
    if not short:
        return f"{head}; every robot sent all {expected:,} states of a full run"
    each = ", ".join(f"{rid} {n:,}" for rid, n in short.items())
    total_short = sum(expected - n for n in short.values())
    return (f"{head}; robot states of the {expected:,} per robot a full run has: {each} "
            f"({total_short:,} short in all)")
