"""``formation command``: change a running formation, or ask for its health, in one command.

A request is a zenoh query to the supervisor; its reply says accepted (with the sim time
at which the change starts) or rejected (with the reason). Values are sent as typed
(``supervisor.cli`` has already refused what is wrong whatever the fleet, a NaN or
nothing to change), so the supervisor is the one place that judges them against the
fleet. Without ``--fleet``, the fleets alive on the router are found by their liveliness
tokens: the only one is used, several are listed.

With ``--json``, stdout holds the reply as one JSON document and the verdict line goes to
stderr; without, the verdict (``accepted: ...`` / ``rejected: ...``) is on stdout.

Only the supervisor's answer counts. The query goes to every queryable on the key and
every reply is kept (zenoh's default consolidation keeps the newest-stamped one: a
forger's future-stamped reply won it); a reply counts only from the session the run's
config names as the supervisor (``supervisor.json5`` beside the ``--zenoh-config``, under
``--secure``) or, without one, from a session that holds the fleet's supervisor token
(the router's admin space lists them, ``bus.presence.token_holders``; when it cannot be
read, every replier counts). Two different answers that count are a conflict, reported
and never taken.

The wait for the answer is ``REPLY_TIMEOUT_S``, or ``--timeout-s``, or the environment's
``FORMATION_REPLY_TIMEOUT_S`` (which the live view's services use too).
"""

from __future__ import annotations

import json
import math
import os
import sys
from collections.abc import Mapping
from pathlib import Path
from types import SimpleNamespace
from typing import Any, TextIO

import zenoh

from bus.keys import alive_key, request_key, status_key
from bus.messages import CommandReply, FleetStatus, MessageError, decode
from bus.presence import alive_roles, canonical_zid, token_holders
from bus.session import SessionError, client_config, open_session
from robots.errors import FormationError

__all__ = ["OPTIONS", "REPLY_TIMEOUT_ENV", "REPLY_TIMEOUT_S", "ConflictingAnswersError",
           "ReplyTimeoutError", "ask_supervisor", "configured_supervisor", "flag_names",
           "print_status", "reply_timeout_s", "run_command"]

REPLY_TIMEOUT_S = 5.0
"""How long a request waits for the supervisor's answer, unless told otherwise."""
REPLY_TIMEOUT_ENV = "FORMATION_REPLY_TIMEOUT_S"
"""The environment variable that tells otherwise (seconds)."""


class ReplyTimeoutError(FormationError, ValueError):
    """A ``FORMATION_REPLY_TIMEOUT_S`` that is not a number of seconds more than 0."""


def reply_timeout_s() -> float:
    """The wait for the supervisor's answer: ``FORMATION_REPLY_TIMEOUT_S`` when it is set
    (and not blank), else ``REPLY_TIMEOUT_S``. Raises ``ReplyTimeoutError`` naming the
    variable and its value when that is not a finite number of seconds more than 0."""
    text = os.environ.get(REPLY_TIMEOUT_ENV, "")
    if not text.strip():
        return REPLY_TIMEOUT_S
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value > 0.0):
        raise ReplyTimeoutError(f"{REPLY_TIMEOUT_ENV}={text!r}: expected a number of "
                                "seconds more than 0")
    return value

_FLAGS = {"l_m": "--l-m", "phi": "--phi-deg", "phi_rad": "--phi-deg",
          "duration_s": "--duration-s", "spacing_m": "--spacing-m", "leader": "--leader",
          "root": "--root"}
"""Request fields by the command-line flag that sets them."""


def flag_names(reason: str) -> str:
    """``reason`` (the supervisor's words) with a leading request field named as the
    flag that sets it: ``l_m: 0.05 m is below ...`` becomes ``--l-m: 0.05 m ...``."""
    head, sep, rest = reason.partition(": ")
    field = head.split(" ", 1)[0]
    if sep and field in _FLAGS:
        return f"{_FLAGS[field]}{head[len(field):]}{sep}{rest}"
    return reason


class _NoFleetError(Exception):
    """No fleet, or more than one, to talk to; the message says which."""


