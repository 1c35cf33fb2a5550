"""The sim link's state messages: ``HIL_SENSOR`` and ``HIL_STATE_QUATERNION`` built and decoded.

Part of :mod:`ipi_mav.mavlink.hil` (which re-exports every name here and documents the
fields and units of each message); pure functions and frozen dataclasses.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from ipi_mav.validate import in_range

__all__ = [
    "SENSOR_FIELDS_IMU",
    "SENSOR_FIELDS_MAG",
    "HilOrigin",
    "HilSensorReading",
    "HilTruth",
    "SensorLike",
    "msg_to_sensor",
    "msg_to_truth",
    "sensor_to_msg",
    "truth_to_msg",
]

#: fields_updated bits of accelerometer + gyro (XACC..ZGYRO = 1..32).
SENSOR_FIELDS_IMU = 0x3F
#: fields_updated bits of the magnetometer (XMAG..ZMAG = 64..256).
SENSOR_FIELDS_MAG = 0x1C0
_FIELDS_BASE = (SENSOR_FIELDS_IMU | mavlink2.HIL_SENSOR_UPDATED_ABS_PRESSURE
                | mavlink2.HIL_SENSOR_UPDATED_TEMPERATURE)
_EARTH_RADIUS_M = 6_378_137.0  # WGS-84 equatorial radius; flat-earth projection
_INT16 = 32767
_INT32 = 2_147_483_647

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]


@dataclass(frozen=True, slots=True)
class HilOrigin:
    """Geodetic origin of the NED frame for HIL_STATE_QUATERNION's lat/lon/alt.

    Parameters
    ----------
    lat_deg, lon_deg
        Latitude and longitude of NED (0, 0, 0), degrees (default Monterey Bay).
        The origin is on the sea surface: ``alt`` = −depth, mm.
    """

    lat_deg: float = 36.8
    lon_deg: float = -121.9

    def __post_init__(self) -> None:
        in_range("lat_deg", self.lat_deg, -89.0, 89.0, "degrees")
        in_range("lon_deg", self.lon_deg, -180.0, 180.0, "degrees")


class SensorLike(Protocol):
    """What :func:`sensor_to_msg` reads (``sim.sensors.SensorSample`` satisfies it)."""

    @property
    def time_usec(self) -> int: ...
    @property
    def abs_pressure_hpa(self) -> float: ...
    @property
    def temperature_c(self) -> float: ...
    @property
    def gyro_body_rad_s(self) -> Vec3: ...
    @property
    def accel_body_m_s2(self) -> Vec3: ...
    @property
    def mag_body_gauss(self) -> Vec3 | None: ...


@dataclass(frozen=True, slots=True)
class HilSensorReading:
    """A decoded HIL_SENSOR, in the units of :class:`SensorLike` (what the autopilot uses).

    Attributes
    ----------
    time_usec : int
        Sim time, µs.
    abs_pressure_hpa : float
        Absolute pressure, hPa (depth via :func:`ipi_mav.mavlink.pressure.pressure_to_depth_m`).
    temperature_c : float
        Water temperature, °C.
    gyro_body_rad_s, accel_body_m_s2 : tuple of 3 floats
        Body rates (rad/s) and specific force (m/s²), body axes.
    mag_body_gauss : tuple of 3 floats or None
        Magnetic field, gauss, or None if its bits are clear.
    fields_updated : int
        HIL_SENSOR_UPDATED_FLAGS bitmask.
    sensor_id : int
        Sensor instance (0 drives lockstep).
    """

    time_usec: int
    abs_pressure_hpa: float
    temperature_c: float
    gyro_body_rad_s: Vec3
    accel_body_m_s2: Vec3
    mag_body_gauss: Vec3 | None
    fields_updated: int
    sensor_id: int


@dataclass(frozen=True, slots=True)
class HilTruth:
    """A decoded HIL_STATE_QUATERNION (ground truth; wire resolution: mm, cm/s, mG).

    Attributes
    ----------
    time_usec : int
        Sim time, µs.
    quaternion : (w, x, y, z)
        Attitude, body to NED.
    rates_body_rad_s : tuple of 3 floats
        Body rates (p, q, r), rad/s.
    north_m, east_m, depth_m : float
        NED position from the origin, m (depth positive down, 1 mm resolution).
    velocity_ned_m_s : tuple of 3 floats
        NED velocity, m/s (1 cm/s resolution).
    speed_m_s : float
        Vehicle speed (``true_airspeed``), m/s.
    """

    time_usec: int
    quaternion: Quat
    rates_body_rad_s: Vec3
    north_m: float
    east_m: float
    depth_m: float
    velocity_ned_m_s: Vec3
    speed_m_s: float


# -- sensors -------------------------------------------------------------------

def sensor_to_msg(sample: SensorLike, *, time_usec: int | None = None,
                  ) -> mavlink2.MAVLink_hil_sensor_message:
    """Build HIL_SENSOR (id 0) from a sensor sample.

    Parameters
    ----------
    sample
        A ``sim.sensors.SensorSample`` or anything with the same attributes.
    time_usec
        Override the sample's time (the SITL stamps its own integer step clock).
    """
    a = sample.accel_body_m_s2
    g = sample.gyro_body_rad_s
    m = sample.mag_body_gauss
    fields = _FIELDS_BASE
    if m is None:
        mx = my = mz = 0.0
    else:
        mx, my, mz = m
        fields |= SENSOR_FIELDS_MAG
    return mavlink2.MAVLink_hil_sensor_message(
        int(sample.time_usec if time_usec is None else time_usec),
        a[0], a[1], a[2], g[0], g[1], g[2], mx, my, mz,
        sample.abs_pressure_hpa, 0.0, 0.0, sample.temperature_c, fields, 0,
    )


def msg_to_sensor(msg: mavlink2.MAVLink_hil_sensor_message) -> HilSensorReading:
    """Decode HIL_SENSOR into a :class:`HilSensorReading`."""
    fields = int(msg.fields_updated)
    mag: Vec3 | None = (
        (float(msg.xmag), float(msg.ymag), float(msg.zmag)) if fields & SENSOR_FIELDS_MAG else None
    )
    return HilSensorReading(
        time_usec=int(msg.time_usec), abs_pressure_hpa=float(msg.abs_pressure),
        temperature_c=float(msg.temperature),
        gyro_body_rad_s=(float(msg.xgyro), float(msg.ygyro), float(msg.zgyro)),
        accel_body_m_s2=(float(msg.xacc), float(msg.yacc), float(msg.zacc)),
        mag_body_gauss=mag, fields_updated=fields, sensor_id=int(msg.id),
    )


# -- ground truth --------------------------------------------------------------

#: The limits of HIL_STATE_QUATERNION's integer fields, in :func:`truth_to_msg`'s order
#: (lat, lon, alt, vx, vy, vz, true and indicated airspeed, xacc, yacc, zacc).
_TRUTH_INT_LIMITS = (_INT32, _INT32, _INT32, _INT16, _INT16, _INT16, 65535, 65535,
                     _INT16, _INT16, _INT16)


def _int_clips(values: tuple[float, ...], limits: tuple[int, ...]) -> list[int]:
    """Each of ``values`` rounded to an int and clipped to ±its limit; 0 if not finite
    (one call for the message's eleven fields)."""
    out: list[int] = []
    for x, limit in zip(values, limits, strict=True):
        try:
            v = round(x)  # an int (x is a float)
        except (ValueError, OverflowError):  # NaN, ±inf
            v = 0
        out.append(-limit if v < -limit else (limit if v > limit else v))
    return out


def truth_to_msg(*, time_usec: int, quaternion: Quat, rates_body_rad_s: Vec3,
                 position_ned_m: Vec3, velocity_ned_m_s: Vec3, speed_m_s: float,
                 specific_force_body_m_s2: Vec3 = (0.0, 0.0, 0.0),
                 origin: HilOrigin = HilOrigin(),
                 ) -> mavlink2.MAVLink_hil_state_quaternion_message:
    """Build HIL_STATE_QUATERNION (ground truth) from the true state.

    Parameters
    ----------
    time_usec
        Sim time, µs.
    quaternion
        (w, x, y, z), body to NED.
    rates_body_rad_s
        (p, q, r), rad/s.
    position_ned_m
        (north, east, down) from the origin, m; down = depth.
    velocity_ned_m_s
        NED velocity, m/s.
    speed_m_s
        Vehicle speed, m/s (reported as true and indicated airspeed).
    specific_force_body_m_s2
        Specific force in body axes, m/s² (reported in mG).
    origin
        Geodetic origin of the NED frame (on the sea surface).
    """
    n, e, d = position_ned_m
    lat0 = origin.lat_deg
    lat = lat0 + math.degrees(n / _EARTH_RADIUS_M)
    lon = origin.lon_deg + math.degrees(e / (_EARTH_RADIUS_M * math.cos(math.radians(lat0))))
    vn, ve, vd = velocity_ned_m_s
    mg = 1000.0 / 9.80665
    f = specific_force_body_m_s2
    spd = abs(speed_m_s) * 100.0
    return mavlink2.MAVLink_hil_state_quaternion_message(
        int(time_usec), [float(q) for q in quaternion],
        rates_body_rad_s[0], rates_body_rad_s[1], rates_body_rad_s[2],
        *_int_clips((lat * 1e7, lon * 1e7, -d * 1000.0, vn * 100.0, ve * 100.0, vd * 100.0,
                     spd, spd, f[0] * mg, f[1] * mg, f[2] * mg), _TRUTH_INT_LIMITS),
    )


def msg_to_truth(msg: mavlink2.MAVLink_hil_state_quaternion_message, *,
                 origin: HilOrigin = HilOrigin()) -> HilTruth:
    """Decode HIL_STATE_QUATERNION back into NED metres around ``origin``."""
    lat0 = origin.lat_deg
    north = math.radians(msg.lat / 1e7 - lat0) * _EARTH_RADIUS_M
    east = (math.radians(msg.lon / 1e7 - origin.lon_deg) * _EARTH_RADIUS_M
            * math.cos(math.radians(lat0)))
    q = msg.attitude_quaternion
    return HilTruth(
        time_usec=int(msg.time_usec),
        quaternion=(float(q[0]), float(q[1]), float(q[2]), float(q[3])),
        rates_body_rad_s=(float(msg.rollspeed), float(msg.pitchspeed), float(msg.yawspeed)),
        north_m=north, east_m=east, depth_m=-msg.alt / 1000.0,
        velocity_ned_m_s=(msg.vx / 100.0, msg.vy / 100.0, msg.vz / 100.0),
        speed_m_s=msg.true_airspeed / 100.0,
    )
