"""The ``formation`` command line: argument parsing and dispatch to one module per verb.

Exit status: 0 success, 1 the work failed (a child died, a command was rejected),
2 bad input (usage, scenario, log file), 130 interrupted (``supervisor.live.policy``
names them). Errors are one line on stderr, never a traceback.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
from collections.abc import Sequence
from pathlib import Path

from bus.session import DEFAULT_ENDPOINT, ShutdownBeforeOpenError
from robots.errors import FormationError, ScenarioError
from supervisor.live.policy import EXIT_INTERRUPTED, EXIT_OK
from supervisor.live.shapes import SHAPES

__all__ = ["main"]

EXIT_BAD_INPUT = 2
"""A usage error, or a scenario or log file that does not read."""


def _cmd_simulate(args: argparse.Namespace) -> int:
    from supervisor.offline.simulate_cmd import run_simulate

    return run_simulate(args.scenario, args.out, sampled=args.sampled, duration_s=args.duration_s)


def _cmd_analyze(args: argparse.Namespace) -> int:
    from supervisor.offline.analyze_cmd import run_analyze

    return run_analyze(args.log, json_out=args.json, plots_dir=args.plots,
                       against_ideal=args.against_ideal)


def _cmd_export(args: argparse.Namespace) -> int:
    from supervisor.offline.export_cmd import run_export

    return run_export(args.log, args.foxglove)


def _cmd_replay(args: argparse.Namespace) -> int:
    from supervisor.offline.replay_cmd import run_replay

    return run_replay(args.log, rate=args.rate, loop=args.loop, topics=args.topics or [],
                      start_offset_s=args.start_offset_s, fleet=args.fleet,
                      connect=args.connect, zenoh_config=args.zenoh_config)


def _cmd_info(args: argparse.Namespace) -> int:
    from supervisor.offline.info_cmd import run_info

    return run_info(args.log, as_json=args.json, full_scan=args.scan)


def _cmd_repair(args: argparse.Namespace) -> int:
    from supervisor.offline.repair_cmd import run_repair

    return run_repair(args.log, args.out)


def _fleet_of(args: argparse.Namespace, scenario_name: str) -> str:
    fleet: str = args.fleet or scenario_name
    return fleet


def _cmd_router(args: argparse.Namespace) -> int:
    from bus.router import run_router

    return run_router(args.listen, zenoh_config=args.zenoh_config)


def _cmd_robot(args: argparse.Namespace) -> int:
    from robots.node.process import run_robot
    from robots.scenario import load_scenario

    scenario = load_scenario(args.scenario)
    if args.id not in {r.id for r in scenario.robots}:
        raise ScenarioError(str(args.scenario), "robots", f"no robot with id {args.id!r}")
    return run_robot(scenario, args.id, connect=args.connect,
                     fleet=_fleet_of(args, scenario.name), zenoh_config=args.zenoh_config)


def _cmd_supervisor(args: argparse.Namespace) -> int:
    from robots.scenario import load_scenario
    from supervisor.live.coordinator import run_supervisor

    scenario = load_scenario(args.scenario)
    return run_supervisor(
        scenario, connect=args.connect, fleet=_fleet_of(args, scenario.name),
        lockstep=args.lockstep, duration_s=args.duration_s,
        wait_for_recorder=args.wait_for_recorder, zenoh_config=args.zenoh_config,
    )


def _cmd_record(args: argparse.Namespace) -> int:
    from bus.recording.recorder import run_recorder

    return run_recorder(args.out, fleet=args.fleet or "paper", connect=args.connect,
                        zenoh_config=args.zenoh_config)


def _cmd_run(args: argparse.Namespace) -> int:
    from supervisor.live.launcher import LaunchOptions, run_fleet

    return run_fleet(LaunchOptions(
        scenario_path=args.scenario, duration_s=args.duration_s, recording_path=args.record,
        lockstep=args.lockstep, listen=args.listen, zenoh_config=args.zenoh_config,
        quiet=args.quiet, secure=args.secure,
        **({} if args.max_robots is None else {"max_robots": args.max_robots}),
    ))


def _cmd_command(args: argparse.Namespace) -> int:
    from supervisor.live.command_cmd import run_command

    return run_command(args)


def _any_float(text: str) -> float:
    """A number as typed (NaN and infinities included): the supervisor validates values."""
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None


def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not value > 0.0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"expected a finite number > 0, got {text!r}")
    return value


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a number >= 1, got {text!r}")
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
    p.add_argument("--against-ideal", action="store_true",
                   help="re-simulate the stored scenario and report the difference")
    p.set_defaults(func=_cmd_analyze)

    p = sub.add_parser("info", help="what a recording holds and whether it is whole")
    p.add_argument("log", type=Path, help="MCAP recording")
    p.add_argument("--json", action="store_true", help="print the report as JSON (for scripts)")
    p.add_argument("--scan", action="store_true",
                   help="read every chunk even when the file has a summary")
    p.set_defaults(func=_cmd_info)

    p = sub.add_parser("repair", help="write a valid MCAP file of what can be read of a "
                                      "truncated or corrupt recording")
    p.add_argument("log", type=Path, help="MCAP recording to read")
    p.add_argument("out", type=Path, metavar="OUT.mcap", help="repaired recording to write")
    p.set_defaults(func=_cmd_repair)

    p = sub.add_parser("export", help="a copy of a recording with Foxglove 3D messages added")
    p.add_argument("log", type=Path, help="MCAP recording")
    p.add_argument("--foxglove", type=Path, required=True, metavar="OUT.mcap",
                   help="write the recording plus foxglove.FrameTransform/SceneUpdate here")
    p.set_defaults(func=_cmd_export)

    def network(p: argparse.ArgumentParser, connect: bool = True) -> None:
        if connect:
            p.add_argument("--connect", default=DEFAULT_ENDPOINT, metavar="ENDPOINT",
                           help=f"router endpoint (default {DEFAULT_ENDPOINT})")
        p.add_argument("--zenoh-config", type=Path, metavar="FILE",
                       help="zenoh JSON5 config to start from (TLS, access control, ...)")

    p = sub.add_parser("run", help="launch a whole fleet: router, recorder, supervisor, robots")
    p.add_argument("scenario", nargs="?", type=Path, help="scenario TOML (default: the paper)")
    p.add_argument("--duration-s", type=_positive_float, help="override the scenario's duration")
    p.add_argument("--record", type=Path, metavar="PATH",
                   help="recording to write (default: logs/<fleet>-<UTC>.mcap)")
    p.add_argument("--lockstep", action="store_true",
                   help="the supervisor advances ticks; equals simulate --sampled")
    p.add_argument("--listen", default=DEFAULT_ENDPOINT, metavar="ENDPOINT",
                   help=f"router endpoint (default {DEFAULT_ENDPOINT})")
    p.add_argument("--quiet", action="store_true", help="no live progress line")
    p.add_argument("--secure", action="store_true",
                   help="the router admits only this run's processes, each to its own keys")
    # The default is robots.scenario.DEFAULT_MAX_ROBOTS, not imported here: pydantic
    # would add 0.2 s to every command's start.
    p.add_argument("--max-robots", type=_positive_int, metavar="N",
                   help="start at most N robot processes (default 128)")
    network(p, connect=False)
    p.set_defaults(func=_cmd_run)

    p = sub.add_parser("router", help="a zenoh router for the fleet")
    p.add_argument("--listen", default=DEFAULT_ENDPOINT, metavar="ENDPOINT",
                   help=f"endpoint to listen on (default {DEFAULT_ENDPOINT})")
    network(p, connect=False)
    p.set_defaults(func=_cmd_router)

    p = sub.add_parser("robot", help="one robot: its plant and controller")
    p.add_argument("scenario", type=Path, nargs="?", help="scenario TOML (default: the paper)")
    p.add_argument("--id", required=True, help="which robot of the scenario")
    p.add_argument("--fleet", help="fleet name (default: the scenario's name)")
    network(p)
    p.set_defaults(func=_cmd_robot)

    p = sub.add_parser("supervisor", help="start the fleet and send its formation changes")
    p.add_argument("scenario", type=Path, nargs="?", help="scenario TOML (default: the paper)")
    p.add_argument("--fleet", help="fleet name (default: the scenario's name)")
    p.add_argument("--lockstep", action="store_true", help="be the fleet's clock")
    p.add_argument("--duration-s", type=_positive_float, help="override the scenario's duration")
    p.add_argument("--wait-for-recorder", action="store_true",
                   help="start only once a recorder of the fleet is alive")
    network(p)
    p.set_defaults(func=_cmd_supervisor)

    p = sub.add_parser("command", help="change a running formation, or show its status")
    actions = p.add_subparsers(dest="action", required=True, metavar="ACTION")
    a = actions.add_parser("set", help="change one follower's l*, phi* and/or leader")
    a.add_argument("robot")
    a.add_argument("--l-m", type=_any_float, help="desired distance l* (m)")
    a.add_argument("--phi-deg", type=_any_float, help="desired bearing phi* (degrees)")
    a.add_argument("--duration-s", type=_any_float, help="blend duration (default 5 s)")
    a.add_argument("--leader", help="follow this robot instead")
    a.add_argument("--json", action="store_true", help="print the whole reply as JSON")
    a = actions.add_parser("shape", help="arrange every follower in a shape")
    a.add_argument("shape", choices=SHAPES)
    a.add_argument("--spacing-m", type=_any_float, required=True, help="spacing (m)")
    a.add_argument("--duration-s", type=_any_float, help="blend duration (default 5 s)")
    a.add_argument("--root", help="the fleet leader to arrange around (default: the first)")
    a.add_argument("--json", action="store_true", help="print the whole reply as JSON")
    a = actions.add_parser("status", help="every robot: alive, mode, leader, reference, error")
    a.add_argument("--json", action="store_true", help="machine-readable output")
    for a in actions.choices.values():
        a.add_argument("--fleet", default="paper", help="fleet name (default: paper)")
        network(a)
    p.set_defaults(func=_cmd_command)

    p = sub.add_parser("replay", help="republish a recording on zenoh, at any speed")
    p.add_argument("log", type=Path, help="MCAP recording")
    p.add_argument("--rate", type=_any_float, default=1.0,
                   help="speed factor: 2 = twice as fast, 0 = as fast as possible")
    p.add_argument("--loop", action="store_true", help="start over at the end, until Ctrl-C")
    p.add_argument("--topics", nargs="+", metavar="PATTERN",
                   help="only keys matching these key expressions (e.g. 'formation/*/robot/**')")
    p.add_argument("--start-offset-s", type=_any_float, default=0.0,
                   help="skip this many seconds from the start of the recording")
    p.add_argument("--fleet", help="publish under this fleet name instead of the recorded one")
    network(p)
    p.set_defaults(func=_cmd_replay)

    p = sub.add_parser("record", help="record a fleet's traffic to MCAP")
    p.add_argument("out", type=Path, metavar="OUT.mcap")
    p.add_argument("--fleet", help="fleet name (default: paper)")
    network(p)
    p.set_defaults(func=_cmd_record)
    return parser


def _configure_logging(verb: str) -> None:
    logging.basicConfig(
        level=logging.INFO,
        format=f"%(asctime)s {verb} %(levelname)s %(message)s",
        stream=sys.stderr,
    )


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.verb in {"router", "robot", "supervisor", "record"}:
        _configure_logging(args.verb)
    try:
        code: int = args.func(args)
    except ShutdownBeforeOpenError as exc:
        print(f"formation {args.verb}: {exc}", file=sys.stderr)
        sys.stderr.flush()
        sys.stdout.flush()
        # The opener thread is still inside zenoh.open; end without waiting for it.
        os._exit(EXIT_OK)
    except FormationError as exc:
        print(f"formation {args.verb}: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print(f"formation {args.verb}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    return code


if __name__ == "__main__":
    sys.exit(main())
