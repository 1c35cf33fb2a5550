"""Nothing listens on anything but loopback unless asked, and asking is warned about (issue 7).

Checked without ever binding a non-loopback address: the defaults of the
transport, the endpoint parser and every CLI option; the warning is shown
with an address that is not on this machine (TEST-NET-1, 192.0.2.1), whose
bind fails *after* the warning, so nothing is exposed by the test.
"""

from __future__ import annotations

import argparse
import logging

import pytest

from ipi_mav.cli import build_parser
from ipi_mav.errors import IpiMavError
from ipi_mav.mavlink.endpoint import LOOPBACK, parse_endpoint
from ipi_mav.mavlink.transport import UdpTransport


def test_transport_binds_loopback_by_default() -> None:
    with UdpTransport(port=0) as t:
        assert t.local_address[0] == "127.0.0.1"
    ep = parse_endpoint("udpin:0")
    assert ep.host == LOOPBACK == "127.0.0.1"
    with UdpTransport.open(ep) as t:
        assert t.local_address[0] == "127.0.0.1"
    with UdpTransport.open(parse_endpoint("udpout:127.0.0.1:9")) as t:  # sender side too
        assert t.local_address[0] == "127.0.0.1"


def _all_defaults(parser: argparse.ArgumentParser) -> list[tuple[str, str, object]]:
    out: list[tuple[str, str, object]] = []
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                out += [(name, d, v) for _n, d, v in _all_defaults(sub)]
        elif action.option_strings:
            out.append((parser.prog, action.option_strings[-1], action.default))
    return out


def test_no_cli_default_binds_beyond_loopback() -> None:
    defaults = _all_defaults(build_parser())
    assert len(defaults) > 100  # every subcommand's options were seen
    for cmd, opt, value in defaults:
        values = value if isinstance(value, list | tuple) else [value]
        for v in values:
            text = str(v)
            assert "0.0.0.0" not in text and "::" not in text.replace("udpin::", ""), (cmd, opt, v)
            if isinstance(v, str) and v.startswith(("udpin:", "udpout:", "udp:")):
                assert parse_endpoint(v).is_loopback, (cmd, opt, v)
    hosts = [(c, o, v) for c, o, v in defaults if o == "--host"]
    assert hosts and all(v == "127.0.0.1" for _c, _o, v in hosts)


def test_a_non_loopback_bind_is_warned_about(caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.WARNING, logger="ipi_mav.mavlink.transport")
    with pytest.raises(IpiMavError):  # 192.0.2.1 is not ours: the bind itself fails
        UdpTransport(host="192.0.2.1", port=0)
    warned = [r for r in caplog.records if r.levelno == logging.WARNING]
    assert warned and "not loopback" in warned[0].getMessage()
    caplog.clear()
    with UdpTransport(port=0):
        pass
    assert not [r for r in caplog.records if r.levelno >= logging.WARNING]