def _pick_fleet(session: zenoh.Session, connect: str) -> str:
    fleets = {f: roles for f, roles in alive_roles(session).items() if "supervisor" in roles}
    if len(fleets) == 1:
        return next(iter(fleets))
    if not fleets:
        raise _NoFleetError(f"no fleet with a supervisor is alive on the router at {connect}")
    raise _NoFleetError(f"{len(fleets)} fleets are alive on the router at {connect}: "
                        f"{', '.join(sorted(fleets))}; choose one with --fleet")


class ConflictingAnswersError(FormationError, RuntimeError):
    """Two sessions that count as the supervisor gave different answers; neither is taken."""


def configured_supervisor(zenoh_config: Path | None) -> str | None:
    """The supervisor's zenoh id as the run's config names it: the ``id`` of the
    ``supervisor.json5`` beside ``zenoh_config`` (the folder ``--secure`` writes), or None
    when there is none."""
    if zenoh_config is None:
        return None
    try:
        text = (zenoh_config.parent / "supervisor.json5").read_text(encoding="utf-8")
        zid = json.loads(text).get("id")
    except (OSError, ValueError, AttributeError):
        return None
    return canonical_zid(zid) if isinstance(zid, str) and zid.strip() else None


_RECHECKS = 4
"""Repliers outside the token's holders for whom the holders are looked up again, at
most (each look is an admin-space query; a crowd of strangers must not multiply them)."""


def _replier(reply: zenoh.Reply) -> str:
    rid = reply.replier_id
    return "" if rid is None else canonical_zid(rid.zid)


def _query(session: zenoh.Session, fleet: str, key: str, payload: bytes | None,
           supervisor: str | None, timeout_s: float) -> bytes | None:
    """The supervisor's answer on ``key`` within ``timeout_s``: replies from
    ``supervisor`` (a zenoh id) only, or, without it, from the holders of the fleet's
    supervisor token (every replier when the router does not say who holds it). None when
    none of them answered; raises ``ConflictingAnswersError`` when they disagree."""
    token = alive_key(fleet, "supervisor", "supervisor")
    trusted = {supervisor} if supervisor is not None else token_holders(session, token)
    answers: dict[str, bytes] = {}
    others: dict[str, bytes] = {}
    rechecked: set[str] = set()
    for reply in session.get(key, payload=payload, timeout=timeout_s,
                             target=zenoh.QueryTarget.ALL,
                             consolidation=zenoh.ConsolidationMode.NONE):
        if reply.ok is None:
            continue
        who = _replier(reply)
        if trusted is not None and who not in trusted and supervisor is None and (
                who not in rechecked and len(rechecked) < _RECHECKS):
            # The router may list a token a moment after its holder answers (a
            # supervisor just started): look again at who holds it, once per replier.
            rechecked.add(who)
            trusted |= token_holders(session, token) or set()
        if trusted is not None and who not in trusted:
            others.setdefault(who or "unknown", reply.ok.payload.to_bytes())
            continue
        answers.setdefault(who, reply.ok.payload.to_bytes())
        if trusted is not None and trusted <= answers.keys():
            break  # every session that counts has answered
    if others and not answers and supervisor is None:
        # ... or list it only after every reply came: one last look.
        trusted = token_holders(session, token) or set()
        answers = {who: data for who, data in others.items() if who in trusted}
    ignored = others.keys() - answers.keys()
    if ignored:
        print(f"warning: ignored the answer of {len(ignored)} session(s) that "
              f"{'are not the configured supervisor' if supervisor else 'hold no supervisor token'}"
              f" of fleet {fleet!r}: {', '.join(sorted(ignored))}", file=sys.stderr)
    distinct = set(answers.values())
    if len(distinct) > 1:
        raise ConflictingAnswersError(
            f"conflicting answers on {key} from {len(answers)} sessions that count as the "
            f"supervisor of fleet {fleet!r} ({', '.join(sorted(answers))}): taking neither")
    return next(iter(distinct), None)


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
                   zenoh_config: Path | None, timeout_s: float) -> bytes | None:
    """What ``formation command <action>`` with ``options`` (by the names in ``OPTIONS``;
    one left out is not given) gets from the supervisor: its answer's bytes, or None when
    none came within ``timeout_s``. Raises ``SessionError`` without a router,
    ``ConflictingAnswersError`` when two sessions answer as the supervisor, differently."""
    config = client_config(connect, extra_config=zenoh_config, wait_for_router=False)
    supervisor = configured_supervisor(zenoh_config)
    with open_session(config) as session:
        if action == "status":
            return _query(session, fleet, status_key(fleet), None, supervisor, timeout_s)
        args = SimpleNamespace(action=action, **{k: options.get(k) for k in OPTIONS[action]})
        payload = json.dumps(_request_json(args)).encode()
        return _query(session, fleet, request_key(fleet), payload, supervisor, timeout_s)


