"""Zenoh endpoints as typed on a command line or in a scenario's ``[[hosts]]``, checked
before zenoh sees them.

An endpoint is ``<protocol>/<address>[?<metadata>][#<config>]``; for the IP protocols the
address is ``<host>:<port>`` with an IPv4 address, a host name or a bracketed IPv6
address, and a port from 0 to 65535. Pure: strings in, strings out.
"""

from __future__ import annotations

import ipaddress
import re

from robots.errors import FormationError

__all__ = ["IP_PROTOCOLS", "PROTOCOLS", "EndpointError", "check_endpoint"]

IP_PROTOCOLS = ("tcp", "udp", "tls", "quic", "ws")
"""Protocols whose address is ``<host>:<port>``."""
PROTOCOLS = (*IP_PROTOCOLS, "unixsock-stream", "unixpipe", "serial", "vsock")
"""Every link protocol zenoh 1.x names."""

_HOST_NAME = re.compile(r"^(?=.{1,253}$)[A-Za-z0-9]([A-Za-z0-9-]{0,61}[A-Za-z0-9])?"
                        r"(\.[A-Za-z0-9]([A-Za-z0-9-]{0,61}[A-Za-z0-9])?)*$")


class EndpointError(FormationError, ValueError):
    """An endpoint that is not ``<protocol>/<host>:<port>``; ``str()`` says what was
    expected and what was found."""


def _check_host(endpoint: str, host: str) -> None:
    if host.startswith("["):
        if not host.endswith("]"):
            raise EndpointError(f"{endpoint!r}: the IPv6 address {host!r} lacks its closing ']'")
        try:
            ipaddress.IPv6Address(host[1:-1])
        except ValueError:
            raise EndpointError(f"{endpoint!r}: {host[1:-1]!r} is not an IPv6 address") from None
        return
    if not host:
        raise EndpointError(f"{endpoint!r}: no host before the ':'; expected e.g. 127.0.0.1")
    if host.replace(".", "").isdigit():
        try:
            ipaddress.IPv4Address(host)
        except ValueError:
            raise EndpointError(f"{endpoint!r}: {host!r} is not an IPv4 address") from None
        return
    if not _HOST_NAME.match(host):
        raise EndpointError(f"{endpoint!r}: {host!r} is not a host name or IP address "
                            "(an IPv6 address goes in brackets: [::1])")


def check_endpoint(text: str) -> str:
    """``text`` if it is an endpoint zenoh can be given, else ``EndpointError`` naming
    what is wrong, e.g. ``tcp/127.0.0.1:7447``, ``tls/localhost:7447``, ``tcp/[::1]:7447``."""
    if any(c.isspace() for c in text) or not text.isprintable():
        raise EndpointError(f"{text!r}: an endpoint has no spaces or control characters")
    protocol, slash, rest = text.partition("/")
    if not slash:
        raise EndpointError(f"{text!r}: expected <protocol>/<host>:<port>, "
                            "e.g. tcp/127.0.0.1:7447")
    if protocol not in PROTOCOLS:
        raise EndpointError(f"{text!r}: unknown protocol {protocol!r}; expected one of "
                            f"{', '.join(PROTOCOLS)}")
    address = re.split(r"[?#]", rest, maxsplit=1)[0]
    if not address:
        raise EndpointError(f"{text!r}: no address after {protocol}/")
    if protocol not in IP_PROTOCOLS:
        return text
    host, colon, port = address.rpartition(":")
    if not colon:
        raise EndpointError(f"{text!r}: no port; expected {protocol}/<host>:<port>")
    if not port.isdigit() or not 0 <= int(port) <= 65535:
        raise EndpointError(f"{text!r}: port {port!r}; expected a number from 0 to 65535")
    _check_host(text, host)
    return text
