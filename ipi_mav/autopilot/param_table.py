"""The autopilot's parameter table: names, types, defaults, ranges, units and meanings.

:data:`PARAM_SPECS` lists every parameter the autopilot has (ArduSub's names
where ArduSub has the parameter; the I + PI tuning ``IPI_*`` and the failsafe
settings ArduSub lacks are this project's own). :class:`ParamSpec` checks and
coerces one value; :func:`tuning_error` is the "parameters" pre-arm check;
:func:`param_or_default` reads a value with the table's default behind it.
The protocol and the store are in :mod:`ipi_mav.autopilot.params`.

This module imports nothing of the autopilot (only the vehicle profiles,
:mod:`ipi_mav.vehicles`): the control side, its configs, the failsafes, the commander
and the ground-station side all read it.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Mapping
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from ipi_mav.errors import ConfigError
from ipi_mav.vehicles import NPSAUV_II

__all__ = [
    "NPSAUV_DEAD_TIME_S",
    "NPSAUV_KP_M_S_PER_RAD",
    "PARAM_DEFAULTS",
    "PARAM_NAME_MAX",
    "PARAM_SPECS",
    "ParamSpec",
    "f32",
    "param_or_default",
    "tuning_error",
]

#: Identified IPDT depth model of the NPS AUV II at 0.8 m/s held surge: Kp [m/s per rad of
#: stern plane] and dead time d [s], from ``ipi-mav identify`` (2° stern step, paper §III).
#: The paper reports Kp = 0.7918. ``tests/test_autopilot_core.py`` re-identifies and checks
#: these constants so they cannot drift from the simulator. The values are the vehicle
#: profile's (:data:`ipi_mav.vehicles.NPSAUV_II`); these names are defined here once, as the
#: defaults of ``IPI_KP`` and ``IPI_DEAD_T``, and re-exported by
#: :mod:`ipi_mav.autopilot.config`, :mod:`~ipi_mav.autopilot.core` and
#: :mod:`~ipi_mav.autopilot.params`.
NPSAUV_KP_M_S_PER_RAD = NPSAUV_II.depth_kp_m_s_per_rad
NPSAUV_DEAD_TIME_S = NPSAUV_II.depth_dead_time_s

#: Longest parameter name the protocol carries (``param_id`` is char[16]).
PARAM_NAME_MAX = 16

_INT_RANGES: dict[int, tuple[int, int]] = {
    mavlink2.MAV_PARAM_TYPE_UINT8: (0, 255),
    mavlink2.MAV_PARAM_TYPE_INT8: (-128, 127),
    mavlink2.MAV_PARAM_TYPE_UINT16: (0, 65535),
    mavlink2.MAV_PARAM_TYPE_INT16: (-32768, 32767),
    mavlink2.MAV_PARAM_TYPE_UINT32: (0, 4294967295),
    mavlink2.MAV_PARAM_TYPE_INT32: (-2147483648, 2147483647),
}
_REAL32 = mavlink2.MAV_PARAM_TYPE_REAL32
_INT8 = mavlink2.MAV_PARAM_TYPE_INT8
_INT16 = mavlink2.MAV_PARAM_TYPE_INT16
_INT32 = mavlink2.MAV_PARAM_TYPE_INT32



def f32(value: float) -> float:
    """Round to the nearest float32 (what goes on the wire)."""
    return float(struct.unpack("<f", struct.pack("<f", value))[0])


@dataclass(frozen=True)
class ParamSpec:
    """One parameter: name, MAVLink type, default, inclusive range, unit, meaning.

    Raises
    ------
    ConfigError
        Name empty, longer than 16 characters or not upper-case ASCII
        ``[A-Z0-9_]``; unknown ``param_type``; range empty or non-finite;
        default outside the range; integer type with non-integral bounds.
    """

    name: str
    param_type: int
    default: float
    minimum: float
    maximum: float
    unit: str = ""
    description: str = ""

    def __post_init__(self) -> None:
        if not (0 < len(self.name) <= PARAM_NAME_MAX) or not all(
            c.isascii() and (c.isupper() or c.isdigit() or c == "_") for c in self.name
        ):
            raise ConfigError(
                f"parameter name {self.name!r} is invalid: must be 1..{PARAM_NAME_MAX} "
                "characters of A-Z, 0-9 and _"
            )
        if self.param_type != _REAL32 and self.param_type not in _INT_RANGES:
            raise ConfigError(
                f"{self.name}: param_type={self.param_type!r} is invalid: use a MAV_PARAM_TYPE "
                "integer type (1..6) or REAL32 (9)"
            )
        if not (math.isfinite(self.minimum) and math.isfinite(self.maximum)
                and self.minimum <= self.maximum):
            raise ConfigError(
                f"{self.name}: range [{self.minimum!r}, {self.maximum!r}] is invalid: "
                "need finite minimum <= maximum"
            )
        if self.is_integer:
            lo, hi = _INT_RANGES[self.param_type]
            if not (float(self.minimum).is_integer() and float(self.maximum).is_integer()
                    and lo <= self.minimum and self.maximum <= hi):
                raise ConfigError(
                    f"{self.name}: integer range [{self.minimum}, {self.maximum}] must be "
                    f"whole numbers within the type's [{lo}, {hi}]"
                )
        if self.check(self.default):
            raise ConfigError(f"{self.name}: default {self.default!r} invalid: "
                              f"{self.check(self.default)}")

    @property
    def is_integer(self) -> bool:
        """True for the MAV_PARAM_TYPE integer types."""
        return self.param_type in _INT_RANGES

    def coerce(self, value: float) -> float:
        """The value as stored: rounded to an integer or to float32 (no range check)."""
        if self.is_integer:
            return float(round(value))
        return f32(value) + 0.0  # + 0.0: -0.0 is stored (and echoed) as 0.0

    def check(self, value: float) -> str:
        """Empty string if ``value`` may be stored, else a short reason."""
        if not math.isfinite(value):
            return f"{value!r} is not finite"
        if self.is_integer and abs(value - round(value)) > 1e-6 * max(1.0, abs(value)):
            return f"{value!r} is not an integer"
        stored = self.coerce(value)
        # Compare in float32 so a range bound sent as float32 is never refused.
        if stored < f32(self.minimum) or stored > f32(self.maximum):
            unit = f" {self.unit}" if self.unit else ""
            return f"{value:g} out of range [{self.minimum:g}, {self.maximum:g}]{unit}"
        return ""


def _p(name: str, ptype: int, default: float, lo: float, hi: float, unit: str,
       text: str) -> ParamSpec:
    return ParamSpec(name, ptype, default, lo, hi, unit, text)


#: The parameter table, in index order (indices are positions in this tuple).
PARAM_SPECS: tuple[ParamSpec, ...] = (
    # --- ArduSub names -------------------------------------------------------------------
    _p("ARMING_CHECK", _INT32, 1, 0, 127, "",
       "pre-arm checks bitmask: 0 none, 1 all, 2 depth sensor and depth limit, "
       "16 simulator link (IMU), 32 parameters, 64 pilot input neutral"),
    _p("SYSID_MYGCS", _INT16, 255, 1, 255, "",
       "system id of the ground station whose heartbeat the GCS failsafe watches"),
    _p("FS_GCS_ENABLE", _INT8, 2, 0, 4, "",
       "GCS heartbeat-loss failsafe: 0 off, 1 warn, 2 disarm, 3 depth hold, 4 surface "
       "(ArduSub; only after a heartbeat from SYSID_MYGCS was seen)"),
    _p("FS_GCS_TIMEOUT", _REAL32, 5.0, 0.5, 120.0, "s",
       "GCS heartbeat timeout, in wall time (heartbeats come at 1 Hz of wall time)"),
    _p("FS_PILOT_INPUT", _INT8, 1, 0, 2, "",
       "pilot-input failsafe: 0 off, 1 warn and neutral inputs, 2 disarm (ArduSub default 2; "
       "1 here so scripts that send MANUAL_CONTROL once are not disarmed)"),
    _p("FS_PILOT_TIMEOUT", _REAL32, 3.0, 0.1, 3.0, "s",
       "pilot input older than this counts as neutral / lost"),
    _p("SURFACE_DEPTH", _REAL32, -10.0, -100.0, 0.0, "cm",
       "depth (as an altitude, negative) below which the vehicle counts as submerged; "
       "SURFACE mode holds this depth"),
    _p("PILOT_SPEED_UP", _INT16, 50, 20, 500, "cm/s",
       "ALT_HOLD, POSHOLD: depth-target rate for full up pilot heave input"),
    _p("PILOT_SPEED_DN", _INT16, 0, 0, 500, "cm/s",
       "ALT_HOLD, POSHOLD: depth-target rate for full down pilot heave input "
       "(0 = PILOT_SPEED_UP)"),
    _p("GCS_PID_MASK", _INT16, 0, 0, 15, "",
       "PID_TUNING stream bitmask (ArduSub): 8 = the depth loop (axis ACCZ)"),
    _p("SYSID_THISMAV", _INT16, 1, 1, 255, "",
       "MAVLink system id of this vehicle on the ground-station links (ArduSub 4.5 name); "
       "seeded from the autopilot's id; a saved change applies at the next start (ArduPilot: "
       "reboot required)"),
    # ArduSub's CIRCLE_ group (libraries/AC_WPNav/AC_Circle.cpp, AP_Float; ipi_mav.autopilot.circle)
    _p("CIRCLE_RADIUS", _REAL32, 1000.0, 0.0, 200000.0, "cm",
       "CIRCLE: the circle is no tighter than this at the speed flown (the rate is lowered "
       "to speed / radius); 0 = no limit; read on entering CIRCLE"),
    _p("CIRCLE_RATE", _REAL32, 20.0, -90.0, 90.0, "deg/s",
       "CIRCLE: turn rate, + clockwise seen from above; limited by the rudder (3 deg/s) and "
       "CIRCLE_RADIUS; read on entering CIRCLE"),
    # --- ArduSub parameters ground stations read (ArduSub/Parameters.cpp 4.5, defaults from
    # ArduSub/config.h; QGroundControl's Sub setup and failsafe pages read them, MAVSDK's
    # param plugin waits 3 s for each missing one). Stored, persisted and echoed; NOT flown:
    # this vehicle has no thrusters to configure, no leak detector, no enclosure pressure or
    # temperature sensor, no EKF, no terrain data and no crash detector. ---------------------
    _p("FRAME_CONFIG", _INT8, 1, 0, 7, "",
       "ArduSub frame (0 BlueROV1, 1 Vectored, ..., 7 Custom); stored, not flown: the NPS "
       "AUV II has one propeller and control planes"),
    _p("FS_LEAK_ENABLE", _INT8, 1, 0, 2, "",
       "leak failsafe: 0 off, 1 warn, 2 surface; stored, not flown (no leak detector)"),
    _p("FS_PRESS_ENABLE", _INT8, 0, 0, 1, "",
       "internal (enclosure) pressure failsafe: 0 off, 1 warn; stored, not flown"),
    _p("FS_PRESS_MAX", _INT32, 105000, 0, 10_000_000, "Pa",
       "internal pressure limit of FS_PRESS_ENABLE (not the water depth: FS_DEPTH_MAX is); "
       "stored, not flown"),
    _p("FS_TEMP_ENABLE", _INT8, 0, 0, 1, "",
       "internal temperature failsafe: 0 off, 1 warn; stored, not flown"),
    _p("FS_TEMP_MAX", _INT8, 62, 0, 127, "degC",
       "internal temperature limit of FS_TEMP_ENABLE; stored, not flown"),
    _p("FS_EKF_ACTION", _INT8, 0, 0, 2, "",
       "EKF failsafe: 0 off, 1 warn, 2 disarm; stored, not flown (the attitude and position "
       "come from the simulator, there is no EKF)"),
    _p("FS_EKF_THRESH", _REAL32, 0.8, 0.6, 1.0, "",
       "EKF variance threshold of FS_EKF_ACTION; stored, not flown"),
    _p("FS_TERRAIN_ENAB", _INT8, 0, 0, 2, "",
       "terrain-data loss failsafe in AUTO: 0 disarm, 1 hold, 2 surface; stored, not flown "
       "(terrain frames are refused, there is no terrain data)"),
    _p("FS_CRASH_CHECK", _INT8, 0, 0, 2, "",
       "crash check: 0 off, 1 warn, 2 disarm; stored, not flown"),
    # --- I + PI depth controller (Kadam; ipi_mav.control.tuning eqs. (10)-(12)) -----------------
    _p("IPI_ZETA", _REAL32, 0.7, 0.05, 5.0, "",
       "damping factor zeta of the design 2nd-order loop (eq. (8))"),
    _p("IPI_WN", _REAL32, 0.03, 0.0, 5.0, "rad/s",
       "natural frequency wn (eq. (8)); 0 = derive wn from IPI_K"),
    _p("IPI_K", _REAL32, 0.0, 0.0, 100.0, "",
       "aggressiveness k of eq. (11), wn = 4k/(zeta(Ts+d)); used when IPI_WN is 0"),
    _p("IPI_KP", _REAL32, NPSAUV_KP_M_S_PER_RAD, -100.0, 100.0, "m/s/rad",
       "IPDT model gain Kp: depth rate per stern-plane angle (eq. (1)); non-zero; "
       "default the identified NPS AUV II value"),
    _p("IPI_DEAD_T", _REAL32, NPSAUV_DEAD_TIME_S, 0.0, 120.0, "s",
       "IPDT model dead time d (eq. (1)); enters the k form of the tuning; default the "
       "identified NPS AUV II value"),
    _p("IPI_RATE_HZ", _REAL32, 10.0, 1.0, 100.0, "Hz",
       "depth-loop rate in sim time"),
    _p("IPI_LIM_DEG", _REAL32, 20.0, 1.0, 45.0, "deg",
       "stern-plane command limit (saturation) of the depth loop"),
    _p("IPI_SCHED", _INT8, 1, 0, 2, "",
       "depth gains scheduled on speed (docs/gain-scheduling.md): 0 fixed, 1 on the "
       "measured surge speed, 2 on the commanded speed"),
    _p("IPI_GUARD_U", _REAL32, 0.5, 0.0, 2.0, "m/s",
       "depth hold is not flown below this surge speed (stern plane reverses at 0.40 m/s "
       "on the NPS AUV II): planes neutral, SYS_STATUS depth control unhealthy; 0 = off"),
    _p("WP_DEPTH_TOL", _REAL32, 0.5, 0.05, 20.0, "m",
       "AUTO: a waypoint counts as reached within this depth error"),
    # --- failsafes this project adds (issue 7) ------------------------------------------
    _p("FS_DEPTH_MAX", _REAL32, 100.0, 1.0, 1000.0, "m",
       "depth limit: deeper targets are refused; exceeding it triggers FS_DEPTH_ENABLE"),
    _p("FS_DEPTH_ENABLE", _INT8, 2, 0, 2, "",
       "depth-limit failsafe: 0 off, 1 warn, 2 surface"),
    _p("FS_SIM_ENABLE", _INT8, 1, 0, 1, "",
       "simulator-link-loss failsafe: 0 off, 1 planes neutral, integrators frozen"),
    _p("FS_SIM_TIMEOUT", _REAL32, 1.0, 0.05, 60.0, "s",
       "no sensor message for this long = simulator link lost"),
    _p("FS_DRATE_MAX", _REAL32, 5.0, 0.1, 100.0, "m/s",
       "pressure samples implying a faster depth change are rejected as implausible"),
    _p("FS_BAD_SAMPLES", _INT16, 10, 1, 1000, "",
       "consecutive rejected samples that trip the depth-sensor failsafe (FS_PRESS_ACTION)"),
    _p("FS_PRESS_XTOL", _REAL32, 1.0, 0.0, 50.0, "m",
       "pressure depth vs the INS vertical velocity integrated (high-passed over 20 s): a "
       "larger disagreement is implausible (catches a stuck sensor while moving); 0 = off"),
    _p("FS_PRESS_ACTION", _INT8, 2, 0, 2, "",
       "depth-sensor failsafe: 0 warn only, 1 MANUAL with planes neutral and propeller off "
       "(ArduSub), 2 surface open loop (pitch FS_SURF_PITCH, cruise speed, time budget)"),
    _p("FS_SURF_PITCH", _REAL32, 15.0, 5.0, 30.0, "deg",
       "open-loop surfacing: nose-up pitch held by the stern plane from the attitude"),
    _p("FS_SURF_MARGIN", _REAL32, 1.5, 1.0, 3.0, "",
       "open-loop surfacing: climb until the estimated climb (integral of u sin(pitch)) is "
       "this times the last good depth"),
    _p("FS_SURF_TMAX", _REAL32, 1200.0, 10.0, 3600.0, "s",
       "open-loop surfacing: longest climb (sim time; 100 m at 15 deg and 0.8 m/s take "
       "about 730 s of budget); then planes neutral, propeller off"),
    # --- auto-tune (issue 18; ipi_mav.autopilot.autotune) ---------------------------------
    _p("ATUN_BAND_M", _REAL32, 2.0, 0.2, 20.0, "m",
       "auto-tune: depth band around the start depth; leaving it aborts the experiment"),
    _p("ATUN_PLANE_DEG", _REAL32, 1.0, 0.5, 10.0, "deg",
       "auto-tune: stern-plane excitation around its trim"),
    _p("ATUN_TMAX_S", _REAL32, 600.0, 60.0, 3600.0, "s",
       "auto-tune: longest experiment (sim time); then it aborts"),
    _p("ATUN_METHOD", _INT8, 0, 0, 1, "",
       "auto-tune excitation: 0 doublet (pulse), 1 relay with hysteresis (Astrom-Hagglund)"),
    _p("ATUN_OLD_KP", _REAL32, NPSAUV_KP_M_S_PER_RAD, -100.0, 100.0, "m/s/rad",
       "auto-tune: IPI_KP before the last auto-tune wrote it (set IPI_KP to it to revert)"),
    _p("ATUN_OLD_DEAD_T", _REAL32, NPSAUV_DEAD_TIME_S, 0.0, 120.0, "s",
       "auto-tune: IPI_DEAD_T before the last auto-tune wrote it (set IPI_DEAD_T to revert)"),
)


def tuning_error(values: Mapping[str, float]) -> str:
    """Empty string if the ``IPI_*`` values give a valid I + PI tuning, else why not.

    The rule (:func:`ipi_mav.control.tuning.tune_ipi`, and what
    :class:`ipi_mav.autopilot.core.AutopilotCore` applies): ``IPI_WN > 0`` gives
    ``wn`` directly; ``IPI_WN = 0`` selects the k form (eqs. (11), (12)) with
    ``IPI_K > 0``; ``IPI_KP`` must be non-zero. Used as the "parameters"
    pre-arm check.
    """
    from ipi_mav.control.ipdt import IpdtModel
    from ipi_mav.control.tuning import tune_ipi

    try:
        model = IpdtModel(kp=values["IPI_KP"], dead_time_s=values["IPI_DEAD_T"])
        wn = values["IPI_WN"]
        k = values["IPI_K"]
        if wn > 0.0:
            tune_ipi(model, zeta=values["IPI_ZETA"], wn_rad_s=wn)
        elif k > 0.0:
            tune_ipi(model, zeta=values["IPI_ZETA"], k=k)
        else:
            return "IPI_WN and IPI_K are both 0: set one of them"
    except ConfigError as exc:
        return str(exc)
    except KeyError as exc:
        return f"missing tuning parameter {exc}"
    return _guard_error(values.get("IPI_GUARD_U", 0.0))


def _guard_error(guard_m_s: float) -> str:
    """Empty unless ``IPI_GUARD_U`` [m/s] is on (> 0) but at or below the stern plane's
    reversal speed of a vehicle with a gain schedule (there it would not guard anything)."""
    from ipi_mav.control.schedule import SCHEDULE_FILES, vehicle_schedule

    for vehicle in SCHEDULE_FILES:
        sch = vehicle_schedule(vehicle)
        if sch is not None and 0.0 < guard_m_s <= sch.reversal_speed_m_s:
            return (f"IPI_GUARD_U {guard_m_s:g} m/s is at or below the {vehicle} stern plane's "
                    f"reversal at {sch.reversal_speed_m_s:.2f} m/s")
    return ""


#: Every parameter's default, by name.
PARAM_DEFAULTS: Mapping[str, float] = {s.name: float(s.default) for s in PARAM_SPECS}


def param_or_default(values: Mapping[str, float], name: str) -> float:
    """Parameter ``name`` from ``values``, or its table default.

    A scripted run (no ground-station side) has no parameter store; the defaults
    then apply. KeyError for a name the table does not have.
    """
    value = values.get(name)
    if value is not None:
        return float(value)
    return PARAM_DEFAULTS[name]
