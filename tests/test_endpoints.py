"""Endpoints checked before zenoh sees them, and zenoh's errors made readable."""

from __future__ import annotations

import pytest

from bus.endpoints import EndpointError, check_endpoint, plain_zenoh_error
from robots.errors import FormationError


@pytest.mark.parametrize("endpoint", [
    "tcp/127.0.0.1:7447", "tcp/localhost:7447", "tcp/[::1]:7447", "tls/localhost:7448",
    "udp/127.0.0.1:0", "quic/127.0.0.1:7447", "tcp/127.0.0.1:7447#iface=lo",
    "tls/localhost:7447?prio=1", "unixsock-stream//tmp/zenoh.sock",
])
def test_a_valid_endpoint_is_returned_as_typed(endpoint: str) -> None:
    assert check_endpoint(endpoint) == endpoint


@pytest.mark.parametrize(("endpoint", "says"), [
    ("garbage", "expected <protocol>/<host>:<port>"),
    ("", "expected <protocol>/<host>:<port>"),
    ("ftp/127.0.0.1:21", "unknown protocol 'ftp'"),
    ("tcp/", "no address"),
    ("tcp/127.0.0.1", "no port"),
    ("tcp/127.0.0.1:", "port ''"),
    ("tcp/127.0.0.1:65536", "from 0 to 65535"),
    ("tcp/127.0.0.1:-1", "from 0 to 65535"),
    ("tcp/127.0.0.1:http", "from 0 to 65535"),
    ("tcp/:7447", "no host"),
    ("tcp/300.1.1.1:7447", "not an IPv4 address"),
    ("tcp/[::g]:7447", "not an IPv6 address"),
    ("tcp/[::1:7447", "closing ']'"),
    ("tcp/ho_st:7447", "not a host name"),
    ("tcp/a b:7447", "no spaces"),
    ("tcp/127.0.0.1:7447\n", "no spaces"),
])
def test_a_bad_endpoint_is_refused_saying_what_was_expected(endpoint: str, says: str) -> None:
    with pytest.raises(EndpointError) as info:
        check_endpoint(endpoint)
    assert str(info.value).startswith(repr(endpoint))
    assert says in str(info.value)
    assert isinstance(info.value, ValueError) and isinstance(info.value, FormationError)
    assert "\n" not in str(info.value)


def test_a_zenoh_error_loses_its_rust_source_paths_and_wrapping() -> None:
    raw = ('Json5Err(Message { msg: "Endpoints must be of the form <protocol>/<address>: '
           'garbage at /root/.cargo/git/checkouts/zenoh-9c5/cc83980/commons/zenoh-protocol/src/'
           'core/endpoint.rs:615.", location: Some(Location { line: 1, column: 2 }) }) at '
           '/root/.cargo/git/checkouts/zenoh-9c5/cc83980/zenoh/src/api/config.rs:86.')
    assert plain_zenoh_error(raw) == ("Endpoints must be of the form <protocol>/<address>: "
                                      "garbage")


def test_a_multi_line_zenoh_error_becomes_one_line() -> None:
    raw = " --> 1:1\n  |\n1 | {bad\n  | ^---\n  |\n  = expected array at /x/src/lib.rs:1486."
    text = plain_zenoh_error(raw)
    assert "\n" not in text and ".rs" not in text and "expected array" in text
