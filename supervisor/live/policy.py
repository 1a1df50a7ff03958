"""What ``formation run`` does when one of its processes ends: restart it, carry on, or
end the run with an exit status.

Pure rules over plain values; the launcher (``supervisor.live.launcher``) applies them.
"""

from __future__ import annotations

import enum
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Literal

__all__ = [
    "EXIT_FAILED",
    "EXIT_INTERRUPTED",
    "EXIT_OK",
    "Action",
    "Decision",
    "EndedChild",
    "RestartRule",
    "Role",
    "decide",
    "decide_router",
    "run_exit_code",
]

EXIT_OK = 0
"""The run went to its end."""
EXIT_FAILED = 1
"""A process the run needs failed (or could not start)."""
EXIT_INTERRUPTED = 130
"""SIGINT or SIGTERM stopped the run (128 + SIGINT, as a shell reports it)."""

Role = Literal["router", "recorder", "supervisor", "robot", "view"]


class Action(enum.Enum):
    RESTART = "restart"
    """Start the same command again (a robot with ``restart = "on-failure"``)."""
    CARRY_ON = "carry on"
    """The run goes on without it."""
    END_RUN = "end run"
    """Stop every process and end the run with ``Decision.exit_code``."""


@dataclass(frozen=True)
class EndedChild:
    """A child process that ended: its role, its exit code (negative: killed by that
    signal, as ``subprocess`` reports it) and how often it was restarted before."""

    role: Role
    exit_code: int
    restarts: int = 0


@dataclass(frozen=True)
class RestartRule:
    """A robot's own rule, from its scenario entry (``restart``, ``max_restarts``), or the
    router's (``[router]``)."""

    restart: Literal["never", "on-failure"]
    max_restarts: int


@dataclass(frozen=True)
class Decision:
    action: Action
    report: bool
    """Whether the launcher names the child and shows the last lines of its log."""
    exit_code: int | None = None
    """The run's exit code, for ``Action.END_RUN`` only."""


def _restarts_left(ended: EndedChild, rule: RestartRule | None) -> bool:
    return (rule is not None and rule.restart == "on-failure"
            and ended.restarts < rule.max_restarts)


def decide(
    ended: EndedChild, rule: RestartRule | None, on_failure: Literal["stop", "continue"]
) -> Decision:
    """What to do about ``ended``; ``rule`` is the robot's restart rule (None: never) and
    ``on_failure`` the scenario's choice for a robot that failed and is not restarted.

    A robot that exits 0 is done and the run carries on. The supervisor ends the run when
    it exits: with 0 when it did (the run is over), else 1. Without the router or the
    recorder the run cannot go on, whatever their exit code (a router with a restart
    rule of its own is ``decide_router``'s). The live view for Foxglove is not part of the
    experiment: the run carries on without it, and says so.
    """
    failed = ended.exit_code != 0
    if ended.role == "robot":
        if not failed:
            return Decision(Action.CARRY_ON, report=False)
        if _restarts_left(ended, rule):
            return Decision(Action.RESTART, report=True)
        if on_failure == "continue":
            return Decision(Action.CARRY_ON, report=True)
        return Decision(Action.END_RUN, report=True, exit_code=EXIT_FAILED)
    if ended.role == "view":
        return Decision(Action.CARRY_ON, report=True)
    if ended.role == "supervisor":
        return Decision(Action.END_RUN, report=failed,
                        exit_code=EXIT_FAILED if failed else EXIT_OK)
    return Decision(Action.END_RUN, report=True, exit_code=EXIT_FAILED)


def decide_router(ended: EndedChild, rule: RestartRule) -> Decision:
    """What to do about a router that ended, under the scenario's ``[router]`` rule: start
    it again on the same endpoint while it has restarts left (its clients reconnect to it
    by themselves within about 0.3 s), else end the run as ``decide`` does."""
    if _restarts_left(ended, rule):
        return Decision(Action.RESTART, report=True)
    return Decision(Action.END_RUN, report=True, exit_code=EXIT_FAILED)


def run_exit_code(decisions: Iterable[Decision]) -> int | None:
    """The run's exit code once any of ``decisions`` (taken together, at one look at the
    children) ends it, else None; a failure outweighs the supervisor's clean end."""
    codes = [d.exit_code for d in decisions
             if d.action is Action.END_RUN and d.exit_code is not None]
    return max(codes, default=None)
