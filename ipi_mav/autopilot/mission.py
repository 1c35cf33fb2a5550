"""Depth-profile missions: the MAVLink mission protocol and the AUTO-mode runner.

Two sans-IO objects (the items in :mod:`ipi_mav.autopilot.mission_items`, the runner in
:mod:`ipi_mav.autopilot.mission_runner`; both re-exported here):

* :class:`MissionProtocol` answers the mission microservice for all three
  ``mission_type`` values (mission, fence, rally): upload (MISSION_COUNT ->
  MISSION_REQUEST ... MISSION_ITEM(_INT) -> MISSION_ACK; ArduPilot asks with the
  legacy MISSION_REQUEST whatever the GCS uses, ``queued_request_send`` in
  libraries/GCS_MAVLink/MissionItemProtocol.cpp, and clients such as dronekit only
  answer that one), download
  (MISSION_REQUEST_LIST -> MISSION_COUNT, MISSION_REQUEST(_INT) ->
  MISSION_ITEM(_INT)), MISSION_CLEAR_ALL and MISSION_SET_CURRENT. Fence and
  rally items are stored and returned on download (accepted, not enforced).
* :class:`MissionRunner` flies a stored mission in AUTO: it gives the depth
  target of the current item, reports MISSION_ITEM_REACHED, holds for the
  item's hold time and advances.

Conventions (ArduPilot's, so MAVProxy ``wp load`` files, MAVSDK's
``mission_raw`` and pymavlink scripts written for ArduSub work unchanged):

* **Item 0 is home**. It is stored and downloaded like any item but never
  flown; AUTO starts at item 1 (so a flyable mission has >= 2 items). As in
  ArduPilot (AP_Mission keeps home at index 0, so ``num_commands()`` is never 0),
  a mission that is empty (never uploaded, cleared, or uploaded with count 0)
  downloads as one item, the ``home`` item given to :class:`MissionProtocol`
  (when one is given), so MISSION_COUNT says 1 and seq 0 is answered.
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
(MISSION_ACK OPERATION_CANCELLED); a MISSION_REQUEST not answered within
:data:`REQUEST_RESEND_S` is sent again, and an item out of order (a duplicate, or
one ahead of the expected) gets MISSION_ACK INVALID_SEQUENCE and the request for
the expected one (``MissionItemProtocol::handle_mission_item`` and ``update``).
MISSION_CLEAR_ALL of a mission AUTO is flying is refused by the GCS core
(:mod:`ipi_mav.gcs.missions`), as ``AP_Mission::clear`` refuses a running mission.
A new MISSION_COUNT from the upload's partner (its system and component, on any link)
restarts the upload; one from another system or component while an upload is open gets
MISSION_ACK DENIED and the upload goes on, and so does an item from another sender
(INVALID_SEQUENCE if it is not the one expected, else DENIED), as
``MissionItemProtocol::handle_mission_count`` and ``handle_mission_item``
(libraries/GCS_MAVLink/MissionItemProtocol.cpp) answer while ``receiving``. One upload
is open at a time here, of any type (ArduPilot's mission, fence and rally protocols each
have their own ``receiving``, so another client may upload a fence meanwhile).
"""
from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from ipi_mav.autopilot.mission_items import (
    DEPTH_COMMANDS,
    FENCE,
    MISSION,
    MISSION_TYPE_NAMES,
    MISSION_TYPES,
    RALLY,
    MissionItem,
    check_item,
    item_depth_m,
)
from ipi_mav.autopilot.mission_runner import MissionRunner, RunnerUpdate

__all__ = [
    "DEPTH_COMMANDS",
    "FENCE",
    "MISSION",
    "RALLY",
    "REQUEST_RESEND_S",
    "MissionItem",
    "MissionProtocol",
    "MissionReply",
    "MissionRunner",
    "RunnerUpdate",
    "check_item",
    "item_depth_m",
]

_M = mavlink2

