"""Datagram transports: UDP (the only module that imports :mod:`socket`) and an in-memory twin.

Both speak whole datagrams (``bytes``) and know nothing of MAVLink; pair them
with :class:`ipi_mav.mavlink.codec.MavCodec`. The interface (:class:`Transport`):

* ``send(data, addr=None)``: one datagram to ``addr`` or, by default, to the
  remembered peer (fixed for ``udpout``, learned from the last sender for
  ``udpin``, as pymavlink does);
* ``recv(timeout_s) -> (data, addr) | None``: the next datagram, waiting at
  most ``timeout_s`` seconds (0: do not wait); ``None`` on timeout;
* ``recv_all() -> list[(data, addr)]``: every datagram already queued, no wait;
* ``peer``, ``local_address``, ``close()`` and context-manager use.

Waiting
-------
The UDP socket is non-blocking; ``recv(0)`` is one ``recvfrom``; a waiting
``recv`` optionally **busy-polls** for ``spin_s`` seconds, then sleeps in
``select(2)`` (microsecond timeout resolution, so real-time pacing can be
precise) for the rest of the timeout, then reads.
A strictly serial lockstep exchange gains a few µs per cycle from a short spin
(the peer's reply usually arrives within tens of µs) at the price of a busy
core while spinning; the default ``spin_s=0`` never burns a core (see
``docs/sim-link.md`` for the measured figures). The wall clock used for
``timeout_s`` is private to the transport and never reaches a simulation.

``UdpTransport(wait_in_recv=True)`` (Linux) sleeps inside ``recvfrom`` itself
instead: the socket is blocking with a kernel receive timeout (``SO_RCVTIMEO``)
and every other call passes ``MSG_DONTWAIT``, so a waiting :meth:`UdpTransport.recv`
is one system call (no ``select``, no second call after the wake-up): about
9 µs less per datagram in CPython. The price is the timeout's resolution: the
kernel rounds it up to its timer tick (a 50 ms wait ends after 50-60 ms), so it
suits a reactive peer with an idle poll (the autopilot), not real-time pacing.

Kernel receive timestamps
-------------------------
``UdpTransport(kernel_timestamps=True)`` asks Linux for ``SO_TIMESTAMPNS``:
the kernel stamps each datagram when it is queued on the socket, and
:meth:`UdpTransport.recv_stamped` / :meth:`UdpTransport.recv_all_stamped`
return that arrival time, so a process that sleeps in ``select`` and wakes
50–150 µs late (more if preempted) still knows when the datagram really came.
The stamp is ``CLOCK_REALTIME``; it is converted to :func:`time.perf_counter`
(``CLOCK_MONOTONIC`` on Linux) with an offset sampled right after each read,
``offset = (r0 + r1) / 2 - m`` from ``r0 = time_ns(), m = perf_counter_ns(),
r1 = time_ns()``. Its error is at most ``(r1 - r0) / 2`` (well under 1 µs)
plus whatever NTP changes ``CLOCK_REALTIME`` by between the arrival and the
sample: a slew of at most 500 ppm (0.5 µs per ms the datagram waited) or, rarely,
a step; the result is clamped so that it is never later than the user-space
read. Where the option does not exist (not Linux, or an architecture whose
value is not known here) or the kernel refuses it, :attr:`kernel_timestamps`
is False and the stamped calls return the user-space time of the read.
"""

from __future__ import annotations

import errno
import logging
import math
import platform
import select
import socket
import struct
import sys
import time
from collections import deque
from threading import Condition
from types import TracebackType
from typing import Protocol, Self

from ipi_mav.errors import ConfigError, LinkError
from ipi_mav.mavlink.endpoint import LOOPBACK, Endpoint, is_loopback_host

__all__ = [
    "Address",
    "MemoryTransport",
    "Stamped",
    "Transport",
    "TransportStats",
    "UdpTransport",
    "free_udp_port",
    "open_endpoint",
]

