"""Sim time from the sensor messages: is a ``HIL_SENSOR`` the next sample, a stale one, or
a simulator restart?

PX4's rule: the simulator's time *is* the autopilot's clock, so the autopilot's only clock
is the ``time_usec`` of the sensor messages. A time earlier than the last one is either a
sample reordered by the link (dropped: issue 7, loss and reordering on the sim link) or a
restart of the simulator (the run starts over).
"""

from __future__ import annotations

from typing import Literal

__all__ = ["RESTART_BELOW_US", "RESTART_JUMP_US", "SensorTime", "classify_sensor_time"]

#: A sensor time earlier than the last one is a simulator restart if it is below this [µs]
#: (a new run starts at t = 0) or jumps back by more than RESTART_JUMP_US; otherwise it is
#: a sample reordered by the link, dropped. In the first second a step back is a restart
#: only if it goes back by a second or more: a real-time sim that catches up after a slow
#: start sends many periods at once, and the link may reorder those by many periods of sim
#: time. In lockstep nothing is reordered (the sim waits for each answer): there every step
#: back in the first second is a restart.
RESTART_BELOW_US = 1_000_000
RESTART_JUMP_US = 5_000_000

SensorTime = Literal["next", "stale", "restart"]


def classify_sensor_time(last_us: int | None, t_us: int, *, lockstep: bool) -> SensorTime:
    """``"next"`` (in order), ``"stale"`` (reordered: drop it) or ``"restart"`` [µs]."""
    if last_us is None or t_us >= last_us:
        return "next"
    back_us = last_us - t_us
    if back_us < RESTART_JUMP_US and (t_us > RESTART_BELOW_US or (
            not lockstep and back_us < RESTART_BELOW_US)):
        return "stale"
    return "restart"
