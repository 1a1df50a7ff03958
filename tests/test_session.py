"""Zenoh sessions: what a bad config or a missing router raises (``SessionError``, from
the ``zenoh.ZError`` zenoh raises)."""

from __future__ import annotations

from pathlib import Path

import pytest

from bus.session import SessionError, client_config, open_session, router_config
from fleet_helpers import free_endpoint


@pytest.mark.parametrize("text", ["{not json5", "{mode: 'nonsense'}", ""],
                         ids=["unparsable", "bad mode", "empty"])
def test_a_config_file_zenoh_rejects_is_a_session_error_naming_it(
    tmp_path: Path, text: str
) -> None:
    path = tmp_path / "bad.json5"
    path.write_text(text)
    for make in (client_config, router_config):
        with pytest.raises(SessionError, match=r"bad\.json5: not a valid zenoh config"):
            make(extra_config=path)


def test_a_missing_config_file_is_a_session_error_naming_it(tmp_path: Path) -> None:
    with pytest.raises(SessionError, match=r"missing\.json5: not a valid zenoh config"):
        client_config(extra_config=tmp_path / "missing.json5")


@pytest.mark.untimed
@pytest.mark.fleet
def test_a_client_that_may_not_wait_for_its_router_fails_to_open_with_a_session_error() -> None:
    config = client_config(free_endpoint(), wait_for_router=False)
    with pytest.raises(SessionError, match="cannot open zenoh session"), open_session(config):
        pass


def test_a_signal_during_a_wait_ends_the_wait_and_many_signals_never_block() -> None:
    """The handler only writes to a pipe (setting the event from it could deadlock on the
    event's own lock); a helper thread sets the event. 10,000 signals must not block the
    handler on a full pipe."""
    import os
    import signal
    import threading
    import time

    from bus.session import ShutdownFlag

    saved = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        flag = ShutdownFlag()
        threading.Timer(0.1, os.kill, (os.getpid(), signal.SIGTERM)).start()
        started = time.monotonic()
        # 5 s: far above the 0.1 s timer on a loaded machine, far below a wait that
        # never ends (which the 30 s timeout below would show as a failure too).
        assert flag.wait(30.0)
        assert time.monotonic() - started < 5.0
        assert flag.requested and flag.signal_name == "SIGTERM"
        for _ in range(10_000):
            os.kill(os.getpid(), signal.SIGTERM)
        assert flag.wait(0.0)
    finally:
        for sig, handler in saved.items():
            signal.signal(sig, handler)
