"""Every log command ends on SIGTERM (and SIGINT) within a second, whatever it is doing:
each is started on a large generated file, signalled once its progress line shows it is
busy, and must have ended, exit 130, nothing half-written left, within ``BOUND_S``.

Why a second holds: the file verbs turn SIGTERM into the interrupt Python raises between
two bytecodes of the main thread, and replay checks its flag before every message and
while reading; the longest step that holds either off is one chunk inflated (256 KiB
here, at most 100 times its compressed bytes anywhere: milliseconds), one simulated
tick or one put. What is left is the interpreter's exit (~0.1 s, measured 0.06-0.14 s).
"""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from hostile_logs import write_states

from fleet_helpers import fleet_toml, follower

pytestmark = pytest.mark.fleet

BOUND_S = 1.0
"""From the signal to the process's end (the issue's bound)."""
_HELPER = Path(__file__).with_name("prompt_progress.py")
LONG = fleet_toml("long", 20000.0, follower("follower"))
"""A scenario that simulates for minutes."""


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """A recording of 400,000 states (seconds to read), the same cut short (no summary:
    ``info`` must scan it), and a scenario that simulates for minutes."""
    folder = tmp_path_factory.mktemp("busy")
    big = folder / "big.mcap"
    write_states(big, 400_000)
    cut = folder / "cut.mcap"
    cut.write_bytes(big.read_bytes()[: big.stat().st_size * 2 // 3])
    scenario = folder / "long.toml"
    scenario.write_text(LONG, encoding="utf-8")
    return {"big": big, "cut": cut, "scenario": scenario, "folder": folder}




def _ended_after_signal(args: list[str], sig: signal.Signals = signal.SIGTERM, *,
                        deaf: bool = False) -> tuple[float | None, int | None, str]:
    """Start ``formation ARGS``, wait for its first progress line (bounded), signal it,
    and return (seconds from the signal to its end, or None if it had not ended within
    ``BOUND_S``; its exit code; its stderr)."""
    extra = ["--ignore-sigterm"] if deaf else []
    proc = subprocess.Popen([sys.executable, str(_HELPER), *extra, *args],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stderr is not None
        seen = []
        for line in proc.stderr:  # ends at EOF if the command finishes first
            seen.append(line)
            if "%)" in line:
                break
        assert proc.poll() is None, f"it ended before it was busy: {''.join(seen)}"
        t0 = time.monotonic()
        proc.send_signal(sig)
        try:
            proc.wait(timeout=BOUND_S)
        except subprocess.TimeoutExpired:
            return None, None, "".join(seen)
        return time.monotonic() - t0, proc.returncode, "".join(seen) + proc.stderr.read()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=30)


def _args(command: str, files: dict[str, Path], out: Path, router: str) -> list[str]:
    big, cut = str(files["big"]), str(files["cut"])
    return {
        "info": ["info", cut],
        "info --scan": ["info", "--scan", big],
        "analyze": ["analyze", big],
        "repair": ["repair", big, str(out)],
        "export": ["export", big, "--foxglove", str(out)],
        "simulate": ["simulate", str(files["scenario"]), "--out", str(out)],
        "replay --rate 0": ["replay", big, "--rate", "0", "--connect", router],
        "replay": ["replay", big, "--rate", "1", "--connect", router],
    }[command]


COMMANDS = ["info", "info --scan", "analyze", "repair", "export", "simulate",
            "replay --rate 0", "replay"]


@pytest.mark.parametrize("command", COMMANDS)
def test_a_busy_log_command_ends_within_a_second_of_sigterm_leaving_no_half_file(
    command: str, files: dict[str, Path], router: str, tmp_path: Path,
) -> None:
    out = tmp_path / "out.mcap"
    seconds, code, stderr = _ended_after_signal(_args(command, files, out, router))
    assert seconds is not None, f"{command}: still running {BOUND_S} s after SIGTERM"
    assert code == 130, stderr
    assert "Traceback" not in stderr
    assert not out.exists() and list(tmp_path.iterdir()) == [], list(tmp_path.iterdir())


@pytest.mark.parametrize("command", ["analyze", "replay --rate 0"])
def test_sigint_ends_them_the_same_way(
    command: str, files: dict[str, Path], router: str, tmp_path: Path,
) -> None:
    seconds, code, stderr = _ended_after_signal(
        _args(command, files, tmp_path / "out.mcap", router), signal.SIGINT)
    assert seconds is not None and code == 130, stderr


@pytest.mark.parametrize("command", ["repair", "replay"])
def test_the_check_fails_for_a_command_that_ignores_sigterm(
    command: str, files: dict[str, Path], router: str, tmp_path: Path,
) -> None:
    seconds, code, _ = _ended_after_signal(
        _args(command, files, tmp_path / "out.mcap", router), deaf=True)
    assert seconds is None and code is None
