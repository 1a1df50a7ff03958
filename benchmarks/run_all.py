"""Run every benchmark script in ``benchmarks/`` and write their figures to BENCHMARKS.md.

Run: ``python -m benchmarks.run_all [--quick] [--only NAME,...] [--out FILE]`` from the
repository root. Each ``benchmarks/bench_*.py`` runs as its own ``python -m
benchmarks.<name>`` process, one after the other (they would disturb each other's figures),
each bounded by ``--timeout-s``; ``--quick`` passes small sizes so that the whole set
finishes in about a minute. The report names the machine (nproc, CPU model, Python, zenoh)
and the date, and keeps every script's output as printed.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import platform
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from datetime import UTC, datetime
from importlib import metadata
from pathlib import Path

from benchmarks.common import TARGET_PREFIX, script_main

__all__ = ["main"]

ROOT = Path(__file__).resolve().parents[1]
HERE = Path(__file__).resolve().parent
STOP_GRACE_S = 20.0
"""After SIGINT, how long a script gets to stop its own processes before it is killed."""

QUICK_ARGS: dict[str, list[str]] = {
    "bench_capacity": ["--sizes", "5,10,20", "--duration-s", "4"],
    "bench_simulate": ["--robots", "10", "--duration-s", "10"],
    "bench_latency": ["--duration-s", "6", "--rounds", "2"],
    "bench_lockstep": ["--robots", "2,10,50", "--ticks", "150"],
    "bench_realtime": ["--robots", "10", "--duration-s", "5", "--floor-s", "2"],
    "bench_recorder": ["--rates", "20000", "--duration-s", "2"],
    "bench_analyze": ["--ticks", "5000"],
    "bench_memory": ["--robots", "5", "--duration-s", "3"],
    "bench_view": ["--robots", "10", "--duration-s", "5"],
    "bench_soak": ["--robots", "3", "--duration-s", "40", "--warmup-s", "10"],
    "bench_hosts": ["--duration-s", "3", "--rounds", "1"],
    "bench_wire": ["--paced", "1000", "--burst", "10000"],
    "bench_replay": ["--messages", "100000", "--rounds", "1"],
}
"""Small sizes per script for ``--quick``; a script not listed runs with its defaults."""


@dataclass(frozen=True)
class _Result:
    name: str
    command: str
    returncode: int | None
    """None when the script was stopped at its timeout."""
    elapsed_s: float
    output: str


def _scripts() -> list[str]:
    return sorted(p.stem for p in HERE.glob("bench_*.py"))


def _summary_line(module: str) -> str:
    """The first line of a benchmark's module docstring, read without importing it."""
    text = (HERE / f"{module}.py").read_text(encoding="utf-8")
    start = text.find('"""')
    if start < 0:
        return ""
    body = text[start + 3:text.find('"""', start + 3)].strip()
    return " ".join(body.split("\n\n")[0].split())


def _run(name: str, args: list[str], timeout_s: float) -> _Result:
    command = [sys.executable, "-m", f"benchmarks.{name}", *args]
    shown = " ".join(["python", "-m", f"benchmarks.{name}", *args])
    print(f"== {shown}", flush=True)
    t0 = time.monotonic()
    proc = subprocess.Popen(command, cwd=ROOT, stdin=subprocess.DEVNULL,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True)
    try:
        output, _ = proc.communicate(timeout=timeout_s)
        code: int | None = proc.returncode
    except subprocess.TimeoutExpired:
        # SIGINT lets the script's finally blocks stop the processes it started.
        proc.send_signal(signal.SIGINT)
        try:
            output, _ = proc.communicate(timeout=STOP_GRACE_S)
        except subprocess.TimeoutExpired:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGKILL)
            output, _ = proc.communicate()
        output += f"\n(stopped after {timeout_s:.0f} s)\n"
        code = None
    finally:
        if proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    elapsed_s = time.monotonic() - t0
    print(output, end="" if output.endswith("\n") else "\n", flush=True)
    return _Result(name, shown, code, elapsed_s, output)


