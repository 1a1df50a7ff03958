"""Log commands on files made to exhaust or crash them: a zstd bomb, 65,535 channels, a
channel without its schema, keys with an empty segment, a wildcard or 100,000 levels, a
scenario nested 100,000 deep. Each ends bounded in time and memory, with one line and
exit 2 or with the file's good part read and the rest named; never a traceback."""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import pytest
from hostile_logs import write_bomb, write_many_channels, write_odd_channels

from bus.recording import MAX_CHANNELS
from fleet_helpers import free_endpoint
from supervisor.cli import main

ODD = ["missing-schema", "empty-segment", "wildcard", "deep-topic", "deep-scenario"]
FILE_COMMANDS = ["info", "info --scan", "analyze", "repair", "export"]


def _args(command: str, log: Path, out: Path) -> list[str]:
    words = command.split()
    if words[0] == "repair":
        return [*words, str(log), str(out)]
    if words[0] == "export":
        return [*words, str(log), "--foxglove", str(out)]
    return [*words, str(log)]


@pytest.fixture(scope="module")
def bombs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """A GiB of zeros in one zstd chunk of ~33 KB: its record states the truth
    (``states-gib``) or 256 KiB (``states-little``)."""
    folder = tmp_path_factory.mktemp("bombs")
    paths = {"states-gib": folder / "gib.mcap", "states-little": folder / "little.mcap"}
    assert write_bomb(paths["states-gib"]) < 64_000
    write_bomb(paths["states-little"], claimed_bytes=256 * 1024)
    return paths


