"""STATUSTEXT under a flood: a bounded queue sent at a bounded rate (wall time).

1 000 mode changes/s on the ground-station port gave 4 434 STATUSTEXT in 10 s (issue
14 item 5): every accepted or refused change is announced. ArduPilot
(``libraries/GCS_MAVLink/GCS.h`` ``StatusTextQueue _statustext_queue{_status_capacity}``,
30 entries, 10 on small boards; ``GCS_Common.cpp`` ``GCS::send_textv``) pushes every
text chunk into that queue with ``push_force`` (a full queue overwrites its oldest
entry), ``GCS::service_statustext`` sends from the front as each link's transmit
space allows, and ``StatusTextQueue::prune`` drops entries older than 5 s. Its rate
limit is the link's bandwidth; over UDP there is none, so :class:`TextLimiter` makes
one: a token bucket of ``burst`` texts refilled at ``rate_hz`` per wall second, in
front of ArduPilot's queue (``queue_len`` entries, the oldest overwritten and counted
as suppressed, entries older than ``max_age_s`` dropped and counted).

A quiet vehicle never notices: a burst of up to ``burst`` texts goes out at once and in
order, exactly as before. Texts of severity CRITICAL or higher (the failsafes; rare by
construction, each latches once) are never queued or dropped, so a flood of mode
changes cannot hide a failsafe.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from ipi_mav.errors import ConfigError

__all__ = ["TextLimiter"]

_CRITICAL = mavlink2.MAV_SEVERITY_CRITICAL


def _itself(item: Any) -> Any:
    return item


class TextLimiter:
    """Rate-limit the STATUSTEXT among outgoing messages (see the module docstring).

    Parameters
    ----------
    rate_hz : float
        Texts (chunks) per wall second in the long run.
    burst : int
        Texts that may go out at once after a quiet spell.
    queue_len : int
        Texts waiting at most (ArduPilot's 30); more overwrite the oldest.
    max_age_s : float
        A text waiting longer [wall s] is dropped (ArduPilot's 5 s).

    Attributes
    ----------
    stats : dict
        ``sent``, ``delayed`` (waited in the queue), ``suppressed`` (overwritten or too old).
    """

    def __init__(self, *, rate_hz: float = 10.0, burst: int = 20, queue_len: int = 30,
                 max_age_s: float = 5.0) -> None:
        if not (math.isfinite(rate_hz) and rate_hz > 0.0):
            raise ConfigError(f"rate_hz={rate_hz!r} is invalid: must be > 0 Hz")
        for name, v in (("burst", burst), ("queue_len", queue_len)):
            if not (isinstance(v, int) and v >= 1):
                raise ConfigError(f"{name}={v!r} is invalid: must be an int >= 1")
        if not (math.isfinite(max_age_s) and max_age_s > 0.0):
            raise ConfigError(f"max_age_s={max_age_s!r} is invalid: must be > 0 s")
        self.rate_hz = float(rate_hz)
        self.burst = burst
        self.max_age_s = float(max_age_s)
        self._tokens = float(burst)
        self._last_s: float | None = None
        self._queue: deque[tuple[float, Any]] = deque(maxlen=queue_len)
        self.stats: dict[str, int] = {"sent": 0, "delayed": 0, "suppressed": 0}

    @property
    def waiting(self) -> int:
        """Texts in the queue."""
        return len(self._queue)

    def filter(self, msgs: list[Any], now_s: float, *,
               msg_of: Callable[[Any], Any] | None = None) -> list[Any]:
        """``msgs`` with their STATUSTEXT limited, plus queued texts now due, at wall ``now_s``.

        ``msg_of(item)`` is the MAVLink message of an item when the items are not messages
        themselves (the port's ``(message, where)`` pairs); default: the item."""
        self._refill(now_s)
        queue, stats = self._queue, self.stats
        get = msg_of if msg_of is not None else _itself
        if not queue and not any(get(m).get_type() == "STATUSTEXT" for m in msgs):
            return msgs
        out: list[Any] = []
        for item in msgs:
            m = get(item)
            if m.get_type() != "STATUSTEXT":
                out.append(item)
            elif int(m.severity) <= _CRITICAL:
                self._tokens -= 1.0  # (may go negative: the next texts wait for it)
                stats["sent"] += 1
                out.append(item)
            elif not queue and self._tokens >= 1.0:
                self._tokens -= 1.0
                stats["sent"] += 1
                out.append(item)
            else:
                if len(queue) == queue.maxlen:
                    stats["suppressed"] += 1  # the oldest is overwritten (push_force)
                queue.append((now_s, item))
                stats["delayed"] += 1
        while queue and now_s - queue[0][0] > self.max_age_s:
            queue.popleft()
            stats["suppressed"] += 1
        while queue and self._tokens >= 1.0:
            out.append(queue.popleft()[1])
            self._tokens -= 1.0
            stats["sent"] += 1
        return out

    def _refill(self, now_s: float) -> None:
        last = self._last_s
        self._last_s = now_s
        if last is None or now_s <= last:
            return
        self._tokens = min(float(self.burst), self._tokens + (now_s - last) * self.rate_hz)
