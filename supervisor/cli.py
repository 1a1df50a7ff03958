"""The ``formation`` command line: argument parsing and dispatch to one module per verb.

Exit status: 0 success, 1 the work failed (a child died, a command was rejected),
2 bad input (usage, scenario, log file). Errors are one line on stderr, never a
traceback.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from datetime import UTC, datetime
from pathlib import Path

from robots.errors import FormationError

__all__ = ["main"]

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_BAD_INPUT = 2


def default_log_path(fleet: str, kind: str = "") -> Path:
    """``logs/<fleet>[-kind]-<UTC timestamp>.mcap`` under the current directory."""
    stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%SZ")
    return Path("logs") / f"{fleet}{'-' + kind if kind else ''}-{stamp}.mcap"


def _cmd_simulate(args: argparse.Namespace) -> int:
    from supervisor.simulate_cmd import run_simulate

    return run_simulate(args.scenario, args.out, sampled=args.sampled, duration_s=args.duration_s)


def _cmd_analyze(args: argparse.Namespace) -> int:
    from supervisor.analyze_cmd import run_analyze

    return run_analyze(args.log, json_out=args.json, plots_dir=args.plots)


def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not value > 0.0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"expected a finite number > 0, got {text!r}")
    return value


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="formation",
        description="Leader-follower formation control of differential-drive robots.",
    )
    sub = parser.add_subparsers(dest="verb", required=True, metavar="COMMAND")

    p = sub.add_parser("simulate", help="simulate a scenario in one process (the ideal system)")
    p.add_argument("scenario", nargs="?", type=Path, help="scenario TOML (default: the paper)")
    p.add_argument("--out", type=Path,
                   help="recording to write (default: logs/<fleet>-sim-<UTC>.mcap)")
    p.add_argument("--sampled", action="store_true",
                   help="hold each command for a control period (the lockstep reference)")
    p.add_argument("--duration-s", type=_positive_float, help="override the scenario's duration")
    p.set_defaults(func=_cmd_simulate)

    p = sub.add_parser("analyze", help="formation error figures of a recording")
    p.add_argument("log", type=Path, help="MCAP recording")
    p.add_argument("--json", type=Path, help="also write the report as JSON here ('-' = stdout)")
    p.add_argument("--plots", type=Path, help="write the paper's figures as PNGs into this folder")
    p.set_defaults(func=_cmd_analyze)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        code: int = args.func(args)
    except FormationError as exc:
        print(f"formation {args.verb}: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print(f"formation {args.verb}: interrupted", file=sys.stderr)
        return 130
    return code


if __name__ == "__main__":
    sys.exit(main())
