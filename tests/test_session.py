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


@pytest.mark.fleet
def test_a_client_that_may_not_wait_for_its_router_fails_to_open_with_a_session_error() -> None:
    config = client_config(free_endpoint(), wait_for_router=False)
    with pytest.raises(SessionError, match="cannot open zenoh session"), open_session(config):
        pass