#: An upload with no item for this long since the last MISSION_REQUEST gets it again [s of
#: ``now_s``]; ArduPilot's ``wp_recv_timeout_ms`` (1000 ms + the link's stream slowdown) in
#: ``MissionItemProtocol::update`` (libraries/GCS_MAVLink/MissionItemProtocol.cpp).
REQUEST_RESEND_S = 1.0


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
    last_request_s: float = 0.0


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
    home : MissionItem, optional
        Item 0 that an empty mission downloads as (ArduPilot's home); None: an
        empty mission downloads as count 0.
    """

    def __init__(self, *, validate: Callable[[MissionItem], tuple[int, str]] | None = None,
                 max_items: int = 700, upload_timeout_s: float = 30.0,
                 home: MissionItem | None = None) -> None:
        self._home = home
        self._validate = validate or (lambda item: check_item(item, max_depth_m=math.inf))
        self._max_items = max_items
        self._timeout_s = upload_timeout_s
        self._store: dict[int, tuple[MissionItem, ...]] = {t: () for t in MISSION_TYPES}
        self._upload: _Upload | None = None
        # the last upload completed: (partner, mission type, its last seq), to answer
        # that item again if the partner re-sends it (its final ACK was lost)
        self._done: tuple[tuple[int, int], int, int] | None = None
        self._current = 0

    def items(self, mission_type: int = MISSION) -> tuple[MissionItem, ...]:
        """The stored items of ``mission_type`` (home first for a mission)."""
        return self._store.get(mission_type, ())

    def download_items(self, mission_type: int = MISSION) -> tuple[MissionItem, ...]:
        """What a download returns: the stored items, or home alone for an empty mission."""
        items = self.items(mission_type)
        if not items and mission_type == MISSION and self._home is not None:
            return (self._home,)
        return items

    @property
    def uploading(self) -> bool:
        """True while an upload transaction is open."""
        return self._upload is not None

    @property
    def partner(self) -> tuple[int, int] | None:
        """(system, component) of the open upload's sender, None without one."""
        return None if self._upload is None else self._upload.partner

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
            if mtype not in MISSION_TYPES:
                reply.messages.append(self._ack(src, _M.MAV_MISSION_UNSUPPORTED, mtype))
            else:
                reply.messages.append(_M.MAVLink_mission_count_message(
                    src[0], src[1], len(self.download_items(mtype)), mtype))
        elif kind in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            mtype = int(msg.mission_type)
            items = self.download_items(mtype)
            seq = int(msg.seq)
            if 0 <= seq < len(items):
                item = items[seq]
                if mtype == MISSION:
                    item = replace(item, current=int(seq == self._current))
                reply.messages.append(item.to_msg(target_system=src[0], target_component=src[1],
                                                  legacy=kind == "MISSION_REQUEST"))
            elif mtype == MISSION:
                # MissionItemProtocol_Waypoints.cpp get_item: past the end, ArduPilot
                # "educates the GCS" with MISSION_COUNT, then MISSION_ACK ERROR.
                reply.messages.append(_M.MAVLink_mission_count_message(
                    src[0], src[1], len(items), mtype))
                reply.messages.append(self._ack(src, _M.MAV_MISSION_ERROR, mtype))
            else:
                reply.messages.append(self._ack(src, _M.MAV_MISSION_INVALID_SEQUENCE, mtype))
        elif kind == "MISSION_CLEAR_ALL":
            mtype = int(msg.mission_type)
            targets = MISSION_TYPES if mtype == _M.MAV_MISSION_TYPE_ALL else (mtype,)
            if not all(t in MISSION_TYPES for t in targets):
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
                                      f"{MISSION_TYPE_NAMES[up.mission_type].capitalize()} upload "
                                      "timed out"))
        elif up is not None and now_s - up.last_request_s > REQUEST_RESEND_S:
            # MissionItemProtocol::update(): no item for 1 s since the last request: ask again
            reply.messages.append(self._request(up, now_s))
        return reply

    # --- upload ---------------------------------------------------------------------------
    def _on_count(self, msg: mavlink2.MAVLink_message, src: tuple[int, int], now_s: float,
                  reply: MissionReply) -> None:
        mtype = int(msg.mission_type)
        count = int(msg.count)
        if mtype not in MISSION_TYPES:
            reply.messages.append(self._ack(src, _M.MAV_MISSION_UNSUPPORTED, mtype))
            return
        up = self._upload
        if up is not None and src != up.partner:
            # MissionItemProtocol::handle_mission_count: while ``receiving``, a MISSION_COUNT
            # from another system or component is DENIED (before the size is
            # looked at) and the upload goes on
            reply.messages.append(self._ack(src, _M.MAV_MISSION_DENIED, mtype))
            reply.statustexts.append((_M.MAV_SEVERITY_WARNING, "Mission upload refused: "
                                      f"{MISSION_TYPE_NAMES[up.mission_type]} upload from "
                                      f"{up.partner[0]}/{up.partner[1]} in progress"))
            return
        if count > self._max_items:
            reply.messages.append(self._ack(src, _M.MAV_MISSION_NO_SPACE, mtype))
            reply.statustexts.append((_M.MAV_SEVERITY_WARNING,
                                      f"Mission too long: {count} > {self._max_items} items"))
            return
        self._upload = self._done = None
        if count == 0:
            self._store[mtype] = ()
            if mtype == MISSION:
                reply.mission_changed = True
                self._current = 0
            reply.messages.append(self._ack(src, _M.MAV_MISSION_ACCEPTED, mtype))
            return
        self._upload = _Upload(partner=src, mission_type=mtype, count=count, items=[],
                               last_progress_s=now_s)
        reply.messages.append(self._request(self._upload, now_s))

    def _on_item(self, msg: mavlink2.MAVLink_message, src: tuple[int, int], now_s: float,
                 reply: MissionReply) -> None:
        up = self._upload
        if int(getattr(msg, "current", 0)) in (2, 3):
            return  # guided / change-altitude items: the GCS core handles them
        if up is None and self._done == (src, int(msg.mission_type), int(msg.seq)):
            # the last item of the upload just completed, again: its ACK was lost on the
            # way. ArduPilot ignores it (MissionItemProtocol.cpp: no link after
            # transfer_is_complete) and the client retries until it gives up; here the
            # ACK is repeated, so an upload over a lossy link always ends.
            reply.messages.append(self._ack(src, _M.MAV_MISSION_ACCEPTED, self._done[1]))
            return
        if up is None or int(msg.mission_type) != up.mission_type:
            return  # not in an upload of this type: ignored
        expected = len(up.items)
        seq = int(msg.seq)
        if src != up.partner:
            # handle_mission_item: the sequence is checked first, then the sender; the
            # partner's upload goes on
            result = _M.MAV_MISSION_INVALID_SEQUENCE if seq != expected else _M.MAV_MISSION_DENIED
            reply.messages.append(self._ack(src, result, up.mission_type))
            return
        if seq != expected:
            # MissionItemProtocol::handle_mission_item: MISSION_ACK INVALID_SEQUENCE, the
            # upload stays open; ArduPilot asks for the expected item again on its 1 s
            # resend timer (update()), here also at once, so a reordered or lost item
            # costs one round trip and the upload never stalls.
            reply.messages.append(self._ack(src, _M.MAV_MISSION_INVALID_SEQUENCE, up.mission_type))
            reply.messages.append(self._request(up, now_s))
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
            reply.messages.append(self._request(up, now_s))
            return
        self._upload = None
        self._done = (src, up.mission_type, up.count - 1)
        self._store[up.mission_type] = tuple(up.items)
        if up.mission_type == MISSION:
            reply.mission_changed = True
            self._current = 0
        reply.messages.append(self._ack(src, _M.MAV_MISSION_ACCEPTED, up.mission_type))
        reply.statustexts.append((_M.MAV_SEVERITY_INFO,
                                  f"{MISSION_TYPE_NAMES[up.mission_type].capitalize()} received: "
                                  f"{up.count} items"))

    @staticmethod
    def _request(up: _Upload, now_s: float) -> mavlink2.MAVLink_message:
        """MISSION_REQUEST for the next expected item (queued_request_send)."""
        up.last_request_s = now_s
        return _M.MAVLink_mission_request_message(up.partner[0], up.partner[1], len(up.items),
                                                  up.mission_type)

    @staticmethod
    def _ack(dst: tuple[int, int], result: int, mtype: int) -> mavlink2.MAVLink_message:
        return _M.MAVLink_mission_ack_message(dst[0], dst[1], result, mtype)
