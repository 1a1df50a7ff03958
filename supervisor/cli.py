"""The ``formation`` command line: argument parsing and dispatch to one module per verb.

Exit status: 0 success, 1 the work failed (a child died, a command was rejected),
2 bad input (usage, scenario, log file, endpoint), 130 interrupted
(``supervisor.live.policy`` names them), 141 the reader of stdout went away (a pipe into
``head``). Errors are one line on stderr (a scenario file: one line per problem), never a
traceback. With ``--json``, stdout holds exactly one JSON document; every line meant for
a person goes to stderr.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib.metadata
import logging
import math
import os
import signal
import sys
from collections.abc import Sequence
from pathlib import Path
from types import FrameType
from typing import NoReturn

from bus.endpoints import check_endpoint
from bus.foxglove_server import DEFAULT_ADDRESS as FOXGLOVE_ADDRESS
from bus.session import DEFAULT_ENDPOINT, ShutdownBeforeOpenError
from robots.errors import FormationError, ScenarioError
from supervisor.live.policy import EXIT_INTERRUPTED, EXIT_OK
from supervisor.live.shapes import SHAPES
from supervisor.live.validation import MAX_DURATION_S

__all__ = ["EXIT_BAD_INPUT", "EXIT_BROKEN_PIPE", "build_parser", "main"]

EXIT_BAD_INPUT = 2
"""A usage error, or a scenario, log file or endpoint that does not read."""
EXIT_BROKEN_PIPE = 128 + 13
"""stdout was closed by its reader (128 + SIGPIPE, as a shell reports a piped ``head``)."""


class _Parser(argparse.ArgumentParser):
    """An argument parser whose errors are one line on stderr (no usage block), exit 2."""

    def error(self, message: str) -> NoReturn:
        text = " ".join(message.split())
        self.exit(EXIT_BAD_INPUT, f"{self.prog}: {text} (see {self.prog} --help)\n")


class _BadInputError(FormationError, ValueError):
    """An argument that parses but cannot be used (a value out of range, a missing
    folder); ``flag`` names the option, as typed on the command line."""

    def __init__(self, flag: str, problem: str) -> None:
        super().__init__(f"{flag}: {problem}")


def _one_or_set(logs: list[Path]) -> Path | list[Path]:
    """One recording as a path (its commands unchanged), several as the list of them."""
    return logs[0] if len(logs) == 1 else logs


def _cmd_simulate(args: argparse.Namespace) -> int:
    from supervisor.offline.simulate_cmd import run_simulate

    return run_simulate(args.scenario, args.out, sampled=args.sampled, duration_s=args.duration_s)


def _cmd_analyze(args: argparse.Namespace) -> int:
    from supervisor.offline.analyze_cmd import run_analyze

    return run_analyze(_one_or_set(args.log), json_out=args.json, plots_dir=args.plots,
                       against_ideal=args.against_ideal)


def _cmd_export(args: argparse.Namespace) -> int:
    from supervisor.offline.export_cmd import run_export

    return run_export(args.log, args.foxglove)


def _cmd_replay(args: argparse.Namespace) -> int:
    from supervisor.offline.replay_cmd import run_replay

    return run_replay(_one_or_set(args.log), rate=args.rate, loop=args.loop,
                      topics=args.topics or [],
                      start_offset_s=args.start_offset_s, fleet=args.fleet,
                      connect=args.connect, zenoh_config=args.zenoh_config,
                      into_live=args.into_live, foxglove=args.foxglove,
                      serve_only=args.serve_only)


def _cmd_info(args: argparse.Namespace) -> int:
    from supervisor.offline.info_cmd import run_info

    return run_info(_one_or_set(args.log), as_json=args.json, full_scan=args.scan)


def _cmd_merge(args: argparse.Namespace) -> int:
    from supervisor.offline.merge_cmd import run_merge

    if len(args.files) < 2:
        raise _BadInputError("formation merge", "expected the recordings to merge, then "
                                                "OUT.mcap")
    *inputs, out = args.files
    try:
        _new_file(str(out))
    except argparse.ArgumentTypeError as exc:
        raise _BadInputError("OUT.mcap", str(exc)) from None
    return run_merge(inputs, out, force=args.force)


def _cmd_repair(args: argparse.Namespace) -> int:
    from supervisor.offline.repair_cmd import run_repair

    return run_repair(args.log, args.out)


def _fleet_of(args: argparse.Namespace, scenario_name: str) -> str:
    fleet: str = args.fleet or scenario_name
    return fleet


def _cmd_router(args: argparse.Namespace) -> int:
    from bus.router import run_router

    return run_router(args.listen, zenoh_config=args.zenoh_config, connect=args.connect)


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


def _cmd_view(args: argparse.Namespace) -> int:
    from robots.scenario import load_scenario
    from supervisor.live.view import run_view

    scenario = load_scenario(args.scenario)
    if args.write_layout is not None:
        from supervisor.live.foxglove_layout import layout_json

        args.write_layout.write_text(layout_json(_fleet_of(args, scenario.name), scenario))
        print(f"wrote {args.write_layout}: import it in Foxglove (Layouts, Import from file)")
        return 0
    return run_view(fleet=_fleet_of(args, scenario.name), scenario=scenario,
                    scenario_from_wire=args.scenario is None, connect=args.connect,
                    zenoh_config=args.zenoh_config, address=args.foxglove,
                    operator_config=args.operator_config, receive_only=args.receive_only)


def _cmd_record(args: argparse.Namespace) -> int:
    from bus.recording.per_host import OwnTraffic
    from bus.recording.recorder import run_recorder
    from robots.scenario import load_scenario

    if args.host is not None and args.scenario is None:
        raise _BadInputError("--host", "needs --scenario FILE (which robots run where)")
    scenario = None if args.scenario is None else load_scenario(args.scenario)
    fleet = args.fleet or (scenario.name if scenario is not None else "paper")
    traffic = None
    if args.host is not None and scenario is not None:
        try:
            traffic = OwnTraffic.of(scenario, args.host, fleet)
        except ValueError as exc:
            raise _BadInputError("--host", str(exc).removeprefix(f"--host {args.host!r}: ")
                                 ) from None
    return run_recorder(args.out, fleet=fleet, connect=args.connect,
                        zenoh_config=args.zenoh_config, scenario=scenario, traffic=traffic)


def _cmd_run(args: argparse.Namespace) -> int:
    from supervisor.live.launcher import LaunchOptions, run_fleet

    return run_fleet(LaunchOptions(
        scenario_path=args.scenario, duration_s=args.duration_s, recording_path=args.record,
        lockstep=args.lockstep, listen=args.listen, host=args.host,
        zenoh_config=args.zenoh_config,
        quiet=args.quiet, secure=args.secure, secure_dir=args.secure_dir,
        foxglove=args.foxglove,
        **({} if args.max_robots is None else {"max_robots": args.max_robots}),
    ))


def _cmd_secure(args: argparse.Namespace) -> int:
    from supervisor.live.secure_cmd import init_secure_folders

    return init_secure_folders(args.scenario, args.out_dir, sys.stdout,
                               zenoh_config=args.zenoh_config)


def _check_finite(flag: str, value: float | None) -> None:
    if value is not None and not math.isfinite(value):
        raise _BadInputError(flag, f"{value!r} is not a finite number")


def _check_command(args: argparse.Namespace) -> None:
    """What is wrong with a ``command set``/``shape`` whatever the fleet: the operator's
    typing, not the fleet's state (the supervisor checks everything again)."""
    if args.action == "status":
        return
    if args.action == "set":
        _check_finite("--l-m", args.l_m)
        _check_finite("--phi-deg", args.phi_deg)
        if args.l_m is None and args.phi_deg is None and args.leader is None:
            raise _BadInputError("nothing to change",
                                 "give --l-m, --phi-deg and/or --leader")
    else:
        _check_finite("--spacing-m", args.spacing_m)
        if not args.spacing_m > 0.0:
            raise _BadInputError("--spacing-m", f"{args.spacing_m:g} m; expected more than 0")
    _check_finite("--duration-s", args.duration_s)
    if args.duration_s is not None and not 0.0 < args.duration_s <= MAX_DURATION_S:
        raise _BadInputError("--duration-s", f"{args.duration_s:g} s; expected more than 0 "
                                             f"and at most {MAX_DURATION_S:g} s")


