"""The router process: a zenoh router opened from Python that every fleet process joins."""

from __future__ import annotations

import logging
from collections.abc import Sequence
from pathlib import Path

from bus.session import ShutdownFlag, open_session, router_config

__all__ = ["run_router"]

log = logging.getLogger("formation.router")


def run_router(listen: str, *, zenoh_config: Path | None = None,
               connect: Sequence[str] = ()) -> int:
    """Route until SIGINT/SIGTERM, linked to the routers at ``connect``; returns an exit
    code."""
    shutdown = ShutdownFlag()
    config = router_config(listen, extra_config=zenoh_config, connect=connect)
    with open_session(config, shutdown) as session:
        log.info("router %s listening on %s%s", session.zid(), listen,
                 f", linked to {', '.join(connect)}" if connect else "")
        while not shutdown.wait(1.0):
            pass
    return 0
