"""HEARTBEAT and SYS_STATUS in wall time while sim time stands still.

When the simulator is not started yet, paused or killed, a schedule in sim time would send
nothing and the ground station would think the vehicle gone. ArduSub sends its 1 Hz
HEARTBEAT in wall time whatever happens, so once sim time has not moved for
``stall_after_s`` of wall time, :class:`StallClock` says "send the status now" every
``stall_interval_s`` of wall time (:class:`ipi_mav.gcs.port.GcsPort` sends
:meth:`GcsCore.status_messages`); as soon as sim time moves again the sim-time schedule
alone paces them.
"""

from __future__ import annotations

import math

from ipi_mav.errors import ConfigError

__all__ = ["StallClock"]


class StallClock:
    """When the wall-time status is due (see the module docstring); times in seconds."""

    def __init__(self, stall_after_s: float = 1.5, stall_interval_s: float = 1.0) -> None:
        for name, value in (("stall_after_s", stall_after_s),
                            ("stall_interval_s", stall_interval_s)):
            if not (isinstance(value, int | float) and math.isfinite(value)
                    and 0.0 < value <= 60.0):
                raise ConfigError(f"{name}={value!r} is invalid: valid range is (0, 60] s")
        self._after_s = float(stall_after_s)
        self._interval_s = float(stall_interval_s)
        self._last_sim_s = -math.inf
        self._progress_wall_s: float | None = None
        self._next_wall_s: float | None = None

    def due(self, sim_time_s: float, wall_s: float) -> bool:
        """True if the status must be sent now (sim time ``sim_time_s``, wall ``wall_s``)."""
        if sim_time_s != self._last_sim_s:  # sim time moves: its own schedule paces all
            self._last_sim_s = sim_time_s
            self._progress_wall_s = wall_s
            self._next_wall_s = None
            return False
        since = self._progress_wall_s
        if since is None:
            self._progress_wall_s = wall_s
            return False
        if wall_s - since < self._after_s:
            return False
        nxt = self._next_wall_s
        if nxt is not None and wall_s < nxt:
            return False
        base = wall_s if nxt is None or wall_s - nxt > self._interval_s else nxt
        self._next_wall_s = base + self._interval_s
        return True
