"""Depth-profile missions: the MAVLink mission protocol and the AUTO-mode runner.

Two sans-IO objects:

* :class:`MissionProtocol` answers the mission microservice for all three
  ``mission_type`` values (mission, fence, rally): upload (MISSION_COUNT ->
  MISSION_REQUEST_INT ... MISSION_ITEM_INT -> MISSION_ACK), download
  (MISSION_REQUEST_LIST -> MISSION_COUNT, MISSION_REQUEST(_INT) ->
  MISSION_ITEM(_INT)), MISSION_CLEAR_ALL and MISSION_SET_CURRENT. Fence and
  rally items are stored and returned on download (accepted, not enforced).
* :class:`MissionRunner` flies a stored mission in AUTO: it gives the depth
  target of the current item, reports MISSION_ITEM_REACHED, holds for the
  item's hold time and advances.

Conventions (ArduPilot's, so MAVProxy ``wp load`` files, MAVSDK's
``mission_raw`` and pymavlink scripts written for ArduSub work unchanged):

* **Item 0 is home**. It is stored and downloaded like any item but never
  flown; AUTO starts at item 1 (so a flyable mission has >= 2 items).
* **Depth from an item** (:func:`item_depth_m`), depth positive down:
  ``GLOBAL``/``GLOBAL_INT`` (alt above MSL, the surface is MSL 0) and
  ``GLOBAL_RELATIVE_ALT``/``_INT`` (alt above home, home at the surface):
  ``depth = -z``; ``LOCAL_NED``: ``depth = z``; ``LOCAL_ENU``:
  ``depth = -z``. Terrain frames (altitude above the sea floor) are refused
  (MAV_MISSION_UNSUPPORTED_FRAME): this vehicle has no altimeter.
* **Hold time**: ``param1`` [s] of NAV_WAYPOINT (16) and NAV_LOITER_TIME (19);
  NAV_LOITER_UNLIM (17) holds forever; NaN counts as 0.
* NAV_RETURN_TO_LAUNCH (20) and NAV_LAND (21) go to the surface depth
  (SURFACE_DEPTH); NAV_DELAY (93) holds the previous target for ``param1`` s;
  DO_CHANGE_SPEED (178) sets the surge target to ``param2`` m/s. Any other
  command is stored, and skipped in flight with a STATUSTEXT.
* A waypoint is reached when ``|depth - target| <= tolerance_m``
  (parameter ``WP_DEPTH_TOL``).

Upload validation (items 1..n of the mission type): a non-finite or
out-of-range depth (above the surface, below ``max_depth_m``) ->
MAV_MISSION_INVALID_PARAM7; a negative hold -> MAV_MISSION_INVALID_PARAM1;
unsupported frame -> MAV_MISSION_UNSUPPORTED_FRAME. A refused upload leaves
the stored mission unchanged (the new one is only committed when complete).

Timeouts run on the ``now_s`` the caller passes (the autopilot's sim time):
an upload that makes no progress for ``upload_timeout_s`` is cancelled
(MISSION_ACK OPERATION_CANCELLED). A new MISSION_COUNT always restarts the
upload (ArduPilot's behaviour for the same partner).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

__all__ = [
    "MissionItem",
    "MissionProtocol",
    "MissionReply",
    "MissionRunner",
    "RunnerUpdate",
    "check_item",
    "item_depth_m",
]

_M = mavlink2
MISSION = _M.MAV_MISSION_TYPE_MISSION
FENCE = _M.MAV_MISSION_TYPE_FENCE
RALLY = _M.MAV_MISSION_TYPE_RALLY
_TYPES = (MISSION, FENCE, RALLY)
_TYPE_NAMES = {MISSION: "mission", FENCE: "fence", RALLY: "rally"}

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
_SURFACE_COMMANDS = frozenset({_M.MAV_CMD_NAV_RETURN_TO_LAUNCH, _M.MAV_CMD_NAV_LAND})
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


@dataclass
class MissionReply:
    """Output of :class:`MissionProtocol`: messages, STATUSTEXTs, and what changed.

    ``mission_changed`` is True when the stored *mission* (type 0) was
    replaced or cleared; ``set_current`` is a sequence number the GCS asked to
    make current (already validated), or None.
    """

    messages: list[mavlink2.MAVLink_message] = field(default_factory=list)
    statustexts: list[tuple[int, str]] = field(default_factory=list)
    mission_changed: bool = False
    set_current: int | None = None


@dataclass
class _Upload:
    partner: tuple[int, int]
    mission_type: int
    count: int
    items: list[MissionItem]
    last_progress_s: float


class MissionProtocol:
    """Sans-IO mission microservice for mission, fence and rally.

    Parameters
    ----------
    validate : callable, optional
        ``validate(item) -> (MAV_MISSION_RESULT, reason)`` for each uploaded
        item; default :func:`check_item` with no depth limit.
    max_items : int
        Items accepted per mission type (more -> MAV_MISSION_NO_SPACE).
    upload_timeout_s : float
        An upload idle for longer than this (in ``now_s`` time) is cancelled.
    """

    def __init__(self, *, validate: Callable[[MissionItem], tuple[int, str]] | None = None,
                 max_items: int = 700, upload_timeout_s: float = 30.0) -> None:
        self._validate = validate or (lambda item: check_item(item, max_depth_m=math.inf))
        self._max_items = max_items
        self._timeout_s = upload_timeout_s
        self._store: dict[int, tuple[MissionItem, ...]] = {t: () for t in _TYPES}
        self._upload: _Upload | None = None
        self._current = 0

    def items(self, mission_type: int = MISSION) -> tuple[MissionItem, ...]:
        """The stored items of ``mission_type`` (home first for a mission)."""
        return self._store.get(mission_type, ())

    @property
    def uploading(self) -> bool:
        """True while an upload transaction is open."""
        return self._upload is not None

    @property
    def current(self) -> int:
        """The sequence number marked current in downloads (kept by the GCS core)."""
        return self._current

    @current.setter
    def current(self, seq: int) -> None:
        self._current = seq

    def handle(self, msg: mavlink2.MAVLink_message, now_s: float) -> MissionReply:
        """Process one mission-protocol message from a ground station (already targeted at us)."""
        reply = MissionReply()
        kind = msg.get_type()
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if kind == "MISSION_COUNT":
            self._on_count(msg, src, now_s, reply)
        elif kind in ("MISSION_ITEM_INT", "MISSION_ITEM"):
            self._on_item(msg, src, now_s, reply)
        elif kind == "MISSION_REQUEST_LIST":
            mtype = int(msg.mission_type)
            if mtype not in _TYPES:
                reply.messages.append(self._ack(src, _M.MAV_MISSION_UNSUPPORTED, mtype))
            else:
                reply.messages.append(_M.MAVLink_mission_count_message(
                    src[0], src[1], len(self._store[mtype]), mtype))
        elif kind in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            mtype = int(msg.mission_type)
            items = self._store.get(mtype, ())
            seq = int(msg.seq)
            if 0 <= seq < len(items):
                item = items[seq]
                if mtype == MISSION:
                    item = replace(item, current=int(seq == self._current))
                reply.messages.append(item.to_msg(target_system=src[0], target_component=src[1],
                                                  legacy=kind == "MISSION_REQUEST"))
            else:
                reply.messages.append(self._ack(src, _M.MAV_MISSION_INVALID_SEQUENCE, mtype))
        elif kind == "MISSION_CLEAR_ALL":
            mtype = int(msg.mission_type)
            targets = _TYPES if mtype == _M.MAV_MISSION_TYPE_ALL else (mtype,)
            if not all(t in _TYPES for t in targets):
                reply.messages.append(self._ack(src, _M.MAV_MISSION_UNSUPPORTED, mtype))
            else:
                for t in targets:
                    self._store[t] = ()
                if MISSION in targets:
                    reply.mission_changed = True
                    self._current = 0
                reply.messages.append(self._ack(src, _M.MAV_MISSION_ACCEPTED, mtype))
        elif kind == "MISSION_SET_CURRENT":
            seq = int(msg.seq)
            if 0 <= seq < len(self._store[MISSION]):
                reply.set_current = seq
            else:
                reply.statustexts.append((_M.MAV_SEVERITY_WARNING,
                                          f"Mission set current {seq}: no such item"))
        # MISSION_ACK from the GCS at the end of a download needs no action.
        return reply

    def tick(self, now_s: float) -> MissionReply:
        """Cancel an upload idle for longer than ``upload_timeout_s``."""
        reply = MissionReply()
        up = self._upload
        if up is not None and now_s - up.last_progress_s > self._timeout_s:
            self._upload = None
            reply.messages.append(self._ack(up.partner, _M.MAV_MISSION_OPERATION_CANCELLED,
                                            up.mission_type))
            reply.statustexts.append((_M.MAV_SEVERITY_WARNING,
                                      f"{_TYPE_NAMES[up.mission_type].capitalize()} upload "
                                      "timed out"))
        return reply

    # --- upload ---------------------------------------------------------------------------
    def _on_count(self, msg: mavlink2.MAVLink_message, src: tuple[int, int], now_s: float,
                  reply: MissionReply) -> None:
        mtype = int(msg.mission_type)
        count = int(msg.count)
        if mtype not in _TYPES:
            reply.messages.append(self._ack(src, _M.MAV_MISSION_UNSUPPORTED, mtype))
            return
        if count > self._max_items:
            reply.messages.append(self._ack(src, _M.MAV_MISSION_NO_SPACE, mtype))
            reply.statustexts.append((_M.MAV_SEVERITY_WARNING,
                                      f"Mission too long: {count} > {self._max_items} items"))
            return
        self._upload = None
        if count == 0:
            self._store[mtype] = ()
            if mtype == MISSION:
                reply.mission_changed = True
                self._current = 0
            reply.messages.append(self._ack(src, _M.MAV_MISSION_ACCEPTED, mtype))
            return
        self._upload = _Upload(partner=src, mission_type=mtype, count=count, items=[],
                               last_progress_s=now_s)
        reply.messages.append(_M.MAVLink_mission_request_int_message(src[0], src[1], 0, mtype))

    def _on_item(self, msg: mavlink2.MAVLink_message, src: tuple[int, int], now_s: float,
                 reply: MissionReply) -> None:
        up = self._upload
        if int(getattr(msg, "current", 0)) in (2, 3):
            return  # guided / change-altitude items: the GCS core handles them
        if up is None or src != up.partner or int(msg.mission_type) != up.mission_type:
            return  # not in an upload with this partner: ignore (ArduPilot does)
        expected = len(up.items)
        seq = int(msg.seq)
        if seq != expected:
            if seq < expected:  # a duplicate (our request crossed its resend): ask again
                reply.messages.append(_M.MAVLink_mission_request_int_message(
                    src[0], src[1], expected, up.mission_type))
            return
        item = MissionItem.from_msg(msg)
        result, reason = self._validate(item)
        if result != _M.MAV_MISSION_ACCEPTED:
            self._upload = None
            reply.messages.append(self._ack(src, result, up.mission_type))
            reply.statustexts.append((_M.MAV_SEVERITY_WARNING, reason))
            return
        up.items.append(item)
        up.last_progress_s = now_s
        if len(up.items) < up.count:
            reply.messages.append(_M.MAVLink_mission_request_int_message(
                src[0], src[1], len(up.items), up.mission_type))
            return
        self._upload = None
        self._store[up.mission_type] = tuple(up.items)
        if up.mission_type == MISSION:
            reply.mission_changed = True
            self._current = 0
        reply.messages.append(self._ack(src, _M.MAV_MISSION_ACCEPTED, up.mission_type))
        reply.statustexts.append((_M.MAV_SEVERITY_INFO,
                                  f"{_TYPE_NAMES[up.mission_type].capitalize()} received: "
                                  f"{up.count} items"))

    @staticmethod
    def _ack(dst: tuple[int, int], result: int, mtype: int) -> mavlink2.MAVLink_message:
        return _M.MAVLink_mission_ack_message(dst[0], dst[1], result, mtype)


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
                elif item.command in _SURFACE_COMMANDS:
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