def _cmd_command(args: argparse.Namespace) -> int:
    from supervisor.live.command_cmd import run_command

    _check_command(args)
    return run_command(args)


def _version() -> str:
    try:
        return importlib.metadata.version("formation")
    except importlib.metadata.PackageNotFoundError:  # run from a source tree, not installed
        return "unknown (not installed)"


def _endpoint(text: str) -> str:
    try:
        return check_endpoint(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _new_file(text: str) -> Path:
    """A file to write: its folder must exist (nothing is created on a typo)."""
    path = Path(text)
    if path.is_dir():
        raise argparse.ArgumentTypeError(f"{text!r} is a folder; expected a file path")
    folder = path.parent
    if not folder.is_dir():
        what = "is not a folder" if folder.exists() else "does not exist"
        raise argparse.ArgumentTypeError(f"{text!r}: its folder {str(folder)!r} {what}")
    return path


def _json_out(text: str) -> Path:
    return Path(text) if text == "-" else _new_file(text)


def _plots_folder(text: str) -> Path:
    """A folder for figures: created if missing, but its parent must exist."""
    path = Path(text)
    if path.exists() and not path.is_dir():
        raise argparse.ArgumentTypeError(f"{text!r} is a file; expected a folder for the PNGs")
    if not path.exists() and not path.parent.is_dir():
        raise argparse.ArgumentTypeError(
            f"{text!r}: its parent folder {str(path.parent)!r} does not exist")
    return path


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
    parser = _Parser(
        prog="formation",
        description="Leader-follower formation control of differential-drive robots.",
        epilog="Exit status: 0 done, 1 the work failed, 2 bad input, 130 interrupted. With "
               "--json, stdout holds one JSON document and nothing else.",
    )
    parser.add_argument("--version", action="version", version=f"formation {_version()}")
    sub = parser.add_subparsers(dest="verb", required=True, metavar="COMMAND")

    p = sub.add_parser("simulate", help="simulate a scenario in one process (the ideal system)")
    p.add_argument("scenario", nargs="?", type=Path, help="scenario TOML (default: the paper)")
    p.add_argument("--out", type=_new_file,
                   help="recording to write, in an existing folder (default: "
                        "logs/<fleet>-sim-<UTC>.mcap, logs/ created if missing)")
    p.add_argument("--sampled", action="store_true",
                   help="hold each command for a control period (the lockstep reference)")
    p.add_argument("--duration-s", type=_positive_float, help="override the scenario's duration")
    p.set_defaults(func=_cmd_simulate)

    p = sub.add_parser("analyze", help="formation error figures of a recording")
    p.add_argument("log", type=Path, nargs="+", metavar="LOG.mcap",
                   help="MCAP recording (several: one run's files, read as one)")
    p.add_argument("--json", type=_json_out, metavar="PATH",
                   help="also write the report as JSON here, in an existing folder; '-' = "
                        "stdout, and then the tables go to stderr")
    p.add_argument("--plots", type=_plots_folder, metavar="FOLDER",
                   help="write the paper's figures as PNGs into this folder (created if "
                        "missing; its parent must exist)")
    p.add_argument("--against-ideal", action="store_true",
                   help="re-simulate the stored scenario and report the difference")
    p.set_defaults(func=_cmd_analyze)

    p = sub.add_parser("info", help="what a recording holds and whether it is whole")
    p.add_argument("log", type=Path, nargs="+", metavar="LOG.mcap",
                   help="MCAP recording (several: one run's files, described as one)")
    p.add_argument("--json", action="store_true", help="print the report as JSON (for scripts)")
    p.add_argument("--scan", action="store_true",
                   help="read every chunk even when the file has a summary")
    p.set_defaults(func=_cmd_info)

    p = sub.add_parser("repair", help="write a valid MCAP file of what can be read of a "
                                      "truncated or corrupt recording")
    p.add_argument("log", type=Path, help="MCAP recording to read")
    p.add_argument("out", type=_new_file, metavar="OUT.mcap",
                   help="repaired recording to write, in an existing folder")
    p.set_defaults(func=_cmd_repair)

    p = sub.add_parser("merge", help="merge one run's recordings (a recorder per host) into "
                                     "one file, by log time")
    p.add_argument("files", type=Path, nargs="+", metavar="FILE",
                   help="the recordings to merge, then OUT.mcap (in an existing folder)")
    p.add_argument("--force", action="store_true", help="replace OUT.mcap if it exists")
    p.set_defaults(func=_cmd_merge)

    p = sub.add_parser("export", help="a copy of a recording with Foxglove 3D messages added")
    p.add_argument("log", type=Path, help="MCAP recording")
    p.add_argument("--foxglove", type=_new_file, required=True, metavar="OUT.mcap",
                   help="write the recording plus foxglove.FrameTransform/SceneUpdate here "
                        "(in an existing folder)")
    p.set_defaults(func=_cmd_export)

    def network(p: argparse.ArgumentParser, connect: bool = True) -> None:
        if connect:
            p.add_argument("--connect", default=DEFAULT_ENDPOINT, metavar="ENDPOINT",
                           type=_endpoint,
                           help=f"router endpoint (default {DEFAULT_ENDPOINT})")
        p.add_argument("--zenoh-config", type=Path, metavar="FILE",
                       help="zenoh JSON5 config to start from (TLS, access control, ...)")

    def foxglove_option(p: argparse.ArgumentParser, what: str) -> None:
        p.add_argument("--foxglove", nargs="?", const=FOXGLOVE_ADDRESS, metavar="HOST:PORT",
                       help=f"{what} (default {FOXGLOVE_ADDRESS})")

    p = sub.add_parser("run", help="launch a whole fleet: router, recorder, supervisor, robots")
    p.add_argument("scenario", nargs="?", type=Path, help="scenario TOML (default: the paper)")
    p.add_argument("--duration-s", type=_positive_float, help="override the scenario's duration")
    p.add_argument("--record", type=Path, metavar="PATH",
                   help="recording to write (default: logs/<fleet>-<UTC>.mcap)")
    p.add_argument("--lockstep", action="store_true",
                   help="the supervisor advances ticks; equals simulate --sampled")
    p.add_argument("--listen", metavar="ENDPOINT", type=_endpoint,
                   help=f"router endpoint of a fleet without [[hosts]] (default "
                        f"{DEFAULT_ENDPOINT})")
    p.add_argument("--host", metavar="NAME",
                   help="start only this host of the scenario's [[hosts]]: its router and "
                        "its processes (default: every host, here)")
    p.add_argument("--quiet", action="store_true", help="no live progress line")
    p.add_argument("--secure", action="store_true",
                   help="the router admits only this run's processes, each to its own keys")
    p.add_argument("--secure-dir", type=Path, metavar="DIR",
                   help="with --host: the host's folder written by formation secure init "
                        "(implies --secure)")
    foxglove_option(p, "also start a live view for Foxglove on HOST:PORT")
    # The default is robots.scenario.DEFAULT_MAX_ROBOTS, not imported here: pydantic
    # would add 0.2 s to every command's start.
    p.add_argument("--max-robots", type=_positive_int, metavar="N",
                   help="start at most N robot processes (default 128)")
    network(p, connect=False)
    p.set_defaults(func=_cmd_run)

    p = sub.add_parser("secure", help="credentials of a fleet across [[hosts]]")
    secure_sub = p.add_subparsers(dest="action", required=True, metavar="ACTION")
    p = secure_sub.add_parser("init", help="write a folder of credentials per host, once")
    p.add_argument("scenario", type=Path, help="scenario TOML with [[hosts]]")
    p.add_argument("out_dir", type=Path, metavar="OUTDIR",
                   help="folder to create (new): OUTDIR/<host>/ for each host")
    p.add_argument("--zenoh-config", type=Path, metavar="FILE",
                   help="TLS settings (transport.link.tls) to put in every config")
    p.set_defaults(func=_cmd_secure)

    p = sub.add_parser("router", help="a zenoh router for the fleet")
    p.add_argument("--listen", default=DEFAULT_ENDPOINT, metavar="ENDPOINT", type=_endpoint,
                   help=f"endpoint to listen on (default {DEFAULT_ENDPOINT})")
    p.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                   type=_endpoint, help="another host's router to link to (repeatable)")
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
    a.add_argument("--json", action="store_true",
                   help="print the whole reply as JSON on stdout (the verdict on stderr)")
    a = actions.add_parser("shape", help="arrange every follower in a shape")
    a.add_argument("shape", choices=SHAPES)
    a.add_argument("--spacing-m", type=_any_float, required=True, help="spacing (m)")
    a.add_argument("--duration-s", type=_any_float, help="blend duration (default 5 s)")
    a.add_argument("--root", help="the fleet leader to arrange around (default: the first)")
    a.add_argument("--json", action="store_true",
                   help="print the whole reply as JSON on stdout (the verdict on stderr)")
    a = actions.add_parser("status", help="every robot: alive, mode, leader, reference, error")
    a.add_argument("--json", action="store_true", help="machine-readable output")
    for a in actions.choices.values():
        a.add_argument("--fleet", help="fleet name (default: the one fleet alive on the "
                                       "router; with several, they are listed)")
        a.add_argument("--timeout-s", type=_positive_float,
                       help="wait this long for the supervisor's answer (default: "
                            "$FORMATION_REPLY_TIMEOUT_S, else 5 s)")
        network(a)
    p.set_defaults(func=_cmd_command)

    p = sub.add_parser("replay", help="republish a recording on zenoh, at any speed")
    p.add_argument("log", type=Path, nargs="+", metavar="LOG.mcap",
                   help="MCAP recording (several: one run's files, merged by log time)")
    p.add_argument("--rate", type=_any_float, default=1.0,
                   help="speed factor: 2 = twice as fast, 0 = as fast as possible")
    p.add_argument("--loop", action="store_true", help="start over at the end, until Ctrl-C")
    p.add_argument("--topics", nargs="+", metavar="PATTERN",
                   help="only keys matching these key expressions (e.g. 'formation/*/robot/**')")
    p.add_argument("--start-offset-s", type=_any_float, default=0.0,
                   help="skip this many seconds from the start of the recording")
    p.add_argument("--fleet", help="publish under this fleet name instead of the recorded one")
    p.add_argument("--into-live", action="store_true",
                   help="publish even though the target fleet is running (its live keys "
                        "and recording get the replayed messages too)")
    foxglove_option(p, "serve the log to Foxglove on HOST:PORT, its playback bar driving "
                       "the replay")
    p.add_argument("--serve-only", action="store_true",
                   help="with --foxglove: publish nothing on zenoh")
    network(p)
    p.set_defaults(func=_cmd_replay)

    p = sub.add_parser("view", help="serve a running fleet to Foxglove, live")
    p.add_argument("scenario", nargs="?", type=Path,
                   help="scenario TOML, for the robots' geometry (default: the one the "
                        "supervisor publishes, else the paper)")
    p.add_argument("--fleet", help="fleet name (default: the scenario's name)")
    p.add_argument("--foxglove", default=FOXGLOVE_ADDRESS, metavar="HOST:PORT",
                   help=f"where to serve (default {FOXGLOVE_ADDRESS})")
    p.add_argument("--operator-config", type=Path, metavar="FILE",
                   help="zenoh config for the set/shape/status services (under --secure: "
                        "the run's operator.json5)")
    p.add_argument("--receive-only", action="store_true",
                   help="refuse the set/shape/status services (unless --operator-config)")
    p.add_argument("--write-layout", type=Path, metavar="FILE.json",
                   help="write the Foxglove layout for this scenario's fleet and exit")
    network(p)
    p.set_defaults(func=_cmd_view)

    p = sub.add_parser("record", help="record a fleet's traffic to MCAP")
    p.add_argument("out", type=Path, metavar="OUT.mcap",
                   help="recording to write (a missing folder is created)")
    p.add_argument("--fleet", help="fleet name (default: the scenario's name, else paper)")
    p.add_argument("--scenario", type=Path, metavar="FILE",
                   help="the run's scenario, stored in the file's metadata at once")
    p.add_argument("--host", metavar="NAME",
                   help="record only this host's own traffic (its robots' states; on the "
                        "supervisor's host everything else): record = \"per-host\"")
    network(p)
    p.set_defaults(func=_cmd_record)
    return parser