@pytest.mark.parametrize("command", FILE_COMMANDS)
@pytest.mark.parametrize("bomb", ["states-gib", "states-little"])
def test_a_zstd_bomb_is_refused_in_one_line_or_skipped_as_damage_never_inflated(
    bombs: dict[str, Path], bomb: str, command: str, tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    out = tmp_path / "out.mcap"
    code = main(_args(command, bombs[bomb], out))
    captured = capsys.readouterr()
    why = "states 1,073,741,855 bytes" if bomb == "states-gib" else "inflates to more than"
    if command in ("analyze", "export"):  # readers that stop at damage refuse the file
        assert code == 2
        lines = captured.err.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith(f"formation {command}: ") and why in lines[0]
        assert not out.exists()
    else:  # readers made to go past damage name it and skip it
        assert code == 0, captured.err
        assert f"InflateError: a zstd chunk {why}" in captured.out or why in captured.out
    assert "Traceback" not in captured.err


@pytest.mark.parametrize("command", FILE_COMMANDS)
@pytest.mark.parametrize("odd", ODD)
def test_an_odd_channel_ends_in_one_line_or_is_read_past_never_a_traceback(
    odd: str, command: str, tmp_path: Path, capsys: pytest.CaptureFixture[str],
) -> None:
    log = tmp_path / f"{odd}.mcap"
    write_odd_channels(log, odd)
    out = tmp_path / "out.mcap"
    t0 = time.process_time()  # CPU time: the pure tests run at niceness 19
    code = main(_args(command, log, out))
    seconds = time.process_time() - t0
    captured = capsys.readouterr()
    assert "Traceback" not in captured.err
    assert seconds < 10.0  # a 100,000-level key once cost gigabytes and minutes
    if code == 2:
        lines = captured.err.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith(f"formation {command.split()[0]}: ")
    else:
        assert code == 0, captured.err
        if command.startswith("info"):
            assert "formation/f/robot/leader/state" in captured.out  # the good channel


def test_a_scenario_nested_100000_deep_is_one_line_for_analyze(
    tmp_path: Path, capsys: pytest.CaptureFixture[str],
) -> None:
    log = tmp_path / "deep.mcap"
    write_odd_channels(log, "deep-scenario")
    assert main(["analyze", str(log)]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and "scenario metadata does not validate" in lines[0], lines


# ------------------------------------------------- measured in a process of its own


@dataclass(frozen=True)
class _Ended:
    code: int
    seconds: float
    max_rss_mb: float
    stdout: str
    stderr: str


def _measured(args: list[str], timeout_s: float, cwd: Path) -> _Ended:
    """Run ``formation ARGS``; its exit code, CPU time and peak resident memory (its own,
    from ``wait4``). CPU time, not wall time: these tests run beside the timed fleets at
    niceness 19, where a process can wait seconds for a core. A hang costs no CPU: the
    process is killed at ``timeout_s`` of wall time, and then its seconds are infinite."""
    out, err = cwd / "stdout.txt", cwd / "stderr.txt"
    killed = threading.Event()

    def kill(pid: int) -> None:
        killed.set()
        os.kill(pid, signal.SIGKILL)

    with out.open("w") as o, err.open("w") as e:
        proc = subprocess.Popen([sys.executable, "-m", "supervisor.cli", *args], stdout=o,
                                stderr=e, cwd=cwd)
        timer = threading.Timer(timeout_s, kill, (proc.pid,))
        timer.start()
        try:
            _, status, usage = os.wait4(proc.pid, 0)
        finally:
            timer.cancel()
    seconds = math.inf if killed.is_set() else usage.ru_utime + usage.ru_stime
    proc.returncode = os.waitstatus_to_exitcode(status)
    return _Ended(proc.returncode, seconds, usage.ru_maxrss / 1024.0,
                  out.read_text(), err.read_text())


# A plain run of these commands peaks at 55-65 MB here; inflating the bomb took 2.1 GB
# and 4-10 s. 300 MB and 10 s leave room for a loaded machine, nowhere near a GiB.
BOMB_RSS_MB = 300.0
BOMB_SECONDS = 10.0


@pytest.mark.untimed
@pytest.mark.fleet
@pytest.mark.parametrize("command", [*FILE_COMMANDS, "replay"])
def test_the_bomb_costs_a_command_neither_a_gib_nor_seconds(
    bombs: dict[str, Path], command: str, tmp_path: Path,
) -> None:
    for bomb in ("states-gib", "states-little"):
        args = _args(command, bombs[bomb], tmp_path / "out.mcap")
        if command == "replay":  # refused before it connects anywhere
            args += ["--rate", "0", "--connect", free_endpoint()]
        ended = _measured(args, 60.0, tmp_path)
        assert ended.code in (0, 2), ended.stderr
        assert ended.max_rss_mb < BOMB_RSS_MB and ended.seconds < BOMB_SECONDS, (bomb, ended)
        assert "Traceback" not in ended.stderr
        (tmp_path / "out.mcap").unlink(missing_ok=True)


@pytest.fixture(scope="module")
def many_channels(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("many") / "many.mcap"
    write_many_channels(path, MAX_CHANNELS)
    return path




@pytest.mark.untimed
@pytest.mark.fleet
def test_65535_channels_replay_in_seconds_not_minutes(
    many_channels: Path, router: str, tmp_path: Path,
) -> None:
    # Measured 5.7 s here; one declared publisher per key took over 900 s (quadratic).
    ended = _measured(["replay", str(many_channels), "--rate", "0", "--connect", router],
                      120.0, tmp_path)
    assert ended.code == 0, ended.stderr
    assert f"sent {MAX_CHANNELS:,} messages in 1 pass" in ended.stdout
    assert ended.seconds < 60.0, ended


@pytest.mark.untimed
@pytest.mark.fleet
def test_65535_channels_export_ends_in_one_line_naming_the_channel_limit(
    many_channels: Path, tmp_path: Path,
) -> None:
    out = tmp_path / "out.mcap"
    ended = _measured(["export", str(many_channels), "--foxglove", str(out)], 120.0, tmp_path)
    assert ended.code == 2
    last = ended.stderr.strip().splitlines()[-1]
    assert last.startswith("formation export: the export needs more than the 65,535 channels")
    assert "Traceback" not in ended.stderr and not out.exists()
    assert not list(tmp_path.glob("*.part"))
    # Refused from the file's summary before any pass (a pass over it took 12.6 s here,
    # linear, 0.2 ms a message; the bound only catches a read gone quadratic again).
    assert ended.seconds < 60.0, ended
    assert "the log declares 65,535" in last


@pytest.mark.untimed
@pytest.mark.fleet
@pytest.mark.parametrize("command", ["info --scan", "analyze", "repair"])
def test_65535_channels_read_in_linear_time(
    many_channels: Path, command: str, tmp_path: Path,
) -> None:
    ended = _measured(_args(command, many_channels, tmp_path / "out.mcap"), 120.0, tmp_path)
    assert ended.code == 0, ended.stderr
    assert ended.seconds < 60.0, ended  # measured 4-10 s
