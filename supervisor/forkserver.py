"""The robots' fork server: one process imports the robot code once and forks every robot.

``formation run`` starts it (``python -m supervisor.forkserver <fd>``, fd one end of a
``SOCK_SEQPACKET`` socket pair) before any robot, and it never opens a zenoh session: it
imports ``supervisor.cli`` and everything a robot imports, checks that it runs one thread
only (numpy's OpenBLAS would start a pool: ``OPENBLAS_NUM_THREADS=1``), freezes the
imported objects out of the garbage collector's reach (``gc.freeze``, so the pages stay
shared copy-on-write), says ``ready`` and then serves requests, one at a time.

A request is the command line one robot process would have (``python -u -m
supervisor.cli robot ...``) as JSON, with its log file's
descriptor passed beside it (``SCM_RIGHTS``). The server forks twice: the middle process
starts a new session and exits at once, so the robot is orphaned to the launcher, which
made itself a child subreaper (``PR_SET_CHILD_SUBREAPER``): the robot is the launcher's
child, waited for and signalled like any other, with its own pid. The reply is its pid
(``pid <n>``) or ``error <why>``. The robot then points stdout and stderr at its log file,
asks for SIGTERM when the launcher dies (``PR_SET_PDEATHSIG``) and runs
``supervisor.cli.main`` with its arguments, exactly as ``python -m supervisor.cli`` would.
"""

from __future__ import annotations

import contextlib
import ctypes
import gc
import json
import os
import signal
import socket
import sys
import threading
import time

import supervisor.cli
from robots.node import process as _robot_process  # noqa: F401  (imported to be shared)

__all__ = ["MAX_REQUEST_BYTES", "main"]

MAX_REQUEST_BYTES = 65536
_PR_SET_PDEATHSIG = 1
_REPARENT_WAIT_S = 2.0


def _threads() -> int:
    """Threads of this process as the kernel counts them (Python's and native ones)."""
    return len(os.listdir("/proc/self/task"))


def _fork_robot(args: list[str], log_fd: int, launcher_pid: int) -> tuple[int, bool]:
    """Fork the robot for ``args``: (its pid, False) in the server, (0, True) in the robot."""
    read_fd, write_fd = os.pipe()
    middle = os.fork()
    if middle == 0:
        robot = 0
        try:
            os.close(read_fd)
            os.setsid()
            # Before the fork, so the robot has its command line from its first instant.
            _set_cmdline(args)
            robot = os.fork()
            if robot > 0:
                os.write(write_fd, b"%d" % robot)
        except BaseException:
            os._exit(1)
        if robot == 0:
            os.close(write_fd)
            return 0, True
        os._exit(0)  # the middle process only hands the robot over
    os.close(write_fd)
    os.waitpid(middle, 0)
    with open(read_fd, "rb") as pipe:
        text = pipe.read()
    if not text:
        raise OSError("the middle process ended before forking the robot")
    return int(text), False


def _set_cmdline(argv: list[str]) -> None:
    """Write ``argv`` over this process's argument area (what /proc/<pid>/cmdline shows),
    NUL-separated and NUL-padded; cut short if it does not fit. The launcher pads the
    server's arguments with spaces to make the room, so a robot's command line reads as a
    spawned robot's does (tools and tests find robots by it)."""
    with open("/proc/self/stat", "rb") as f:
        fields = f.read().rpartition(b")")[2].split()
    start, end = int(fields[45]), int(fields[46])  # arg_start, arg_end (fields 48, 49)
    room = end - start
    data = b"\0".join(a.encode() for a in argv)[:room - 1]
    ctypes.memmove(start, data.ljust(room, b"\0"), room)


def _become_robot(log_fd: int, launcher_pid: int, argv: list[str]) -> None:
    """In the robot: wait to be the launcher's child, ask for SIGTERM when it dies, and
    write to the log file."""
    deadline = time.monotonic() + _REPARENT_WAIT_S
    while os.getppid() != launcher_pid and time.monotonic() < deadline:
        time.sleep(0.001)
    with contextlib.suppress(OSError, AttributeError):
        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)
    if os.getppid() != launcher_pid:  # the launcher died already, or never adopted it
        os._exit(1)
    sys.argv = [supervisor.cli.__file__, *argv[argv.index("supervisor.cli") + 1:]]
    devnull = os.open(os.devnull, os.O_RDONLY)
    os.dup2(devnull, 0)
    os.close(devnull)
    os.dup2(log_fd, 1)
    os.dup2(log_fd, 2)
    os.close(log_fd)
    # As ``python -u``: every line reaches the log file as it is written.
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(AttributeError, ValueError):
            stream.reconfigure(line_buffering=True, write_through=True)  # type: ignore[union-attr]
    # The imported objects stay frozen: a collection that visited them would write to
    # every page they are on and copy it.


def _serve(sock: socket.socket, launcher_pid: int) -> tuple[list[str], int] | None:
    """Answer requests until the launcher closes its end (None), or, in a forked robot,
    return its arguments and log descriptor."""
    while True:
        data, fds, _flags, _addr = socket.recv_fds(sock, MAX_REQUEST_BYTES, 1)
        if not data:
            return None
        try:
            args = json.loads(data)
            if (not isinstance(args, list) or not all(isinstance(a, str) for a in args)
                    or "supervisor.cli" not in args or len(fds) != 1):
                raise ValueError("expected a JSON list of strings with supervisor.cli, "
                                 "and one descriptor")
            pid, in_robot = _fork_robot(args, fds[0], launcher_pid)
        except (OSError, ValueError) as exc:
            for fd in fds:
                os.close(fd)
            sock.send(f"error {' '.join(str(exc).split())}".encode())
            continue
        if in_robot:
            sock.close()
            return args, fds[0]
        os.close(fds[0])
        sock.send(b"pid %d" % pid)


def main(argv: list[str] | None = None) -> int:
    """Serve the launcher on the socket whose descriptor is ``argv[0]``; in each forked
    robot, run it and return its exit code."""
    fd = int((sys.argv[1:] if argv is None else argv)[0])
    launcher_pid = os.getppid()
    sock = socket.socket(fileno=fd)
    if threading.active_count() != 1 or _threads() != 1:
        sock.send(f"error {_threads()} threads before forking (expected 1)".encode())
        return 1
    gc.collect()
    gc.freeze()
    sock.send(b"ready")
    try:
        robot = _serve(sock, launcher_pid)
    except KeyboardInterrupt:
        return 0
    if robot is None:
        return 0
    argv, log_fd = robot
    _become_robot(log_fd, launcher_pid, argv)
    return supervisor.cli.main(sys.argv[1:])


if __name__ == "__main__":
    sys.exit(main())
