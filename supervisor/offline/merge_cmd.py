"""``formation merge``: the recordings of one run (a recorder per host) as one valid MCAP
file, messages in log-time order, schemas and channels de-duplicated, every input's
metadata kept under its host's (or file's) name, attachments kept
(``bus.recording.merge``).

An input cut short is read as far as it goes (every complete chunk, past damage as
``formation repair`` reads), with a warning. The output is written next to its final
path and renamed into place, so a failed or interrupted merge leaves no half-written
file; an existing output is refused unless ``force``, and an output that is one of the
inputs always.
"""

from __future__ import annotations

import contextlib
import os
import secrets
import sys
from collections.abc import Sequence
from pathlib import Path

from bus.recording import SCENARIO_METADATA
from bus.recording.merge import LogSet, MergeCounts, write_merged
from robots.errors import LogError
from robots.scenario import Scenario
from supervisor.offline.progress import Progress

__all__ = ["merge_logs", "run_merge"]

_PROGRESS_EVERY = 1000


def _run_duration_s(logs: LogSet) -> float | None:
    """The run's duration from the scenario an input has stored so far, if any (a
    recorder per host stores it as it opens its file)."""
    for reader in logs.readers:
        meta = reader.metadata.get(SCENARIO_METADATA)
        if meta is not None:
            try:
                return float(Scenario.model_validate_json(meta.get("scenario", "")).duration_s)
            except ValueError:
                continue
    return None


def _check_output(inputs: Sequence[Path], out: Path, force: bool) -> None:
    if out.is_dir():
        raise LogError(f"{out}: is a folder; expected the path of the merged file")
    for path in inputs:
        same = out.resolve() == path.resolve() or (
            out.exists() and path.exists() and os.path.samefile(out, path))
        if same:
            raise LogError(f"{out}: is the input {path}; write the merge to another path")
    if (out.exists() or out.is_symlink()) and not force:
        raise LogError(f"{out}: exists; give --force to replace it")


def merge_logs(inputs: Sequence[Path], out: Path, *, force: bool = False,
               progress: bool = False) -> tuple[LogSet, MergeCounts]:
    """Merge the recordings ``inputs`` into ``out``; returns the set as read (how each
    input's read ended) and what was written.

    Raises ``LogError`` naming a missing, unreadable or non-MCAP input, an ``out`` that
    exists (without ``force``) or is an input, and ``MergeError`` for inputs that are not
    one run (conflicting schemas, different scenarios) or out of log-time order.
    """
    _check_output(inputs, out, force)
    logs = LogSet(inputs, skip_damage=True, keep_attachments=True)
    part = out.with_name(f".{out.name}.{secrets.token_hex(4)}.part")
    created = False
    bar = Progress(f"merging {len(inputs)} files", unit=" s") if progress else None
    first_ns: list[int] = []
    count = [0]
    duration_s: list[float] = []

    def seen(log_time_ns: int) -> None:
        count[0] += 1
        if not first_ns:
            first_ns.append(log_time_ns)
        if bar is None or count[0] % _PROGRESS_EVERY:
            return
        done_s = max(0.0, (log_time_ns - first_ns[0]) / 1e9)
        if not duration_s and (found := _run_duration_s(logs)) is not None:
            duration_s.append(found)
        total_s = max(done_s, duration_s[0] if duration_s else 0.0)
        bar.update(done_s, total_s, f"{count[0]:,} messages")

    try:
        with part.open("xb") as f:
            created = True
            counts = write_merged(logs, f, seen=seen)
        os.replace(part, out)
        created = False
    except OSError as exc:
        raise LogError(f"{out}: cannot write the merge: {exc.strerror or exc}") from None
    finally:
        if bar is not None:
            bar.close()
        if created:
            with contextlib.suppress(OSError):
                part.unlink()
    return logs, counts


def run_merge(inputs: Sequence[Path], out: Path, *, force: bool = False) -> int:
    """Merge ``inputs`` into ``out`` and say what each input gave and what was written."""
    logs, counts = merge_logs(inputs, out, force=force, progress=True)
    for path, status, problem, messages in logs.inputs_read():
        if status != "complete":
            print(f"warning: {path} is {status} ({problem}); merged its {messages:,} "
                  "complete messages", file=sys.stderr)
    labels = ", ".join(f"{label} ({path})" for label, path in zip(logs.labels(), inputs,
                                                                   strict=True))
    print(f"merged {len(inputs)} recordings ({labels}) into {out}: {counts.messages:,} "
          f"messages on {counts.channels:,} channels, {counts.schemas:,} schemas, "
          f"{counts.metadata:,} metadata records, {counts.attachments:,} attachments")
    return 0
