"""``formation analyze``: formation error figures (and the paper's plots) of a recording.

The tables go to stdout, unless the JSON report does (``--json -``): then stdout holds
that one document and every line for a person goes to stderr. Several recordings of one
run (a recorder per host) are analysed as one, their messages merged by log time.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from pathlib import Path

from bus.recording.integrity import read_outcome
from supervisor.offline.analysis import analyze_series
from supervisor.offline.log_series import load_series
from supervisor.offline.progress import Progress
from supervisor.offline.report import print_follower_table, print_network_tables, print_warnings

__all__ = ["run_analyze"]


def run_analyze(
    log_path: Path | Sequence[Path], *, json_out: Path | None = None,
    plots_dir: Path | None = None, against_ideal: bool = False,
) -> int:
    """Analyse the recording ``log_path`` (or the recordings of one run, as one)."""
    json_to_stdout = json_out is not None and str(json_out) == "-"
    out = sys.stderr if json_to_stdout else sys.stdout
    name_of = str(log_path) if isinstance(log_path, Path) else " + ".join(map(str, log_path))
    with Progress(f"reading {name_of}", unit=" msgs") as bar:
        log = load_series(log_path, progress=lambda n: bar.update(n, n))
    report = analyze_series(name_of, log, ideal=against_ideal)
    if log.truncated and isinstance(log_path, Path):
        _, why = read_outcome(log_path, truncated=True, problem=log.problem)
        print(f"warning: {log_path} was cut short ({why}); "
              f"analysing the {log.message_count:,} complete messages", file=sys.stderr)
    elif log.truncated:  # the problem names the file cut short
        print(f"warning: a recording was cut short ({log.problem}); "
              f"analysing the {log.message_count:,} complete messages", file=sys.stderr)
    if log.invalid_messages:
        raw = (f" ({log.raw_messages:,} of them kept raw by the recorder: bytes that were no "
               "valid message, or keys off the fleet's contract)" if log.raw_messages else "")
        print(f"warning: {log.invalid_messages:,} messages did not decode and were skipped"
              f"{raw}", file=sys.stderr)
    name = report.scenario_name or "unknown scenario"
    print(f"{name_of}: {name}, {report.messages:,} messages, {len(log.robots)} robots",
          file=out)
    print_follower_table(report.followers, out)
    print_network_tables(report.topics, report.followers, out, network=report.network)
    print_warnings(report, sys.stderr)
    if against_ideal and log.scenario is None:
        print("warning: no scenario stored in the log; cannot compare with the ideal run",
              file=sys.stderr)
    if json_out is not None:
        text = report.model_dump_json(indent=2)
        if json_to_stdout:
            print(text)
        else:
            json_out.write_text(text + "\n", encoding="utf-8")
    if plots_dir is not None:
        from supervisor.offline.plots import write_network_figures, write_paper_figures

        written = write_paper_figures(log, plots_dir)
        if report.network:
            written += write_network_figures(log, plots_dir)
        for p in written:
            print(f"wrote {p}", file=out)
        if not report.network:
            print("no latency_cdf.png or leader_age.png: no network in this log", file=out)
    return 0
