"""The AUTO-mode mission runner: a stored mission's depth profile, flown in sim time.

:class:`MissionRunner` gives the depth target of the current item, reports
MISSION_ITEM_REACHED, holds for the item's hold time and advances (conventions in
:mod:`ipi_mav.autopilot.mission`). Sans-IO: ``now_s`` is the autopilot's sim time; the
ground-station side sets the targets it returns through the commander.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from ipi_mav.autopilot.mission_items import (
    DEPTH_COMMANDS,
    SURFACE_COMMANDS,
    MissionItem,
)

__all__ = ["MissionRunner", "RunnerUpdate"]

_M = mavlink2


@dataclass(frozen=True)
class RunnerUpdate:
    """What one :meth:`MissionRunner.step` decided.

    ``depth_target_m``: the depth to hold now (None: keep the current target).
    ``reached``: items reached this step (MISSION_ITEM_REACHED each).
    ``current_changed``: the current item changed (send MISSION_CURRENT).
    ``speed_m_s``: a new surge target from DO_CHANGE_SPEED, else None.
    ``statustexts``: (severity, text) pairs. ``complete``: the last item is done.
    """

    depth_target_m: float | None
    reached: tuple[int, ...] = ()
    current_changed: bool = False
    speed_m_s: float | None = None
    statustexts: tuple[tuple[int, str], ...] = ()
    complete: bool = False


class MissionRunner:
    """Flies a stored mission's depth profile in AUTO (sans-IO; time is ``now_s``).

    Parameters
    ----------
    items : tuple of MissionItem
        The mission, home (item 0) first.
    tolerance_m : float
        Depth error [m] within which a waypoint counts as reached.
    surface_depth_m : float
        Depth [m] that RTL / LAND items go to (from SURFACE_DEPTH).
    """

    def __init__(self, items: tuple[MissionItem, ...], *, tolerance_m: float,
                 surface_depth_m: float = 0.0) -> None:
        self._items = items
        self._tol = tolerance_m
        self._surface = surface_depth_m
        self._seq = 1
        self._target: float | None = None
        self._reached_at: float | None = None
        self._started = False
        self._complete = False

    @property
    def seq(self) -> int:
        """Current item."""
        return self._seq

    @property
    def total(self) -> int:
        """Number of items, home included."""
        return len(self._items)

    @property
    def complete(self) -> bool:
        """True once the last item has been reached and its hold has ended."""
        return self._complete

    def set_current(self, seq: int) -> None:
        """Jump to item ``seq`` (1..n-1; 0 is taken as 1); its approach starts again."""
        self._seq = max(1, min(seq, max(1, len(self._items) - 1)))
        self._reached_at = None
        self._started = False
        self._complete = False

    def step(self, now_s: float, depth_m: float) -> RunnerUpdate:
        """Advance the mission given the measured depth [m] at sim time ``now_s`` [s]."""
        reached: list[int] = []
        texts: list[tuple[int, str]] = []
        changed = False
        speed: float | None = None
        # Bounded: each pass either returns or consumes one item.
        for _ in range(len(self._items) + 1):
            if self._complete or self._seq >= len(self._items):
                if not self._complete:
                    self._complete = True
                    texts.append((_M.MAV_SEVERITY_INFO, "Mission complete"))
                return RunnerUpdate(self._target, tuple(reached), changed, speed,
                                    tuple(texts), True)
            item = self._items[self._seq]
            if not self._started:
                self._started = True
                self._reached_at = None
                if item.command in DEPTH_COMMANDS:
                    self._target = item.depth_m
                elif item.command in SURFACE_COMMANDS:
                    self._target = self._surface
                elif item.command == _M.MAV_CMD_NAV_DELAY:
                    self._reached_at = now_s
                    reached.append(self._seq)
                elif item.command == _M.MAV_CMD_DO_CHANGE_SPEED:
                    if math.isfinite(item.param2) and item.param2 > 0.0:
                        speed = float(item.param2)
                    self._advance(reached)
                    changed = True
                    continue
                else:
                    texts.append((_M.MAV_SEVERITY_WARNING,
                                  f"Mission item {self._seq}: command {item.command} "
                                  "not supported, skipped"))
                    self._advance(reached)
                    changed = True
                    continue
            if self._reached_at is None:
                target = self._target
                close = (target is not None and math.isfinite(depth_m)
                         and abs(depth_m - target) <= self._tol)
                if close:
                    self._reached_at = now_s
                    reached.append(self._seq)
                else:
                    return RunnerUpdate(self._target, tuple(reached), changed, speed,
                                        tuple(texts))
            if now_s - self._reached_at >= item.hold_s:
                self._seq += 1
                self._started = False
                changed = True
                continue
            return RunnerUpdate(self._target, tuple(reached), changed, speed, tuple(texts))
        return RunnerUpdate(self._target, tuple(reached), changed, speed, tuple(texts))

    def _advance(self, reached: list[int]) -> None:
        reached.append(self._seq)
        self._seq += 1
        self._started = False
