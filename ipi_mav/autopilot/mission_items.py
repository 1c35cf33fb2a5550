"""Mission items: the stored form, the depth an item asks for, and the upload checks.

Conventions as in :mod:`ipi_mav.autopilot.mission` (ArduPilot's): item 0 is home; the
depth of an item from its frame (:func:`item_depth_m`, depth positive down; terrain
frames refused, this vehicle has no altimeter); :func:`check_item` validates an
uploaded item against the depth limit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

__all__ = [
    "DEPTH_COMMANDS",
    "FENCE",
    "MISSION",
    "MISSION_TYPES",
    "MISSION_TYPE_NAMES",
    "RALLY",
    "SURFACE_COMMANDS",
    "MissionItem",
    "check_item",
    "item_depth_m",
]

_M = mavlink2
MISSION = _M.MAV_MISSION_TYPE_MISSION
FENCE = _M.MAV_MISSION_TYPE_FENCE
RALLY = _M.MAV_MISSION_TYPE_RALLY
MISSION_TYPES = (MISSION, FENCE, RALLY)
MISSION_TYPE_NAMES = {MISSION: "mission", FENCE: "fence", RALLY: "rally"}

_DEPTH_FRAMES_UP = frozenset({
    _M.MAV_FRAME_GLOBAL, _M.MAV_FRAME_GLOBAL_INT,
    _M.MAV_FRAME_GLOBAL_RELATIVE_ALT, _M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    _M.MAV_FRAME_LOCAL_ENU,
})
_DEPTH_FRAMES_DOWN = frozenset({_M.MAV_FRAME_LOCAL_NED})

#: Commands that carry a depth target (z) in their frame.
DEPTH_COMMANDS = frozenset({
    _M.MAV_CMD_NAV_WAYPOINT, _M.MAV_CMD_NAV_LOITER_UNLIM, _M.MAV_CMD_NAV_LOITER_TIME,
})
SURFACE_COMMANDS = frozenset({_M.MAV_CMD_NAV_RETURN_TO_LAUNCH, _M.MAV_CMD_NAV_LAND})
_HOLD_COMMANDS = frozenset({_M.MAV_CMD_NAV_WAYPOINT, _M.MAV_CMD_NAV_LOITER_TIME,
                            _M.MAV_CMD_NAV_DELAY})


def item_depth_m(frame: int, z: float) -> float | None:
    """Depth [m, positive down] that ``z`` means in ``frame``; None if the frame has no depth.

    Altitude frames (GLOBAL*, LOCAL_ENU) give ``-z``, LOCAL_NED gives ``z``
    (module docstring). Non-finite ``z`` is returned as is (the caller refuses it).
    """
    if frame in _DEPTH_FRAMES_UP:
        return -float(z)
    if frame in _DEPTH_FRAMES_DOWN:
        return float(z)
    return None


def _zero_nan(value: float) -> float:
    return 0.0 if math.isnan(value) else float(value)


@dataclass(frozen=True)
class MissionItem:
    """One stored mission item, exactly as MISSION_ITEM_INT carries it.

    ``x``/``y`` are latitude/longitude in degE7 (or local x/y * 1e4 for local
    frames, as the MAVLink spec says for MISSION_ITEM_INT); ``z`` is in the
    item's frame (see :func:`item_depth_m`).
    """

    seq: int
    frame: int
    command: int
    current: int = 0
    autocontinue: int = 1
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    x: int = 0
    y: int = 0
    z: float = 0.0
    mission_type: int = MISSION

    @classmethod
    def from_msg(cls, msg: mavlink2.MAVLink_message) -> MissionItem:
        """Build from MISSION_ITEM_INT, or from legacy MISSION_ITEM (float x/y converted)."""
        if msg.get_type() == "MISSION_ITEM":
            x = _deg_to_e7(msg.x)
            y = _deg_to_e7(msg.y)
        else:
            x, y = int(msg.x), int(msg.y)
        return cls(seq=int(msg.seq), frame=int(msg.frame), command=int(msg.command),
                   current=int(msg.current), autocontinue=int(msg.autocontinue),
                   param1=float(msg.param1), param2=float(msg.param2),
                   param3=float(msg.param3), param4=float(msg.param4),
                   x=x, y=y, z=float(msg.z), mission_type=int(getattr(msg, "mission_type", 0)))

    @property
    def depth_m(self) -> float | None:
        """Target depth [m] of a depth-carrying command, else None."""
        if self.command not in DEPTH_COMMANDS:
            return None
        return item_depth_m(self.frame, self.z)

    @property
    def hold_s(self) -> float:
        """Hold time [s] at the item (inf for NAV_LOITER_UNLIM, 0 if none)."""
        if self.command == _M.MAV_CMD_NAV_LOITER_UNLIM:
            return math.inf
        if self.command in _HOLD_COMMANDS:
            return max(0.0, _zero_nan(self.param1))
        return 0.0

    def to_msg(self, *, target_system: int, target_component: int,
               legacy: bool = False) -> mavlink2.MAVLink_message:
        """MISSION_ITEM_INT (or MISSION_ITEM when ``legacy``) addressed to the target."""
        if legacy:
            return _M.MAVLink_mission_item_message(
                target_system, target_component, self.seq, self.frame, self.command,
                self.current, self.autocontinue, self.param1, self.param2, self.param3,
                self.param4, self.x / 1e7, self.y / 1e7, self.z, self.mission_type)
        return _M.MAVLink_mission_item_int_message(
            target_system, target_component, self.seq, self.frame, self.command,
            self.current, self.autocontinue, self.param1, self.param2, self.param3,
            self.param4, self.x, self.y, self.z, self.mission_type)


def _deg_to_e7(value: float) -> int:
    v = float(value)
    if not math.isfinite(v):
        return 0
    return max(-2**31, min(2**31 - 1, round(v * 1e7)))


def check_item(item: MissionItem, *, max_depth_m: float) -> tuple[int, str]:
    """Validate an uploaded mission item (not home); return (MAV_MISSION_RESULT, reason).

    ``(MAV_MISSION_ACCEPTED, "")`` when it can be flown. Fence and rally items
    are accepted as they are (stored, not enforced).
    """
    if item.mission_type != MISSION or item.seq == 0:
        return _M.MAV_MISSION_ACCEPTED, ""
    if item.command in DEPTH_COMMANDS:
        depth = item_depth_m(item.frame, item.z)
        if depth is None:
            return (_M.MAV_MISSION_UNSUPPORTED_FRAME,
                    f"Mission item {item.seq}: frame {item.frame} has no depth (use a "
                    "GLOBAL, RELATIVE_ALT or LOCAL_NED frame)")
        if not math.isfinite(depth):
            return _M.MAV_MISSION_INVALID_PARAM7, f"Mission item {item.seq}: depth not finite"
        if depth < 0.0 or depth > max_depth_m:
            return (_M.MAV_MISSION_INVALID_PARAM7,
                    f"Mission item {item.seq}: depth {depth:.2f} m outside 0..{max_depth_m:g} m")
    if item.command in _HOLD_COMMANDS:
        hold = item.param1
        if not math.isnan(hold) and (not math.isfinite(hold) or hold < 0.0):
            return _M.MAV_MISSION_INVALID_PARAM1, f"Mission item {item.seq}: bad hold {hold!r} s"
    return _M.MAV_MISSION_ACCEPTED, ""
