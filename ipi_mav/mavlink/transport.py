"""The UDP datagram transport: waiting reads and kernel arrival stamps.

:class:`UdpTransport` is the :class:`~ipi_mav.mavlink.datagram.Transport` of the three
programs: a :class:`~ipi_mav.mavlink.udp.UdpSocket` (binding, sending, non-blocking
reads, the learned peer) plus the waiting reads below. It knows nothing of MAVLink;
pair it with :class:`ipi_mav.mavlink.codec.MavCodec`. The interface and the in-memory
twin (:class:`MemoryTransport`) live in :mod:`ipi_mav.mavlink.datagram` and are
re-exported here, with :func:`free_udp_port`.

Waiting
-------
The UDP socket is non-blocking; ``recv(0)`` is one ``recvfrom``; a waiting
``recv`` optionally **busy-polls** for ``spin_s`` seconds, then sleeps in
``select(2)`` (microsecond timeout resolution, so real-time pacing can be
precise) for the rest of the timeout, then reads.
``adaptive_spin`` (:class:`ipi_mav.mavlink.spin.AdaptiveSpin`) learns that window
from the measured waits and drops it where spinning does not pay; the default
``spin_s=0`` never burns a core. The wall clock used for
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
The stamp (``CLOCK_REALTIME``) is converted to :func:`time.perf_counter` with an
offset sampled around each read, ``(r0 + r1) / 2 - m`` (error under 1 µs plus any NTP
slew while the datagram waited), never later than the user-space read. Where the
option does not exist or the kernel refuses it, :attr:`kernel_timestamps` is False
and the stamped calls return the user-space time of the read.
"""

from __future__ import annotations

import math
import socket
import struct
import sys
import time

from ipi_mav.errors import ConfigError, LinkError
from ipi_mav.mavlink.datagram import (
    Address,
    MemoryTransport,
    Stamped,
    Transport,
    TransportStats,
)
from ipi_mav.mavlink.endpoint import LOOPBACK, Endpoint
from ipi_mav.mavlink.spin import AdaptiveSpin
from ipi_mav.mavlink.udp import MAX_DATAGRAM, UdpSocket, check_port, free_udp_port, so_timestampns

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

_SO_TIMESTAMPNS = so_timestampns()
#: ``struct timeval`` of SO_RCVTIMEO on Linux (time_t and suseconds_t, both C ``long``).
_TIMEVAL = struct.Struct("@ll")
_MSG_DONTWAIT: int = getattr(socket, "MSG_DONTWAIT", 0)
#: ``struct timespec`` of SO_TIMESTAMPNS_OLD: time_t and long, both C ``long`` on Linux.
_TIMESPEC = struct.Struct("@ll")
_ANC_SIZE = socket.CMSG_SPACE(_TIMESPEC.size) if hasattr(socket, "CMSG_SPACE") else 0


