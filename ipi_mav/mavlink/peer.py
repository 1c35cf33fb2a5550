"""The one rule for whom a program answers: the peer latch.

A program on a ``udpin`` socket (the sim, the link emulator's listen side) learns its
peer from the first address that sends a *valid* MAVLink frame, and keeps it. Another
address is not decoded, relayed or answered, only counted, while the adopted peer is
alive. The peer is **gone** only after ``silence_s`` of silence *while the program was
listening*; then a new address takes its place only with the **sign of a restart**:

1. **silence counted while listening.** The program tells the latch each time it looks
   at its socket (:meth:`PeerLatch.look`, the shell's clock); a gap longer than
   ``stall_s`` between two looks (the process was stopped, SIGSTOP, or starved of the
   CPU) is not the peer's silence: the peer's last datagram is moved on by the gap. So
   whatever queued up while the program did not listen (a stranger's frames during a
   stall) is read against a peer that is still alive, and refused;
2. **the restart sign.** After the silence, the first datagram that holds a
   ``HEARTBEAT`` (a restarted autopilot speaks first with one) from the **same host**
   as the gone peer, sent by the **same MAVLink system id** as the gone peer's first
   valid frame (when it was known), is adopted. Anything else is refused and counted.

The first peer (nobody latched yet) is the first address whose datagram holds a valid
frame, whatever it is. This narrows who can take over to a process on the peer's host
that speaks as the peer's system after the peer really went quiet; only signing
(``ipi_mav.mavlink.signing``) tells such a process from the peer itself.

Usage, per datagram (``msgs``: the datagram's valid frames)::

    latch.look(now_s)                         # the shell's clock, at every look at the socket
    if latch.admits(source, now_s):           # the peer, or nobody latched / the peer is gone
        msgs = codec.feed(data)
        if source != latch.peer:
            if msgs and latch.takes_over(source, msgs):
                latch.adopt(source, now_s, system_id=msgs[0].get_srcSystem())
            else:
                latch.refuse()                # noise, or no restart sign
    else:
        latch.refuse()

Time is the caller's clock [s]: wall time in the shells.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from typing import Any

from ipi_mav.program import Address

__all__ = ["PeerLatch"]


class PeerLatch:
    """The adopted peer of a program, and the strangers refused.

    Parameters
    ----------
    silence_s
        How long [s] the adopted peer must be silent, while the program listens, before
        another address may take its place (> 0; ``math.inf``: never).
    stall_s
        A gap longer than this [s] between two :meth:`look` calls is the program's own
        stall, not the peer's silence (> 0; ``math.inf``: every gap counts as silence).
    """

    __slots__ = ("_looked_s", "adopted", "last_rx_s", "peer", "refused", "silence_s",
                 "stall_s", "stalled_s", "stalls", "system_id")

    def __init__(self, silence_s: float = 1.0, *, stall_s: float = math.inf) -> None:
        if not silence_s > 0.0:
            raise ValueError(f"silence_s={silence_s!r} must be > 0 s")
        if not stall_s > 0.0:
            raise ValueError(f"stall_s={stall_s!r} must be > 0 s")
        self.silence_s = silence_s
        self.stall_s = stall_s
        #: The adopted peer's address (None until the first valid frame).
        self.peer: Address | None = None
        #: The adopted peer's MAVLink system id (None: not known).
        self.system_id: int | None = None
        #: When the peer last sent anything [caller's clock s], moved on by stalls.
        self.last_rx_s = -math.inf
        #: Addresses adopted (1 + replacements after a silence).
        self.adopted = 0
        #: Datagrams from other addresses that were neither decoded nor answered.
        self.refused = 0
        #: The program's own stalls seen by :meth:`look` (count, and their total [s]).
        self.stalls = 0
        self.stalled_s = 0.0
        self._looked_s = math.nan

    def look(self, now_s: float) -> None:
        """The program looks at its socket at ``now_s``: a gap longer than ``stall_s``
        since the last look is its own stall, which does not count as the peer's silence."""
        last = self._looked_s
        if now_s > last or last != last:  # (monotonic; NaN: the first look)
            gap = now_s - last
            if gap > self.stall_s:
                self.stalls += 1
                self.stalled_s += gap
                if self.last_rx_s > -math.inf:
                    self.last_rx_s += gap
            self._looked_s = now_s

    def gone(self, now_s: float) -> bool:
        """True while nobody is latched or the peer has been silent for ``silence_s``."""
        return self.peer is None or now_s - self.last_rx_s >= self.silence_s

    def admits(self, source: Address, now_s: float) -> bool:
        """Whether to decode a datagram from ``source``: the peer's (noted as alive), or
        anyone's while no peer is latched or the peer is :meth:`gone`."""
        if source == self.peer:
            self.last_rx_s = now_s
            return True
        return self.peer is None or now_s - self.last_rx_s >= self.silence_s

    def takes_over(self, source: Address, msgs: Iterable[Any]) -> bool:
        """Whether a datagram from ``source`` holding the valid frames ``msgs`` may be
        adopted (call only once :meth:`admits` said yes): any valid frame while nobody is
        latched, else the restart sign (a HEARTBEAT from the peer's host and system id)."""
        peer = self.peer
        if peer is None:
            return True
        if source[0] != peer[0]:
            return False
        sysid = self.system_id
        return any(m.get_type() == "HEARTBEAT" and (sysid is None or m.get_srcSystem() == sysid)
                   for m in msgs)

    def adopt(self, source: Address, now_s: float, *, system_id: int | None = None) -> bool:
        """Latch ``source`` (it sent a valid frame, as system ``system_id`` if known);
        True if it is the first peer ever. A replacement keeps the known system id."""
        first = self.peer is None
        self.peer = source
        self.last_rx_s = now_s
        self.adopted += 1
        if self.system_id is None:
            self.system_id = system_id
        return first

    def refuse(self) -> None:
        """Count a datagram from a stranger."""
        self.refused += 1
