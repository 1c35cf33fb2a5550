"""Endpoint strings: pymavlink's forms, loopback by default, clear errors."""

from __future__ import annotations

import pytest

from ipi_mav.errors import ConfigError
from ipi_mav.mavlink.endpoint import Endpoint, parse_endpoint


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("udpin:127.0.0.1:39217", Endpoint("udpin", "127.0.0.1", 39217)),
        ("udpout:127.0.0.1:24550", Endpoint("udpout", "127.0.0.1", 24550)),
        ("udp:0.0.0.0:24550", Endpoint("udpin", "0.0.0.0", 24550)),
        ("udpin:39217", Endpoint("udpin", "127.0.0.1", 39217)),
        ("udpin::0", Endpoint("udpin", "127.0.0.1", 0)),
        ("  UDPOUT:localhost:5000 ", Endpoint("udpout", "localhost", 5000)),
    ],
)
def test_parse_accepted_forms(text: str, expected: Endpoint) -> None:
    assert parse_endpoint(text) == expected


def test_str_round_trips_and_peer_string_swaps_direction() -> None:
    ep = parse_endpoint("udpin:127.0.0.1:39217")
    assert parse_endpoint(str(ep)) == ep
    assert ep.peer_string() == "udpout:127.0.0.1:39217"
    assert ep.address == ("127.0.0.1", 39217)


def test_loopback_detection() -> None:
    assert parse_endpoint("udpin:127.0.0.2:1").is_loopback
    assert parse_endpoint("udpin:localhost:1").is_loopback
    assert not parse_endpoint("udpin:0.0.0.0:1").is_loopback
    assert not parse_endpoint("udpout:192.168.2.1:24550").is_loopback


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("tcp:127.0.0.1:24576", "unknown kind 'tcp'"),
        ("udpin:127.0.0.1:port", "not a number"),
        ("udpin:127.0.0.1:70000", "out of range"),
        ("udpout:127.0.0.1:0", "out of range for udpout"),
        ("udpin", "not understood"),
        ("udpin:a:b:c", "not understood"),
        ("", "not understood"),
        ("udpin:bad host:1", "invalid host"),
    ],
)
def test_bad_strings_raise_config_error_naming_the_problem(text: str, needle: str) -> None:
    with pytest.raises(ConfigError, match=needle) as info:
        parse_endpoint(text)
    assert isinstance(info.value, ValueError)


def test_endpoint_is_frozen() -> None:
    ep = parse_endpoint("udpin:39217")
    with pytest.raises(AttributeError):
        ep.port = 1  # type: ignore[misc]
