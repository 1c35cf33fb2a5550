"""The one rule for whom a program answers: the peer latch.

A program on a ``udpin`` socket (the sim, the link emulator's listen side) learns its
peer from the first address that sends a *valid* MAVLink frame, and keeps it. Another
address is not decoded, relayed or answered, only counted, while the adopted peer is
alive; once it has been silent for ``silence_s`` (its process restarted and bound a new
port), the next address that sends a valid frame is adopted in its place.

Usage, per datagram::

    if latch.admits(source, now_s):          # the peer, or nobody is latched / the peer is silent
        msgs = codec.feed(data)
        if msgs and source != latch.peer:
            latch.adopt(source, now_s)        # a valid frame from a new address
        elif source != latch.peer:
            latch.refuse()                    # noise from a stranger
    else:
        latch.refuse()

Time is the caller's clock [s]: wall time in the shells.
"""

from __future__ import annotations

import math

from ipi_mav.program import Address

__all__ = ["PeerLatch"]


class PeerLatch:
    """The adopted peer of a program, and the strangers refused.

    Parameters
    ----------
    silence_s
        How long [s] the adopted peer must be silent before another address may take
        its place (> 0; ``math.inf``: never).
    """

    __slots__ = ("adopted", "last_rx_s", "peer", "refused", "silence_s")

    def __init__(self, silence_s: float = 1.0) -> None:
        if not silence_s > 0.0:
            raise ValueError(f"silence_s={silence_s!r} must be > 0 s")
        self.silence_s = silence_s
        #: The adopted peer's address (None until the first valid frame).
        self.peer: Address | None = None
        #: When the peer last sent anything [caller's clock s].
        self.last_rx_s = -math.inf
        #: Addresses adopted (1 + replacements after a silence).
        self.adopted = 0
        #: Datagrams from other addresses that were neither decoded nor answered.
        self.refused = 0

    def admits(self, source: Address, now_s: float) -> bool:
        """Whether to decode a datagram from ``source``: the peer's (noted as alive), or
        anyone's while no peer is latched or the peer has been silent for ``silence_s``."""
        if source == self.peer:
            self.last_rx_s = now_s
            return True
        return self.peer is None or now_s - self.last_rx_s >= self.silence_s

    def adopt(self, source: Address, now_s: float) -> bool:
        """Latch ``source`` (it sent a valid frame); True if it is the first peer ever."""
        first = self.peer is None
        self.peer = source
        self.last_rx_s = now_s
        self.adopted += 1
        return first

    def refuse(self) -> None:
        """Count a datagram from a stranger."""
        self.refused += 1
