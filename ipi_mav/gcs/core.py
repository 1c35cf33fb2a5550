"""The ground-station side of the autopilot: an ArduSub vehicle on the wire, sans-IO.

:class:`GcsCore` takes decoded MAVLink messages from ground stations
(MAVProxy, QGroundControl, MAVSDK, dronekit2, pymavlink scripts) and returns
the messages to send back; :meth:`GcsCore.tick` returns the periodic
telemetry. It never touches a socket or a clock: ``now_s`` is the
autopilot's **sim time** [s] (from HIL_SENSOR), so telemetry rates, timeouts
and ``time_boot_ms`` scale with the simulation's speed-up. Every returned
message is meant for every connected ground station (the process shell
broadcasts; replies carry the requester in their target fields).

It writes the commanded fields of the shared
:class:`~ipi_mav.autopilot.vehicle_state.VehicleState` (mode, armed, depth target,
manual inputs, mission progress, parameters) and reads the control side's
:class:`~ipi_mav.autopilot.vehicle_state.Telemetry`.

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
  its sender: ACCEPTED, DENIED (invalid parameters, e.g. unknown mode,
  out-of-range or non-finite target), FAILED (valid but not possible now,
  e.g. a pre-arm check), UNSUPPORTED (unknown command). NaN in parameters a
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
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from typing import ClassVar, TypeAlias

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from ipi_mav.autopilot.commander import (
    ArmingChanged,
    ArmRefused,
    Event,
    FailsafeCleared,
    FailsafeLatched,
    ModeChanged,
    ModeRefused,
    StatusText,
    TargetChanged,
)
from ipi_mav.autopilot.mission import (
    MissionItem,
    MissionProtocol,
    MissionRunner,
    check_item,
    item_depth_m,
)
from ipi_mav.autopilot.modes import (
    ARM_FORCE_MAGIC,
    MODE_SPECS,
    Decision,
    Mode,
    VehicleFacts,
    prearm_failures,
)
from ipi_mav.autopilot.params import ParamStore, tuning_error
from ipi_mav.autopilot.vehicle_state import ManualInputs, Telemetry, VehicleState
from ipi_mav.errors import ConfigError

__all__ = ["DEFAULT_RATES_HZ", "STREAM_GROUPS", "GcsConfig", "GcsCore", "build_gcs_ports"]

_M = mavlink2
Msg: TypeAlias = mavlink2.MAVLink_message

#: Default telemetry rates [Hz] in sim time (``gcs-clients.md`` section 0).
DEFAULT_RATES_HZ: dict[str, float] = {
    "HEARTBEAT": 1.0,
    "SYS_STATUS": 1.0,
    "SYSTEM_TIME": 1.0,
    "GPS_RAW_INT": 1.0,
    "EKF_STATUS_REPORT": 1.0,
    "EXTENDED_SYS_STATE": 1.0,
    "HOME_POSITION": 1.0,
    "MISSION_CURRENT": 1.0,
    "ATTITUDE": 10.0,
    "GLOBAL_POSITION_INT": 5.0,
    "LOCAL_POSITION_NED": 5.0,
    "VFR_HUD": 5.0,
    "SCALED_PRESSURE": 2.0,
    "SCALED_PRESSURE2": 2.0,
    "SERVO_OUTPUT_RAW": 2.0,
    "NAMED_VALUE_FLOAT": 2.0,
    "PID_TUNING": 5.0,
    "ATTITUDE_QUATERNION": 0.0,  # off unless asked for (MAVSDK's attitude_quaternion)
}

#: REQUEST_DATA_STREAM groups (ArduPilot's ``GCS_MAVLINK::stream_entries`` layout).
STREAM_GROUPS: dict[int, tuple[str, ...]] = {
    _M.MAV_DATA_STREAM_RAW_SENSORS: ("SCALED_PRESSURE", "SCALED_PRESSURE2"),
    _M.MAV_DATA_STREAM_EXTENDED_STATUS: ("SYS_STATUS", "GPS_RAW_INT", "MISSION_CURRENT"),
    _M.MAV_DATA_STREAM_RC_CHANNELS: ("SERVO_OUTPUT_RAW",),
    _M.MAV_DATA_STREAM_RAW_CONTROLLER: ("PID_TUNING",),
    _M.MAV_DATA_STREAM_POSITION: ("GLOBAL_POSITION_INT", "LOCAL_POSITION_NED"),
    _M.MAV_DATA_STREAM_EXTRA1: ("ATTITUDE",),
    _M.MAV_DATA_STREAM_EXTRA2: ("VFR_HUD", "NAMED_VALUE_FLOAT"),
    _M.MAV_DATA_STREAM_EXTRA3: ("SYSTEM_TIME", "EKF_STATUS_REPORT", "EXTENDED_SYS_STATE"),
}

_NAME_BY_ID: dict[int, str] = {
    _M.MAVLINK_MSG_ID_HEARTBEAT: "HEARTBEAT",
    _M.MAVLINK_MSG_ID_SYS_STATUS: "SYS_STATUS",
    _M.MAVLINK_MSG_ID_SYSTEM_TIME: "SYSTEM_TIME",
    _M.MAVLINK_MSG_ID_GPS_RAW_INT: "GPS_RAW_INT",
    _M.MAVLINK_MSG_ID_EKF_STATUS_REPORT: "EKF_STATUS_REPORT",
    _M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: "EXTENDED_SYS_STATE",
    _M.MAVLINK_MSG_ID_HOME_POSITION: "HOME_POSITION",
    _M.MAVLINK_MSG_ID_MISSION_CURRENT: "MISSION_CURRENT",
    _M.MAVLINK_MSG_ID_ATTITUDE: "ATTITUDE",
    _M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: "GLOBAL_POSITION_INT",
    _M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: "LOCAL_POSITION_NED",
    _M.MAVLINK_MSG_ID_VFR_HUD: "VFR_HUD",
    _M.MAVLINK_MSG_ID_SCALED_PRESSURE: "SCALED_PRESSURE",
    _M.MAVLINK_MSG_ID_SCALED_PRESSURE2: "SCALED_PRESSURE2",
    _M.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW: "SERVO_OUTPUT_RAW",
    _M.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT: "NAMED_VALUE_FLOAT",
    _M.MAVLINK_MSG_ID_PID_TUNING: "PID_TUNING",
    _M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: "ATTITUDE_QUATERNION",
}

_ACCEPTED: int = _M.MAV_RESULT_ACCEPTED
_DENIED: int = _M.MAV_RESULT_DENIED
_FAILED: int = _M.MAV_RESULT_FAILED
_UNSUPPORTED: int = _M.MAV_RESULT_UNSUPPORTED

_INFO: int = _M.MAV_SEVERITY_INFO
_WARNING: int = _M.MAV_SEVERITY_WARNING

_CAPABILITIES = (
    _M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | _M.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | _M.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
    | _M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | _M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | _M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
    | _M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | _M.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
    | _M.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
    | _M.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY
    | _M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
)

# SYS_STATUS sensor bits: what this vehicle has. GPS stands for the simulator's
# ground-truth position (clients test the bit: gcs-clients.md section 0).
_SENSORS = (
    _M.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | _M.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | _M.MAV_SYS_STATUS_SENSOR_3D_MAG
    | _M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | _M.MAV_SYS_STATUS_SENSOR_GPS
    | _M.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | _M.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | _M.MAV_SYS_STATUS_SENSOR_YAW_POSITION
    | _M.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
    | _M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    | _M.MAV_SYS_STATUS_AHRS
    | _M.MAV_SYS_STATUS_PREARM_CHECK
)
_GEOFENCE = _M.MAV_SYS_STATUS_GEOFENCE
_SIM_SENSORS = (
    _M.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | _M.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | _M.MAV_SYS_STATUS_SENSOR_3D_MAG
    | _M.MAV_SYS_STATUS_SENSOR_GPS
    | _M.MAV_SYS_STATUS_AHRS
)

# FTP (FILE_TRANSFER_PROTOCOL payload) opcodes and errors (MAVLink FTP spec).
_FTP_ACK = 128
_FTP_NAK = 129
_FTP_TERMINATE = 1
_FTP_RESET = 2
_FTP_ERR_UNKNOWN_COMMAND = 7
_FTP_ERR_FILE_NOT_FOUND = 10
_FTP_FILE_OPS = frozenset({3, 4, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15})

_STATUSTEXT_LEN = 50
_EARTH_RADIUS_M = 6378137.0
_UINT16_MAX = 65535
_INT16_MAX = 32767


@dataclass(frozen=True)
class GcsConfig:
    """Identity and fixed settings of the ground-station side.

    Attributes
    ----------
    system_id, component_id : int
        Our MAVLink address (ArduSub: 1, 1; MAVProxy keys on component 1).
    home_lat_deg, home_lon_deg : float
        Home (the launch point at the surface) [deg, WGS84]; default in
        Monterey Bay, home of the NPS AUV II.
    home_alt_msl_m : float
        Home altitude above MSL [m]; 0 = the surface is MSL.
    unix_epoch_s : float
        Unix time [s] of sim time 0, for SYSTEM_TIME.time_unix_usec (0 = not
        known, sent as 0 as ArduPilot does without a GPS time).
    flight_sw_version : tuple[int, int, int]
        Version reported in AUTOPILOT_VERSION (ArduSub 4.5.0, official).
    max_speed_m_s : float
        Largest DO_CHANGE_SPEED accepted [m/s].
    ack_set_mode_as_176 : bool
        Also ACK a SET_MODE message as command 176 (DO_SET_MODE), which the
        Blue Robotics ``change_flight_mode.py`` example waits for; ArduPilot
        ACKs SET_MODE with command = 11 only.
    statustext_repeat_s : float
        The same refusal text for a *streamed* setpoint is repeated at most
        this often [s, sim time].
    """

    system_id: int = 1
    component_id: int = 1
    home_lat_deg: float = 36.80
    home_lon_deg: float = -121.90
    home_alt_msl_m: float = 0.0
    unix_epoch_s: float = 0.0
    flight_sw_version: tuple[int, int, int] = (4, 5, 0)
    max_speed_m_s: float = 5.0
    ack_set_mode_as_176: bool = False
    statustext_repeat_s: float = 2.0

    def __post_init__(self) -> None:
        for name in ("system_id", "component_id"):
            v = getattr(self, name)
            if not (isinstance(v, int) and 1 <= v <= 255):
                raise ConfigError(f"GcsConfig.{name}={v!r} is invalid: must be an int 1..255")
        if not (math.isfinite(self.home_lat_deg) and -90.0 <= self.home_lat_deg <= 90.0):
            raise ConfigError(f"GcsConfig.home_lat_deg={self.home_lat_deg!r} is invalid: "
                              "must be in -90..90 deg")
        if not (math.isfinite(self.home_lon_deg) and -180.0 <= self.home_lon_deg <= 180.0):
            raise ConfigError(f"GcsConfig.home_lon_deg={self.home_lon_deg!r} is invalid: "
                              "must be in -180..180 deg")
        for name in ("home_alt_msl_m", "unix_epoch_s"):
            v = getattr(self, name)
            if not math.isfinite(v):
                raise ConfigError(f"GcsConfig.{name}={v!r} is invalid: must be finite")
        if not (math.isfinite(self.max_speed_m_s) and self.max_speed_m_s > 0.0):
            raise ConfigError(f"GcsConfig.max_speed_m_s={self.max_speed_m_s!r} is invalid: "
                              "must be finite and > 0 m/s")
        if not (math.isfinite(self.statustext_repeat_s) and self.statustext_repeat_s >= 0.0):
            raise ConfigError(f"GcsConfig.statustext_repeat_s={self.statustext_repeat_s!r} "
                              "is invalid: must be finite and >= 0 s")


@dataclass
class _Stream:
    interval_s: float | None
    next_s: float = 0.0


@dataclass
class _Command:
    """A COMMAND_LONG or COMMAND_INT, normalised."""

    command: int
    params: tuple[float, float, float, float, float, float, float]
    frame: int
    is_int: bool
    src: tuple[int, int]
    x: int = 0
    y: int = 0
    z: float = math.nan


@dataclass
class _Out:
    msgs: list[Msg] = field(default_factory=list)


class GcsCore:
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

    def __init__(self, state: VehicleState, params: ParamStore | None = None, *,
                 config: GcsConfig | None = None,
                 params_check: Callable[[Mapping[str, float]], str] | None = None) -> None:
        self.state = state
        self.params = params if params is not None else ParamStore()
        self.config = config if config is not None else GcsConfig()
        self._params_check: Callable[[Mapping[str, float]], str] = (
            params_check if params_check is not None else tuning_error)
        self.state.params = self.params.values
        self.mission = MissionProtocol(validate=self._validate_item)
        self._runner: MissionRunner | None = None
        self._streams: dict[str, _Stream] = {
            name: _Stream(1.0 / hz if hz > 0.0 else None) for name, hz in DEFAULT_RATES_HZ.items()
        }
        self._last_now_s = -math.inf
        self._last_tick_s: float | None = None
        self.commander = state.commander
        #: the commander's events not yet announced; those from ``_mark`` on are this
        #: handler's own (announced in place), the earlier ones wait for ``tick``
        self._events: list[Event] = []
        self._mark = 0
        self.commander.subscribe(self._on_event)
        self._text_last: dict[str, float] = {}
        self._text_id = 0
        self._params_error_rev = -1
        self._params_error = ""
        self._rc: dict[int, float] = {}
        self.gcs_seen: dict[tuple[int, int], float] = {}
        #: Counters for diagnostics: ignored (wrong target), unhandled (unknown type).
        self.counters: dict[str, int] = {"ignored": 0, "unhandled": 0, "handled": 0}

    # ==================================================================== public API
    def handle(self, msg: Msg, now_s: float) -> list[Msg]:
        """Process one message from a ground station at sim time ``now_s`` [s]; return replies."""
        self._clock(now_s)
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if src == (self.config.system_id, self.config.component_id):
            return []  # our own echo (e.g. a router looping back)
        kind = msg.get_type()
        if kind == "BAD_DATA" or not self._for_us(msg):
            self.counters["ignored"] += 1
            return []
        handler = self._HANDLERS.get(kind)
        if handler is None:
            self.counters["unhandled"] += 1
            return []
        self.counters["handled"] += 1
        out = _Out()
        self._mark = len(self._events)
        handler(self, msg, src, now_s, out)
        self._flush(out)
        self._mark = 0
        return out.msgs

    def tick(self, now_s: float) -> list[Msg]:
        """Periodic work at sim time ``now_s`` [s]: telemetry due, mission progress, outbox."""
        self._clock(now_s)
        out = _Out()
        dt = 0.0 if self._last_tick_s is None else max(0.0, now_s - self._last_tick_s)
        self._last_tick_s = now_s
        self._mark = 0
        self._flush(out, status=False)  # mode and arming changes made by others (failsafes)
        self._pilot_depth_rate(now_s, dt)
        self._run_mission(now_s, out)
        self._flush(out)  # status texts and failsafe latches
        mrep = self.mission.tick(now_s)
        out.msgs.extend(mrep.messages)
        for sev, text in mrep.statustexts:
            self._text(out, sev, text)
        for name, stream in self._streams.items():
            if stream.interval_s is None or now_s < stream.next_s:
                continue
            out.msgs.extend(self._build(name, now_s))
            stream.next_s += stream.interval_s
            if stream.next_s <= now_s:  # fell behind (a time jump): re-phase, don't burst
                stream.next_s = now_s + stream.interval_s
        return out.msgs

    def has_pending(self) -> bool:
        """True if the commander has announced something :meth:`tick` has not sent yet."""
        return bool(self._events)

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

    def facts(self, now_s: float) -> VehicleFacts:
        """The :class:`~ipi_mav.autopilot.modes.VehicleFacts` the mode/arming rules see now."""
        st = self.state
        tel = st.telemetry
        manual = st.manual.effective(now_s)
        if self._params_error_rev != st.params_revision:
            self._params_error = self._params_check(self.params.values)
            self._params_error_rev = st.params_revision
        return VehicleFacts(
            mode=int(st.mode), armed=st.armed,
            depth_sensor_ok=tel.valid and tel.sensor_ok and math.isfinite(tel.depth_m),
            depth_m=tel.depth_m if tel.valid else math.nan,
            sim_link_ok=tel.valid and tel.sim_link_ok,
            mission_items=len(self.mission.items()),
            failsafes=tuple(st.failsafes),
            arming_check=int(self.params.get("ARMING_CHECK")),
            max_depth_m=self.params.get("FS_DEPTH_MAX"),
            pilot_neutral=abs(manual.forward) < 0.1 and abs(manual.heave) < 0.1,
            params_error=self._params_error,
        )

    def set_rate(self, name: str, rate_hz: float | None) -> None:
        """Set the rate [Hz] of a telemetry message (None or 0 = off)."""
        if name not in self._streams:
            raise ConfigError(f"unknown telemetry message {name!r}; "
                              f"known: {', '.join(sorted(self._streams))}")
        stream = self._streams[name]
        if rate_hz is None or rate_hz <= 0.0:
            stream.interval_s = None
        else:
            stream.interval_s = 1.0 / rate_hz
            stream.next_s = min(stream.next_s, self._last_now_s + stream.interval_s)

    def rate_hz(self, name: str) -> float:
        """Current rate [Hz] of a telemetry message (0 = off)."""
        iv = self._streams[name].interval_s
        return 0.0 if iv is None else 1.0 / iv

    # ==================================================================== plumbing
    def _clock(self, now_s: float) -> None:
        if now_s < self._last_now_s:  # time went backwards: restart the schedule
            for stream in self._streams.values():
                stream.next_s = now_s
            self._last_tick_s = None
            self._text_last.clear()
        self._last_now_s = now_s

    def _for_us(self, msg: Msg) -> bool:
        sysid = getattr(msg, "target_system", None)
        if sysid is None:
            sysid = getattr(msg, "target", None) if msg.get_type() == "MANUAL_CONTROL" else None
        if sysid is not None and sysid not in (0, self.config.system_id):
            return False
        comp = getattr(msg, "target_component", None)
        return comp is None or comp in (0, self.config.component_id)

    def _text(self, out: _Out, severity: int, text: str, *, key: str | None = None,
              now_s: float | None = None) -> None:
        """Queue a STATUSTEXT (chunked if > 50 chars); ``key`` rate-limits repeats."""
        if key is not None and now_s is not None:
            last = self._text_last.get(key)
            if last is not None and now_s - last < self.config.statustext_repeat_s:
                return
            self._text_last[key] = now_s
        raw = text.encode("ascii", errors="replace")
        if len(raw) <= _STATUSTEXT_LEN:
            out.msgs.append(_M.MAVLink_statustext_message(severity, raw, 0, 0))
            return
        self._text_id = self._text_id % 65535 + 1
        chunks = [raw[i:i + _STATUSTEXT_LEN] for i in range(0, len(raw), _STATUSTEXT_LEN)]
        for seq, chunk in enumerate(chunks[:256]):
            out.msgs.append(_M.MAVLink_statustext_message(severity, chunk, self._text_id, seq))

    def _ack(self, out: _Out, cmd: int, result: int, src: tuple[int, int]) -> None:
        out.msgs.append(_M.MAVLink_command_ack_message(cmd, result, 0, 0, src[0], src[1]))

    def _on_event(self, event: Event) -> None:
        if not isinstance(event, TargetChanged):  # targets need no announcement
            self._events.append(event)

    def _flush(self, out: _Out, *, status: bool = True) -> None:
        """Announce the commander's events from ``_mark`` on (status texts only if ``status``)."""
        events = self._events
        mark = self._mark
        if len(events) <= mark:
            return
        keep = events[:mark]
        self._events = keep
        for ev in events[mark:]:
            if isinstance(ev, ModeChanged):
                self._mode_changed(ev)
                suffix = f" ({ev.reason})" if ev.reason else ""
                self._text(out, _INFO, f"Mode {ev.mode.name}{suffix}")
            elif isinstance(ev, ModeRefused | ArmRefused):
                self._text(out, _WARNING, ev.decision.reason)
            elif isinstance(ev, ArmingChanged):
                self._text(out, _INFO, ev.text)
            elif not status:
                keep.append(ev)
            elif isinstance(ev, FailsafeLatched):
                self._text(out, ev.severity, ev.text)
            elif isinstance(ev, FailsafeCleared):
                self._text(out, _INFO, ev.text)
            elif isinstance(ev, StatusText):
                self._text(out, ev.severity, ev.text)

    def _mode_changed(self, ev: ModeChanged) -> None:
        """The mission side of a mode change: AUTO starts the mission, any other mode drops it."""
        if ev.mode == Mode.AUTO:
            self._start_mission(seq=max(1, self.mission.current))
        else:
            self._runner = None

    def _validate_item(self, item: MissionItem) -> tuple[int, str]:
        return check_item(item, max_depth_m=self.params.get("FS_DEPTH_MAX"))

    def _current_depth(self) -> float:
        tel = self.state.telemetry
        return tel.depth_m if tel.valid else math.nan


    # ==================================================================== modes and arming
    def _set_mode(self, number: int, now_s: float, out: _Out, *, reason: str = "") -> Decision:
        decision = self.commander.set_mode(number, self.facts(now_s), reason=reason)
        self._flush(out)
        return decision

    def _start_mission(self, *, seq: int) -> None:
        items = self.mission.items()
        self._runner = MissionRunner(items, tolerance_m=self.params.get("WP_DEPTH_TOL"),
                                     surface_depth_m=self.commander.surface_depth_m())
        self._runner.set_current(seq)
        self.state.mission_seq = self._runner.seq
        self.state.mission_total = len(items)
        self.mission.current = self._runner.seq
        self.commander.hold_depth_target(self._current_depth())

    def _arm(self, arm: bool, force: bool, now_s: float, out: _Out) -> Decision:
        facts = self.facts(now_s)
        if arm:
            was_armed = self.state.armed
            decision = self.commander.arm(facts, force=force)
            if decision.allowed and not was_armed and self.state.mode == Mode.AUTO:
                self._start_mission(seq=max(1, self.mission.current))
        else:
            decision = self.commander.disarm(facts, force=force)
        self._flush(out)
        return decision

    # ==================================================================== depth targets
    def _set_depth_target(self, depth_m: float, now_s: float, out: _Out, *, origin: str,
                          streamed: bool = False) -> str:
        """Set the depth target if valid; return "" or the refusal reason (STATUSTEXT sent)."""
        why = self.commander.depth_refusal(depth_m)
        if why:
            text = f"{origin} refused: {why}"
            if streamed:
                self._text(out, _WARNING, text, key=origin + why.rsplit(" ", 1)[-1], now_s=now_s)
            else:
                self._text(out, _WARNING, text)
            return why
        return self.commander.set_depth_target(depth_m)

    def _pilot_depth_rate(self, now_s: float, dt: float) -> None:
        """ALT_HOLD: the pilot's heave stick moves the depth target (ArduSub PILOT_SPEED_*)."""
        st = self.state
        if not (st.armed and st.mode == Mode.ALT_HOLD and st.depth_target_m is not None):
            return
        manual = st.manual.effective(now_s)
        heave = manual.heave
        if abs(heave) < 0.05 or dt <= 0.0:
            return
        up = self.params.get("PILOT_SPEED_UP") / 100.0
        down = self.params.get("PILOT_SPEED_DN") / 100.0 or up
        rate = heave * (up if heave > 0 else down)  # m/s, + = up = shallower
        self.commander.move_depth_target(-(rate * dt))

    def _run_mission(self, now_s: float, out: _Out) -> None:
        st = self.state
        runner = self._runner
        if runner is None or st.mode != Mode.AUTO or not st.armed:
            return
        depth = self._current_depth()
        upd = runner.step(now_s, depth)
        if upd.depth_target_m is not None:
            self.commander.set_depth_target(upd.depth_target_m)  # (refused: not flown)
        if upd.speed_m_s is not None:
            self.commander.set_speed_target(min(upd.speed_m_s, self.config.max_speed_m_s))
        for seq in upd.reached:
            out.msgs.append(_M.MAVLink_mission_item_reached_message(seq))
            self._text(out, _INFO, f"Reached waypoint #{seq}")
        for sev, text in upd.statustexts:
            self._text(out, sev, text)
        if upd.current_changed:
            st.mission_seq = runner.seq
            self.mission.current = min(runner.seq, max(0, runner.total - 1))
            out.msgs.append(self._mission_current())

    def _mission_current(self) -> Msg:
        st = self.state
        total = len(self.mission.items())
        runner = self._runner
        if total == 0:
            state = _M.MISSION_STATE_NO_MISSION
        elif runner is None:
            state = _M.MISSION_STATE_NOT_STARTED
        elif runner.complete:
            state = _M.MISSION_STATE_COMPLETE
        elif st.mode == Mode.AUTO and st.armed:
            state = _M.MISSION_STATE_ACTIVE
        else:
            state = _M.MISSION_STATE_PAUSED
        seq = min(self.mission.current, max(0, total - 1))
        return _M.MAVLink_mission_current_message(seq, total, state,
                                                  int(st.mode == Mode.AUTO))

    # ==================================================================== message handlers
    def _on_heartbeat(self, msg: Msg, src: tuple[int, int], now_s: float, out: _Out) -> None:
        if msg.type == _M.MAV_TYPE_GCS:
            self.state.gcs_heartbeat_s[src[0]] = now_s
            self.gcs_seen[src] = now_s

    def _on_set_mode(self, msg: Msg, src: tuple[int, int], now_s: float, out: _Out) -> None:
        if not int(msg.base_mode) & _M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            self._text(out, _WARNING, "SET_MODE without CUSTOM_MODE_ENABLED: not supported")
            result = _DENIED
        else:
            result = self._set_mode(int(msg.custom_mode), now_s, out).result
        # ArduPilot ACKs SET_MODE with command = the message id (11).
        self._ack(out, _M.MAVLINK_MSG_ID_SET_MODE, result, src)
        if self.config.ack_set_mode_as_176:
            self._ack(out, _M.MAV_CMD_DO_SET_MODE, result, src)

    def _on_command(self, msg: Msg, src: tuple[int, int], now_s: float, out: _Out) -> None:
        is_int = msg.get_type() == "COMMAND_INT"
        p = (float(msg.param1), float(msg.param2), float(msg.param3), float(msg.param4),
             float(msg.x) if is_int else float(msg.param5),
             float(msg.y) if is_int else float(msg.param6),
             float(msg.z) if is_int else float(msg.param7))
        cmd = _Command(command=int(msg.command), params=p,
                       frame=int(msg.frame) if is_int else _M.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                       is_int=is_int, src=src,
                       x=int(msg.x) if is_int else 0, y=int(msg.y) if is_int else 0,
                       z=float(msg.z) if is_int else float(msg.param7))
        handler = self._COMMANDS.get(cmd.command)
        result = _UNSUPPORTED if handler is None else handler(self, cmd, now_s, out)
        self._ack(out, cmd.command, result, src)

    def _on_param(self, msg: Msg, src: tuple[int, int], now_s: float, out: _Out) -> None:
        reply = self.params.handle(msg)
        out.msgs.extend(reply.messages)
        for sev, text in reply.statustexts:
            self._text(out, sev, text)
        if reply.changed:
            self.state.params_revision += 1
            if "FS_PILOT_TIMEOUT" in reply.changed:
                self.state.manual = replace(self.state.manual,
                                            stale_after_s=self.params.get("FS_PILOT_TIMEOUT"))

    def _on_mission(self, msg: Msg, src: tuple[int, int], now_s: float, out: _Out) -> None:
        kind = msg.get_type()
        if kind in ("MISSION_ITEM_INT", "MISSION_ITEM") and int(msg.current) in (2, 3):
            self._guided_item(msg, src, now_s, out)
            return
        reply = self.mission.handle(msg, now_s)
        out.msgs.extend(reply.messages)
        for sev, text in reply.statustexts:
            self._text(out, sev, text)
        if reply.mission_changed:
            self.state.mission_total = len(self.mission.items())
            if self.state.mode == Mode.AUTO:
                if len(self.mission.items()) >= 2:
                    self._start_mission(seq=1)
                else:
                    self._runner = None
                    self._set_mode(int(Mode.ALT_HOLD), now_s, out, reason="mission cleared")
        if reply.set_current is not None:
            self._set_current(reply.set_current, now_s, out)

    def _set_current(self, seq: int, now_s: float, out: _Out) -> None:
        self.mission.current = seq
        if self._runner is not None:
            self._runner.set_current(seq)
            self.state.mission_seq = self._runner.seq
            self.mission.current = self._runner.seq
        out.msgs.append(self._mission_current())
        del now_s

    def _guided_item(self, msg: Msg, src: tuple[int, int], now_s: float, out: _Out) -> None:
        """MISSION_ITEM(_INT) current=2 (guided goto) or current=3 (change altitude)."""
        mtype = int(getattr(msg, "mission_type", 0))
        current = int(msg.current)
        mode = self.state.mode
        if current == 2 and mode != Mode.GUIDED:
            self._text(out, _WARNING, f"Guided target refused: mode {mode.name} is not GUIDED")
            result = _M.MAV_MISSION_ERROR
        elif current == 3 and not MODE_SPECS[mode].accepts_setpoints:
            self._text(out, _WARNING, f"Change altitude refused in {mode.name}")
            result = _M.MAV_MISSION_ERROR
        else:
            depth = item_depth_m(int(msg.frame), float(msg.z))
            if depth is None:
                self._text(out, _WARNING, f"Guided target refused: frame {msg.frame} has no depth")
                result = _M.MAV_MISSION_UNSUPPORTED_FRAME
            elif self._set_depth_target(depth, now_s, out, origin="Guided"):
                result = _M.MAV_MISSION_INVALID_PARAM7
            else:
                result = _M.MAV_MISSION_ACCEPTED
        out.msgs.append(_M.MAVLink_mission_ack_message(src[0], src[1], result, mtype))

    def _on_target_global(self, msg: Msg, src: tuple[int, int], now_s: float,
                          out: _Out) -> None:
        mode = self.state.mode
        if not MODE_SPECS[mode].accepts_setpoints:
            self._text(out, _WARNING, f"Position target ignored in {mode.name} "
                       "(use ALT_HOLD or GUIDED)", key="sptg-mode", now_s=now_s)
            return
        mask = int(msg.type_mask)
        frame = int(msg.coordinate_frame)
        if frame in (_M.MAV_FRAME_GLOBAL_TERRAIN_ALT, _M.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT):
            self._text(out, _WARNING, "Position target refused: terrain frames need an "
                       "altimeter", key="sptg-frame", now_s=now_s)
            return
        if not mask & _M.POSITION_TARGET_TYPEMASK_Z_IGNORE:
            self._set_depth_target(-float(msg.alt), now_s, out, origin="Target",
                                   streamed=True)
        self._yaw_from_mask(mask, float(msg.yaw))

    def _on_target_local(self, msg: Msg, src: tuple[int, int], now_s: float,
                         out: _Out) -> None:
        mode = self.state.mode
        if mode != Mode.GUIDED:
            self._text(out, _WARNING, f"Local position target ignored in {mode.name} "
                       "(use GUIDED)", key="sptl-mode", now_s=now_s)
            return
        mask = int(msg.type_mask)
        frame = int(msg.coordinate_frame)
        z = float(msg.z)
        if not mask & _M.POSITION_TARGET_TYPEMASK_Z_IGNORE:
            if frame == _M.MAV_FRAME_LOCAL_NED:
                depth = z
            elif frame in (_M.MAV_FRAME_LOCAL_OFFSET_NED, _M.MAV_FRAME_BODY_NED,
                           _M.MAV_FRAME_BODY_OFFSET_NED, _M.MAV_FRAME_BODY_FRD):
                depth = self._current_depth() + z
            else:
                self._text(out, _WARNING, f"Local position target refused: frame {frame} "
                           "not supported", key="sptl-frame", now_s=now_s)
                return
            self._set_depth_target(depth, now_s, out, origin="Local target", streamed=True)
        self._yaw_from_mask(mask, float(msg.yaw))

    def _yaw_from_mask(self, mask: int, yaw_rad: float) -> None:
        if not mask & _M.POSITION_TARGET_TYPEMASK_YAW_IGNORE and math.isfinite(yaw_rad):
            self.commander.set_heading_target(_wrap_2pi(yaw_rad))

    def _on_attitude_target(self, msg: Msg, src: tuple[int, int], now_s: float,
                            out: _Out) -> None:
        """SET_ATTITUDE_TARGET: only the heading is used (planes, no roll/pitch thrusters)."""
        if int(msg.type_mask) & _M.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE:
            return
        w, x, y, z = (float(v) for v in msg.q)
        if not all(math.isfinite(v) for v in (w, x, y, z)) or (w * w + x * x + y * y + z * z) < 0.5:
            return
        yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
        self.commander.set_heading_target(_wrap_2pi(yaw))

    def _on_manual_control(self, msg: Msg, src: tuple[int, int], now_s: float,
                           out: _Out) -> None:
        def axis(v: int, scale: float = 1000.0) -> float:
            return 0.0 if int(v) == _INT16_MAX else _clip1(float(v) / scale)

        ext = int(getattr(msg, "enabled_extensions", 0) or 0)
        pitch = axis(msg.s) if ext & 1 else 0.0
        roll = axis(msg.t) if ext & 2 else 0.0
        z = int(msg.z)
        heave = 0.0 if z == _INT16_MAX else _clip1((float(z) - 500.0) / 500.0)
        # ArduSub (GCS_Mavlink.cpp): pilot input from the ground station counts as its
        # heartbeat for the GCS failsafe (which watches SYSID_MYGCS only).
        self.state.gcs_heartbeat_s[src[0]] = now_s
        self.state.manual = ManualInputs(
            pitch=pitch, roll=roll, heave=heave, yaw=axis(msg.r), forward=axis(msg.x),
            lateral=axis(msg.y), buttons=int(msg.buttons), time_s=now_s,
            source="manual_control", stale_after_s=self.params.get("FS_PILOT_TIMEOUT"))

    def _on_rc_override(self, msg: Msg, src: tuple[int, int], now_s: float, out: _Out) -> None:
        if src[0] != int(self.params.get("SYSID_MYGCS")):
            self._text(out, _WARNING, f"RC override from sys {src[0]} ignored: not SYSID_MYGCS",
                       key="rc-sysid", now_s=now_s)
            return
        self.state.gcs_heartbeat_s[src[0]] = now_s  # a heartbeat, as in ArduSub
        for ch in range(1, 19):
            raw = int(getattr(msg, f"chan{ch}_raw"))
            release = raw == 0 if ch <= 8 else raw in (0, _UINT16_MAX - 1)
            if raw == _UINT16_MAX and ch <= 8:
                continue  # ignore this channel, keep its value
            if ch > 8 and raw == _UINT16_MAX:
                continue
            if release:
                self._rc.pop(ch, None)
            else:
                self._rc[ch] = _clip1((raw - 1500.0) / 400.0)
        rc = self._rc
        self.state.manual = ManualInputs(
            pitch=rc.get(1, 0.0), roll=rc.get(2, 0.0), heave=rc.get(3, 0.0),
            yaw=rc.get(4, 0.0), forward=rc.get(5, 0.0), lateral=rc.get(6, 0.0),
            time_s=now_s if rc else -math.inf, source="rc_override" if rc else "none",
            stale_after_s=self.params.get("FS_PILOT_TIMEOUT"))

    def _on_ftp(self, msg: Msg, src: tuple[int, int], now_s: float, out: _Out) -> None:
        """MAVLink FTP: NAK everything file-related so MAVProxy falls back to PARAM_* at once."""
        payload = list(msg.payload)
        if len(payload) < 12:
            return
        seq = payload[0] | (payload[1] << 8)
        session, opcode = payload[2], payload[3]
        if opcode in (_FTP_TERMINATE, _FTP_RESET):
            reply_op, data = _FTP_ACK, []
        elif opcode in _FTP_FILE_OPS:
            reply_op, data = _FTP_NAK, [_FTP_ERR_FILE_NOT_FOUND]
        else:
            reply_op, data = _FTP_NAK, [_FTP_ERR_UNKNOWN_COMMAND]
        rseq = (seq + 1) & 0xFFFF
        body = [rseq & 0xFF, rseq >> 8, session, reply_op, len(data), opcode, 0, 0,
                0, 0, 0, 0, *data]
        body.extend([0] * (251 - len(body)))
        out.msgs.append(_M.MAVLink_file_transfer_protocol_message(0, src[0], src[1], body))

    def _on_timesync(self, msg: Msg, src: tuple[int, int], now_s: float, out: _Out) -> None:
        if int(msg.tc1) != 0:
            return  # a reply to someone else's request
        tc1 = max(1, int(now_s * 1e9))
        out.msgs.append(_M.MAVLink_timesync_message(tc1, int(msg.ts1)))

    def _on_data_stream(self, msg: Msg, src: tuple[int, int], now_s: float, out: _Out) -> None:
        stream_id = int(msg.req_stream_id)
        rate = float(msg.req_message_rate) if int(msg.start_stop) else 0.0
        groups = (STREAM_GROUPS.values() if stream_id == _M.MAV_DATA_STREAM_ALL
                  else [STREAM_GROUPS.get(stream_id, ())])
        for names in groups:
            for name in names:
                self.set_rate(name, rate)

    def _on_ping(self, msg: Msg, src: tuple[int, int], now_s: float, out: _Out) -> None:
        if int(msg.target_system) == 0:  # a request (replies are targeted at the requester)
            out.msgs.append(_M.MAVLink_ping_message(int(msg.time_usec), int(msg.seq),
                                                    src[0], src[1]))

    _HANDLERS: ClassVar[dict[str, Callable[[GcsCore, Msg, tuple[int, int], float, _Out], None]]] = {
        "HEARTBEAT": _on_heartbeat,
        "SET_MODE": _on_set_mode,
        "COMMAND_LONG": _on_command,
        "COMMAND_INT": _on_command,
        "PARAM_REQUEST_LIST": _on_param,
        "PARAM_REQUEST_READ": _on_param,
        "PARAM_SET": _on_param,
        "MISSION_COUNT": _on_mission,
        "MISSION_ITEM": _on_mission,
        "MISSION_ITEM_INT": _on_mission,
        "MISSION_REQUEST_LIST": _on_mission,
        "MISSION_REQUEST": _on_mission,
        "MISSION_REQUEST_INT": _on_mission,
        "MISSION_CLEAR_ALL": _on_mission,
        "MISSION_SET_CURRENT": _on_mission,
        "MISSION_ACK": _on_mission,
        "SET_POSITION_TARGET_GLOBAL_INT": _on_target_global,
        "SET_POSITION_TARGET_LOCAL_NED": _on_target_local,
        "SET_ATTITUDE_TARGET": _on_attitude_target,
        "MANUAL_CONTROL": _on_manual_control,
        "RC_CHANNELS_OVERRIDE": _on_rc_override,
        "FILE_TRANSFER_PROTOCOL": _on_ftp,
        "TIMESYNC": _on_timesync,
        "REQUEST_DATA_STREAM": _on_data_stream,
        "PING": _on_ping,
    }

    # ==================================================================== commands
    def _cmd_set_mode(self, c: _Command, now_s: float, out: _Out) -> int:
        base, custom = c.params[0], c.params[1]
        if not (math.isfinite(base) and int(base) & _M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED):
            self._text(out, _WARNING, "DO_SET_MODE needs param1 CUSTOM_MODE_ENABLED (1)")
            return _DENIED
        if not math.isfinite(custom):
            self._text(out, _WARNING, "DO_SET_MODE: mode number not finite")
            return _DENIED
        return self._set_mode_value(custom, now_s, out)

    def _set_mode_value(self, number: float, now_s: float, out: _Out) -> int:
        if number != int(number):
            self._text(out, _WARNING, f"Unknown mode {number!r}")
            return _DENIED
        return self._set_mode(int(number), now_s, out).result

    def _cmd_arm(self, c: _Command, now_s: float, out: _Out) -> int:
        p1, p2 = c.params[0], c.params[1]
        if p1 not in (0.0, 1.0):
            self._text(out, _WARNING, f"ARM_DISARM: param1 must be 0 or 1, got {p1!r}")
            return _DENIED
        force = math.isfinite(p2) and int(p2) in ARM_FORCE_MAGIC
        return self._arm(p1 == 1.0, force, now_s, out).result

    def _cmd_request_message(self, c: _Command, now_s: float, out: _Out) -> int:
        msg_id = c.params[0]
        if not math.isfinite(msg_id):
            return _DENIED
        built = self._build_by_id(int(msg_id), now_s)
        if built is None:
            self._text(out, _WARNING, f"REQUEST_MESSAGE: message {int(msg_id)} not available")
            return _FAILED
        out.msgs.extend(built)
        return _ACCEPTED

    def _cmd_capabilities(self, c: _Command, now_s: float, out: _Out) -> int:
        out.msgs.append(self._autopilot_version())
        return _ACCEPTED

    def _cmd_home(self, c: _Command, now_s: float, out: _Out) -> int:
        out.msgs.append(self._home_position(now_s))
        return _ACCEPTED

    def _cmd_message_interval(self, c: _Command, now_s: float, out: _Out) -> int:
        msg_id, interval_us = c.params[0], c.params[1]
        if not (math.isfinite(msg_id) and math.isfinite(interval_us)):
            return _DENIED
        name = _NAME_BY_ID.get(int(msg_id))
        if name is None:
            self._text(out, _WARNING, f"SET_MESSAGE_INTERVAL: message {int(msg_id)} not "
                       "streamed by this vehicle", key=f"smi{int(msg_id)}", now_s=now_s)
            return _FAILED
        if interval_us < 0:
            if name == "HEARTBEAT":
                self._text(out, _WARNING, "HEARTBEAT cannot be disabled")
                return _DENIED
            self.set_rate(name, None)
        elif interval_us == 0:
            hz = DEFAULT_RATES_HZ[name]
            self.set_rate(name, hz)
        else:
            self.set_rate(name, 1e6 / interval_us)
        return _ACCEPTED

    def _cmd_get_message_interval(self, c: _Command, now_s: float, out: _Out) -> int:
        msg_id = c.params[0]
        if not math.isfinite(msg_id):
            return _DENIED
        name = _NAME_BY_ID.get(int(msg_id))
        if name is None:
            interval = 0
        else:
            iv = self._streams[name].interval_s
            interval = -1 if iv is None else round(iv * 1e6)
        out.msgs.append(_M.MAVLink_message_interval_message(int(msg_id), interval))
        return _ACCEPTED

    def _cmd_reposition(self, c: _Command, now_s: float, out: _Out) -> int:
        flags = c.params[1]
        change_mode = math.isfinite(flags) and int(flags) & _M.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE
        if self.state.mode != Mode.GUIDED and not change_mode:
            self._text(out, _WARNING, f"DO_REPOSITION refused: mode {self.state.mode.name} "
                       "is not GUIDED (set the CHANGE_MODE flag)")
            return _DENIED
        depth: float | None = None
        if not math.isnan(c.z):
            depth = item_depth_m(c.frame, c.z)
            if depth is None:
                self._text(out, _WARNING, f"DO_REPOSITION refused: frame {c.frame} has no depth")
                return _DENIED
            why = self.commander.depth_refusal(depth)
            if why:
                self._text(out, _WARNING, f"Reposition refused: {why}")
                return _DENIED
        if self.state.mode != Mode.GUIDED:
            decision = self._set_mode(int(Mode.GUIDED), now_s, out)
            if not decision.allowed:
                return decision.result
        if depth is not None:
            self.commander.set_depth_target(depth)
        yaw = c.params[3]
        if math.isfinite(yaw):
            self.commander.set_heading_target(_wrap_2pi(math.radians(yaw)))
        return _ACCEPTED

    def _cmd_change_altitude(self, c: _Command, now_s: float, out: _Out) -> int:
        alt, frame = c.params[0], c.params[1]
        mode = self.state.mode
        if not MODE_SPECS[mode].accepts_setpoints:
            self._text(out, _WARNING, f"DO_CHANGE_ALTITUDE refused in {mode.name} "
                       "(use ALT_HOLD or GUIDED)")
            return _DENIED
        frame_i = int(frame) if math.isfinite(frame) else _M.MAV_FRAME_GLOBAL_RELATIVE_ALT
        depth = item_depth_m(frame_i, alt)
        if depth is None:
            self._text(out, _WARNING, f"DO_CHANGE_ALTITUDE refused: frame {frame_i} has no depth")
            return _DENIED
        if self._set_depth_target(depth, now_s, out, origin="Changealt"):
            return _DENIED
        return _ACCEPTED

    def _cmd_condition_yaw(self, c: _Command, now_s: float, out: _Out) -> int:
        angle, direction, relative = c.params[0], c.params[2], c.params[3]
        if not (math.isfinite(angle) and 0.0 <= angle <= 360.0):
            self._text(out, _WARNING, f"CONDITION_YAW: angle {angle!r} outside 0..360 deg")
            return _DENIED
        if math.isfinite(relative) and relative == 1.0:
            sign = -1.0 if math.isfinite(direction) and direction < 0 else 1.0
            base = self.state.telemetry.yaw_rad
            self.commander.set_heading_target(_wrap_2pi(base + sign * math.radians(angle)))
        else:
            self.commander.set_heading_target(_wrap_2pi(math.radians(angle)))
        return _ACCEPTED

    def _cmd_change_speed(self, c: _Command, now_s: float, out: _Out) -> int:
        speed = c.params[1]
        if not (math.isfinite(speed) and 0.0 <= speed <= self.config.max_speed_m_s):
            self._text(out, _WARNING, f"DO_CHANGE_SPEED: {speed!r} m/s outside "
                       f"0..{self.config.max_speed_m_s:g}")
            return _DENIED
        self.commander.set_speed_target(speed)
        return _ACCEPTED

    def _cmd_mission_start(self, c: _Command, now_s: float, out: _Out) -> int:
        first = c.params[0]
        seq = int(first) if math.isfinite(first) and first >= 1 else 1
        if seq >= len(self.mission.items()):
            seq = 1
        self.mission.current = seq
        result = self._set_mode(int(Mode.AUTO), now_s, out).result
        if result == _ACCEPTED:
            self._start_mission(seq=seq)
        return result

    def _cmd_set_mission_current(self, c: _Command, now_s: float, out: _Out) -> int:
        seq = c.params[0]
        n = len(self.mission.items())
        if not (math.isfinite(seq) and 0 <= seq < n):
            self._text(out, _WARNING, f"Set mission current {seq!r}: no such item (0..{n - 1})")
            return _DENIED
        self._set_current(int(seq), now_s, out)
        return _ACCEPTED

    def _cmd_loiter_unlim(self, c: _Command, now_s: float, out: _Out) -> int:
        return self._set_mode(int(Mode.POSHOLD), now_s, out).result

    def _cmd_land(self, c: _Command, now_s: float, out: _Out) -> int:
        return self._set_mode(int(Mode.SURFACE), now_s, out).result

    def _cmd_storage(self, c: _Command, now_s: float, out: _Out) -> int:
        action = c.params[0]
        if action == 1.0:  # write parameters
            if self.params.path is None:
                self._text(out, _WARNING, "Parameters not persisted: no parameter file")
                return _FAILED
            try:
                self.params.save()
            except ConfigError as exc:
                self._text(out, _WARNING, str(exc))
                return _FAILED
            return _ACCEPTED
        if action == 0.0:  # read: values are always current
            return _ACCEPTED
        return _UNSUPPORTED

    _COMMANDS: ClassVar[dict[int, Callable[[GcsCore, _Command, float, _Out], int]]] = {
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
    }

    # ==================================================================== telemetry builders
    def _build_by_id(self, msg_id: int, now_s: float) -> list[Msg] | None:
        if msg_id == _M.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return [self._autopilot_version()]
        name = _NAME_BY_ID.get(msg_id)
        if name is None:
            return None
        return self._build(name, now_s, forced=True)

    def _build(self, name: str, now_s: float, *, forced: bool = False) -> list[Msg]:
        tel = self.state.telemetry
        boot_ms = int(now_s * 1000.0) & 0xFFFFFFFF
        if name == "HEARTBEAT":
            return [self.heartbeat()]
        if name == "SYS_STATUS":
            return [self._sys_status(now_s)]
        if name == "SYSTEM_TIME":
            unix_us = (int((self.config.unix_epoch_s + now_s) * 1e6)
                       if self.config.unix_epoch_s > 0.0 else 0)
            return [_M.MAVLink_system_time_message(unix_us, boot_ms)]
        if name == "HOME_POSITION":
            return [self._home_position(now_s)]
        if name == "EXTENDED_SYS_STATE":
            landed = (_M.MAV_LANDED_STATE_IN_AIR if self.state.armed
                      else _M.MAV_LANDED_STATE_ON_GROUND)
            return [_M.MAVLink_extended_sys_state_message(0, landed)]
        if name == "MISSION_CURRENT":
            return [self._mission_current()]
        if not tel.valid and not forced:
            return []
        lat, lon = self._latlon(tel)
        depth = tel.depth_m if math.isfinite(tel.depth_m) else 0.0
        alt_msl = self.config.home_alt_msl_m - depth
        heading_cdeg = round(math.degrees(_wrap_2pi(tel.yaw_rad)) * 100.0) % 36000
        if name == "ATTITUDE_QUATERNION":
            w, x, y, z = _euler_to_quat(tel.roll_rad, tel.pitch_rad, tel.yaw_rad)
            return [_M.MAVLink_attitude_quaternion_message(
                boot_ms, w, x, y, z, tel.p_rad_s, tel.q_rad_s, tel.r_rad_s, [0.0] * 4)]
        if name == "ATTITUDE":
            return [_M.MAVLink_attitude_message(boot_ms, tel.roll_rad, tel.pitch_rad,
                                                _wrap_pi(tel.yaw_rad), tel.p_rad_s,
                                                tel.q_rad_s, tel.r_rad_s)]
        if name == "GLOBAL_POSITION_INT":
            return [_M.MAVLink_global_position_int_message(
                boot_ms, lat, lon, _i32(alt_msl * 1000.0), _i32(-depth * 1000.0),
                _i16(tel.vn_m_s * 100.0), _i16(tel.ve_m_s * 100.0), _i16(tel.vd_m_s * 100.0),
                heading_cdeg)]
        if name == "LOCAL_POSITION_NED":
            return [_M.MAVLink_local_position_ned_message(
                boot_ms, _fin(tel.north_m), _fin(tel.east_m), depth,
                tel.vn_m_s, tel.ve_m_s, tel.vd_m_s)]
        if name == "VFR_HUD":
            ground = math.hypot(tel.vn_m_s, tel.ve_m_s)
            throttle = max(0, min(100, round(abs(tel.propeller) * 100.0)))
            return [_M.MAVLink_vfr_hud_message(tel.surge_m_s, ground, heading_cdeg // 100,
                                               throttle, alt_msl, -tel.vd_m_s)]
        if name == "SCALED_PRESSURE":
            # Baro 0 on ArduSub is the enclosure's internal pressure sensor.
            return [_M.MAVLink_scaled_pressure_message(boot_ms, 1013.25, 0.0, 2500, 0)]
        if name == "SCALED_PRESSURE2":
            press_hpa = tel.pressure_abs_pa / 100.0 if math.isfinite(tel.pressure_abs_pa) else 0.0
            temp = round(tel.temperature_c * 100.0) if math.isfinite(tel.temperature_c) else 0
            return [_M.MAVLink_scaled_pressure2_message(boot_ms, press_hpa, 0.0, _i16(temp), 0)]
        if name == "SERVO_OUTPUT_RAW":
            pwm = [1500] * 16
            for i, u in enumerate(tel.controls[:16]):
                if math.isfinite(u):
                    pwm[i] = max(1000, min(2000, round(1500.0 + 500.0 * u)))
            return [_M.MAVLink_servo_output_raw_message(
                int(now_s * 1e6) & 0xFFFFFFFF, 0, *pwm)]
        if name == "GPS_RAW_INT":
            speed = math.hypot(tel.vn_m_s, tel.ve_m_s)
            cog = (round(math.degrees(math.atan2(tel.ve_m_s, tel.vn_m_s)) * 100.0) % 36000
                   if speed > 0.05 else _UINT16_MAX)
            return [_M.MAVLink_gps_raw_int_message(
                int(now_s * 1e6), _M.GPS_FIX_TYPE_3D_FIX, lat, lon, _i32(alt_msl * 1000.0),
                100, 100, max(0, min(_UINT16_MAX - 1, round(speed * 100.0))), cog, 12)]
        if name == "EKF_STATUS_REPORT":
            flags = (_M.EKF_ATTITUDE | _M.EKF_VELOCITY_HORIZ | _M.EKF_VELOCITY_VERT
                     | _M.EKF_POS_HORIZ_REL | _M.EKF_POS_HORIZ_ABS | _M.EKF_POS_VERT_ABS
                     | _M.EKF_PRED_POS_HORIZ_REL | _M.EKF_PRED_POS_HORIZ_ABS)
            return [_M.MAVLink_ekf_status_report_message(flags, 0.01, 0.01, 0.01, 0.01, 0.0)]
        if name == "NAMED_VALUE_FLOAT":
            values = (("DEP_SP", tel.setpoint_m), ("DEP_Y", tel.measurement_m),
                      ("DEP_FFI", tel.ff_i), ("DEP_FBP", tel.fb_p), ("DEP_FBI", tel.fb_i),
                      ("DEP_U", tel.output))
            return [_M.MAVLink_named_value_float_message(boot_ms, n.encode(), _fin(v))
                    for n, v in values]
        if name == "PID_TUNING":
            if not int(self.params.get("GCS_PID_MASK")) & 8 and not forced:
                return []
            return [_M.MAVLink_pid_tuning_message(
                _M.PID_TUNING_ACCZ, _fin(tel.setpoint_m), _fin(tel.measurement_m),
                _fin(tel.ff_i), _fin(tel.fb_p), _fin(tel.fb_i), 0.0, 0.0, 0.0)]
        return []

    def _sys_status(self, now_s: float) -> Msg:
        tel = self.state.telemetry
        present = _SENSORS | _GEOFENCE
        health = _GEOFENCE | _SENSORS
        if not (tel.valid and tel.sim_link_ok):
            health &= ~_SIM_SENSORS
        if not (tel.valid and tel.sensor_ok and math.isfinite(tel.depth_m)):
            health &= ~_M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
            health &= ~_M.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
        if prearm_failures(self.facts(now_s)):
            health &= ~_M.MAV_SYS_STATUS_PREARM_CHECK
        return _M.MAVLink_sys_status_message(
            present, present, health, 0, 16000, -1, -1, 0, 0, 0, 0, 0, 0)

    def _home_position(self, now_s: float) -> Msg:
        cfg = self.config
        return _M.MAVLink_home_position_message(
            _i32(cfg.home_lat_deg * 1e7), _i32(cfg.home_lon_deg * 1e7),
            _i32(cfg.home_alt_msl_m * 1000.0), 0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0],
            0.0, 0.0, 0.0, int(now_s * 1e6))

    def _autopilot_version(self) -> Msg:
        major, minor, patch = self.config.flight_sw_version
        version = (major << 24) | (minor << 16) | (patch << 8) | _M.FIRMWARE_VERSION_TYPE_OFFICIAL
        return _M.MAVLink_autopilot_version_message(
            _CAPABILITIES, version, 0, 0, 0, list(b"ipimav01"), [0] * 8, [0] * 8, 0, 0, 0,
            [0] * 18)

    def _latlon(self, tel: Telemetry) -> tuple[int, int]:
        north = _fin(tel.north_m)
        east = _fin(tel.east_m)
        lat0 = self.config.home_lat_deg
        lat = lat0 + math.degrees(north / _EARTH_RADIUS_M)
        lon = self.config.home_lon_deg + math.degrees(
            east / (_EARTH_RADIUS_M * max(1e-6, math.cos(math.radians(lat0)))))
        return _i32(lat * 1e7), _i32(lon * 1e7)