def print_status(status: FleetStatus, out: TextIO) -> None:
    """The fleet's health as a table, one robot a line; a ``host`` column when the fleet
    spans hosts."""
    mode = "lockstep" if status.lockstep else "real time"
    state = f"{mode}, t = {status.sim_time_s:.2f} s" if status.started else "not started"
    print(f"fleet {status.fleet!r}: {state}", file=out)
    width = max(5, *(len(r.robot_id) for r in status.robots))
    hosts = [r.host or "-" for r in status.robots]
    host_width = max([4, *map(len, hosts)]) if any(r.host for r in status.robots) else 0

    def host_cell(text: str) -> str:
        return f"{text:<{host_width}}  " if host_width else ""

    print(f"{'robot':<{width}}  {host_cell('host')}{'alive':<5}  {'mode':<8}  "
          f"{'leader':<{width}}  {'l* m':>6}  "
          f"{'phi* deg':>8}  {'error mm':>8}  {'age s':>6}  {'lost':>6}  {'rejected':>8}",
          file=out)
    for r, host in zip(status.robots, hosts, strict=True):
        ref = r.reference
        print(
            f"{r.robot_id:<{width}}  {host_cell(host)}{'yes' if r.alive else 'NO':<5}  "
            f"{r.mode or '-':<8}  {r.leader or '-':<{width}}  "
            f"{'-' if ref is None else f'{ref.l_m:.3f}':>6}  "
            f"{'-' if ref is None else f'{math.degrees(ref.phi_rad):.1f}':>8}  "
            f"{'-' if r.position_error_m is None else f'{1000 * r.position_error_m:.2f}':>8}  "
            f"{'-' if r.age_s is None else f'{r.age_s:.2f}':>6}  {r.lost_states:>6}  "
            f"{r.rejected_messages:>8}",
            file=out,
        )


def run_command(args: Any, out: TextIO | None = None) -> int:
    """Carry out ``formation command ...``; 0 accepted (or status shown), 1 rejected, no
    answer, conflicting answers, or no single fleet to ask."""
    out = out if out is not None else sys.stdout
    fleet: str | None = args.fleet
    timeout_s: float = args.timeout_s if args.timeout_s is not None else reply_timeout_s()
    config = client_config(args.connect, extra_config=args.zenoh_config, wait_for_router=False)
    supervisor = configured_supervisor(args.zenoh_config)
    try:
        with open_session(config) as session:
            if fleet is None:
                fleet = _pick_fleet(session, args.connect)
            if args.action == "status":
                data = _query(session, fleet, status_key(fleet), None, supervisor, timeout_s)
            else:
                data = _query(session, fleet, request_key(fleet),
                              json.dumps(_request_json(args)).encode(), supervisor, timeout_s)
            others = [] if data is not None else sorted(
                f for f, roles in alive_roles(session).items()
                if f != fleet and "supervisor" in roles)
    except SessionError as exc:
        print(f"formation command: cannot reach the router at {args.connect}: {exc}",
              file=sys.stderr)
        return 1
    except (_NoFleetError, ConflictingAnswersError) as exc:
        print(f"formation command: {exc}", file=sys.stderr)
        return 1
    if data is None:
        hint = f"; fleets alive there: {', '.join(others)}" if others else ""
        print(f"formation command: no supervisor of fleet {fleet!r} answered within "
              f"{timeout_s:g} s at {args.connect}{hint}", file=sys.stderr)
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
    as_json = bool(getattr(args, "json", False))
    if as_json:
        print(reply.model_dump_json(indent=2), file=out)
    verdict = sys.stderr if as_json else out
    if reply.accepted:
        robots = ", ".join(c.robot_id for c in reply.commands)
        print(f"accepted: starts at sim time {reply.start_s:.2f} s ({robots})", file=verdict)
        return 0
    print(f"rejected: {flag_names(reply.reason or 'no reason given')}", file=verdict)
    return 1

