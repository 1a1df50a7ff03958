"""Zenoh endpoints (checked by ``robots.endpoints``, here for the processes that open
sessions) and zenoh's own error texts made fit to show a person (one line, no Rust source
paths). Pure: strings in, strings out.
"""

from __future__ import annotations

import re

from robots.endpoints import IP_PROTOCOLS, PROTOCOLS, EndpointError, check_endpoint

__all__ = ["IP_PROTOCOLS", "PROTOCOLS", "EndpointError", "check_endpoint", "plain_zenoh_error"]

_RUST_LOCATION = re.compile(r"\s+at\s+\S+\.rs:\d+(:\d+)?\.?")


def plain_zenoh_error(error: object) -> str:
    """A zenoh error's text on one line, without the Rust source locations and the
    ``Json5Err(Message { msg: ... })`` wrapping it comes in."""
    text = _RUST_LOCATION.sub("", str(error))
    wrapped = re.search(r'msg: "(.*?)"(, location|\s*\})', text)
    if wrapped:
        text = wrapped.group(1)
    lines = [line.strip(" |=^-") for line in text.splitlines()]
    return " ".join(line for line in lines if line).strip() or "zenoh gave no reason"
