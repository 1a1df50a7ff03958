"""How long ``formation command`` and the view's services wait for the supervisor, and
whom they trust while they wait: the timeout's sources and their refusals, and the
trust lookup's second look (pure: a stand-in session answers as a router would)."""

from __future__ import annotations

import json
from collections.abc import Iterator
from types import SimpleNamespace
from typing import Any

import pytest

from bus.foxglove_server import ServiceFailedError
from supervisor.cli import main
from supervisor.live.command_cmd import (
    _RECHECKS,
    REPLY_TIMEOUT_ENV,
    REPLY_TIMEOUT_S,
    ReplyTimeoutError,
    _query,
    reply_timeout_s,
)
from supervisor.live.view import Operator

ROUTER = "1234abcd"
SUPERVISOR = "5e"
REQUEST = "formation/paper/request"
ANSWER = b'{"accepted": false}'


# -- the timeout's sources ---------------------------------------------------------------


def test_without_the_variable_the_wait_is_the_default(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(REPLY_TIMEOUT_ENV, raising=False)
    assert reply_timeout_s() == REPLY_TIMEOUT_S
    monkeypatch.setenv(REPLY_TIMEOUT_ENV, "  ")
    assert reply_timeout_s() == REPLY_TIMEOUT_S


def test_the_variable_sets_the_wait(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(REPLY_TIMEOUT_ENV, "12.5")
    assert reply_timeout_s() == 12.5


@pytest.mark.parametrize("text", ["0", "-1", "nan", "inf", "five", "5 s"])
def test_a_variable_that_is_no_wait_is_refused_naming_it(
    monkeypatch: pytest.MonkeyPatch, text: str,
) -> None:
    monkeypatch.setenv(REPLY_TIMEOUT_ENV, text)
    with pytest.raises(ReplyTimeoutError, match=f"^{REPLY_TIMEOUT_ENV}='{text}': expected a "
                                                "number of seconds more than 0$"):
        reply_timeout_s()


def test_formation_command_refuses_a_bad_variable_before_it_connects(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str],
) -> None:
    # Not marked fleet: opening a session here would fail the test (conftest's guard).
    monkeypatch.setenv(REPLY_TIMEOUT_ENV, "soon")
    assert main(["command", "status", "--connect", "tcp/127.0.0.1:9"]) == 2
    err = capsys.readouterr().err
    assert f"{REPLY_TIMEOUT_ENV}='soon': expected a number of seconds" in err


@pytest.mark.parametrize("text", ["0", "-2", "inf", "x"])
def test_formation_command_refuses_a_timeout_that_is_no_wait(
    capsys: pytest.CaptureFixture[str], text: str,
) -> None:
    with pytest.raises(SystemExit) as exit_:
        main(["command", "status", "--timeout-s", text])
    assert exit_.value.code == 2
    assert "--timeout-s" in capsys.readouterr().err


def test_the_view_refuses_a_service_call_under_a_bad_variable_naming_it(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setenv(REPLY_TIMEOUT_ENV, "0")
    operator = Operator("paper", "tcp/127.0.0.1:9", None)
    with pytest.raises(ServiceFailedError, match=f"{REPLY_TIMEOUT_ENV}='0'"):
        operator.call("status", b"{}")


# -- whom the wait trusts ------------------------------------------------------------------


def _reply(zid: str, data: bytes) -> Any:
    return SimpleNamespace(ok=SimpleNamespace(payload=SimpleNamespace(to_bytes=lambda: data)),
                           replier_id=SimpleNamespace(zid=zid))


class _Router:
    """A stand-in session on one router: the admin space lists the supervisor token's
    holders as ``listings`` says, one entry a look (the last one from then on), and the
    request's replies come from ``repliers`` in turn. Past the last reply the query
    would wait out its timeout: the stand-in notes it instead."""

    def __init__(self, listings: list[list[str]], repliers: list[str]) -> None:
        self.listings = listings
        self.repliers = repliers
        self.looks = 0
        self.waited_out = False
        self.info = SimpleNamespace(routers_zid=lambda: [ROUTER])

    def get(self, key: str, **_options: object) -> Iterator[Any]:
        if key == f"@/{ROUTER}/router":
            return iter([_reply(ROUTER, b"{}")])
        if key.startswith(f"@/{ROUTER}/router/token/"):
            listed = self.listings[min(self.looks, len(self.listings) - 1)]
            self.looks += 1
            return iter([_reply(ROUTER, json.dumps({"clients": listed}).encode())])
        assert key == REQUEST, key
        return self._answers()

    def _answers(self) -> Iterator[Any]:
        for who in self.repliers:
            yield _reply(who, ANSWER)
        self.waited_out = True


def _ask(router: _Router) -> bytes | None:
    return _query(router, "paper", REQUEST, b"{}", None, 5.0)  # type: ignore[arg-type]


def test_an_answer_from_a_holder_is_taken_without_waiting_out_the_timeout() -> None:
    router = _Router([[SUPERVISOR]], [SUPERVISOR, "0ther"])
    assert _ask(router) == ANSWER
    assert router.looks == 1 and not router.waited_out


def test_a_supervisor_whose_token_is_listed_only_after_it_answered_is_taken_at_once() -> None:
    # The router lists no holder at the first look (the supervisor has just started) and
    # the supervisor at the second, taken as its answer comes.
    router = _Router([[], [SUPERVISOR]], [SUPERVISOR])
    assert _ask(router) == ANSWER
    assert router.looks == 2 and not router.waited_out


def test_a_token_listed_only_after_every_reply_came_is_looked_for_once_more() -> None:
    router = _Router([[], [], [SUPERVISOR]], [SUPERVISOR])
    assert _ask(router) == ANSWER
    assert router.looks == 3 and router.waited_out


def test_strangers_are_ignored_and_cost_a_bounded_number_of_looks(
    capsys: pytest.CaptureFixture[str],
) -> None:
    strangers = [f"{n:x}a" for n in range(1, 11)]
    router = _Router([[SUPERVISOR]], strangers)
    assert _ask(router) is None
    assert router.waited_out
    assert router.looks == 1 + _RECHECKS + 1
    assert "ignored the answer of 10 session(s) that hold no supervisor token" in (
        capsys.readouterr().err)
