"""What the ground-station port takes from a socket in one service call, under any load.

Issue 14 item 5: 20 000 valid datagrams/s on the ground-station port filled the socket
buffer, the kernel dropped the real ground station's heartbeats with the flood, the
GCS failsafe disarmed, and the control loop (which services the port between two
sensor messages) lost its period. :class:`Intake` bounds the cost and keeps the
heartbeats:

1. **drain**: every waiting datagram is read (at most ``drain_max`` datagrams and
   ``drain_s`` [wall s] per call, so a flood faster than the reads cannot hold the
   loop), so the kernel's buffer never fills with the flood while a heartbeat of the
   real ground station waits behind it; the buffer itself is enlarged to
   ``rcvbuf_bytes`` (:meth:`Intake.configure`) to ride out a late service call;
2. **fair share**: the datagrams are grouped by sender address and taken round-robin,
   one per sender in turn, so a flood from one socket cannot crowd out another
   client's messages (:meth:`Intake.take`, at most ``max_messages`` datagrams and
   ``handle_s`` [wall s] of handling per call: the port checks :meth:`Intake.spent`);
   up to ``backlog`` of the others wait for the next call (shared the same way), so a
   client's burst is late, never lost;
3. **heartbeats wherever they are**: of the datagrams over budget, only those whose
   MAVLink header says HEARTBEAT from a system the port cares about (the GCS
   failsafe's ``SYSID_MYGCS`` and every ground station seen) are decoded, at most one
   per system and call (:func:`heartbeat_sysids` reads the frame headers without
   decoding; the codec then verifies the CRC and, with signing, the signature);
   the rest (a flood, once the backlog is full) is **dropped and counted**.

The header is read, never written: the MAVLink 2 layout (marker ``0xFD``, payload
length, incompatibility flags, ..., system id at byte 5, the 24-bit message id at
bytes 7-9) and MAVLink 1's (marker ``0xFE``, system id at byte 3, message id at byte
5), with pymavlink's constants for the markers, lengths and the signed flag.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from ipi_mav.errors import ConfigError, LinkError
from ipi_mav.mavlink.transport import Address, Transport

__all__ = ["Intake", "IntakeBudget", "heartbeat_sysids"]

_M = mavlink2
_V2 = _M.PROTOCOL_MARKER_V2
_V1 = _M.PROTOCOL_MARKER_V1
_HB = _M.MAVLINK_MSG_ID_HEARTBEAT
_V2_FRAME = _M.HEADER_LEN_V2 + 2  # header + CRC
_V1_FRAME = _M.HEADER_LEN_V1 + 2
_SIGNED = _M.MAVLINK_IFLAG_SIGNED
_SIG_LEN = _M.MAVLINK_SIGNATURE_BLOCK_LEN
_CHUNK = 256  # datagrams read between two looks at the clock


@dataclass(frozen=True)
class IntakeBudget:
    """How much one service call of the ground-station port may take (wall time).

    Attributes
    ----------
    max_messages : int
        Datagrams handled (decoded and given to the core) per call and endpoint.
    handle_s : float
        Wall time [s] of handling per call and endpoint, after which the rest is dropped
        (but never before ``min_messages`` were handled: a slow first message, on a
        loaded machine, must not cost the next few).
    min_messages : int
        Datagrams handled per call whatever the time (at most ``max_messages``).
    backlog : int
        Datagrams over budget kept for the next call (a burst is handled late, not
        lost; a flood overflows it and is dropped).
    drain_max : int
        Datagrams read from the socket per call and endpoint (the rest waits in the
        kernel's buffer).
    drain_s : float
        Wall time [s] of reading per call and endpoint.
    rcvbuf_bytes : int
        Receive buffer asked of the kernel (``SO_RCVBUF``; Linux caps it at
        ``net.core.rmem_max`` and doubles it); 0 keeps the system's default.
    """

    max_messages: int = 16
    handle_s: float = 0.0005
    min_messages: int = 4
    backlog: int = 256
    drain_max: int = 4096
    drain_s: float = 0.004
    rcvbuf_bytes: int = 1 << 21

    def __post_init__(self) -> None:
        for name in ("max_messages", "drain_max", "min_messages", "backlog"):
            v = getattr(self, name)
            low = 0 if name == "backlog" else 1
            if not (isinstance(v, int) and v >= low):
                raise ConfigError(f"{name}={v!r} is invalid: must be an int >= {low}")
        for name in ("handle_s", "drain_s"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and 0.0 < v <= 1.0):
                raise ConfigError(f"{name}={v!r} is invalid: valid range is (0, 1] s")
        if not (isinstance(self.rcvbuf_bytes, int) and 0 <= self.rcvbuf_bytes <= 1 << 28):
            raise ConfigError(f"rcvbuf_bytes={self.rcvbuf_bytes!r} is invalid: "
                              "valid range is 0..268435456")


def heartbeat_sysids(data: bytes) -> list[int]:
    """The system ids of the frames in ``data`` whose header says HEARTBEAT.

    Reads the MAVLink 1/2 headers only (no CRC, no signature: the caller decodes the
    datagram to check them); stops at the first byte that does not start a frame.
    """
    out: list[int] = []
    i, n = 0, len(data)
    while i < n:
        marker = data[i]
        if marker == _V2 and i + _V2_FRAME <= n:
            length = data[i + 1] + _V2_FRAME + (_SIG_LEN if data[i + 2] & _SIGNED else 0)
            msgid = data[i + 7] | data[i + 8] << 8 | data[i + 9] << 16
            sysid = data[i + 5]
        elif marker == _V1 and i + _V1_FRAME <= n:
            length = data[i + 1] + _V1_FRAME
            msgid, sysid = data[i + 5], data[i + 3]
        else:
            break
        if msgid == _HB:
            out.append(sysid)
        i += length
    return out


class Intake:
    """One endpoint's reads under a budget (see the module docstring).

    Parameters
    ----------
    transport : Transport
        The endpoint's socket.
    budget : IntakeBudget
        The limits.
    clock : callable
        Wall clock [s] for the time budgets (default ``time.perf_counter``).

    Attributes
    ----------
    stats : dict
        ``drained`` (datagrams read), ``dropped`` (read, over budget, not handled),
        ``late_heartbeats`` (over budget, decoded for their heartbeat),
        ``drain_capped`` (calls that left datagrams in the socket),
        ``receive_errors``.
    """

    def __init__(self, transport: Transport, budget: IntakeBudget, *,
                 clock: Callable[[], float] = time.perf_counter) -> None:
        self.transport = transport
        self.budget = budget
        self._clock = clock
        self._t0 = 0.0
        self._backlog: list[tuple[bytes, Address]] = []
        self.stats: dict[str, int] = {"drained": 0, "dropped": 0, "late_heartbeats": 0,
                                      "drain_capped": 0, "receive_errors": 0}

    def configure(self) -> None:
        """Ask the kernel for the receive buffer of the budget (best effort)."""
        want = self.budget.rcvbuf_bytes
        setter = getattr(self.transport, "set_receive_buffer", None)
        if want and callable(setter):
            setter(want)

    def drain(self) -> list[list[tuple[bytes, Address]]]:
        """Read what is waiting (within the drain budget); the datagrams by sender, in
        order of first arrival, each sender's in arrival order."""
        budget, clock = self.budget, self._clock
        read = self._reader()
        by_sender: dict[Address, list[tuple[bytes, Address]]] = {}
        for item in self._backlog:  # last call's, first
            by_sender.setdefault(item[1], []).append(item)
        self._backlog = []
        deadline = clock() + budget.drain_s
        count = 0
        while True:
            want = min(_CHUNK, budget.drain_max - count)
            try:
                chunk = read(want)
            except LinkError:
                self.stats["receive_errors"] += 1
                break
            for item in chunk:
                queue = by_sender.get(item[1])
                if queue is None:
                    by_sender[item[1]] = [item]
                else:
                    queue.append(item)
            count += len(chunk)
            if len(chunk) < want:
                break  # the socket is empty
            if count >= budget.drain_max or clock() > deadline:
                self.stats["drain_capped"] += 1
                break
        self.stats["drained"] += count
        self._t0 = clock()
        if not by_sender:
            return []
        return list(by_sender.values())

    def _reader(self) -> Callable[[int], list[tuple[bytes, Address]]]:
        """``read(n)``: up to ``n`` waiting datagrams (the socket's bounded batch read if it
        has one, else ``recv(0)`` in a loop)."""
        batch = getattr(self.transport, "recv_upto", None)
        if callable(batch):
            return batch  # type: ignore[no-any-return]
        recv = self.transport.recv

        def read(n: int) -> list[tuple[bytes, Address]]:
            out: list[tuple[bytes, Address]] = []
            for _ in range(n):
                got = recv(0.0)
                if got is None:
                    break
                out.append(got)
            return out

        return read

    def take(self, queues: list[list[tuple[bytes, Address]]]
             ) -> tuple[list[tuple[bytes, Address]], list[list[tuple[bytes, Address]]]]:
        """Split the drained datagrams: (to handle: round-robin by sender, at most
        ``max_messages``; the rest, over budget, by sender), each sender's in arrival order."""
        limit = self.budget.max_messages
        if sum(len(q) for q in queues) <= limit:
            return ([d for q in queues for d in q] if len(queues) > 1
                    else (queues[0] if queues else [])), []
        return _round_robin(queues, limit)

    def spent(self, handled: int) -> bool:
        """True once the handling time of this call (since :meth:`drain`) is used up and
        ``handled`` datagrams are at least ``min_messages``."""
        return (handled >= self.budget.min_messages
                and self._clock() - self._t0 > self.budget.handle_s)

    @staticmethod
    def give_back(items: list[tuple[bytes, Address]], rest: list[list[tuple[bytes, Address]]]
                  ) -> list[list[tuple[bytes, Address]]]:
        """``rest`` with ``items`` (taken, not handled: the time ran out) put back in front
        of their senders' datagrams."""
        by_sender: dict[Address, list[tuple[bytes, Address]]] = {}
        for item in items:
            by_sender.setdefault(item[1], []).append(item)
        for q in rest:
            by_sender.setdefault(q[0][1], []).extend(q)
        return list(by_sender.values())

    def over_budget(self, rest: list[list[tuple[bytes, Address]]],
                    wanted: Callable[[int], bool]) -> list[tuple[bytes, Address]]:
        """The datagrams over budget (by sender): up to ``backlog`` wait for the next call
        (shared round-robin by sender: a burst is handled late, not lost); of the others,
        those holding a HEARTBEAT of a ``wanted`` system (the first one per system) are
        returned to be handled now, and the rest are counted as dropped."""
        self._backlog, over = _round_robin(rest, self.budget.backlog)
        keep: list[tuple[bytes, Address]] = []
        noted: set[int] = set()
        total = 0
        for q in over:
            total += len(q)
            for item in q:
                data = item[0]
                n = len(data)
                if n >= _V2_FRAME and data[0] == _V2 and n == data[1] + _V2_FRAME:  # 1 frame
                    if data[7] or data[8] or data[9] or data[5] in noted:
                        continue  # not a HEARTBEAT, or its system's is noted already
                    sysids: Sequence[int] = (data[5],)
                else:
                    sysids = heartbeat_sysids(data)
                for sysid in sysids:
                    if sysid not in noted and wanted(sysid):
                        noted.add(sysid)
                        keep.append(item)
                        break
        self.stats["late_heartbeats"] += len(keep)
        self.stats["dropped"] += total - len(keep)
        return keep


def _round_robin(queues: list[list[tuple[bytes, Address]]], limit: int
                 ) -> tuple[list[tuple[bytes, Address]], list[list[tuple[bytes, Address]]]]:
    """(up to ``limit`` datagrams, one per sender in turn; the others, by sender), each
    sender's in arrival order."""
    if len(queues) == 1:
        q = queues[0]
        return q[:limit], ([q[limit:]] if len(q) > limit else [])
    counts = [0] * len(queues)
    left, depth = limit, 0
    while left > 0:  # one more from each sender that has one, until the limit
        grew = False
        for i, q in enumerate(queues):
            if left > 0 and depth < len(q):
                counts[i] += 1
                left -= 1
                grew = True
        if not grew:
            break
        depth += 1
    taken = [q[k] for k in range(depth) for i, q in enumerate(queues) if k < counts[i]]
    rest = [q[counts[i]:] for i, q in enumerate(queues) if len(q) > counts[i]]
    return taken, rest
