"""``formation command``: change a running formation, or ask for its health, in one command.

A request is a zenoh query to the supervisor; its reply says accepted (with the sim time
at which the change starts) or rejected (with the reason). Values are sent as typed, so
the supervisor, not this client, is the one place that validates them.
"""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Mapping
from pathlib import Path
from types import SimpleNamespace
from typing import Any, TextIO

from bus.keys import request_key, status_key
from bus.messages import CommandReply, FleetStatus, MessageError, decode
from bus.session import SessionError, client_config, open_session

__all__ = ["OPTIONS", "REPLY_TIMEOUT_S", "ask_supervisor", "print_status", "run_command"]

REPLY_TIMEOUT_S = 5.0


def _query(connect: str, key: str, payload: bytes | None, zenoh_config: Path | None
           ) -> bytes | None:
    config = client_config(connect, extra_config=zenoh_config, wait_for_router=False)
    with open_session(config) as session:
        replies = session.get(key, payload=payload, timeout=REPLY_TIMEOUT_S)
        for reply in replies:
            if reply.ok is not None:
                data: bytes = reply.ok.payload.to_bytes()
                return data
    return None


def _request_json(args: Any) -> dict[str, Any]:
    if args.action == "set":
        req: dict[str, Any] = {"kind": "set", "robot": args.robot}
        if args.l_m is not None:
            req["l_m"] = args.l_m
        if args.phi_deg is not None:
            req["phi_rad"] = math.radians(args.phi_deg)
        if args.leader is not None:
            req["leader"] = args.leader
    else:
        req = {"kind": "shape", "shape": args.shape, "spacing_m": args.spacing_m}
        if args.root is not None:
            req["root"] = args.root
    if args.duration_s is not None:
        req["duration_s"] = args.duration_s
    return {"request": req}


OPTIONS = {
    "set": ("robot", "l_m", "phi_deg", "duration_s", "leader"),
    "shape": ("shape", "spacing_m", "duration_s", "root"),
    "status": (),
}
"""The options of each action, by their argument names."""


def ask_supervisor(action: str, options: Mapping[str, Any], *, fleet: str, connect: str,
                   zenoh_config: Path | None) -> bytes | None:
    """What ``formation command <action>`` with ``options`` (by the names in ``OPTIONS``;
    one left out is not given) gets from the supervisor: its answer's bytes, or None when
    none came within ``REPLY_TIMEOUT_S``. Raises ``SessionError`` without a router."""
    if action == "status":
        return _query(connect, status_key(fleet), None, zenoh_config)
    args = SimpleNamespace(action=action, **{k: options.get(k) for k in OPTIONS[action]})
    payload = json.dumps(_request_json(args)).encode()
    return _query(connect, request_key(fleet), payload, zenoh_config)


def print_status(status: FleetStatus, out: TextIO) -> None:
    """The fleet's health as a table, one robot a line."""
    mode = "lockstep" if status.lockstep else "real time"
    state = f"{mode}, t = {status.sim_time_s:.2f} s" if status.started else "not started"
    print(f"fleet {status.fleet!r}: {state}", file=out)
    width = max(5, *(len(r.robot_id) for r in status.robots))
    print(f"{'robot':<{width}}  {'alive':<5}  {'mode':<8}  {'leader':<{width}}  {'l* m':>6}  "
          f"{'phi* deg':>8}  {'error mm':>8}  {'age s':>6}  {'rejected':>8}", file=out)
    for r in status.robots:
        ref = r.reference
        print(
            f"{r.robot_id:<{width}}  {'yes' if r.alive else 'NO':<5}  {r.mode or '-':<8}  "
            f"{r.leader or '-':<{width}}  "
            f"{'-' if ref is None else f'{ref.l_m:.3f}':>6}  "
            f"{'-' if ref is None else f'{math.degrees(ref.phi_rad):.1f}':>8}  "
            f"{'-' if r.position_error_m is None else f'{1000 * r.position_error_m:.2f}':>8}  "
            f"{'-' if r.age_s is None else f'{r.age_s:.2f}':>6}  {r.rejected_messages:>8}",
            file=out,
        )


def run_command(args: Any, out: TextIO | None = None) -> int:
    """Carry out ``formation command ...``; 0 accepted (or status shown), 1 rejected or no
    answer."""
    out = out if out is not None else sys.stdout
    fleet: str = args.fleet
    try:
        if args.action == "status":
            data = _query(args.connect, status_key(fleet), None, args.zenoh_config)
        else:
            payload = json.dumps(_request_json(args)).encode()
            data = _query(args.connect, request_key(fleet), payload, args.zenoh_config)
    except SessionError as exc:
        print(f"formation command: cannot reach the router at {args.connect}: {exc}",
              file=sys.stderr)
        return 1
    if data is None:
        print(f"formation command: no supervisor of fleet {fleet!r} answered within "
              f"{REPLY_TIMEOUT_S:g} s at {args.connect}", file=sys.stderr)
        return 1
    try:
        if args.action == "status":
            status = decode(FleetStatus, data)
            if args.json:
                print(status.model_dump_json(indent=2), file=out)
            else:
                print_status(status, out)
            return 0
        reply = decode(CommandReply, data)
    except MessageError as exc:
        print(f"formation command: the supervisor's answer does not validate: {exc}",
              file=sys.stderr)
        return 1
    if getattr(args, "json", False):
        print(reply.model_dump_json(indent=2), file=out)
    if reply.accepted:
        robots = ", ".join(c.robot_id for c in reply.commands)
        print(f"accepted: starts at sim time {reply.start_s:.2f} s ({robots})", file=out)
        return 0
    print(f"rejected: {reply.reason}", file=out)
    return 1
