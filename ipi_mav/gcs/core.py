"""The ground-station side of the autopilot: an ArduSub vehicle on the wire, sans-IO.

:class:`GcsCore` takes decoded MAVLink messages from ground stations
(MAVProxy, QGroundControl, MAVSDK, dronekit2, pymavlink scripts) and returns
the messages to send back; :meth:`GcsCore.tick` returns the periodic
telemetry. It never touches a socket or a clock: ``now_s`` is the
autopilot's **sim time** [s] (from HIL_SENSOR), so telemetry rates, timeouts
and ``time_boot_ms`` scale with the simulation's speed-up.

Where each message goes (:meth:`GcsCore.handle_routed`, :meth:`GcsCore.tick_routed`):
a direct answer (COMMAND_ACK, MESSAGE_INTERVAL, a requested message, PARAM_VALUE for a
read or a refused set, PARAM_ERROR, the parameter list, the mission protocol, TIMESYNC,
PING, FTP) to the link and address that asked only; a broadcast (STATUSTEXT, PARAM_VALUE after an
accepted PARAM_SET, AUTO's progress, the telemetry) to every link: ArduPilot's split
(docs/ground-station.md, "Where answers go"). The port sends; :meth:`GcsCore.handle`
and :meth:`GcsCore.tick` give the same messages without the routing.

It asks the commander of the shared
:class:`~ipi_mav.autopilot.vehicle_state.VehicleState` for mode changes, arming and
targets (:mod:`ipi_mav.autopilot.commander`, which applies the rules and announces each
change as an event this core turns into STATUSTEXT), writes the manual inputs, mission
progress and parameters, and reads the control side's
:class:`~ipi_mav.autopilot.vehicle_state.Telemetry`.

The package: this module dispatches (:meth:`GcsCore.handle`, :meth:`GcsCore.tick`);
:mod:`~ipi_mav.gcs.commands` has the COMMAND_LONG/INT table,
:mod:`~ipi_mav.gcs.setpoints` the targets and pilot input, :mod:`~ipi_mav.gcs.missions`
the mission messages and AUTO, :mod:`~ipi_mav.gcs.telemetry` the table of telemetry
builders, :mod:`~ipi_mav.gcs.base` the shared machinery, :mod:`~ipi_mav.gcs.wire` the
constants and :class:`GcsConfig`; :mod:`ipi_mav.gcs.port` serves it on UDP.

Wire behaviour (ArduSub's where ArduSub defines it; sources in
``mavlink-conventions.md`` section 2-3 and ``gcs-clients.md`` section 0):

* identity: system 1, component 1, HEARTBEAT 1 Hz, MAV_TYPE_SUBMARINE,
  MAV_AUTOPILOT_ARDUPILOTMEGA, base_mode CUSTOM_MODE_ENABLED |
  STABILIZE_ENABLED | MANUAL_INPUT_ENABLED (| GUIDED_ENABLED in AUTO, GUIDED,
  CIRCLE, POSHOLD) | SAFETY_ARMED when armed; custom_mode = ArduSub mode
  number; system_status BOOT (no sensor data yet), STANDBY, ACTIVE (armed),
  CRITICAL (a failsafe is active) or EMERGENCY (the depth-sensor failsafe is
  surfacing open loop, without depth control);
* targeting: a message whose target system is neither 0 nor ours is
  ignored (no answer); target component 0 is accepted;
* commands: every COMMAND_LONG / COMMAND_INT gets a COMMAND_ACK addressed to
  its sender: ACCEPTED, DENIED (invalid parameters, e.g. an out-of-range or
  non-finite target), FAILED (cannot be done: an unknown or refused mode, a
  pre-arm check), UNSUPPORTED (unknown command); SETUP_SIGNING is handled
  as ArduPilot does (:mod:`ipi_mav.gcs.signing`); telemetry rates are per link
  (:meth:`GcsCore.use_link`). NaN in parameters a
  command does not use is ignored;
* depth setpoints: SET_POSITION_TARGET_GLOBAL_INT (``alt`` metres up, depth =
  -alt; ALT_HOLD and GUIDED; ``type_mask`` Z_IGNORE honoured),
  SET_POSITION_TARGET_LOCAL_NED (GUIDED; frame LOCAL_NED absolute z down,
  LOCAL_OFFSET_NED / BODY_NED / BODY_OFFSET_NED / BODY_FRD offsets from the
  current depth), DO_REPOSITION (GUIDED, or any mode with the CHANGE_MODE
  flag), DO_CHANGE_ALTITUDE and MAVProxy's MISSION_ITEM current=3 (ALT_HOLD,
  GUIDED), guided MISSION_ITEM(_INT) current=2 (GUIDED). A target that is
  non-finite, above the surface or deeper than FS_DEPTH_MAX is refused with a
  STATUSTEXT and never flown; the vehicle keeps its previous target;
* horizontal position targets are accepted but not flown (this emulator
  controls depth, heading and speed only).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import replace
from typing import ClassVar

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from ipi_mav.gcs.commands import CommandsMixin
from ipi_mav.gcs.missions import MissionsMixin
from ipi_mav.gcs.param_protocol import answer
from ipi_mav.gcs.setpoints import SetpointsMixin
from ipi_mav.gcs.signing import SigningMixin
from ipi_mav.gcs.telemetry import TelemetryMixin
from ipi_mav.gcs.wire import (
    DEFAULT_RATES_HZ,
    DENIED,
    FTP_ACK,
    FTP_ERR_FILE_NOT_FOUND,
    FTP_ERR_UNKNOWN_COMMAND,
    FTP_FILE_OPS,
    FTP_NAK,
    FTP_RESET,
    FTP_TERMINATE,
    STREAM_GROUPS,
    WARNING,
    GcsConfig,
    Msg,
    Out,
    ReplyTo,
)

__all__ = ["DEFAULT_RATES_HZ", "STREAM_GROUPS", "GcsConfig", "GcsCore"]

_M = mavlink2


class GcsCore(CommandsMixin, SetpointsMixin, MissionsMixin, TelemetryMixin, SigningMixin):
    """ArduSub-compatible ground-station core (sans-IO).

    Parameters
    ----------
    state : VehicleState
        The shared state (see :mod:`ipi_mav.autopilot.vehicle_state`).
    params : ParamStore, optional
        Parameter store (default: a fresh :class:`ParamStore` with defaults,
        not persisted). ``state.params`` is pointed at its live view.
    config : GcsConfig, optional
        Identity and fixed settings.
    params_check : callable, optional
        ``params_check(values) -> reason`` ("" if fine), the "parameters"
        pre-arm check; default :func:`ipi_mav.autopilot.params.tuning_error`.

    Notes
    -----
    ``handle(msg, now_s)`` and ``tick(now_s)`` expect a non-decreasing
    ``now_s``; if it goes backwards (a restarted simulator) the telemetry
    schedule restarts.
    """

    def handle(self, msg: Msg, now_s: float) -> list[Msg]:
        """Process one message from a ground station at sim time ``now_s`` [s]; return replies."""
        return self.handle_routed(msg, now_s, None).msgs

    def handle_routed(self, msg: Msg, now_s: float, reply_to: ReplyTo | None) -> Out:
        """:meth:`handle` for a message that came from ``reply_to`` (the port's link and
        sender address; None: unknown): the replies, the direct answers among them marked
        for ``reply_to`` (:class:`~ipi_mav.gcs.wire.Out`)."""
        self._clock(now_s)
        out = Out(asker=reply_to)
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if src == (self.config.system_id, self.config.component_id):
            return out  # our own echo (e.g. a router looping back)
        kind = msg.get_type()
        if kind == "BAD_DATA" or not self._for_us(msg):
            self.counters["ignored"] += 1
            return out
        handler = self._HANDLERS.get(kind)
        if handler is None:
            self.counters["unhandled"] += 1
            return out
        self.counters["handled"] += 1
        self._mark = len(self._events)
        handler(self, msg, src, now_s, out)
        self._flush(out)
        self._mark = 0
        return out

    def tick(self, now_s: float, *, streams: bool = True) -> list[Msg]:
        """Periodic work at sim time ``now_s`` [s]: telemetry due, mission progress, outbox.

        ``streams=False``: without the selected link's telemetry streams (a port with
        several links asks each link's with :meth:`use_link` + :meth:`stream_messages`)."""
        return self.tick_routed(now_s, streams=streams).msgs

    def tick_routed(self, now_s: float, *, streams: bool = True) -> Out:
        """:meth:`tick` with where each message goes: a parameter list's next batch to where
        its request came from, a mission upload's re-sent request or timeout to the
        upload's link, the rest to every link."""
        self._clock(now_s)
        self._built = (-math.inf, {})  # streams are built afresh after each tick
        out = Out()
        dt = 0.0 if self._last_tick_s is None else max(0.0, now_s - self._last_tick_s)
        self._last_tick_s = now_s
        self._mark = 0
        self._flush(out, status=False)  # mode and arming changes made by others (failsafes)
        self._pilot_depth_rate(now_s, dt)
        self._run_mission(now_s, out)
        self._flush(out)  # status texts and failsafe latches
        self._autotune_tick(now_s, out)
        mrep = self.mission.tick(now_s)
        out.send_to(self._mission_route, mrep.messages)
        for sev, text in mrep.statustexts:
            self._text(out, sev, text)
        if self.param_transfers.active:
            self._param_batches(out)
        if streams:
            out.msgs.extend(self.stream_messages(now_s))
        return out

    def _on_heartbeat(self, msg: Msg, src: tuple[int, int], now_s: float, out: Out) -> None:
        if msg.type == _M.MAV_TYPE_GCS:
            self.state.gcs_heartbeat_s[src[0]] = now_s
            if src not in self.gcs_seen:  # a new ground station: what the file had refused
                for text in self.params.refused:
                    self._text(out, WARNING, text)
            self.gcs_seen[src] = now_s

    def _on_set_mode(self, msg: Msg, src: tuple[int, int], now_s: float, out: Out) -> None:
        if not int(msg.base_mode) & _M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            self._text(out, WARNING, "SET_MODE without CUSTOM_MODE_ENABLED: not supported")
            result = DENIED
        else:
            result = self._set_mode(int(msg.custom_mode), now_s, out).result
        # ArduPilot ACKs SET_MODE with command = the message id (11).
        self._ack(out, _M.MAVLINK_MSG_ID_SET_MODE, result, src)
        if self.config.ack_set_mode_as_176:
            self._ack(out, _M.MAV_CMD_DO_SET_MODE, result, src)

    def _on_param(self, msg: Msg, src: tuple[int, int], now_s: float, out: Out) -> None:
        kind = msg.get_type()
        if kind == "PARAM_REQUEST_LIST":  # one paced transfer per client, on its link
            started = self.param_transfers.request(src)
            if src in self.param_transfers.clients:
                self._param_routes[src] = out.asker  # a repeat from elsewhere moves it
            if started:
                out.reply(*self._param_values(self.param_transfers.next_batch(src)))
            return
        reply = answer(self.params, msg)  # (ipi_mav.gcs.param_protocol)
        if kind == "PARAM_SET" and not reply.refused:
            # AP_Param::save -> GCS::send_parameter_value: to all active channels
            # (libraries/GCS_MAVLink/GCS_Param.cpp, libraries/AP_Param/AP_Param.cpp)
            out.msgs.extend(reply.messages)
        else:  # a read, a refused set, PARAM_ERROR (GCS_MAVLINK::send_*: this chan)
            out.reply(*reply.messages)
        for sev, text in reply.statustexts:
            self._text(out, sev, text)
        if reply.changed:
            self.state.params_revision += 1
            if "FS_PILOT_TIMEOUT" in reply.changed:
                self.state.manual = replace(self.state.manual,
                                            stale_after_s=self.params.get("FS_PILOT_TIMEOUT"))

    def _param_batches(self, out: Out) -> None:
        """The next PARAM_VALUEs of each running list transfer, to where it was asked from
        (``queued_param_send`` sends on the requesting channel, GCS_Param.cpp)."""
        routes, transfers = self._param_routes, self.param_transfers
        for client in transfers.clients:
            out.send_to(routes.get(client), self._param_values(transfers.next_batch(client)))
        running = set(transfers.clients)
        for client in [c for c in routes if c not in running]:
            del routes[client]  # (that transfer is complete)

    def _on_ftp(self, msg: Msg, src: tuple[int, int], now_s: float, out: Out) -> None:
        """MAVLink FTP: NAK everything file-related so MAVProxy falls back to PARAM_* at once."""
        payload = list(msg.payload)
        if len(payload) < 12:
            return
        seq = payload[0] | (payload[1] << 8)
        session, opcode = payload[2], payload[3]
        if opcode in (FTP_TERMINATE, FTP_RESET):
            reply_op, data = FTP_ACK, []
        elif opcode in FTP_FILE_OPS:
            reply_op, data = FTP_NAK, [FTP_ERR_FILE_NOT_FOUND]
        else:
            reply_op, data = FTP_NAK, [FTP_ERR_UNKNOWN_COMMAND]
        rseq = (seq + 1) & 0xFFFF
        body = [rseq & 0xFF, rseq >> 8, session, reply_op, len(data), opcode, 0, 0,
                0, 0, 0, 0, *data]
        body.extend([0] * (251 - len(body)))
        out.reply(_M.MAVLink_file_transfer_protocol_message(0, src[0], src[1], body))

    def _on_timesync(self, msg: Msg, src: tuple[int, int], now_s: float, out: Out) -> None:
        if int(msg.tc1) != 0:
            return  # a reply to someone else's request
        tc1 = max(1, int(now_s * 1e9))
        out.reply(_M.MAVLink_timesync_message(tc1, int(msg.ts1)))  # handle_timesync: chan

    def _on_data_stream(self, msg: Msg, src: tuple[int, int], now_s: float, out: Out) -> None:
        stream_id = int(msg.req_stream_id)
        rate = float(msg.req_message_rate) if int(msg.start_stop) else 0.0
        groups = (STREAM_GROUPS.values() if stream_id == _M.MAV_DATA_STREAM_ALL
                  else [STREAM_GROUPS.get(stream_id, ())])
        for names in groups:
            for name in names:
                self.set_rate(name, rate)

    def _on_ping(self, msg: Msg, src: tuple[int, int], now_s: float, out: Out) -> None:
        if int(msg.target_system) == 0:  # a request (replies are targeted at the requester)
            out.reply(_M.MAVLink_ping_message(int(msg.time_usec), int(msg.seq),
                                              src[0], src[1]))

    _HANDLERS: ClassVar[dict[str, Callable[[GcsCore, Msg, tuple[int, int], float, Out], None]]] = {
        "HEARTBEAT": _on_heartbeat,
        "SET_MODE": _on_set_mode,
        "COMMAND_LONG": CommandsMixin._on_command,
        "COMMAND_INT": CommandsMixin._on_command,
        "PARAM_REQUEST_LIST": _on_param,
        "PARAM_REQUEST_READ": _on_param,
        "PARAM_SET": _on_param,
        "MISSION_COUNT": MissionsMixin._on_mission,
        "MISSION_ITEM": MissionsMixin._on_mission,
        "MISSION_ITEM_INT": MissionsMixin._on_mission,
        "MISSION_REQUEST_LIST": MissionsMixin._on_mission,
        "MISSION_REQUEST": MissionsMixin._on_mission,
        "MISSION_REQUEST_INT": MissionsMixin._on_mission,
        "MISSION_CLEAR_ALL": MissionsMixin._on_mission,
        "MISSION_SET_CURRENT": MissionsMixin._on_mission,
        "MISSION_ACK": MissionsMixin._on_mission,
        "SET_POSITION_TARGET_GLOBAL_INT": SetpointsMixin._on_target_global,
        "SET_POSITION_TARGET_LOCAL_NED": SetpointsMixin._on_target_local,
        "SET_ATTITUDE_TARGET": SetpointsMixin._on_attitude_target,
        "MANUAL_CONTROL": SetpointsMixin._on_manual_control,
        "RC_CHANNELS_OVERRIDE": SetpointsMixin._on_rc_override,
        "FILE_TRANSFER_PROTOCOL": _on_ftp,
        "TIMESYNC": _on_timesync,
        "REQUEST_DATA_STREAM": _on_data_stream,
        "PING": _on_ping,
        "SETUP_SIGNING": SigningMixin._on_setup_signing,
    }