def _figures(results: list[_Result]) -> dict[str, list[dict[str, float | None]]]:
    """The ``issue18 <key> <JSON>`` lines the scripts printed, by key."""
    found: dict[str, list[dict[str, float | None]]] = {}
    for r in results:
        for line in r.output.splitlines():
            if line.startswith(TARGET_PREFIX):
                key, _, text = line[len(TARGET_PREFIX):].partition(" ")
                with contextlib.suppress(ValueError):
                    found.setdefault(key, []).append(json.loads(text))
    return found


def _at(rows: list[dict[str, float | None]], robots: int) -> dict[str, float | None] | None:
    return next((r for r in rows if r.get("robots") == robots), None)


def _num(row: dict[str, float | None] | None, name: str) -> float | None:
    value = None if row is None else row.get(name)
    return None if value is None else float(value)


NOT_MEASURED = "not measured in this run"


def targets_table(results: list[_Result]) -> list[str]:
    """Issue 18's targets, each figure beside its baseline from the same run, as Markdown."""
    f = _figures(results)
    rows = ["| what | measured (baseline in the same run) | target | verdict |",
            "| --- | --- | --- | --- |"]

    cpu_parts, cpu_ok = [], []
    for n in (10, 25):
        row = _at(f.get("cpu", []), n)
        robot, raw = _num(row, "robot_ms_s"), _num(row, "raw_ms_s")
        if robot is None or not raw:
            cpu_parts.append(f"{n} robots: {NOT_MEASURED}")
            continue
        cpu_parts.append(f"{n} robots: {robot:.1f} vs raw {raw:.1f} ms/s = {robot / raw:.2f} ×")
        cpu_ok.append(robot / raw <= 1.3)
    rows.append(_row("robot CPU per robot, real time, 10 and 25 robots", "; ".join(cpu_parts),
                     "≤ 1.3 × raw", cpu_ok if len(cpu_ok) == 2 else None))

    big = f["largest"][-1] if f.get("largest") else None
    size, raw_n = _num(big, "robots"), _num(big, "raw")
    rows.append(_row("largest fleet with < 1 % late ticks at 50 Hz",
                     NOT_MEASURED if size is None or not raw_n else
                     f"{size:.0f} robots vs raw {raw_n:.0f} = {size / raw_n:.2f} ×",
                     "≥ 0.8 × raw's largest",
                     None if size is None or not raw_n else [size / raw_n >= 0.8]))

    alive = _at(f.get("alive", []), 50)
    lock = _at(f.get("lockstep", []), 50)
    start_s = _num(alive, "robot_s")
    start_s = _num(lock, "alive_s") if start_s is None else start_s
    raw_s = _num(alive, "raw_s")
    rows.append(_row("50 robots from `formation run` to all alive",
                     NOT_MEASURED if start_s is None else f"{start_s:.2f} s"
                     + ("" if raw_s is None else f" (raw zenoh: 50 plain clients ready in "
                                                 f"{raw_s:.2f} s)"),
                     "≤ 4 s", None if start_s is None else [start_s <= 4.0]))

    pss = f["pss"][-1] if f.get("pss") else None
    robot_mb, raw_mb = _num(pss, "robot_mb"), _num(pss, "raw_mb")
    rows.append(_row("memory per robot process, proportional (PSS)",
                     NOT_MEASURED if robot_mb is None else
                     f"{robot_mb:.1f} MB ({_num(pss, 'robots') or 0:.0f} robots; a bare zenoh "
                     f"client session process {raw_mb or 0:.1f} MB)",
                     "≤ 15 MB", None if robot_mb is None else [robot_mb <= 15.0]))

    ticks, sim = _num(lock, "ticks_s"), _num(lock, "simulate_ticks_s")
    rows.append(_row("lockstep, 50 robots",
                     NOT_MEASURED if ticks is None else f"{ticks:.1f} ticks/s"
                     + ("" if sim is None else f" (one-process simulation {sim:.0f}/s)"),
                     "≥ 150 ticks/s", None if ticks is None else [ticks >= 150.0]))
    return rows


