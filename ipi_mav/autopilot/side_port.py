"""The shape of what else the autopilot serves between sensor messages: a side port.

The autopilot program (:mod:`ipi_mav.autopilot.program`) services its side ports (the
failsafes first, then the ground-station endpoints) after every datagram that holds a
sensor message and at least every ``idle_poll_s``. A side port may also have a
``report()`` returning its counters as a JSON-ready dict; the program adds those to its
stats file under ``"gcs"``.
"""

from __future__ import annotations

from typing import Protocol

__all__ = ["SidePort"]


class SidePort(Protocol):
    """Something else the autopilot serves (a ground-station endpoint, the failsafes)."""

    def service(self, *, sim_time_s: float, wall_s: float) -> None:
        """Handle whatever is waiting and send what is due; never block."""

    def close(self) -> None:
        """Release sockets (idempotent)."""
