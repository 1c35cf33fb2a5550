"""COMMAND_LONG / COMMAND_INT: one handler per MAV_CMD in a table, each answered by an ACK.

Every command gets a COMMAND_ACK addressed to its sender, on the link and to the address it
came from only (the other answers of a command too: AUTOPILOT_VERSION, HOME_POSITION,
MESSAGE_INTERVAL, a requested message), as ArduPilot's ``handle_command_long`` sends on the
requesting channel (``libraries/GCS_MAVLink/GCS_Common.cpp``); STATUSTEXT goes to every link.
Results: ACCEPTED, DENIED (invalid parameters: out-of-range or non-finite target,
DO_CHANGE_SPEED not above 0, SET_MESSAGE_INTERVAL of a message this vehicle does not
stream), FAILED (cannot be done: an unknown or refused mode, as ArduPilot's
``_set_mode_common`` in libraries/GCS_MAVLink/GCS_Common.cpp; a pre-arm check; a message
that cannot be sent or its interval read), UNSUPPORTED (not in
:attr:`CommandsMixin._COMMANDS`).
NaN in parameters a command does not use is ignored. Mode changes, arming and targets
go through the commander (:mod:`ipi_mav.autopilot.commander`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import replace
from typing import ClassVar

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from ipi_mav.autopilot.mission import item_depth_m
from ipi_mav.autopilot.modes import ARM_FORCE_MAGIC, MODE_SPECS, Mode
from ipi_mav.errors import ConfigError
from ipi_mav.gcs.base import GcsBase
from ipi_mav.gcs.wire import (
    ACCEPTED,
    DEFAULT_RATES_HZ,
    DENIED,
    FAILED,
    INFO,
    NAME_BY_ID,
    UNSUPPORTED,
    WARNING,
    Command,
    Msg,
    Out,
    wrap_2pi,
)

__all__ = ["CommandsMixin"]

_M = mavlink2


class CommandsMixin(GcsBase):
    """The MAV_CMD handlers of the ground-station core."""

    def _on_command(self, msg: Msg, src: tuple[int, int], now_s: float, out: Out) -> None:
        is_int = msg.get_type() == "COMMAND_INT"
        p = (float(msg.param1), float(msg.param2), float(msg.param3), float(msg.param4),
             float(msg.x) if is_int else float(msg.param5),
             float(msg.y) if is_int else float(msg.param6),
             float(msg.z) if is_int else float(msg.param7))
        cmd = Command(command=int(msg.command), params=p,
                       frame=int(msg.frame) if is_int else _M.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                       is_int=is_int, src=src,
                       x=int(msg.x) if is_int else 0, y=int(msg.y) if is_int else 0,
                       z=float(msg.z) if is_int else float(msg.param7))
        handler = self._COMMANDS.get(cmd.command)
        result = UNSUPPORTED if handler is None else handler(self, cmd, now_s, out)
        self._ack(out, cmd.command, result, src)

    def _cmd_set_mode(self, c: Command, now_s: float, out: Out) -> int:
        base, custom = c.params[0], c.params[1]
        if not (math.isfinite(base) and int(base) & _M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED):
            self._text(out, WARNING, "DO_SET_MODE needs param1 CUSTOM_MODE_ENABLED (1)")
            return DENIED
        if not math.isfinite(custom):
            self._text(out, WARNING, "DO_SET_MODE: mode number not finite")
            return DENIED
        return self._set_mode_value(custom, now_s, out)

    def _set_mode_value(self, number: float, now_s: float, out: Out) -> int:
        if number != int(number):  # no such mode: FAILED, as _set_mode_common answers
            self._text(out, WARNING, f"Unknown mode {number!r}")
            return FAILED
        return self._set_mode(int(number), now_s, out).result

    def _cmd_arm(self, c: Command, now_s: float, out: Out) -> int:
        p1, p2 = c.params[0], c.params[1]
        if p1 not in (0.0, 1.0):
            self._text(out, WARNING, f"ARM_DISARM: param1 must be 0 or 1, got {p1!r}")
            return DENIED
        force = math.isfinite(p2) and int(p2) in ARM_FORCE_MAGIC
        return self._arm(p1 == 1.0, force, now_s, out).result

    def _cmd_request_message(self, c: Command, now_s: float, out: Out) -> int:
        """REQUEST_MESSAGE as ``handle_command_request_message`` (GCS_Common.cpp): message
        244 (MESSAGE_INTERVAL) is GET_MESSAGE_INTERVAL of the message in param2; one this
        vehicle cannot send is FAILED (with a STATUSTEXT here)."""
        msg_id = c.params[0]
        if not math.isfinite(msg_id):
            return DENIED
        if int(msg_id) == _M.MAVLINK_MSG_ID_MESSAGE_INTERVAL:
            asked = replace(c, params=(c.params[1], *c.params[1:]))
            return self._cmd_get_message_interval(asked, now_s, out)
        built = self._build_by_id(int(msg_id), now_s)
        if built is None:
            self._text(out, WARNING, f"REQUEST_MESSAGE: message {int(msg_id)} not available")
            return FAILED
        out.reply(*built)  # send_message(id) on the asking link (handle_command_request_message)
        return ACCEPTED

    def _cmd_capabilities(self, c: Command, now_s: float, out: Out) -> int:
        out.reply(self._autopilot_version())
        return ACCEPTED

    def _cmd_home(self, c: Command, now_s: float, out: Out) -> int:
        out.reply(self._home_position(now_s))
        return ACCEPTED

    def _cmd_message_interval(self, c: Command, now_s: float, out: Out) -> int:
        """SET_MESSAGE_INTERVAL as ArduPilot master's ``handle_command_set_message_interval``
        and ``set_message_interval`` (libraries/GCS_MAVLink/GCS_Common.cpp): DENIED for a
        param3 (response target) other than 0 (NaN counts as 0 here), for a message this
        vehicle cannot stream (``mavlink_id_to_ap_message_id`` gives MSG_LAST) and for a
        negative interval other than -1; -1 stops the message, 0 restores its default
        rate (off if it has none), any other interval [us] is cut to whole ms within
        1 ms .. 60 s (``(int32_t)param2``, ``interval_us / 1000``). HEARTBEAT cannot be
        stopped here (DENIED; ArduPilot stops it, and the link with it)."""
        msg_id, interval, target = c.params[0], c.params[1], c.params[2]
        if not (math.isfinite(msg_id) and math.isfinite(interval)):
            return DENIED
        if math.isfinite(target) and target != 0.0:
            self._text(out, WARNING, f"SET_MESSAGE_INTERVAL: param3 {target:g} not supported "
                       "(0: the flight stack's default target)")
            return DENIED
        name = NAME_BY_ID.get(int(msg_id))
        if name is None:
            self._text(out, WARNING, f"SET_MESSAGE_INTERVAL: message {int(msg_id)} not "
                       "streamed by this vehicle", key=f"smi{int(msg_id)}", now_s=now_s)
            return DENIED
        interval_us = int(min(max(interval, -2.0**31), 2.0**31 - 1))  # (int32_t)param2
        if interval_us < -1:
            self._text(out, WARNING, f"SET_MESSAGE_INTERVAL: interval {interval_us} us "
                       "(-1 stops, 0 restores the default)")
            return DENIED
        if interval_us == -1:
            if name == "HEARTBEAT":
                self._text(out, WARNING, "HEARTBEAT cannot be disabled")
                return DENIED
            self.set_rate(name, None)
        elif interval_us == 0:
            self.set_rate(name, DEFAULT_RATES_HZ[name])  # 0 (off) if none by default
        else:
            interval_ms = min(max(interval_us // 1000, 1), 60_000)
            self.set_rate(name, 1000.0 / interval_ms)
        return ACCEPTED

    def _cmd_get_message_interval(self, c: Command, now_s: float, out: Out) -> int:
        """GET_MESSAGE_INTERVAL as ``handle_command_get_message_interval`` (GCS_Common.cpp):
        MESSAGE_INTERVAL 0 ("not available") and FAILED for a message this vehicle cannot
        stream, -1 and ACCEPTED for one it is not streaming now, else the interval [us]."""
        msg_id = c.params[0]
        if not math.isfinite(msg_id):
            return DENIED
        mid = int(msg_id)
        name = NAME_BY_ID.get(mid)
        # mavlink_msg_message_interval_send(chan, ...): the asking link only; the id as the
        # uint16 field carries it (an id beyond it is FAILED, "not available", there too)
        if name is None:
            out.reply(_M.MAVLink_message_interval_message(mid & 0xFFFF, 0))
            return FAILED
        iv = self._streams[name].interval_s
        interval = -1 if iv is None else round(iv * 1e6)
        out.reply(_M.MAVLink_message_interval_message(mid, interval))
        return ACCEPTED

    def _cmd_reposition(self, c: Command, now_s: float, out: Out) -> int:
        flags = c.params[1]
        change_mode = math.isfinite(flags) and int(flags) & _M.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE
        if self.state.mode != Mode.GUIDED and not change_mode:
            self._text(out, WARNING, f"DO_REPOSITION refused: mode {self.state.mode.name} "
                       "is not GUIDED (set the CHANGE_MODE flag)")
            return DENIED
        depth: float | None = None
        if not math.isnan(c.z):
            depth = item_depth_m(c.frame, c.z)
            if depth is None:
                self._text(out, WARNING, f"DO_REPOSITION refused: frame {c.frame} has no depth")
                return DENIED
            why = self.commander.depth_refusal(depth)
            if why:
                self._text(out, WARNING, f"Reposition refused: {why}")
                return DENIED
        if self.state.mode != Mode.GUIDED:
            decision = self._set_mode(int(Mode.GUIDED), now_s, out)
            if not decision.allowed:
                return decision.result
        if depth is not None:
            self.commander.set_depth_target(depth)
        yaw = c.params[3]
        if math.isfinite(yaw):
            self.commander.set_heading_target(wrap_2pi(math.radians(yaw)))
        return ACCEPTED

    def _cmd_change_altitude(self, c: Command, now_s: float, out: Out) -> int:
        alt, frame = c.params[0], c.params[1]
        mode = self.state.mode
        if not MODE_SPECS[mode].accepts_setpoints:
            self._text(out, WARNING, f"DO_CHANGE_ALTITUDE refused in {mode.name} "
                       "(use ALT_HOLD or GUIDED)")
            return DENIED
        frame_i = int(frame) if math.isfinite(frame) else _M.MAV_FRAME_GLOBAL_RELATIVE_ALT
        depth = item_depth_m(frame_i, alt)
        if depth is None:
            self._text(out, WARNING, f"DO_CHANGE_ALTITUDE refused: frame {frame_i} has no depth")
            return DENIED
        if self._set_depth_target(depth, now_s, out, origin="Changealt"):
            return DENIED
        return ACCEPTED

    def _cmd_condition_yaw(self, c: Command, now_s: float, out: Out) -> int:
        # ArduSub's handle_MAV_CMD_CONDITION_YAW (ArduSub/GCS_MAVLink_Sub.cpp): DENIED unless
        # 0 <= param1 <= 360 and param4 is 0 (absolute) or 1 (relative); NaN counts as 0
        angle, direction, relative = c.params[0], c.params[2], c.params[3]
        if not (math.isfinite(angle) and 0.0 <= angle <= 360.0):
            self._text(out, WARNING, f"CONDITION_YAW: angle {angle!r} outside 0..360 deg")
            return DENIED
        if not (math.isnan(relative) or relative in (0.0, 1.0)):
            self._text(out, WARNING, f"CONDITION_YAW: param4 {relative!r} is neither 0 "
                       "(absolute) nor 1 (relative)")
            return DENIED
        if math.isfinite(relative) and relative == 1.0:
            sign = -1.0 if math.isfinite(direction) and direction < 0 else 1.0
            base = self.state.telemetry.yaw_rad
            self.commander.set_heading_target(wrap_2pi(base + sign * math.radians(angle)))
        else:
            self.commander.set_heading_target(wrap_2pi(math.radians(angle)))
        return ACCEPTED

    def _cmd_change_speed(self, c: Command, now_s: float, out: Out) -> int:
        """DO_CHANGE_SPEED as ArduSub's ``handle_MAV_CMD_DO_CHANGE_SPEED``
        (ArduSub/GCS_MAVLink_Sub.cpp): DENIED unless param2 > 0 and param1 is
        SPEED_TYPE_AIRSPEED (0, taken as ground speed) or SPEED_TYPE_GROUNDSPEED (1);
        here also DENIED above the vehicle's top speed (``max_speed_m_s``)."""
        kind, speed = c.params[0], c.params[1]
        if kind not in (_M.SPEED_TYPE_AIRSPEED, _M.SPEED_TYPE_GROUNDSPEED):
            self._text(out, WARNING, f"DO_CHANGE_SPEED: speed type {kind!r} not supported "
                       "(0 airspeed or 1 ground speed)")
            return DENIED
        if not (math.isfinite(speed) and 0.0 < speed <= self.config.max_speed_m_s):
            self._text(out, WARNING, f"DO_CHANGE_SPEED: {speed!r} m/s outside "
                       f"(0, {self.config.max_speed_m_s:g}]")
            return DENIED
        self.commander.set_speed_target(speed)
        return ACCEPTED

    def _cmd_mission_start(self, c: Command, now_s: float, out: Out) -> int:
        """AUTO from item ``param1`` (>= 1, else 1); FAILED unless armed and the mode change
        works, as ArduSub's ``handle_MAV_CMD_MISSION_START`` (ArduSub/GCS_MAVLink_Sub.cpp)."""
        if not self.state.armed:
            self._text(out, WARNING, "MISSION_START refused: disarmed (arm first)")
            return FAILED
        first = c.params[0]
        seq = int(first) if math.isfinite(first) and first >= 1 else 1
        if seq >= len(self.mission.items()):
            seq = 1
        self.mission.current = seq
        result = self._set_mode(int(Mode.AUTO), now_s, out).result
        if result == ACCEPTED:
            self._start_mission(seq=seq)
        return result

    def _cmd_set_mission_current(self, c: Command, now_s: float, out: Out) -> int:
        seq = c.params[0]
        n = len(self.mission.items())
        if not (math.isfinite(seq) and 0 <= seq < n):
            self._text(out, WARNING, f"Set mission current {seq!r}: no such item (0..{n - 1})")
            return DENIED
        self._set_current(int(seq), now_s, out)
        return ACCEPTED

    def _cmd_loiter_unlim(self, c: Command, now_s: float, out: Out) -> int:
        return self._set_mode(int(Mode.POSHOLD), now_s, out).result

    def _cmd_land(self, c: Command, now_s: float, out: Out) -> int:
        return self._set_mode(int(Mode.SURFACE), now_s, out).result

    def _cmd_storage(self, c: Command, now_s: float, out: Out) -> int:
        action = c.params[0]
        if action == 1.0:  # write parameters
            if self.params.path is None:
                self._text(out, WARNING, "Parameters not persisted: no parameter file")
                return FAILED
            try:
                self.params.save()
            except ConfigError as exc:
                self._text(out, WARNING, str(exc))
                return FAILED
            return ACCEPTED
        if action == 0.0:  # read: values are always current
            return ACCEPTED
        return UNSUPPORTED

    def _cmd_autotune(self, c: Command, now_s: float, out: Out) -> int:
        """MAV_CMD_DO_AUTOTUNE_ENABLE: param1 1 start, 0 abort. ACCEPTED at once, the
        experiment reports by STATUSTEXT (ArduPlane's handle_MAV_CMD_DO_AUTOTUNE_ENABLE,
        ArduPlane/GCS_Mavlink.cpp, answers ACCEPTED and runs the tune in the background);
        FAILED with the reason when it cannot start now, DENIED for a bad param1."""
        p1 = c.params[0]
        session = self.state.autotune
        if p1 == 0.0:
            if not session.abort("aborted by ground station"):
                self._text(out, INFO, "Autotune: not running")
            return ACCEPTED
        if p1 != 1.0:
            self._text(out, WARNING, f"Autotune: param1 must be 1 (start) or 0 (abort), "
                       f"got {p1!r}")
            return DENIED
        if self._autotune_start(now_s, out):
            return FAILED
        self._autotune_tick(now_s, out)
        return ACCEPTED

    def _autotune_start(self, now_s: float, out: Out) -> str:
        """Start the experiment at sim time ``now_s`` [s] if the rules allow it; "" or the
        refusal (sent as STATUSTEXT)."""
        from ipi_mav.autopilot.autotune_apply import config_from_params, start_refusal

        tel = self.state.telemetry
        why = start_refusal(self.state.intent(), self.state.failsafes,
                            tel.valid and tel.sensor_ok and math.isfinite(tel.depth_m),
                            self.state.manual, now_s)
        if not why:
            try:
                why = self.state.autotune.start(config_from_params(self.params.get))
            except ConfigError as exc:
                why = str(exc)
        if why:
            self._text(out, WARNING, f"Autotune: refused: {why}")
        return why

    def _autotune_tick(self, now_s: float, out: Out) -> None:
        """Announce the experiment's phases (STATUSTEXT + NAMED_VALUE_FLOAT ``ATUN_PH``) and
        apply its result (:func:`ipi_mav.autopilot.autotune_apply.apply_result`)."""
        from ipi_mav.autopilot.autotune_apply import apply_result

        if self.state.autotune.due(now_s):
            self._autotune_start(now_s, out)
        boot_ms = max(0, int(now_s * 1000.0)) & 0xFFFFFFFF
        for ev in self.state.autotune.drain():
            failed = ev.text.startswith("Autotune: failed")
            self._text(out, WARNING if failed else INFO, ev.text)
            values = [("ATUN_PH", float(ev.phase))]
            if ev.result is not None:
                applied = apply_result(self.params, ev.result)
                self.state.params_revision += 1
                self._text(out, INFO if applied.ok else WARNING, applied.text)
                self.state.autotune.note(text=applied.text, applied=applied.ok,
                                         kc=applied.kc, ti_s=applied.ti_s)
                if applied.ok:
                    values += [("ATUN_KP", applied.kp), ("ATUN_D", applied.dead_time_s),
                               ("ATUN_KC", applied.kc), ("ATUN_TI", applied.ti_s)]
            out.msgs.extend(_M.MAVLink_named_value_float_message(boot_ms, n.encode(), v)
                            for n, v in values)

    _COMMANDS: ClassVar[dict[int, Callable[[CommandsMixin, Command, float, Out], int]]] = {
        _M.MAV_CMD_DO_SET_MODE: _cmd_set_mode,
        _M.MAV_CMD_COMPONENT_ARM_DISARM: _cmd_arm,
        _M.MAV_CMD_REQUEST_MESSAGE: _cmd_request_message,
        _M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: _cmd_capabilities,
        _M.MAV_CMD_GET_HOME_POSITION: _cmd_home,
        _M.MAV_CMD_SET_MESSAGE_INTERVAL: _cmd_message_interval,
        _M.MAV_CMD_GET_MESSAGE_INTERVAL: _cmd_get_message_interval,
        _M.MAV_CMD_DO_REPOSITION: _cmd_reposition,
        _M.MAV_CMD_DO_CHANGE_ALTITUDE: _cmd_change_altitude,
        _M.MAV_CMD_CONDITION_YAW: _cmd_condition_yaw,
        _M.MAV_CMD_DO_CHANGE_SPEED: _cmd_change_speed,
        _M.MAV_CMD_MISSION_START: _cmd_mission_start,
        _M.MAV_CMD_DO_SET_MISSION_CURRENT: _cmd_set_mission_current,
        _M.MAV_CMD_NAV_LOITER_UNLIM: _cmd_loiter_unlim,
        _M.MAV_CMD_NAV_LAND: _cmd_land,
        _M.MAV_CMD_PREFLIGHT_STORAGE: _cmd_storage,
        _M.MAV_CMD_DO_AUTOTUNE_ENABLE: _cmd_autotune,
    }
