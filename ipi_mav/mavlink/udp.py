"""The bound UDP socket under :class:`ipi_mav.mavlink.transport.UdpTransport`.

:class:`UdpSocket` owns what every UDP use shares: binding (with a message that says
what to do when the port is taken), the default destination (fixed for ``udpout``,
learned from the last sender for ``udpin``, as pymavlink does), sending whole
datagrams, reading every datagram already queued without blocking, waiting for the
socket to become readable (``select(2)``, microsecond timeout resolution; ``poll(2)``
for a descriptor beyond ``FD_SETSIZE``), the counters and closing.
:class:`~ipi_mav.mavlink.transport.UdpTransport` adds the waiting reads (spin, select,
kernel receive timeout) and the arrival stamps. This module and
:mod:`ipi_mav.mavlink.transport` are the only ones that import :mod:`socket`.
"""

from __future__ import annotations

import errno
import logging
import math
import platform
import select
import socket
import sys
from types import TracebackType
from typing import Self

from ipi_mav.errors import ConfigError, LinkError
from ipi_mav.mavlink.datagram import Address, TransportStats
from ipi_mav.mavlink.endpoint import LOOPBACK, is_loopback_host

__all__ = ["MAX_DATAGRAM", "UdpSocket", "check_port", "free_udp_port", "so_timestampns"]

_log = logging.getLogger(__name__)

#: Largest UDP datagram read, bytes.
MAX_DATAGRAM = 65535
_FD_SETSIZE = 1024  # select(2)'s limit on Linux
_NO_FDS: list[int] = []


#: Linux's ``SO_TIMESTAMPNS`` (= ``SCM_TIMESTAMPNS``; ``SO_TIMESTAMPNS_OLD`` in
#: asm-generic/socket.h). Python's :mod:`socket` does not export it (3.11), so it
#: is given here only for architectures known to use the asm-generic value 35.
_ASM_GENERIC_MACHINES = frozenset({
    "x86_64", "amd64", "i386", "i486", "i586", "i686", "aarch64", "arm64", "armv6l",
    "armv7l", "armv8l", "riscv64", "s390x", "ppc64le", "ppc64", "loongarch64",
})


def so_timestampns() -> int | None:
    """Linux's ``SO_TIMESTAMPNS`` option number (None where unknown)."""
    value = getattr(socket, "SO_TIMESTAMPNS", None)
    if isinstance(value, int):
        return value
    if sys.platform.startswith("linux"):
        if platform.machine().lower() in _ASM_GENERIC_MACHINES:
            return 35
    return None


def check_port(port: int) -> None:
    """Refuse a port outside 0..65535 with :class:`ConfigError` (0 = a free port)."""
    if not 0 <= port <= 65535:
        raise ConfigError(f"port={port} is out of range; use 0..65535 (0 = a free port)")


def _bind_error(host: str, port: int, exc: OSError) -> LinkError:
    if exc.errno == errno.EADDRINUSE:
        return LinkError(
            f"cannot bind UDP {host}:{port}: port in use; choose another with --port "
            "(or 0 for a free port)"
        )
    if exc.errno == errno.EADDRNOTAVAIL:
        return LinkError(
            f"cannot bind UDP {host}:{port}: address not available on this machine; "
            f"use {LOOPBACK} or one of this machine's addresses (--host)"
        )
    if exc.errno == errno.EACCES:
        return LinkError(
            f"cannot bind UDP {host}:{port}: permission denied; use a port above 1023"
        )
    return LinkError(f"cannot bind UDP {host}:{port}: {exc.strerror or exc}")