_log = logging.getLogger(__name__)

#: ``(host, port)`` of a UDP peer.
Address = tuple[str, int]

_MAX_DATAGRAM = 65535
_FD_SETSIZE = 1024  # select(2)'s limit on Linux
_NO_FDS: list[int] = []

#: Linux's ``SO_TIMESTAMPNS`` (= ``SCM_TIMESTAMPNS``; ``SO_TIMESTAMPNS_OLD`` in
#: asm-generic/socket.h). Python's :mod:`socket` does not export it (3.11), so it
#: is given here only for architectures known to use the asm-generic value 35.
_ASM_GENERIC_MACHINES = frozenset({
    "x86_64", "amd64", "i386", "i486", "i586", "i686", "aarch64", "arm64", "armv6l",
    "armv7l", "armv8l", "riscv64", "s390x", "ppc64le", "ppc64", "loongarch64",
})


def _so_timestampns() -> int | None:
    value = getattr(socket, "SO_TIMESTAMPNS", None)
    if isinstance(value, int):
        return value
    if sys.platform.startswith("linux"):
        if platform.machine().lower() in _ASM_GENERIC_MACHINES:
            return 35
    return None


_SO_TIMESTAMPNS = _so_timestampns()
#: ``struct timeval`` of SO_RCVTIMEO on Linux (time_t and suseconds_t, both C ``long``).
_TIMEVAL = struct.Struct("@ll")
_MSG_DONTWAIT: int = getattr(socket, "MSG_DONTWAIT", 0)
#: ``struct timespec`` of SO_TIMESTAMPNS_OLD: time_t and long, both C ``long`` on Linux.
_TIMESPEC = struct.Struct("@ll")
_ANC_SIZE = socket.CMSG_SPACE(_TIMESPEC.size) if hasattr(socket, "CMSG_SPACE") else 0

#: A received datagram, its source, and its arrival time [s] on ``time.perf_counter``.
Stamped = tuple[bytes, Address, float]


class Transport(Protocol):
    """What a process shell needs from a datagram transport."""

    @property
    def peer(self) -> Address | None:
        """Where ``send`` goes by default (``None`` until a ``udpin`` side has heard anyone)."""
        ...

    def send(self, data: bytes, addr: Address | None = None) -> None:
        """Send one datagram to ``addr`` or the peer."""
        ...

    def recv(self, timeout_s: float) -> tuple[bytes, Address] | None:
        """Next datagram within ``timeout_s`` seconds, or ``None``."""
        ...

    def recv_all(self) -> list[tuple[bytes, Address]]:
        """All datagrams already waiting; never blocks."""
        ...

    def close(self) -> None:
        """Release the transport (idempotent)."""
        ...


class TransportStats:
    """Counters of one transport (datagrams and bytes each way, datagrams dropped on send)."""

    __slots__ = ("bytes_in", "bytes_out", "datagrams_in", "datagrams_out", "send_dropped")

    def __init__(self) -> None:
        self.datagrams_in = 0
        self.bytes_in = 0
        self.datagrams_out = 0
        self.bytes_out = 0
        self.send_dropped = 0

    def __repr__(self) -> str:
        return (
            f"TransportStats(datagrams_in={self.datagrams_in}, bytes_in={self.bytes_in}, "
            f"datagrams_out={self.datagrams_out}, bytes_out={self.bytes_out}, "
            f"send_dropped={self.send_dropped})"
        )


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


