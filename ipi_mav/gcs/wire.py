"""The ground-station side's fixed vocabulary: rates, stream groups, identity, wire helpers.

Constants of the ArduSub profile (``gcs-clients.md`` section 0), :class:`GcsConfig`
(identity and fixed settings), the normalised command and output holders the
handlers share, and the numeric helpers that encode values for the wire.
"""

from __future__ import annotations

import math
from collections.abc import Hashable, Iterable
from dataclasses import dataclass, field
from typing import TypeAlias

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from ipi_mav.errors import ConfigError

_M = mavlink2
Msg: TypeAlias = mavlink2.MAVLink_message
#: Where a direct answer goes: the link and address a request came from. Opaque to the core
#: (the port passes ``(link index, sender address)``); None is every link (a broadcast).
ReplyTo: TypeAlias = Hashable
#: One outgoing message and where it goes (None: every link and every peer).
Routed: TypeAlias = tuple[Msg, Hashable | None]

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

NAME_BY_ID: dict[int, str] = {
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

ACCEPTED: int = _M.MAV_RESULT_ACCEPTED
DENIED: int = _M.MAV_RESULT_DENIED
FAILED: int = _M.MAV_RESULT_FAILED
UNSUPPORTED: int = _M.MAV_RESULT_UNSUPPORTED

INFO: int = _M.MAV_SEVERITY_INFO
WARNING: int = _M.MAV_SEVERITY_WARNING

CAPABILITIES = (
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
SENSORS = (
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
GEOFENCE = _M.MAV_SYS_STATUS_GEOFENCE
SIM_SENSORS = (
    _M.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | _M.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | _M.MAV_SYS_STATUS_SENSOR_3D_MAG
    | _M.MAV_SYS_STATUS_SENSOR_GPS
    | _M.MAV_SYS_STATUS_AHRS
)

# FTP (FILE_TRANSFER_PROTOCOL payload) opcodes and errors (MAVLink FTP spec).
FTP_ACK = 128
FTP_NAK = 129
FTP_TERMINATE = 1
FTP_RESET = 2
FTP_ERR_UNKNOWN_COMMAND = 7
FTP_ERR_FILE_NOT_FOUND = 10
FTP_FILE_OPS = frozenset({3, 4, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15})

STATUSTEXT_LEN = 50
EARTH_RADIUS_M = 6378137.0
UINT16_MAX = 65535
INT16_MAX = 32767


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
class Stream:
    interval_s: float | None
    next_s: float = 0.0


@dataclass
class Command:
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
class Out:
    """What one handler call or tick produces, in order.

    ``msgs[i]`` goes to every link unless ``to[i]`` names the link and address it answers
    (a direct answer: ArduPilot sends it on the requesting channel only, see
    docs/ground-station.md, "Where answers go"). ``asker`` is where the message being
    handled came from (None: unknown, every answer is then a broadcast, as for a core
    driven without a port).
    """

    msgs: list[Msg] = field(default_factory=list)
    to: dict[int, ReplyTo] = field(default_factory=dict)
    asker: ReplyTo | None = None

    def reply(self, *msgs: Msg) -> None:
        """Append direct answers to the asker (on its link only)."""
        self.send_to(self.asker, msgs)

    def send_to(self, dest: ReplyTo | None, msgs: Iterable[Msg]) -> None:
        """Append messages for ``dest`` (None: every link)."""
        for m in msgs:
            if dest is not None:
                self.to[len(self.msgs)] = dest
            self.msgs.append(m)

    def routed(self) -> list[Routed]:
        """Each message with where it goes (None: every link)."""
        to = self.to
        return [(m, to.get(i)) for i, m in enumerate(self.msgs)]


# ======================================================================== helpers
def euler_to_quat(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """ZYX Euler angles [rad] -> unit quaternion (w, x, y, z) (Fossen 2021, eq. 2.46 inverse)."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy)


def clip1(v: float) -> float:
    return max(-1.0, min(1.0, v)) if math.isfinite(v) else 0.0


def fin(v: float) -> float:
    return v if math.isfinite(v) else 0.0


def i32(v: float) -> int:
    return max(-2**31, min(2**31 - 1, round(v))) if math.isfinite(v) else 0


def i16(v: float) -> int:
    return max(-32768, min(32767, round(v))) if math.isfinite(v) else 0


def wrap_pi(a: float) -> float:
    return math.atan2(math.sin(a), math.cos(a)) if math.isfinite(a) else 0.0


def wrap_2pi(a: float) -> float:
    return a % (2.0 * math.pi) if math.isfinite(a) else 0.0