class UdpSocket:
    """A bound, non-blocking UDP socket speaking whole datagrams.

    Parameters
    ----------
    host : str
        Local address to bind (default loopback; a non-loopback address is
        logged as a warning).
    port : int
        Local port, 0..65535; 0 binds a free port (read :attr:`local_address`).
    peer : (str, int) or None
        Fixed destination (``udpout``). ``None``: learn it from the sender of
        each received datagram (``udpin``).
    learn_peer : bool
        Update :attr:`peer` from each received datagram's source. Default: only
        when no fixed ``peer`` is given.

    Raises
    ------
    LinkError
        If the socket cannot be bound (port in use, address not available).
    """

    def __init__(self, *, host: str = LOOPBACK, port: int = 0, peer: Address | None = None,
                 learn_peer: bool | None = None) -> None:
        check_port(port)
        if not is_loopback_host(host):
            _log.warning(
                "binding UDP %s:%d, which is not loopback: other machines can reach this link",
                host, port,
            )
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.bind((host, port))
        except OSError as exc:
            sock.close()
            raise _bind_error(host, port, exc) from exc
        except (OverflowError, UnicodeError) as exc:
            sock.close()
            raise ConfigError(f"cannot bind UDP {host!r}:{port}: {exc}") from exc
        sock.setblocking(False)
        self._sock = sock
        self._recvfrom = sock.recvfrom
        self._sendto = sock.sendto
        #: flags of every call that must not block (MSG_DONTWAIT on a blocking socket)
        self._nb = 0
        self._poller = select.poll()
        self._poller.register(sock.fileno(), select.POLLIN)
        self._fdlist = [sock.fileno()]
        self._wait = self._wait_select if sock.fileno() < _FD_SETSIZE else self._wait_poll
        self._peer: Address | None = peer
        self._learn = (peer is None) if learn_peer is None else learn_peer
        addr = sock.getsockname()
        self.local_address: Address = (str(addr[0]), int(addr[1]))
        self.stats = TransportStats()
        self._closed = False

    # -- properties -----------------------------------------------------
    @property
    def peer(self) -> Address | None:
        """Default destination of :meth:`send` (fixed, or the last sender heard)."""
        return self._peer

    @property
    def port(self) -> int:
        """The bound local port."""
        return self.local_address[1]

    def fileno(self) -> int:
        """The socket's file descriptor (for ``select``/``poll`` in a shell)."""
        return self._sock.fileno()

    def set_receive_buffer(self, size_bytes: int) -> int:
        """Ask the kernel for a receive buffer of ``size_bytes`` (``SO_RCVBUF``; Linux caps
        it at ``net.core.rmem_max`` and doubles it); return what it gave, 0 if refused."""
        try:
            self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, int(size_bytes))
            return int(self._sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF))
        except OSError:
            return 0

    # -- I/O --------------------------------------------------------------
    def send(self, data: bytes, addr: Address | None = None) -> None:
        """Send one datagram to ``addr`` or to :attr:`peer`.

        A full socket buffer drops the datagram (counted in ``stats.send_dropped``),
        as UDP would.

        Raises
        ------
        LinkError
            If there is no destination yet or the socket refuses the send.
        """
        dest = self._peer if addr is None else addr
        if dest is None:
            raise LinkError(
                "no peer to send to yet: a udpin endpoint can only reply after its peer "
                "has spoken (start the peer, or give a udpout endpoint)"
            )
        try:
            self._sendto(data, self._nb, dest)
        except (BlockingIOError, ConnectionRefusedError):
            self.stats.send_dropped += 1
            return
        except OSError as exc:
            raise LinkError(
                f"cannot send UDP to {dest[0]}:{dest[1]}: {exc.strerror or exc}"
            ) from exc
        stats = self.stats
        stats.datagrams_out += 1
        stats.bytes_out += len(data)

    def _got(self, data: bytes, addr: Address) -> tuple[bytes, Address]:
        if self._learn:
            self._peer = addr
        stats = self.stats
        stats.datagrams_in += 1
        stats.bytes_in += len(data)
        return data, addr

    def recv_all(self) -> list[tuple[bytes, Address]]:
        """Every datagram already waiting in the socket buffer, in order; never blocks."""
        out: list[tuple[bytes, Address]] = []
        recvfrom = self._recvfrom
        nb = self._nb
        while True:
            try:
                data, addr = recvfrom(MAX_DATAGRAM, nb)
            except (BlockingIOError, ConnectionRefusedError):
                return out
            except OSError as exc:
                raise LinkError(f"UDP receive failed on {self.local_address}: {exc}") from exc
            out.append(self._got(data, addr))

    def recv_upto(self, limit: int) -> list[tuple[bytes, Address]]:
        """At most ``limit`` datagrams already waiting, in order; never blocks (a bounded
        :meth:`recv_all`, one ``recvfrom`` each and no per-datagram call overhead)."""
        out: list[tuple[bytes, Address]] = []
        recvfrom = self._recvfrom
        nb = self._nb
        nbytes = 0
        for _ in range(limit):
            try:
                data, addr = recvfrom(MAX_DATAGRAM, nb)
            except (BlockingIOError, ConnectionRefusedError):
                break
            except OSError as exc:
                raise LinkError(f"UDP receive failed on {self.local_address}: {exc}") from exc
            out.append((data, addr))
            nbytes += len(data)
        if out:
            if self._learn:
                self._peer = out[-1][1]
            stats = self.stats
            stats.datagrams_in += len(out)
            stats.bytes_in += nbytes
        return out

    def _wait_select(self, timeout_s: float) -> bool:
        # select(2) takes a timeval: microsecond resolution (poll(2) has whole ms)
        return bool(select.select(self._fdlist, _NO_FDS, _NO_FDS, timeout_s)[0])

    def _wait_poll(self, timeout_s: float) -> bool:
        # only for descriptors beyond FD_SETSIZE; round up so we never give up early
        return bool(self._poller.poll(math.ceil(timeout_s * 1000.0)))

    # -- lifetime -----------------------------------------------------------
    def close(self) -> None:
        """Close the socket (idempotent)."""
        if not self._closed:
            self._closed = True
            self._sock.close()

    @property
    def closed(self) -> bool:
        """True after :meth:`close`."""
        return self._closed

    def __enter__(self) -> Self:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"{type(self).__name__}(local={self.local_address}, peer={self._peer})"


def free_udp_port(host: str = LOOPBACK) -> int:
    """A UDP port that was free a moment ago on ``host`` (bind port 0, read it, close).

    For tests and runners that must pass a port number to another process;
    the port can in principle be taken in between, so prefer binding port 0
    in the process that uses it and reading the port back when you can.
    """
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        try:
            sock.bind((host, 0))
        except OSError as exc:
            raise _bind_error(host, 0, exc) from exc
        return int(sock.getsockname()[1])