def _configure_logging(verb: str) -> None:
    logging.basicConfig(
        level=logging.INFO,
        format=f"%(asctime)s {verb} %(levelname)s %(message)s",
        stream=sys.stderr,
    )


def _say(verb: str, line: str) -> None:
    print(f"formation {verb}: {line}", file=sys.stderr)


def _quiet_stdout() -> None:
    """After a broken pipe: point stdout at /dev/null, so the flush at exit cannot fail
    again (and print 'Exception ignored')."""
    with contextlib.suppress(OSError, ValueError, AttributeError):
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)


def _run(args: argparse.Namespace) -> int:
    verb: str = args.verb if getattr(args, "action", None) is None else (
        f"{args.verb} {args.action}")
    try:
        code: int = args.func(args)
        sys.stdout.flush()  # a closed pipe shows here, not at exit
    except ShutdownBeforeOpenError as exc:
        _say(verb, str(exc))
        sys.stderr.flush()
        with contextlib.suppress(OSError, ValueError):
            sys.stdout.flush()
        # A person's Ctrl-C on a wait for a router is an interruption; SIGTERM is how the
        # launcher stops its children, and a router stopped as it starts has nothing to
        # interrupt: both a clean end. The opener thread is still inside zenoh.open: end
        # without waiting for it.
        interrupted = exc.waiting and exc.signal_name == "SIGINT"
        os._exit(EXIT_INTERRUPTED if interrupted else EXIT_OK)
    except ScenarioError as exc:
        for line in exc.lines():
            _say(verb, line)
        return EXIT_BAD_INPUT
    except FormationError as exc:
        _say(verb, " ".join(str(exc).split()))
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        _say(verb, "interrupted")
        return EXIT_INTERRUPTED
    return code


_FILE_VERBS = frozenset({"simulate", "analyze", "info", "repair", "export", "merge"})
"""Verbs that only read and write files: SIGTERM interrupts them as SIGINT does."""


def _interrupt(_signum: int, _frame: FrameType | None) -> None:
    raise KeyboardInterrupt


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``formation`` with ``argv`` (default: the process's arguments); the exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.verb in {"router", "robot", "supervisor", "record", "replay", "view"}:
        _configure_logging(args.verb)
    # A file verb's SIGTERM is raised between two bytecodes of the main thread, so the
    # work stops within one bounded step (a chunk inflated, a tick simulated) and every
    # ``finally`` runs (half-written outputs are removed); the default would leave them.
    previous = signal.signal(signal.SIGTERM, _interrupt) if args.verb in _FILE_VERBS else None
    try:
        return _run(args)
    except BrokenPipeError:
        _quiet_stdout()
        return EXIT_BROKEN_PIPE
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


if __name__ == "__main__":
    sys.exit(main())
