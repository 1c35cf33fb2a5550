"""pymavlink-style UDP endpoint strings, parsed once into a frozen :class:`Endpoint`.

Accepted forms (the same words as ``mavutil.mavlink_connection``):

``udpin:HOST:PORT``
    We **bind** ``HOST:PORT`` and reply to whoever spoke to us last
    (a ``udpin`` side cannot send before its peer has spoken). ``PORT`` 0
    binds a free port (read it back from ``UdpTransport.local_address``).
``udpout:HOST:PORT``
    We **send** to ``HOST:PORT`` from a free local port and accept replies.
``udp:HOST:PORT``
    pymavlink's alias of ``udpin``.

``HOST`` may be omitted (``udpin:4560`` or ``udpin::4560``): it defaults to
loopback, ``127.0.0.1``. ``localhost`` is accepted and kept as written.
Binding a non-loopback address is allowed but logged as a warning by
:class:`ipi_mav.mavlink.transport.UdpTransport` (other machines could then talk to the
vehicle).
"""

from __future__ import annotations

import ipaddress
from dataclasses import dataclass
from typing import Literal

from ipi_mav.errors import ConfigError

__all__ = ["LOOPBACK", "Endpoint", "EndpointKind", "is_loopback_host", "parse_endpoint"]

#: The default host of every endpoint.
LOOPBACK = "127.0.0.1"

EndpointKind = Literal["udpin", "udpout"]

_KIND_ALIASES: dict[str, EndpointKind] = {"udpin": "udpin", "udp": "udpin", "udpout": "udpout"}
_FORMS = "udpin:HOST:PORT (we bind and reply) or udpout:HOST:PORT (we send to it)"


def is_loopback_host(host: str) -> bool:
    """True if ``host`` is a loopback address (``127.0.0.0/8``, ``::1``, ``localhost``)."""
    if host.lower() == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


@dataclass(frozen=True, slots=True)
class Endpoint:
    """One UDP endpoint.

    Attributes
    ----------
    kind : {"udpin", "udpout"}
        ``udpin``: bind ``host:port`` and reply to the peer that speaks;
        ``udpout``: send to ``host:port``.
    host : str
        IPv4 address or host name (default loopback).
    port : int
        UDP port, 0..65535; 0 (free port) only for ``udpin``.
    """

    kind: EndpointKind
    host: str = LOOPBACK
    port: int = 0

    def __post_init__(self) -> None:
        if self.kind not in ("udpin", "udpout"):
            raise ConfigError(f"endpoint kind={self.kind!r} is invalid; use 'udpin' or 'udpout'")
        if not self.host:
            raise ConfigError("endpoint host is empty; give an address such as 127.0.0.1")
        low = 0 if self.kind == "udpin" else 1
        if not low <= self.port <= 65535:
            raise ConfigError(
                f"endpoint port={self.port} is out of range for {self.kind}; use {low}..65535"
                + (" (0 = a free port)" if low == 0 else "")
            )

    @property
    def address(self) -> tuple[str, int]:
        """``(host, port)`` as the socket layer wants it."""
        return (self.host, self.port)

    @property
    def is_loopback(self) -> bool:
        """True if the host is a loopback address."""
        return is_loopback_host(self.host)

    def __str__(self) -> str:
        return f"{self.kind}:{self.host}:{self.port}"

    def peer_string(self) -> str:
        """The string a peer passes to ``mavutil.mavlink_connection`` to reach this endpoint.

        ``udpin:H:P`` -> ``udpout:H:P`` and vice versa.
        """
        other = "udpout" if self.kind == "udpin" else "udpin"
        return f"{other}:{self.host}:{self.port}"


def parse_endpoint(text: str) -> Endpoint:
    """Parse ``udpin:HOST:PORT`` / ``udpout:HOST:PORT`` (HOST optional) into an :class:`Endpoint`.

    Raises
    ------
    ConfigError
        If the string is not of one of the accepted forms; the message shows them.
    """
    raw = text.strip()
    parts = raw.split(":")
    if len(parts) < 2 or len(parts) > 3:
        raise ConfigError(f"endpoint {text!r} is not understood; use {_FORMS}")
    kind = _KIND_ALIASES.get(parts[0].lower())
    if kind is None:
        raise ConfigError(
            f"endpoint {text!r} has unknown kind {parts[0]!r}; use {_FORMS} "
            "(only UDP is supported)"
        )
    host = parts[1] if len(parts) == 3 else ""
    port_text = parts[-1]
    if not port_text.isdigit():
        raise ConfigError(f"endpoint {text!r} has port {port_text!r}, not a number; use {_FORMS}")
    port = int(port_text)
    if not host:
        host = LOOPBACK
    elif " " in host or "/" in host:
        raise ConfigError(f"endpoint {text!r} has an invalid host {host!r}; use e.g. 127.0.0.1")
    return Endpoint(kind=kind, host=host, port=port)