class UdpTransport(UdpSocket):
    """A UDP socket speaking whole datagrams, with waiting reads and arrival stamps.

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
        A waiting :meth:`recv` tries one non-blocking ``recvfrom`` before sleeping in
        ``select`` (one system call when the datagram is usually queued already, the
        lockstep sim's case). Default False.
    kernel_timestamps : bool
        Ask the kernel to stamp each arrival (Linux ``SO_TIMESTAMPNS``) for
        :meth:`recv_stamped` and :meth:`recv_all_stamped` (user-space read times where
        unsupported, see :attr:`kernel_timestamps`). Default False.
    wait_in_recv : bool
        A waiting :meth:`recv` sleeps in ``recvfrom`` itself (kernel receive timeout,
        see the module docstring): one system call per datagram instead of two, the
        timeout rounded up to the kernel's tick. Linux only; elsewhere (or if the
        kernel refuses the option) it silently keeps ``select`` (see
        :attr:`wait_in_recv`). Default False.
    adaptive_spin : AdaptiveSpin or None
        Busy-poll before sleeping for a window learned from the measured waits and
        dropped where spinning does not pay (:mod:`ipi_mav.mavlink.spin`); replaces
        ``spin_s`` and ``read_first`` (the first poll is that read). Default None.

    Raises
    ------
    LinkError
        If the socket cannot be bound (port in use, address not available).
    """

    def __init__(self, *, host: str = LOOPBACK, port: int = 0, peer: Address | None = None,
                 learn_peer: bool | None = None, spin_s: float = 0.0,
                 read_first: bool = False, kernel_timestamps: bool = False,
                 wait_in_recv: bool = False, adaptive_spin: AdaptiveSpin | None = None) -> None:
        check_port(port)
        if not 0.0 <= spin_s <= 0.01:
            raise ConfigError(f"spin_s={spin_s} is out of range; use 0..0.01 s")
        super().__init__(host=host, port=port, peer=peer, learn_peer=learn_peer)
        self._rcvtimeo_s = math.nan  # the SO_RCVTIMEO set last (wait_in_recv)
        self._spin_s = spin_s
        self.read_first = read_first
        self._kernel_ts = kernel_timestamps and self._enable_kernel_timestamps()
        self._wait_in_recv = wait_in_recv and self._enable_wait_in_recv()
        #: the adaptive busy-poll (None: ``spin_s`` / ``read_first`` as given)
        self.adaptive_spin = adaptive_spin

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
             kernel_timestamps: bool = False, wait_in_recv: bool = False,
             adaptive_spin: AdaptiveSpin | None = None) -> UdpTransport:
        """Open the transport an :class:`~ipi_mav.mavlink.endpoint.Endpoint` describes.

        ``udpin``: bind ``host:port``, learn the peer. ``udpout``: bind a free
        port (on loopback if the destination is loopback, else on all
        interfaces) and send to ``host:port``.
        """
        if endpoint.kind == "udpin":
            return cls(host=endpoint.host, port=endpoint.port, spin_s=spin_s,
                       kernel_timestamps=kernel_timestamps, wait_in_recv=wait_in_recv,
                       adaptive_spin=adaptive_spin)
        local = LOOPBACK if endpoint.is_loopback else "0.0.0.0"
        try:
            dest = socket.gethostbyname(endpoint.host)
        except OSError as exc:
            raise LinkError(f"cannot resolve host {endpoint.host!r} of {endpoint}: {exc}") from exc
        return cls(host=local, port=0, peer=(dest, endpoint.port), spin_s=spin_s,
                   kernel_timestamps=kernel_timestamps, wait_in_recv=wait_in_recv,
                   adaptive_spin=adaptive_spin)

    # -- I/O --------------------------------------------------------------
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
            return self._try_read()
        if self.adaptive_spin is not None:
            return self._recv_adaptive(self.adaptive_spin, timeout_s)
        if self.read_first and not nb:
            try:
                data, addr = recvfrom(MAX_DATAGRAM)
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
                    data, addr = recvfrom(MAX_DATAGRAM, nb)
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

    def _try_read(self) -> tuple[bytes, Address] | None:
        """One non-blocking read: a datagram and its source, or None."""
        try:
            data, addr = self._recvfrom(MAX_DATAGRAM, self._nb)
        except (BlockingIOError, ConnectionRefusedError):
            return None
        except OSError as exc:
            raise LinkError(f"UDP receive failed on {self.local_address}: {exc}") from exc
        return self._got(data, addr)

    def _recv_adaptive(self, spin: AdaptiveSpin,
                       timeout_s: float) -> tuple[bytes, Address] | None:
        """Read once; then busy-poll for the adaptive window; then sleep for the rest."""
        got = self._try_read()
        if got is not None:
            return got  # already queued: no wait to learn from
        got, t0, spun = spin.poll(self._try_read, timeout_s)
        if got is None:
            # (wait_in_recv: the whole timeout, so SO_RCVTIMEO is not set anew each time;
            # the wait may then end up to one window later than asked)
            rest = timeout_s - spun
            if self._nb:
                got = self._recv_waiting(timeout_s)
            elif rest > 0.0:
                got = self._recv_select(rest)
            spin.missed(spun, math.inf if got is None else time.perf_counter() - t0)
        return got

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
                    data, addr = recvfrom(MAX_DATAGRAM, nb)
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
            got: tuple[bytes, Address] = self._recvfrom(MAX_DATAGRAM)
        except BlockingIOError:  # the kernel's timeout
            return None
        except ConnectionRefusedError:  # an ICMP error was reported: wait out the rest
            remaining = timeout_s - (time.perf_counter() - t0)
            return self._recv_select(remaining) if remaining > 0.0 else None
        except OSError as exc:
            raise LinkError(f"UDP receive failed on {self.local_address}: {exc}") from exc
        if self._learn:  # (_got inline: one call and one tuple less per datagram)
            self._peer = got[1]
        stats = self.stats
        stats.datagrams_in, stats.bytes_in = stats.datagrams_in + 1, stats.bytes_in + len(got[0])
        return got

    def _read_stamped(self) -> Stamped:
        """One non-blocking read with its arrival time (raises BlockingIOError if none)."""
        if not self._kernel_ts:
            data, addr = self._recvfrom(MAX_DATAGRAM, self._nb)
            t_user = time.perf_counter()
            data, addr = self._got(data, addr)
            return data, addr, t_user
        data, anc, _flags, addr = self._sock.recvmsg(MAX_DATAGRAM, _ANC_SIZE, self._nb)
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

def open_endpoint(endpoint: Endpoint, *, spin_s: float = 0.0,
                  kernel_timestamps: bool = False, wait_in_recv: bool = False) -> UdpTransport:
    """Shorthand for :meth:`UdpTransport.open`."""
    return UdpTransport.open(endpoint, spin_s=spin_s, kernel_timestamps=kernel_timestamps,
                             wait_in_recv=wait_in_recv)
