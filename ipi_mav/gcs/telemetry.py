"""Telemetry of the ground-station side: a table of builders keyed by message name.

:data:`TELEMETRY` maps each streamed message name (the keys of
:data:`~ipi_mav.gcs.wire.DEFAULT_RATES_HZ`) to a :class:`Builder`: whether it needs the
control side's telemetry (``needs_telemetry``: nothing is sent before the first sensor
message unless the message was asked for) and the function that builds it from the
:class:`~ipi_mav.autopilot.vehicle_state.Telemetry` snapshot at sim time ``now_s``.
Frames: NED, depth positive down, altitude = home altitude - depth; attitude ZYX Euler
(Fossen 2021, eq. 2.18); ``time_boot_ms`` is sim time.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from ipi_mav.autopilot.modes import MODE_SPECS, prearm_failures
from ipi_mav.autopilot.vehicle_state import Telemetry
from ipi_mav.gcs.base import GcsBase, default_streams
from ipi_mav.gcs.wire import (
    CAPABILITIES,
    EARTH_RADIUS_M,
    GEOFENCE,
    NAME_BY_ID,
    SENSORS,
    SIM_SENSORS,
    UINT16_MAX,
    Msg,
    euler_to_quat,
    fin,
    i16,
    i32,
    wrap_2pi,
    wrap_pi,
)

__all__ = ["FLT32_MAX", "TELEMETRY", "Builder", "TelemetryMixin"]

_M = mavlink2


#: The largest finite float32: a larger value cannot be packed in a float field.
FLT32_MAX = 3.4028234663852886e38


class TelemetryMixin(GcsBase):
    """HEARTBEAT, SYS_STATUS and the streamed telemetry (:data:`TELEMETRY`).

    :attr:`telemetry_clipped` counts the float fields that could not be packed as
    float32 (beyond +-:data:`FLT32_MAX`) and were clipped to it: a value the wire
    cannot carry must never end the process (issue 14).
    """

    telemetry_clipped: int = 0
    _built: tuple[float, dict[str, list[Msg]]] = (-math.inf, {})

    def use_link(self, link: int) -> None:
        """Select ground-station link ``link`` (0, 1, ...): the stream rates that the next
        SET_MESSAGE_INTERVAL / REQUEST_DATA_STREAM set and read, and that
        :meth:`stream_messages` sends, are that link's own.

        ArduPilot keeps stream rates per link (each ``GCS_MAVLINK`` channel has its own
        ``streamRates`` and message intervals: ``handle_request_data_stream`` and
        ``set_ap_message_interval`` in libraries/GCS_MAVLink/GCS_Common.cpp), so one ground
        station's rates do not change another link's. A new link starts at the defaults.
        Clients that share one ``udpin`` endpoint share its link, as clients of one
        ArduPilot serial port share its channel.
        """
        table = self._by_link.get(link)
        if table is None:
            table = self._by_link[link] = default_streams()
        self._streams = table

    def link_streams(self, n_links: int, now_s: float) -> list[list[Msg]]:
        """The telemetry due at ``now_s`` on each of links 0..n_links-1 (:meth:`use_link`)."""
        out = []
        for link in range(n_links):
            self.use_link(link)
            out.append(self.stream_messages(now_s))
        return out

    def stream_messages(self, now_s: float) -> list[Msg]:
        """The selected link's telemetry due at sim time ``now_s`` [s] (advances its schedule).

        A message due on several links at the same ``now_s`` is built once and shared.
        """
        when, built = self._built
        if when != now_s:
            built = {}
            self._built = (now_s, built)
        out: list[Msg] = []
        for name, stream in self._streams.items():
            if stream.interval_s is None or now_s < stream.next_s:
                continue
            msgs = built.get(name)
            if msgs is None:
                msgs = built[name] = self._build(name, now_s)
            out.extend(msgs)
            stream.next_s += stream.interval_s
            if stream.next_s <= now_s:  # fell behind (a time jump): re-phase, don't burst
                stream.next_s = now_s + stream.interval_s
        return out

    def f32_field(self, v: float) -> float:
        """``v`` for a float32 field: NaN/inf as 0 (as :func:`fin`), beyond float32 clipped."""
        v = fin(v)
        if abs(v) > FLT32_MAX:
            self.telemetry_clipped += 1
            return math.copysign(FLT32_MAX, v)
        return v

    def heartbeat(self) -> Msg:
        """The HEARTBEAT describing the current mode, arming and status."""
        st = self.state
        spec = MODE_SPECS.get(st.mode)
        base = (_M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | _M.MAV_MODE_FLAG_STABILIZE_ENABLED
                | _M.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED)
        if spec is not None and spec.guided:
            base |= _M.MAV_MODE_FLAG_GUIDED_ENABLED
        if st.armed:
            base |= _M.MAV_MODE_FLAG_SAFETY_ARMED
        if st.open_loop_surface:  # depth control lost: flying a blind failsafe climb
            status = _M.MAV_STATE_EMERGENCY
        elif st.failsafes:
            status = _M.MAV_STATE_CRITICAL
        elif not st.telemetry.valid:
            status = _M.MAV_STATE_BOOT
        elif st.armed:
            status = _M.MAV_STATE_ACTIVE
        else:
            status = _M.MAV_STATE_STANDBY
        return _M.MAVLink_heartbeat_message(
            _M.MAV_TYPE_SUBMARINE, _M.MAV_AUTOPILOT_ARDUPILOTMEGA, base, int(st.mode), status, 3)

    def status_messages(self, now_s: float) -> list[Msg]:
        """HEARTBEAT and SYS_STATUS as of now (sim time ``now_s`` [s]), outside the schedule.

        For the process shell to keep the ground station informed in **wall**
        time while sim time stands still (:class:`ipi_mav.gcs.port.GcsPort`).
        """
        return [self.heartbeat(), self._sys_status(now_s)]

    def _build_by_id(self, msg_id: int, now_s: float) -> list[Msg] | None:
        if msg_id == _M.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return [self._autopilot_version()]
        name = NAME_BY_ID.get(msg_id)
        if name is None:
            return None
        return self._build(name, now_s, forced=True)

    def _sys_status(self, now_s: float) -> Msg:
        tel = self.state.telemetry
        present = SENSORS | GEOFENCE
        health = GEOFENCE | SENSORS
        if not (tel.valid and tel.sim_link_ok):
            health &= ~SIM_SENSORS
        if not (tel.valid and tel.sensor_ok and math.isfinite(tel.depth_m)):
            health &= ~_M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
            health &= ~_M.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
        if tel.valid and not tel.depth_ctl_ok:  # the low-speed guard (docs/gain-scheduling.md)
            health &= ~_M.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
        if prearm_failures(self.facts(now_s)):
            health &= ~_M.MAV_SYS_STATUS_PREARM_CHECK
        return _M.MAVLink_sys_status_message(
            present, present, health, 0, 16000, -1, -1, 0, 0, 0, 0, 0, 0)

    def _home_position(self, now_s: float) -> Msg:
        cfg = self.config
        return _M.MAVLink_home_position_message(
            i32(cfg.home_lat_deg * 1e7), i32(cfg.home_lon_deg * 1e7),
            i32(cfg.home_alt_msl_m * 1000.0), 0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0],
            0.0, 0.0, 0.0, int(now_s * 1e6))

    def _autopilot_version(self) -> Msg:
        major, minor, patch = self.config.flight_sw_version
        version = (major << 24) | (minor << 16) | (patch << 8) | _M.FIRMWARE_VERSION_TYPE_OFFICIAL
        return _M.MAVLink_autopilot_version_message(
            CAPABILITIES, version, 0, 0, 0, list(b"ipimav01"), [0] * 8, [0] * 8, 0, 0, 0,
            [0] * 18)

    def _latlon(self, tel: Telemetry) -> tuple[int, int]:
        north = fin(tel.north_m)
        east = fin(tel.east_m)
        lat0 = self.config.home_lat_deg
        lat = lat0 + math.degrees(north / EARTH_RADIUS_M)
        lon = self.config.home_lon_deg + math.degrees(
            east / (EARTH_RADIUS_M * max(1e-6, math.cos(math.radians(lat0)))))
        return i32(lat * 1e7), i32(lon * 1e7)

    def _build(self, name: str, now_s: float, *, forced: bool = False) -> list[Msg]:
        """Message ``name`` as of sim time ``now_s`` [s]; ``forced``: asked for, send anyway."""
        builder = TELEMETRY.get(name)
        if builder is None:
            return []
        tel = self.state.telemetry
        if builder.needs_telemetry and not tel.valid and not forced:
            return []
        return builder.build(self, tel, now_s, forced)


@dataclass(frozen=True)
class Builder:
    """How one telemetry message is built (see the module docstring)."""

    needs_telemetry: bool
    build: Callable[[TelemetryMixin, Telemetry, float, bool], list[Msg]]


def _boot_ms(now_s: float) -> int:
    return int(now_s * 1000.0) & 0xFFFFFFFF


def _depth(tel: Telemetry) -> float:
    return tel.depth_m if math.isfinite(tel.depth_m) else 0.0


def _alt_msl(g: TelemetryMixin, tel: Telemetry) -> float:
    return g.config.home_alt_msl_m - _depth(tel)


def _heading_cdeg(tel: Telemetry) -> int:
    return round(math.degrees(wrap_2pi(tel.yaw_rad)) * 100.0) % 36000


def _system_time(g: TelemetryMixin, tel: Telemetry, now_s: float, forced: bool) -> list[Msg]:
    unix_us = (int((g.config.unix_epoch_s + now_s) * 1e6) if g.config.unix_epoch_s > 0.0 else 0)
    return [_M.MAVLink_system_time_message(unix_us, _boot_ms(now_s))]


def _extended_sys_state(g: TelemetryMixin, tel: Telemetry, now_s: float,
                        forced: bool) -> list[Msg]:
    landed = _M.MAV_LANDED_STATE_IN_AIR if g.state.armed else _M.MAV_LANDED_STATE_ON_GROUND
    return [_M.MAVLink_extended_sys_state_message(0, landed)]


def _attitude_quaternion(g: TelemetryMixin, tel: Telemetry, now_s: float,
                         forced: bool) -> list[Msg]:
    w, x, y, z = euler_to_quat(tel.roll_rad, tel.pitch_rad, tel.yaw_rad)
    return [_M.MAVLink_attitude_quaternion_message(
        _boot_ms(now_s), w, x, y, z, tel.p_rad_s, tel.q_rad_s, tel.r_rad_s, [0.0] * 4)]


def _attitude(g: TelemetryMixin, tel: Telemetry, now_s: float, forced: bool) -> list[Msg]:
    return [_M.MAVLink_attitude_message(_boot_ms(now_s), tel.roll_rad, tel.pitch_rad,
                                        wrap_pi(tel.yaw_rad), tel.p_rad_s, tel.q_rad_s,
                                        tel.r_rad_s)]


def _global_position_int(g: TelemetryMixin, tel: Telemetry, now_s: float,
                         forced: bool) -> list[Msg]:
    lat, lon = g._latlon(tel)
    return [_M.MAVLink_global_position_int_message(
        _boot_ms(now_s), lat, lon, i32(_alt_msl(g, tel) * 1000.0), i32(-_depth(tel) * 1000.0),
        i16(tel.vn_m_s * 100.0), i16(tel.ve_m_s * 100.0), i16(tel.vd_m_s * 100.0),
        _heading_cdeg(tel))]


def _local_position_ned(g: TelemetryMixin, tel: Telemetry, now_s: float,
                        forced: bool) -> list[Msg]:
    return [_M.MAVLink_local_position_ned_message(
        _boot_ms(now_s), fin(tel.north_m), fin(tel.east_m), _depth(tel),
        tel.vn_m_s, tel.ve_m_s, tel.vd_m_s)]


def _vfr_hud(g: TelemetryMixin, tel: Telemetry, now_s: float, forced: bool) -> list[Msg]:
    ground = math.hypot(tel.vn_m_s, tel.ve_m_s)
    throttle = max(0, min(100, round(abs(tel.propeller) * 100.0)))
    return [_M.MAVLink_vfr_hud_message(tel.surge_m_s, ground, _heading_cdeg(tel) // 100,
                                       throttle, _alt_msl(g, tel), -tel.vd_m_s)]


def _scaled_pressure(g: TelemetryMixin, tel: Telemetry, now_s: float, forced: bool) -> list[Msg]:
    # Baro 0 on ArduSub is the enclosure's internal pressure sensor.
    return [_M.MAVLink_scaled_pressure_message(_boot_ms(now_s), 1013.25, 0.0, 2500, 0)]


def _scaled_pressure2(g: TelemetryMixin, tel: Telemetry, now_s: float,
                      forced: bool) -> list[Msg]:
    press_hpa = tel.pressure_abs_pa / 100.0 if math.isfinite(tel.pressure_abs_pa) else 0.0
    temp = round(tel.temperature_c * 100.0) if math.isfinite(tel.temperature_c) else 0
    return [_M.MAVLink_scaled_pressure2_message(_boot_ms(now_s), press_hpa, 0.0, i16(temp), 0)]


def _servo_output_raw(g: TelemetryMixin, tel: Telemetry, now_s: float,
                      forced: bool) -> list[Msg]:
    pwm = [1500] * 16
    for i, u in enumerate(tel.controls[:16]):
        if math.isfinite(u):
            pwm[i] = max(1000, min(2000, round(1500.0 + 500.0 * u)))
    return [_M.MAVLink_servo_output_raw_message(int(now_s * 1e6) & 0xFFFFFFFF, 0, *pwm)]


def _gps_raw_int(g: TelemetryMixin, tel: Telemetry, now_s: float, forced: bool) -> list[Msg]:
    lat, lon = g._latlon(tel)
    speed = math.hypot(tel.vn_m_s, tel.ve_m_s)
    cog = (round(math.degrees(math.atan2(tel.ve_m_s, tel.vn_m_s)) * 100.0) % 36000
           if speed > 0.05 else UINT16_MAX)
    return [_M.MAVLink_gps_raw_int_message(
        int(now_s * 1e6), _M.GPS_FIX_TYPE_3D_FIX, lat, lon, i32(_alt_msl(g, tel) * 1000.0),
        100, 100, max(0, min(UINT16_MAX - 1, round(speed * 100.0))), cog, 12)]


def _ekf_status_report(g: TelemetryMixin, tel: Telemetry, now_s: float,
                       forced: bool) -> list[Msg]:
    flags = (_M.EKF_ATTITUDE | _M.EKF_VELOCITY_HORIZ | _M.EKF_VELOCITY_VERT
             | _M.EKF_POS_HORIZ_REL | _M.EKF_POS_HORIZ_ABS | _M.EKF_POS_VERT_ABS
             | _M.EKF_PRED_POS_HORIZ_REL | _M.EKF_PRED_POS_HORIZ_ABS)
    return [_M.MAVLink_ekf_status_report_message(flags, 0.01, 0.01, 0.01, 0.01, 0.0)]


def _named_value_float(g: TelemetryMixin, tel: Telemetry, now_s: float,
                       forced: bool) -> list[Msg]:
    values = (("DEP_SP", tel.setpoint_m), ("DEP_Y", tel.measurement_m),
              ("DEP_FFI", tel.ff_i), ("DEP_FBP", tel.fb_p), ("DEP_FBI", tel.fb_i),
              ("DEP_U", tel.output), ("SCH_U", tel.sched_speed_m_s),
              ("SCH_KP", tel.sched_kp_m_s_per_rad), ("SCH_D", tel.sched_dead_time_s),
              ("SCH_KC", tel.kc), ("SCH_TI", tel.ti_s))
    boot_ms = _boot_ms(now_s)
    return [_M.MAVLink_named_value_float_message(boot_ms, n.encode(), g.f32_field(v))
            for n, v in values]


def _pid_tuning(g: TelemetryMixin, tel: Telemetry, now_s: float, forced: bool) -> list[Msg]:
    if not int(g.params.get("GCS_PID_MASK")) & 8 and not forced:
        return []
    return [_M.MAVLink_pid_tuning_message(
        _M.PID_TUNING_ACCZ, g.f32_field(tel.setpoint_m), g.f32_field(tel.measurement_m),
        g.f32_field(tel.ff_i), g.f32_field(tel.fb_p), g.f32_field(tel.fb_i), 0.0, 0.0, 0.0)]


#: Every telemetry message the vehicle streams or sends on request, by name.
TELEMETRY: dict[str, Builder] = {
    "HEARTBEAT": Builder(False, lambda g, tel, now_s, forced: [g.heartbeat()]),
    "SYS_STATUS": Builder(False, lambda g, tel, now_s, forced: [g._sys_status(now_s)]),
    "SYSTEM_TIME": Builder(False, _system_time),
    "HOME_POSITION": Builder(False, lambda g, tel, now_s, forced: [g._home_position(now_s)]),
    "EXTENDED_SYS_STATE": Builder(False, _extended_sys_state),
    "MISSION_CURRENT": Builder(False, lambda g, tel, now_s, forced: [g._mission_current()]),
    "ATTITUDE_QUATERNION": Builder(True, _attitude_quaternion),
    "ATTITUDE": Builder(True, _attitude),
    "GLOBAL_POSITION_INT": Builder(True, _global_position_int),
    "LOCAL_POSITION_NED": Builder(True, _local_position_ned),
    "VFR_HUD": Builder(True, _vfr_hud),
    "SCALED_PRESSURE": Builder(True, _scaled_pressure),
    "SCALED_PRESSURE2": Builder(True, _scaled_pressure2),
    "SERVO_OUTPUT_RAW": Builder(True, _servo_output_raw),
    "GPS_RAW_INT": Builder(True, _gps_raw_int),
    "EKF_STATUS_REPORT": Builder(True, _ekf_status_report),
    "NAMED_VALUE_FLOAT": Builder(True, _named_value_float),
    "PID_TUNING": Builder(True, _pid_tuning),
}