class UdpTransport:
    """A UDP socket speaking whole datagrams.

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
    spin_s : float
        Busy-poll this long inside :meth:`recv` before sleeping in ``poll(2)``
        (0..0.01 s; 0 = never spin).
    read_first : bool
        A waiting :meth:`recv` first tries one non-blocking ``recvfrom`` and sleeps
        in ``select`` only if nothing is queued: one system call instead of two when
        the datagram is usually there already (the lockstep sim, whose peer answers
        while it is still busy), one wasted call when it usually is not. Default False.
    kernel_timestamps : bool
        Ask the kernel to stamp each datagram's arrival (Linux ``SO_TIMESTAMPNS``)
        for :meth:`recv_stamped` and :meth:`recv_all_stamped`; silently falls
        back to user-space read times where unsupported (see
        :attr:`kernel_timestamps`). :meth:`recv` and :meth:`recv_all` are unchanged
        (they discard the stamp). Default False.
    wait_in_recv : bool
        A waiting :meth:`recv` sleeps in ``recvfrom`` itself (kernel receive timeout,
        see the module docstring): one system call per datagram instead of two, the
        timeout rounded up to the kernel's tick. Linux only; elsewhere (or if the
        kernel refuses the option) it silently keeps ``select`` (see
        :attr:`wait_in_recv`). Default False.

    Raises
    ------
    LinkError
        If the socket cannot be bound (port in use, address not available).
    """

    def __init__(self, *, host: str = LOOPBACK, port: int = 0, peer: Address | None = None,
                 learn_peer: bool | None = None, spin_s: float = 0.0,
                 read_first: bool = False, kernel_timestamps: bool = False,
                 wait_in_recv: bool = False) -> None:
        if not 0 <= port <= 65535:
            raise ConfigError(f"port={port} is out of range; use 0..65535 (0 = a free port)")
        if not 0.0 <= spin_s <= 0.01:
            raise ConfigError(f"spin_s={spin_s} is out of range; use 0..0.01 s")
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
        self._rcvtimeo_s = math.nan  # the SO_RCVTIMEO set last (wait_in_recv)
        self._poller = select.poll()
        self._poller.register(sock.fileno(), select.POLLIN)
        self._fdlist = [sock.fileno()]
        self._wait = self._wait_select if sock.fileno() < _FD_SETSIZE else self._wait_poll
        self._peer: Address | None = peer
        self._learn = (peer is None) if learn_peer is None else learn_peer
        self._spin_s = spin_s
        self.read_first = read_first
        addr = sock.getsockname()
        self.local_address: Address = (str(addr[0]), int(addr[1]))
        self.stats = TransportStats()
        self._closed = False
        self._kernel_ts = kernel_timestamps and self._enable_kernel_timestamps()
        self._wait_in_recv = wait_in_recv and self._enable_wait_in_recv()

    def _enable_wait_in_recv(self) -> bool:
        if not sys.platform.startswith("linux") or not _MSG_DONTWAIT:
            return False
        sock = self._sock
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVTIMEO, _TIMEVAL.pack(0, 50_000))
            sock.setblocking(True)
        except OSError:
            sock.setblocking(False)
            return False
        self._rcvtimeo_s = 0.05
        self._nb = _MSG_DONTWAIT
        return True

    @property
    def wait_in_recv(self) -> bool:
        """True if a waiting :meth:`recv` sleeps in ``recvfrom`` (``wait_in_recv=True``
        and supported)."""
        return self._wait_in_recv

    def _enable_kernel_timestamps(self) -> bool:
        opt = _SO_TIMESTAMPNS
        if opt is None or _ANC_SIZE == 0 or not hasattr(self._sock, "recvmsg"):
            return False
        try:
            self._sock.setsockopt(socket.SOL_SOCKET, opt, 1)
            return bool(self._sock.getsockopt(socket.SOL_SOCKET, opt))
        except OSError:
            return False

    @property
    def kernel_timestamps(self) -> bool:
        """True if the kernel stamps arrivals (``kernel_timestamps=True`` and supported)."""
        return self._kernel_ts

    @classmethod
    def open(cls, endpoint: Endpoint, *, spin_s: float = 0.0,
             kernel_timestamps: bool = False, wait_in_recv: bool = False) -> UdpTransport:
        """Open the transport an :class:`~ipi_mav.mavlink.endpoint.Endpoint` describes.

        ``udpin``: bind ``host:port``, learn the peer. ``udpout``: bind a free
        port (on loopback if the destination is loopback, else on all
        interfaces) and send to ``host:port``.
        """
        if endpoint.kind == "udpin":
            return cls(host=endpoint.host, port=endpoint.port, spin_s=spin_s,
                       kernel_timestamps=kernel_timestamps, wait_in_recv=wait_in_recv)
        local = LOOPBACK if endpoint.is_loopback else "0.0.0.0"
        try:
            dest = socket.gethostbyname(endpoint.host)
        except OSError as exc:
            raise LinkError(f"cannot resolve host {endpoint.host!r} of {endpoint}: {exc}") from exc
        return cls(host=local, port=0, peer=(dest, endpoint.port), spin_s=spin_s,
                   kernel_timestamps=kernel_timestamps, wait_in_recv=wait_in_recv)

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

    def recv(self, timeout_s: float) -> tuple[bytes, Address] | None:
        """Receive the next datagram, waiting at most ``timeout_s`` seconds.

        Returns
        -------
        (bytes, (str, int)) or None
            The datagram and its source, or ``None`` if none arrived in time.
        """
        recvfrom = self._recvfrom
        nb = self._nb
        if timeout_s <= 0.0:
            try:
                data, addr = recvfrom(_MAX_DATAGRAM, nb)
            except (BlockingIOError, ConnectionRefusedError):
                return None
            except OSError as exc:
                raise LinkError(f"UDP receive failed on {self.local_address}: {exc}") from exc
            return self._got(data, addr)
        if self.read_first and not nb:
            try:
                data, addr = recvfrom(_MAX_DATAGRAM)
                return self._got(data, addr)
            except (BlockingIOError, ConnectionRefusedError):
                pass
            except OSError as exc:
                raise LinkError(f"UDP receive failed on {self.local_address}: {exc}") from exc
        clock = time.perf_counter
        if self._spin_s > 0.0:
            spin_end = clock() + min(self._spin_s, timeout_s)
            while True:
                try:
                    data, addr = recvfrom(_MAX_DATAGRAM, nb)
                    return self._got(data, addr)
                except (BlockingIOError, ConnectionRefusedError):
                    if clock() >= spin_end:
                        break
            timeout_s -= self._spin_s
            if timeout_s <= 0.0:
                return None
        if nb:
            return self._recv_waiting(timeout_s)
        return self._recv_select(timeout_s)

    def _recv_select(self, timeout_s: float) -> tuple[bytes, Address] | None:
        """Sleep in ``select`` (at most ``timeout_s``), then read without blocking."""
        clock = time.perf_counter
        deadline = clock() + timeout_s
        recvfrom = self._recvfrom
        nb = self._nb
        wait = self._wait
        while True:
            if wait(timeout_s):
                try:
                    data, addr = recvfrom(_MAX_DATAGRAM, nb)
                    return self._got(data, addr)
                except (BlockingIOError, ConnectionRefusedError):
                    pass  # spurious wake-up (or an ICMP error): wait again
                except OSError as exc:
                    raise LinkError(f"UDP receive failed on {self.local_address}: {exc}") from exc
            timeout_s = deadline - clock()
            if timeout_s <= 0.0:
                return None

    def _recv_waiting(self, timeout_s: float) -> tuple[bytes, Address] | None:
        """``wait_in_recv``: one blocking ``recvfrom`` under ``SO_RCVTIMEO`` = ``timeout_s``."""
        if timeout_s != self._rcvtimeo_s:
            # (a zero timeval would mean "wait forever": at least 1 µs)
            usec = max(1, math.ceil(timeout_s * 1e6))
            self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVTIMEO,
                                  _TIMEVAL.pack(usec // 1_000_000, usec % 1_000_000))
            self._rcvtimeo_s = timeout_s
        t0 = time.perf_counter()
        try:
            data, addr = self._recvfrom(_MAX_DATAGRAM)
        except BlockingIOError:  # the kernel's timeout
            return None
        except ConnectionRefusedError:  # an ICMP error was reported: wait out the rest
            remaining = timeout_s - (time.perf_counter() - t0)
            return self._recv_select(remaining) if remaining > 0.0 else None
        except OSError as exc:
            raise LinkError(f"UDP receive failed on {self.local_address}: {exc}") from exc
        return self._got(data, addr)

    def _read_stamped(self) -> Stamped:
        """One non-blocking read with its arrival time (raises BlockingIOError if none)."""
        if not self._kernel_ts:
            data, addr = self._recvfrom(_MAX_DATAGRAM, self._nb)
            t_user = time.perf_counter()
            data, addr = self._got(data, addr)
            return data, addr, t_user
        data, anc, _flags, addr = self._sock.recvmsg(_MAX_DATAGRAM, _ANC_SIZE, self._nb)
        r0 = time.time_ns()
        m = time.perf_counter_ns()
        r1 = time.time_ns()
        t_user = m * 1e-9
        t_arr = t_user
        for level, kind, payload in anc:
            if (level == socket.SOL_SOCKET and kind == _SO_TIMESTAMPNS
                    and len(payload) >= _TIMESPEC.size):
                sec, nsec = _TIMESPEC.unpack_from(payload)
                # realtime ns -> perf_counter ns with the offset sampled around m
                t_ns = sec * 1_000_000_000 + nsec - ((r0 + r1) // 2 - m)
                t_arr = min(t_ns * 1e-9, t_user)
                break
        data, addr = self._got(data, addr)
        return data, addr, t_arr

    def recv_stamped(self, timeout_s: float) -> Stamped | None:
        """Like :meth:`recv` (always reading once before waiting), plus the arrival time.

        Returns
        -------
        (bytes, (str, int), float) or None
            The datagram, its source and its arrival time [s] on
            :func:`time.perf_counter`'s clock: the kernel's receive timestamp
            if :attr:`kernel_timestamps` (never later than the read), else the
            time of the read; ``None`` if nothing arrived within ``timeout_s``.
        """
        read = self._read_stamped
        try:
            return read()
        except (BlockingIOError, ConnectionRefusedError):
            pass
        except OSError as exc:
            raise LinkError(f"UDP receive failed on {self.local_address}: {exc}") from exc
        if timeout_s <= 0.0:
            return None
        clock = time.perf_counter
        deadline = clock() + timeout_s
        if self._spin_s > 0.0:
            spin_end = clock() + min(self._spin_s, timeout_s)
            while clock() < spin_end:
                try:
                    return read()
                except (BlockingIOError, ConnectionRefusedError):
                    pass
        wait = self._wait
        while True:
            timeout_s = deadline - clock()
            if timeout_s <= 0.0:
                return None
            if wait(timeout_s):
                try:
                    return read()
                except (BlockingIOError, ConnectionRefusedError):
                    pass  # spurious wake-up (or an ICMP error): wait again
                except OSError as exc:
                    raise LinkError(f"UDP receive failed on {self.local_address}: {exc}") from exc

    def recv_all_stamped(self) -> list[Stamped]:
        """Every datagram already waiting, each with its arrival time (see :meth:`recv_stamped`)."""
        out: list[Stamped] = []
        read = self._read_stamped
        while True:
            try:
                out.append(read())
            except (BlockingIOError, ConnectionRefusedError):
                return out
            except OSError as exc:
                raise LinkError(f"UDP receive failed on {self.local_address}: {exc}") from exc

    def _wait_select(self, timeout_s: float) -> bool:
        # select(2) takes a timeval: microsecond resolution (poll(2) has whole ms)
        return bool(select.select(self._fdlist, _NO_FDS, _NO_FDS, timeout_s)[0])

    def _wait_poll(self, timeout_s: float) -> bool:
        # only for descriptors beyond FD_SETSIZE; round up so we never give up early
        return bool(self._poller.poll(math.ceil(timeout_s * 1000.0)))

    def recv_all(self) -> list[tuple[bytes, Address]]:
        """Every datagram already waiting in the socket buffer, in order; never blocks."""
        out: list[tuple[bytes, Address]] = []
        recvfrom = self._recvfrom
        nb = self._nb
        while True:
            try:
                data, addr = recvfrom(_MAX_DATAGRAM, nb)
            except (BlockingIOError, ConnectionRefusedError):
                return out
            except OSError as exc:
                raise LinkError(f"UDP receive failed on {self.local_address}: {exc}") from exc
            out.append(self._got(data, addr))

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
        return f"UdpTransport(local={self.local_address}, peer={self._peer})"


def open_endpoint(endpoint: Endpoint, *, spin_s: float = 0.0,
                  kernel_timestamps: bool = False, wait_in_recv: bool = False) -> UdpTransport:
    """Shorthand for :meth:`UdpTransport.open`."""
    return UdpTransport.open(endpoint, spin_s=spin_s, kernel_timestamps=kernel_timestamps,
                             wait_in_recv=wait_in_recv)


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


class MemoryTransport:
    """In-memory datagram transport, one end of a pair made by :meth:`pair`.

    Same interface as :class:`UdpTransport`; thread-safe, so the two ends may
    live in two threads (``recv`` then really waits up to ``timeout_s``). Each
    end has a fake address ``("memory", n)``.
    """

    _counter = 0

    def __init__(self, name: Address) -> None:
        self.local_address: Address = name
        self._inbox: deque[tuple[bytes, Address]] = deque()
        self._cond = Condition()
        self._other: MemoryTransport | None = None
        self._peer: Address | None = None
        self._closed = False
        self.stats = TransportStats()

    @classmethod
    def pair(cls) -> tuple[MemoryTransport, MemoryTransport]:
        """Two connected ends; each one's peer is the other."""
        cls._counter += 2
        a = cls(("memory", cls._counter - 1))
        b = cls(("memory", cls._counter))
        a._other, b._other = b, a
        a._peer, b._peer = b.local_address, a.local_address
        return a, b

    @property
    def peer(self) -> Address | None:
        """The other end's address."""
        return self._peer

    def send(self, data: bytes, addr: Address | None = None) -> None:
        """Queue one datagram at the other end (``addr`` must be the other end or ``None``)."""
        other = self._other
        if self._closed or other is None:
            raise LinkError("memory transport is closed")
        if addr is not None and addr != other.local_address:
            raise LinkError(f"memory transport can only reach {other.local_address}, not {addr}")
        self.stats.datagrams_out += 1
        self.stats.bytes_out += len(data)
        if other._closed:
            self.stats.send_dropped += 1
            return
        with other._cond:
            other._inbox.append((bytes(data), self.local_address))
            other._cond.notify()

    def recv(self, timeout_s: float) -> tuple[bytes, Address] | None:
        """Next datagram, waiting at most ``timeout_s`` seconds (0: no wait)."""
        with self._cond:
            if not self._inbox and timeout_s > 0.0:
                self._cond.wait_for(lambda: bool(self._inbox), timeout=timeout_s)
            if not self._inbox:
                return None
            item = self._inbox.popleft()
        self.stats.datagrams_in += 1
        self.stats.bytes_in += len(item[0])
        return item

    def recv_all(self) -> list[tuple[bytes, Address]]:
        """Every queued datagram; never blocks."""
        with self._cond:
            items = list(self._inbox)
            self._inbox.clear()
        self.stats.datagrams_in += len(items)
        self.stats.bytes_in += sum(len(d) for d, _ in items)
        return items

    def pending(self) -> int:
        """Number of queued datagrams."""
        return len(self._inbox)

    def close(self) -> None:
        """Close this end (idempotent); datagrams sent to it are then dropped."""
        self._closed = True

    @property
    def closed(self) -> bool:
        """True after :meth:`close`."""
        return self._closed

    def __enter__(self) -> Self:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()
