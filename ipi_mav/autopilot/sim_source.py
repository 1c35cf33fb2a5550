"""Who the autopilot hears on the simulator link: its simulator's address, nobody else.

The autopilot sends to a fixed simulator address (``udpout``), so the simulator is known
before it speaks: :class:`SimSource` tells the program whether a datagram's source is it.
A datagram from any other source is dropped before it is decoded (issue 14: one forged
HIL_SENSOR from another socket reset the run, tripped the depth limit and blinded the
sensor failsafe), counted, and told to the ground stations by a STATUSTEXT at the first
one and then at most every :data:`FOREIGN_TEXT_INTERVAL_S` of wall time
(``foreign sim datagram from HOST:PORT dropped``). Time is the caller's clock [s].
"""

from __future__ import annotations

from collections.abc import Callable

from ipi_mav.program import Address

__all__ = ["FOREIGN_TEXT_INTERVAL_S", "SimSource"]

#: The STATUSTEXT about strangers on the simulator link comes at the first datagram from
#: one, then at most this often [wall s of the caller's clock].
FOREIGN_TEXT_INTERVAL_S = 10.0
_SEVERITY_WARNING = 4  # MAV_SEVERITY_WARNING


class SimSource:
    """The simulator's address, and the datagrams from others that were dropped.

    Parameters
    ----------
    address
        The simulator's address (None: every source is the simulator, e.g. a test
        feeding the program in memory).
    post_status
        ``(severity, text)``: a STATUSTEXT for the ground stations
        (:meth:`ipi_mav.autopilot.vehicle_state.VehicleState.post_status`).
    """

    __slots__ = ("_last_text_s", "_post", "address", "dropped")

    def __init__(self, address: Address | None, post_status: Callable[[int, str], None]) -> None:
        self.address = address
        self._post = post_status
        #: Datagrams from other sources than the simulator (dropped, not decoded).
        self.dropped = 0
        self._last_text_s: float | None = None

    def drop(self, source: Address, now_s: float) -> None:
        """A datagram from the stranger ``source`` was dropped: count it, maybe say so."""
        self.dropped += 1
        last = self._last_text_s
        if last is None or now_s - last >= FOREIGN_TEXT_INTERVAL_S:
            self._last_text_s = now_s
            more = "" if self.dropped == 1 else f" ({self.dropped} so far)"
            self._post(_SEVERITY_WARNING,
                       f"foreign sim datagram from {source[0]}:{source[1]} dropped{more}")
