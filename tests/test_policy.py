"""The launcher's policy for a process that ended: restart, carry on, or end the run."""

from __future__ import annotations

from typing import Literal

import pytest

from supervisor.live.policy import (
    EXIT_FAILED,
    EXIT_OK,
    Action,
    Decision,
    EndedChild,
    RestartRule,
    Role,
    decide,
    decide_router,
    run_exit_code,
)

NEVER = RestartRule("never", 3)
ON_FAILURE = RestartRule("on-failure", 2)
KILLED = -9
"""SIGKILL, as ``subprocess`` reports a child killed by it."""

RESTART = Decision(Action.RESTART, report=True)
CARRY_ON_QUIETLY = Decision(Action.CARRY_ON, report=False)
CARRY_ON_REPORTED = Decision(Action.CARRY_ON, report=True)
END_FAILED = Decision(Action.END_RUN, report=True, exit_code=EXIT_FAILED)
END_OK = Decision(Action.END_RUN, report=False, exit_code=EXIT_OK)


@pytest.mark.parametrize(
    ("ended", "rule", "on_failure", "expected"),
    [
        # a robot that is done carries on, whatever its rules
        (EndedChild("robot", 0), NEVER, "stop", CARRY_ON_QUIETLY),
        (EndedChild("robot", 0), ON_FAILURE, "stop", CARRY_ON_QUIETLY),
        # a failed robot: restarted while it has restarts left...
        (EndedChild("robot", KILLED, restarts=0), ON_FAILURE, "stop", RESTART),
        (EndedChild("robot", 1, restarts=1), ON_FAILURE, "stop", RESTART),
        (EndedChild("robot", KILLED, restarts=0), ON_FAILURE, "continue", RESTART),
        # ...then, or never restarted, the scenario's on_failure decides
        (EndedChild("robot", KILLED, restarts=2), ON_FAILURE, "stop", END_FAILED),
        (EndedChild("robot", KILLED, restarts=2), ON_FAILURE, "continue", CARRY_ON_REPORTED),
        (EndedChild("robot", KILLED), NEVER, "stop", END_FAILED),
        (EndedChild("robot", 1), NEVER, "continue", CARRY_ON_REPORTED),
        (EndedChild("robot", KILLED), None, "stop", END_FAILED),
        (EndedChild("robot", KILLED), RestartRule("on-failure", 0), "stop", END_FAILED),
        # the supervisor ends the run: cleanly when it exits 0
        (EndedChild("supervisor", 0), None, "stop", END_OK),
        (EndedChild("supervisor", 0), None, "continue", END_OK),
        (EndedChild("supervisor", 1), None, "continue", END_FAILED),
        (EndedChild("supervisor", KILLED), None, "stop", END_FAILED),
        # without router or recorder the run cannot go on, even after a clean exit
        (EndedChild("router", KILLED), None, "continue", END_FAILED),
        (EndedChild("router", 0), None, "stop", END_FAILED),
        (EndedChild("recorder", KILLED), None, "continue", END_FAILED),
        (EndedChild("recorder", 0), None, "stop", END_FAILED),
        # the live view is not part of the experiment: named, and the run carries on
        (EndedChild("view", KILLED), None, "stop", CARRY_ON_REPORTED),
        (EndedChild("view", 0), None, "stop", CARRY_ON_REPORTED),
    ],
)
def test_a_child_that_ended_gets_the_decision_of_the_table(
    ended: EndedChild, rule: RestartRule | None, on_failure: Literal["stop", "continue"],
    expected: Decision,
) -> None:
    assert decide(ended, rule, on_failure) == expected


@pytest.mark.parametrize("role", ["supervisor", "router", "recorder"])
def test_a_restart_rule_applies_only_to_robots(role: Role) -> None:
    assert decide(EndedChild(role, KILLED), ON_FAILURE, "continue") == END_FAILED


@pytest.mark.parametrize(
    ("decisions", "expected"),
    [
        ([], None),
        ([CARRY_ON_QUIETLY, RESTART, CARRY_ON_REPORTED], None),
        ([END_OK], EXIT_OK),
        ([END_FAILED], EXIT_FAILED),
        # the supervisor's clean end and a failure seen at the same look: the run failed
        ([END_OK, RESTART, END_FAILED], EXIT_FAILED),
        ([END_FAILED, END_OK], EXIT_FAILED),
    ],
)
def test_the_run_ends_when_one_decision_ends_it_and_a_failure_outweighs_a_clean_end(
    decisions: list[Decision], expected: int | None,
) -> None:
    assert run_exit_code(decisions) == expected


@pytest.mark.parametrize(
    ("ended", "rule", "expected"),
    [
        (EndedChild("router", KILLED, restarts=0), ON_FAILURE, RESTART),
        (EndedChild("router", 0, restarts=1), ON_FAILURE, RESTART),
        (EndedChild("router", KILLED, restarts=2), ON_FAILURE, END_FAILED),
        (EndedChild("router", KILLED), NEVER, END_FAILED),
        (EndedChild("router", KILLED), RestartRule("on-failure", 0), END_FAILED),
    ],
    ids=["killed, restarts left", "exited, restarts left", "no restarts left",
         "restart never", "no restarts allowed"],
)
def test_a_router_is_restarted_under_its_own_rule_while_it_has_restarts_left(
    ended: EndedChild, rule: RestartRule, expected: Decision,
) -> None:
    assert decide_router(ended, rule) == expected
