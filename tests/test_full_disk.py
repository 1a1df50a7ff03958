"""A full disk under the recorder: it stops at once with one clear line, the launcher
names it without crashing, stops the run with exit 1 and still prints its summary and
the recording's path; ``info`` calls the file truncated and ``repair`` makes it whole.

The disk is full by injection (``bus.recording.recorder.TEST_DISK_BYTES_ENV``, a byte
budget after which every write fails with ENOSPC), and, where this runs as root and can
mount one, by a real tmpfs too small for the run.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from bus.recording.recorder import TEST_DISK_BYTES_ENV
from fleet_helpers import formation, free_endpoint, processes_mentioning

pytestmark = pytest.mark.fleet

FLEET = """
name = "{name}"
duration_s = 60.0
[[robots]]
id = "leader"
trajectory = { kind = "line", speed_mps = 0.05 }
[[robots]]
id = "f1"
leader = "leader"
"""

DISK_BYTES = 12_000
"""The injected disk's size: room for the file's start and a few seconds of two robots'
states (some 6 kB a second, compressed), so that it fills early in the run."""


def _run(scenario: Path, record: Path, env: dict[str, str]) -> subprocess.CompletedProcess[str]:
    """``formation run`` to its end (the full disk ends it long before its 60 s)."""
    endpoint = free_endpoint()
    try:
        return subprocess.run(
            [sys.executable, "-m", "supervisor.cli", "run", str(scenario), "--record",
             str(record), "--listen", endpoint, "--quiet"],
            capture_output=True, text=True, timeout=120, env=os.environ | env,
        )
    finally:
        assert not processes_mentioning(endpoint), "processes left behind"


def _check_the_aftermath(result: subprocess.CompletedProcess[str], record: Path,
                         tmp_path: Path) -> None:
    out = result.stdout
    assert result.returncode == 1, out + result.stderr
    assert "Traceback" not in out + result.stderr  # the launcher did not crash
    assert "recorder 'recorder' exited with status 1" in out
    assert "No space left on device; recording stopped" in out  # its line, in the tail
    assert f"recording: {record}" in out  # the summary and the path, always
    info = formation("info", str(record), "--json")
    assert json.loads(info.stdout)["status"] == "truncated", info.stdout + info.stderr
    repaired = tmp_path / "repaired.mcap"
    assert formation("repair", str(record), str(repaired)).returncode == 0
    info = formation("info", str(repaired), "--json")
    assert json.loads(info.stdout)["status"] == "complete"
    assert json.loads(info.stdout)["message_count"] > 0


def test_a_recorder_on_a_full_disk_stops_at_once_and_the_launcher_reports_it_cleanly(
    tmp_path: Path, write_scenario: Callable[[str, str], Path],
) -> None:
    scenario = write_scenario(FLEET.replace("{name}", "fulldisk"), "fulldisk")
    record = tmp_path / "fulldisk.mcap"
    result = _run(scenario, record, {TEST_DISK_BYTES_ENV: str(DISK_BYTES)})
    _check_the_aftermath(result, record, tmp_path)
    assert record.stat().st_size <= DISK_BYTES


@pytest.fixture
def small_tmpfs(tmp_path: Path) -> Iterator[Path]:
    """A 48 KiB tmpfs, for as long as the test runs (skipped where none can be mounted)."""
    mount = tmp_path / "small"
    mount.mkdir()
    if os.geteuid() != 0:
        pytest.skip("mounting a tmpfs needs root")
    made = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=48k", "tmpfs", str(mount)],
                          capture_output=True, text=True, timeout=30)
    if made.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {made.stderr.strip()}")
    try:
        yield mount
    finally:
        subprocess.run(["umount", str(mount)], capture_output=True, timeout=30)


def test_a_recorder_on_a_real_full_filesystem_stops_the_same_way(
    tmp_path: Path, write_scenario: Callable[[str, str], Path], small_tmpfs: Path,
) -> None:
    scenario = write_scenario(FLEET.replace("{name}", "tmpfs"), "tmpfs")
    # The recording on the small filesystem, its logs beside it: those fill it too, and
    # the launcher must cope with log files it can no longer write.
    record = small_tmpfs / "tmpfs.mcap"
    result = _run(scenario, record, {})
    assert result.returncode == 1, result.stdout + result.stderr
    assert "Traceback" not in result.stdout + result.stderr
    assert "recorder 'recorder' exited with status 1" in result.stdout
    assert f"recording: {record}" in result.stdout
    copy = tmp_path / "copy.mcap"  # info and repair need room of their own
    copy.write_bytes(record.read_bytes())
    info = formation("info", str(copy), "--json")
    assert json.loads(info.stdout)["status"] == "truncated", info.stdout + info.stderr
    assert formation("repair", str(copy), str(tmp_path / "repaired.mcap")).returncode == 0
