"""The datagram transport interface and its in-memory twin.

:class:`Transport` is what a process shell needs from a transport: whole datagrams
(``bytes``) in and out, nothing of MAVLink (pair it with
:class:`ipi_mav.mavlink.codec.MavCodec`):

* ``send(data, addr=None)``: one datagram to ``addr`` or, by default, to the
  remembered peer;
* ``recv(timeout_s) -> (data, addr) | None``: the next datagram, waiting at
  most ``timeout_s`` seconds (0: do not wait); ``None`` on timeout;
* ``recv_all() -> list[(data, addr)]``: every datagram already queued, no wait;
* ``peer``, ``close()`` and context-manager use.

:class:`MemoryTransport` implements it with two connected in-memory ends (tests,
threads); :class:`ipi_mav.mavlink.transport.UdpTransport` with a UDP socket.
:class:`TransportStats` counts what either carried.
"""

from __future__ import annotations

from collections import deque
from threading import Condition
from types import TracebackType
from typing import Protocol, Self

from ipi_mav.errors import LinkError

__all__ = ["Address", "MemoryTransport", "Stamped", "Transport", "TransportStats"]

#: ``(host, port)`` of a UDP peer.
Address = tuple[str, int]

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