# ======================================================================== helpers
def _euler_to_quat(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """ZYX Euler angles [rad] -> unit quaternion (w, x, y, z) (Fossen 2021, eq. 2.46 inverse)."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy)


def _clip1(v: float) -> float:
    return max(-1.0, min(1.0, v)) if math.isfinite(v) else 0.0


def _fin(v: float) -> float:
    return v if math.isfinite(v) else 0.0


def _i32(v: float) -> int:
    return max(-2**31, min(2**31 - 1, round(v))) if math.isfinite(v) else 0


def _i16(v: float) -> int:
    return max(-32768, min(32767, round(v))) if math.isfinite(v) else 0


def _wrap_pi(a: float) -> float:
    return math.atan2(math.sin(a), math.cos(a)) if math.isfinite(a) else 0.0


def _wrap_2pi(a: float) -> float:
    return a % (2.0 * math.pi) if math.isfinite(a) else 0.0


def build_gcs_ports(endpoints: list[str], *, core: object, **kwargs: object) -> list[object]:
    """The autopilot process's ground-station ports (see :func:`ipi_mav.gcs.port.build_gcs_ports`).

    Lives here because ``ipi-mav autopilot --gcs`` looks it up in this module;
    the socket-owning implementation is imported only when called.
    """
    from ipi_mav.gcs.port import build_gcs_ports as _build

    return list(_build(endpoints, core=core, **kwargs))  # type: ignore[arg-type]
