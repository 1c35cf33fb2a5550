"""The vehicle's intent as immutable values: the :class:`Intent` snapshot and the events.

The :class:`~ipi_mav.autopilot.commander.Commander` is the one writer of the intent;
it hands out :class:`Intent` snapshots (the control side flies them) and announces
every change as one of the frozen events below (the ground-station side turns them
into STATUSTEXT and mission actions). Nothing here changes anything.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum
from typing import TypeAlias

from ipi_mav.autopilot.modes import MODE_SPECS, Decision, Mode

__all__ = [
    "DEPTH_HOLD_MODES",
    "ArmRefused",
    "ArmingChanged",
    "ControlKind",
    "Event",
    "FailsafeCleared",
    "FailsafeLatched",
    "Intent",
    "ModeChanged",
    "ModeRefused",
    "StatusText",
    "TargetChanged",
]

#: Modes in which the I + PI loop holds the depth target (when armed).
DEPTH_HOLD_MODES: frozenset[Mode] = frozenset(m for m, s in MODE_SPECS.items() if s.holds_depth)


class ControlKind(Enum):
    """What the control side does this step (see :mod:`ipi_mav.autopilot.vehicle_state`)."""

    NEUTRAL = "neutral"
    MANUAL = "manual"
    STABILIZE = "stabilize"
    DEPTH_HOLD = "depth_hold"
    OPEN_LOOP_SURFACE = "open_loop_surface"


@dataclass(frozen=True, slots=True)
class Intent:
    """An immutable snapshot of what the vehicle is told to do.

    Attributes
    ----------
    mode : Mode
        Current ArduSub flight mode.
    armed : bool
        Motors armed.
    depth_target_m : float | None
        Depth to hold in the depth-hold modes [m, positive down]; None = none yet.
    heading_target_rad, speed_target_m_s : float | None
        Targets of the heading [rad] and surge [m/s] loops; None = the autopilot's default.
    open_loop_surface : bool
        The depth-sensor failsafe is surfacing open loop (no depth trusted).
    """

    mode: Mode = Mode.MANUAL
    armed: bool = False
    depth_target_m: float | None = None
    heading_target_rad: float | None = None
    speed_target_m_s: float | None = None
    open_loop_surface: bool = False

    def control_kind(self) -> ControlKind:
        """What the control side must do with this intent (the contract in vehicle_state)."""
        if not self.armed:
            return ControlKind.NEUTRAL
        if self.open_loop_surface and self.mode == Mode.SURFACE:
            return ControlKind.OPEN_LOOP_SURFACE
        if self.mode in DEPTH_HOLD_MODES:
            target = self.depth_target_m
            if target is None or not math.isfinite(target):
                return ControlKind.STABILIZE  # no target (yet): never fly a non-finite one
            return ControlKind.DEPTH_HOLD
        if self.mode in (Mode.MANUAL, Mode.ACRO):
            return ControlKind.MANUAL
        return ControlKind.STABILIZE


# ------------------------------------------------------------------------ events
@dataclass(frozen=True, slots=True)
class ModeChanged:
    """The mode changed from ``previous`` to ``mode``; ``reason`` is empty for a pilot's request."""

    mode: Mode
    previous: Mode
    reason: str = ""


@dataclass(frozen=True, slots=True)
class ModeRefused:
    """A mode change was refused (``decision.reason`` says why)."""

    target: int
    decision: Decision


@dataclass(frozen=True, slots=True)
class ArmingChanged:
    """Armed or disarmed; ``text`` is the announcement ("Arming motors", "Disarmed", ...)."""

    armed: bool
    text: str


@dataclass(frozen=True, slots=True)
class ArmRefused:
    """An arm request failed a pre-arm check (``decision.reason``)."""

    decision: Decision


@dataclass(frozen=True, slots=True)
class TargetChanged:
    """A target changed: ``name`` is ``depth_target_m``, ``heading_target_rad`` or
    ``speed_target_m_s``."""

    name: str
    value: float | None


@dataclass(frozen=True, slots=True)
class FailsafeLatched:
    """Failsafe ``name`` became active (``text``, a MAV_SEVERITY ``severity``)."""

    name: str
    text: str
    severity: int


@dataclass(frozen=True, slots=True)
class FailsafeCleared:
    """Failsafe ``name`` cleared (``text``)."""

    name: str
    text: str


@dataclass(frozen=True, slots=True)
class StatusText:
    """A message for the ground stations (a STATUSTEXT; MAV_SEVERITY ``severity``)."""

    severity: int
    text: str


Event: TypeAlias = (ModeChanged | ModeRefused | ArmingChanged | ArmRefused | TargetChanged
                    | FailsafeLatched | FailsafeCleared | StatusText)
