"""The router process: a zenoh router opened from Python that every fleet process joins."""

from __future__ import annotations

import logging
from pathlib import Path

from bus.session import ShutdownFlag, open_session, router_config

__all__ = ["run_router"]

log = logging.getLogger("formation.router")


def run_router(listen: str, *, zenoh_config: Path | None = None) -> int:
    """Route until SIGINT/SIGTERM; returns an exit code."""
    shutdown = ShutdownFlag()
    with open_session(router_config(listen, extra_config=zenoh_config), shutdown) as session:
        log.info("router %s listening on %s", session.zid(), listen)
        while not shutdown.wait(1.0):
            pass
    return 0