def _row(what: str, measured: str, target: str, ok: list[bool] | None) -> str:
    verdict = "—" if ok is None else "meets" if all(ok) else "misses"
    return f"| {what} | {measured} | {target} | {verdict} |"


def _cpu_model() -> str:
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.partition(":")[2].strip()
    return platform.processor() or "unknown"


def _version(dist: str) -> str:
    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return "not installed"


def _machine() -> list[str]:
    nproc = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return [
        f"- cores: nproc {nproc} (os.cpu_count {os.cpu_count()})",
        f"- CPU: {_cpu_model()}",
        f"- OS: {platform.system()} {platform.release()} {platform.machine()}",
        f"- Python {platform.python_version()} ({sys.executable})",
        f"- eclipse-zenoh {_version('eclipse-zenoh')}, pydantic {_version('pydantic')}, "
        f"mcap {_version('mcap')}, numpy {_version('numpy')}",
    ]


def _report(results: list[_Result], quick: bool, started: datetime, total_s: float) -> str:
    lines = [
        "# Benchmarks",
        "",
        f"Written by `python -m benchmarks.run_all{' --quick' if quick else ''}` on "
        f"{started.strftime('%Y-%m-%d %H:%M UTC')} in {total_s:.0f} s"
        + (" (quick: small sizes, figures are rougher)." if quick else "."),
        "Every figure's baseline is measured in the same run; absolute times on shared "
        "machines drift, ratios less so.",
        "",
        "## Machine",
        "",
        *_machine(),
    ]
    lines += ["", "## Issue 18's targets, from this run", "", *targets_table(results)]
    findings = Path(__file__).with_name("findings.md")
    if findings.exists():  # the hand-written reading of the figures, kept beside the script
        lines += ["", findings.read_text(encoding="utf-8").rstrip("\n")]
    for r in results:
        status = ("stopped at its timeout" if r.returncode is None
                  else "ok" if r.returncode == 0 else f"FAILED, exit {r.returncode}")
        lines += [
            "",
            f"## {r.name}",
            "",
            _summary_line(r.name),
            "",
            f"`{r.command}`: {r.elapsed_s:.0f} s, {status}",
            "",
            "```",
            r.output.rstrip("\n"),
            "```",
        ]
    return "\n".join(lines) + "\n"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true",
                        help="small sizes: the whole set in about a minute")
    parser.add_argument("--only", help="comma-separated script names, e.g. bench_latency")
    parser.add_argument("--out", type=Path, default=ROOT / "BENCHMARKS.md",
                        help="report to write (default BENCHMARKS.md at the repository root)")
    parser.add_argument("--timeout-s", type=float,
                        help="longest one script may run (default 180 with --quick, else 600)")
    args = parser.parse_args()
    names = _scripts()
    if args.only:
        wanted = [n.strip() for n in args.only.split(",") if n.strip()]
        unknown = sorted(set(wanted) - set(names))
        if unknown:
            parser.error(f"--only: no benchmark {', '.join(unknown)}; "
                         f"expected some of {', '.join(names)}")
        names = [n for n in names if n in wanted]
    timeout_s = args.timeout_s or (180.0 if args.quick else 600.0)
    started = datetime.now(UTC)
    t0 = time.monotonic()
    results = [_run(n, QUICK_ARGS.get(n, []) if args.quick else [], timeout_s) for n in names]
    print("\n".join(["issue 18's targets:", *targets_table(results)]))
    args.out.write_text(_report(results, args.quick, started, time.monotonic() - t0),
                        encoding="utf-8")
    print(f"wrote {args.out}")
    return 0 if all(r.returncode == 0 for r in results) else 1


if __name__ == "__main__":
    script_main(main)
