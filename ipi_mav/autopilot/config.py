"""The autopilot's typed configuration: the depth, heading and surge loops and the whole.

Frozen dataclasses with SI units in the field names, validated in ``__post_init__``
(raising :class:`ipi_mav.errors.ConfigError`). The vehicle's facts (plane and
propeller limits, the self-propulsion feedforward, the identified depth model) come
from its profile (:mod:`ipi_mav.vehicles`); the defaults are the NPS AUV II's.

Loops (all run at the control rate, in sim time; the classes are in
:mod:`ipi_mav.control.loops`)
------------------------------------------------------------------------------------
Depth (stern plane)
    Kadam's I + PI (:class:`ipi_mav.control.ipi.IpiController`, paper Fig. 1 and
    eq. (13)): ``δs = (Kc/Ti) ∫(r − y) dt − Kc y`` with ``y`` the depth computed
    from ``HIL_SENSOR.abs_pressure`` (:func:`ipi_mav.mavlink.pressure.pressure_to_depth_m`),
    tuned by eq. (10) from the identified IPDT model (``Kc = 2ζωn/Kp``,
    ``Ti = 2ζ/ωn``), saturated at ±20° with anti-windup. A positive stern plane
    pitches the NPS AUV II nose down (``M'δs < 0``), so it dives: Kp > 0.
    Any other :class:`ipi_mav.control.ipi.Controller` can take its place
    (``AutopilotCore(controller=...)``).
Heading (rudder)
    A PD heading hold, ``δr = s (kψ wrap(ψ − ψref) + kr r)``, clipped at ±20°,
    with ``s = +1`` because a positive rudder gives the NPS AUV II a negative
    yaw moment (``N'δr < 0``, Healey & Lienard 1993). ψref is the heading at
    the first control update unless the commander's ``Intent.heading_target_rad`` is set.
    A pure depth manoeuvre does not excite yaw, so in a depth test this loop
    only holds the vehicle straight against noise and asymmetries.
Surge (propeller)
    ``n = n_ff(u_ref) + kp (u_ref − u) + ki ∫(u_ref − u) dt`` [rpm], clipped at
    ±1500 rpm, with the feedforward ``n_ff = u_ref / 0.012`` rad/s (the NPS AUV
    II's straight-and-level self-propulsion relation ``u = 0.012 n``,
    ``npsauv-model.md`` §2.5) and conditional integration; kp = 3000 rpm per
    m/s, ki = 100 rpm per m (the speed comes from ``HIL_STATE_QUATERNION`` in
    1 cm/s steps, which bounds kp before the propeller chatters). In free surge
    a 10 m dive at fixed rpm sags from 0.8 to 0.71 m/s; with this loop to
    0.76 m/s, back to 0.80 m/s at the end. When the simulator holds surge speed
    itself (``--surge hold``, the paper's case) the propeller command is ignored.

The **control rate** defaults to 10 Hz of sim time: the paper's loop (ωn = 0.03
rad/s) has a bandwidth of a few hundredths of a rad/s, so a 0.1 s period (an added
average delay of 0.05 s, half a sample) is negligible against the plant's identified
dead time of about 11 s and costs about 0.1° of phase at crossover; the actuators'
0.1 s lag smooths the staircase; and a tenth of the 100 Hz sensor rate keeps the
controller's cost off the lockstep exchange. Faster rates are an option
(``DepthLoopConfig.rate_hz``, up to the sensor rate).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, fields, replace
from typing import Any

from ipi_mav.autopilot.param_table import NPSAUV_DEAD_TIME_S, NPSAUV_KP_M_S_PER_RAD
from ipi_mav.control.ipdt import IpdtModel
from ipi_mav.control.ipi import IpiConfig
from ipi_mav.control.schedule_gains import SCHED_MEASURED, ScheduleConfig
from ipi_mav.control.schedule_rule import DesignPoint
from ipi_mav.control.tuning import IpiTuning, tune_ipi
from ipi_mav.errors import ConfigError
from ipi_mav.mavlink.pressure import ATMOSPHERE_HPA, SEAWATER_DENSITY_KG_M3
from ipi_mav.validate import finite, in_range, positive
from ipi_mav.vehicles import (
    DEFAULT_VEHICLE,
    NPSAUV_II,
    VEHICLES,
    VehicleProfile,
    max_plane_limit_rad,
    vehicle_profile,
)

__all__ = [
    "NPSAUV_DEAD_TIME_S",
    "NPSAUV_KP_M_S_PER_RAD",
    "PLANE_LIMIT_RAD",
    "PROP_LIMIT_RPM",
    "AutopilotConfig",
    "DepthLoopConfig",
    "HeadingLoopConfig",
    "SurgeLoopConfig",
    "depth_changes_from_params",
]

#: Control-surface deflection limit of the NPS AUV II [rad] (its profile: ±20°).
PLANE_LIMIT_RAD = NPSAUV_II.plane_limit_rad
#: Propeller speed limit of the NPS AUV II [rpm] (its profile: MSS ``npsauv.m``).
PROP_LIMIT_RPM = NPSAUV_II.prop_max_rpm

#: NPSAUV_KP_M_S_PER_RAD, NPSAUV_DEAD_TIME_S: the identified IPDT depth model of the NPS
#: AUV II (the profile's, :data:`ipi_mav.vehicles.NPSAUV_II`), defined once in
#: :mod:`ipi_mav.autopilot.param_table` as the defaults of ``IPI_KP`` / ``IPI_DEAD_T``.

#: Straight-and-level NPS AUV II self-propulsion: u = 0.012 n with n in rad/s, as rpm per m/s.
_RPM_PER_M_S = NPSAUV_II.rpm_per_m_s
#: No registered vehicle has planes beyond this [rad]: the vehicle-free bound of the loop
#: configs (AutopilotConfig checks them against its own vehicle).
_PLANE_BOUND_RAD = max_plane_limit_rad()
_PROP_BOUND_RPM = max(p.prop_max_rpm for p in VEHICLES.values())


def _at_most(name: str, value: object, hi: float) -> float:
    """``value`` in (0, hi] (:func:`ipi_mav.validate.positive`, then ``in_range``)."""
    return in_range(name, positive(name, value), 0.0, hi)



@dataclass(frozen=True)
class DepthLoopConfig:
    """The I + PI depth loop (stern plane).

    Parameters
    ----------
    kp_m_s_per_rad
        Identified IPDT gain Kp [m/s of depth rate per rad of stern plane] (paper eq. (1));
        non-zero, finite.
    dead_time_s
        Identified dead time d [s], >= 0 (used by the ``k`` form of eq. (11)).
    zeta
        Damping factor ζ (eq. (8)), > 0.
    wn_rad_s
        Natural frequency ωn [rad/s] (eq. (8)); give exactly one of ``wn_rad_s`` and ``k``.
    k
        Aggressiveness factor of eq. (11), ωn = 4k/(ζ(Ts + d)).
    rate_hz
        Control rate in sim time [Hz], (0, 1000].
    stern_limit_rad
        Stern-plane saturation [rad], (0, the vehicle's plane limit] (NPS AUV II: 20°).
    stern_rate_limit_rad_s
        Optional slew limit of the command [rad/s]; None for none.
    gain_schedule
        ``IPI_SCHED``: 0 fixed gains; 1 (default) Kc, Ti re-derived from the vehicle's
        IPDT schedule at the measured speed, 2 at the commanded speed
        (:mod:`ipi_mav.control.schedule_gains`, ``docs/gain-scheduling.md``). The model
        above is the design model, identified at the schedule's design speed.
    guard_speed_m_s
        ``IPI_GUARD_U`` [m/s]: below this measured speed depth hold is not flown on the
        stern plane (planes neutral); 0 = no guard. Only for a vehicle with a schedule.
    """

    kp_m_s_per_rad: float = NPSAUV_KP_M_S_PER_RAD
    dead_time_s: float = NPSAUV_DEAD_TIME_S
    zeta: float = 0.7
    wn_rad_s: float | None = 0.03
    k: float | None = None
    rate_hz: float = 10.0
    stern_limit_rad: float = PLANE_LIMIT_RAD
    stern_rate_limit_rad_s: float | None = None
    gain_schedule: int = SCHED_MEASURED
    guard_speed_m_s: float = 0.5

    def __post_init__(self) -> None:
        finite("kp_m_s_per_rad", self.kp_m_s_per_rad)
        if self.kp_m_s_per_rad == 0.0:
            raise ConfigError("kp_m_s_per_rad=0.0 is invalid: the process gain must be non-zero")
        in_range("dead_time_s", self.dead_time_s, 0.0, 1e4)
        _at_most("rate_hz", self.rate_hz, 1000.0)
        _at_most("stern_limit_rad", self.stern_limit_rad, _PLANE_BOUND_RAD)
        if self.stern_rate_limit_rad_s is not None:
            _at_most("stern_rate_limit_rad_s", self.stern_rate_limit_rad_s, 1e3)
        self.tuning()  # validates zeta, wn_rad_s / k
        self.schedule_config()

    def schedule_config(self) -> ScheduleConfig:
        """The gain scheduler's settings (mode and guard speed; the rest its defaults)."""
        return ScheduleConfig(mode=self.gain_schedule, guard_speed_m_s=self.guard_speed_m_s)

    def design_point(self) -> DesignPoint:
        """The fixed tuning the gain schedule is anchored on."""
        return DesignPoint(self.model(), self.zeta, wn_rad_s=self.wn_rad_s, k=self.k)

    @property
    def period_us(self) -> int:
        """Control period [µs], rounded to the microsecond grid of ``time_usec``."""
        return max(1, round(1e6 / self.rate_hz))

    def model(self) -> IpdtModel:
        """The IPDT model ``Kp e^{-ds}/s`` the loop is tuned for."""
        return IpdtModel(kp=self.kp_m_s_per_rad, dead_time_s=self.dead_time_s)

    def tuning(self) -> IpiTuning:
        """Kc and Ti by Kadam's rule (eq. (10)-(12), :func:`ipi_mav.control.tuning.tune_ipi`)."""
        return tune_ipi(self.model(), zeta=self.zeta, wn_rad_s=self.wn_rad_s, k=self.k)

    def ipi_config(self) -> IpiConfig:
        """Controller settings: the tuning, ±``stern_limit_rad`` saturation, anti-windup."""
        return IpiConfig.from_tuning(self.tuning(), u_limit=self.stern_limit_rad,
                                     rate_limit_per_s=self.stern_rate_limit_rad_s)

    def with_changes(self, **changes: Any) -> DepthLoopConfig:
        """A copy with ``changes`` (field names) applied; setting one of ``wn_rad_s`` and
        ``k`` clears the other.

        Raises
        ------
        ConfigError
            Unknown field or invalid value.
        """
        names = {f.name for f in fields(self)}
        unknown = set(changes) - names
        if unknown:
            raise ConfigError(
                f"unknown depth-loop setting(s) {sorted(unknown)}; valid: {sorted(names)}")
        if "wn_rad_s" in changes and changes["wn_rad_s"] is not None and "k" not in changes:
            changes["k"] = None
        if "k" in changes and changes["k"] is not None and "wn_rad_s" not in changes:
            changes["wn_rad_s"] = None
        return replace(self, **changes)


def depth_changes_from_params(params: Mapping[str, Any]) -> dict[str, Any]:
    """The :class:`DepthLoopConfig` changes the ``IPI_*`` parameters in ``params`` ask for.

    ``IPI_KP``, ``IPI_DEAD_T``, ``IPI_ZETA``, ``IPI_RATE_HZ`` map one to one;
    ``IPI_LIM_DEG`` [deg] to ``stern_limit_rad``; ``IPI_WN > 0`` selects ωn, else
    ``IPI_K > 0`` the aggressiveness factor k (see :mod:`ipi_mav.autopilot.params`);
    ``IPI_SCHED`` to ``gain_schedule``, ``IPI_GUARD_U`` to ``guard_speed_m_s``.
    """
    changes: dict[str, Any] = {}
    names = {"IPI_KP": "kp_m_s_per_rad", "IPI_DEAD_T": "dead_time_s", "IPI_ZETA": "zeta",
             "IPI_RATE_HZ": "rate_hz"}
    for pname, fname in names.items():
        if pname in params:
            changes[fname] = float(params[pname])
    if "IPI_LIM_DEG" in params:
        changes["stern_limit_rad"] = math.radians(float(params["IPI_LIM_DEG"]))
    if "IPI_SCHED" in params:
        changes["gain_schedule"] = int(params["IPI_SCHED"])
    if "IPI_GUARD_U" in params:
        changes["guard_speed_m_s"] = float(params["IPI_GUARD_U"])
    wn = params.get("IPI_WN")
    k = params.get("IPI_K")
    if wn is not None and float(wn) > 0.0:
        changes["wn_rad_s"], changes["k"] = float(wn), None
    elif k is not None and float(k) > 0.0:
        changes["wn_rad_s"], changes["k"] = None, float(k)
    return changes


@dataclass(frozen=True)
class HeadingLoopConfig:
    """PD heading hold on the rudder: ``δr = s (kψ wrap(ψ − ψref) + kr r)``.

    Parameters
    ----------
    enabled
        False: rudder neutral.
    k_psi
        Heading gain [rad of rudder per rad of heading error], >= 0.
    k_r_s
        Yaw-rate gain [rad of rudder per rad/s], >= 0.
    rudder_limit_rad
        Rudder saturation [rad], (0, the vehicle's plane limit] (NPS AUV II: 20°).
    sign
        +1 if a positive rudder gives a negative yaw moment (NPS AUV II, ``N'δr < 0``), else −1.
    """

    enabled: bool = True
    k_psi: float = 1.0
    k_r_s: float = 3.0
    rudder_limit_rad: float = PLANE_LIMIT_RAD
    sign: int = NPSAUV_II.rudder_sign

    def __post_init__(self) -> None:
        in_range("k_psi", self.k_psi, 0.0, 100.0)
        in_range("k_r_s", self.k_r_s, 0.0, 1000.0)
        _at_most("rudder_limit_rad", self.rudder_limit_rad, _PLANE_BOUND_RAD)
        if self.sign not in (1, -1):
            raise ConfigError(f"heading sign={self.sign!r} is invalid: use +1 or -1")


@dataclass(frozen=True)
class SurgeLoopConfig:
    """PI speed hold on the propeller with the self-propulsion feedforward.

    Parameters
    ----------
    enabled
        False: the propeller runs at the feedforward only.
    speed_m_s
        Default surge-speed target [m/s], [0, 3].
    rpm_per_m_s
        Feedforward [rpm per m/s]; default ``60/(2π·0.012)`` ≈ 795.8 (``u = 0.012 n``).
    kp_rpm_s_m
        Proportional gain [rpm per m/s of speed error], >= 0.
    ki_rpm_per_m
        Integral gain [rpm per m of integrated speed error], >= 0.
    rpm_limit
        Propeller limit [rpm], (0, the vehicle's limit] (NPS AUV II: 1500).
    """

    enabled: bool = True
    speed_m_s: float = NPSAUV_II.cruise_speed_m_s
    rpm_per_m_s: float = _RPM_PER_M_S
    kp_rpm_s_m: float = 3000.0
    ki_rpm_per_m: float = 100.0
    rpm_limit: float = PROP_LIMIT_RPM

    def __post_init__(self) -> None:
        in_range("speed_m_s", self.speed_m_s, 0.0, 3.0)
        in_range("rpm_per_m_s", self.rpm_per_m_s, 0.0, 1e5)
        in_range("kp_rpm_s_m", self.kp_rpm_s_m, 0.0, 1e5)
        in_range("ki_rpm_per_m", self.ki_rpm_per_m, 0.0, 1e5)
        _at_most("rpm_limit", self.rpm_limit, _PROP_BOUND_RPM)


@dataclass(frozen=True)
class AutopilotConfig:
    """Everything the control side needs.

    Parameters
    ----------
    depth, heading, surge
        The three loops.
    lockstep
        Set ``HIL_ACTUATOR_CONTROLS.flags`` bit 0 (the simulator waits for us).
    atmosphere_hpa, density_kg_m3
        Constants of the depth-from-pressure conversion (use the simulator's).
    system_id, component_id
        Our MAVLink identity (1, 1: ArduSub's autopilot).
    vehicle
        The vehicle flown (a name in :data:`ipi_mav.vehicles.VEHICLES`): its profile
        gives the wire scaling and channel map, and bounds the loops' limits.
    """

    depth: DepthLoopConfig = field(default_factory=DepthLoopConfig)
    heading: HeadingLoopConfig = field(default_factory=HeadingLoopConfig)
    surge: SurgeLoopConfig = field(default_factory=SurgeLoopConfig)
    lockstep: bool = True
    atmosphere_hpa: float = ATMOSPHERE_HPA
    density_kg_m3: float = SEAWATER_DENSITY_KG_M3
    system_id: int = 1
    component_id: int = 1
    vehicle: str = DEFAULT_VEHICLE

    def __post_init__(self) -> None:
        in_range("atmosphere_hpa", self.atmosphere_hpa, 0.0, 2e5)
        _at_most("density_kg_m3", self.density_kg_m3, 2e4)
        in_range("system_id", self.system_id, 1, 255)
        in_range("component_id", self.component_id, 0, 255)
        prof = self.profile
        plane = prof.plane_limit_rad
        _at_most("depth.stern_limit_rad", self.depth.stern_limit_rad, plane)
        _at_most("heading.rudder_limit_rad", self.heading.rudder_limit_rad, plane)
        _at_most("surge.rpm_limit", self.surge.rpm_limit, prof.prop_max_rpm)

    @classmethod
    def for_vehicle(cls, vehicle: str, **changes: Any) -> AutopilotConfig:
        """The configuration a vehicle's profile implies, with ``changes`` (whole fields).

        The depth loop is tuned for the profile's identified model and limited to its
        planes; the heading loop takes its rudder sign and limit; the surge loop its
        feedforward, cruise speed and propeller limit. ``for_vehicle("npsauv")`` equals
        ``AutopilotConfig()``.
        """
        p = vehicle_profile(vehicle)
        fields_: dict[str, Any] = {
            "vehicle": p.name,
            "depth": DepthLoopConfig(kp_m_s_per_rad=p.depth_kp_m_s_per_rad,
                                     dead_time_s=p.depth_dead_time_s,
                                     stern_limit_rad=p.plane_limit_rad),
            "heading": HeadingLoopConfig(rudder_limit_rad=p.plane_limit_rad,
                                         sign=p.rudder_sign),
            "surge": SurgeLoopConfig(speed_m_s=p.cruise_speed_m_s, rpm_per_m_s=p.rpm_per_m_s,
                                     rpm_limit=p.prop_max_rpm),
        }
        fields_.update(changes)
        return cls(**fields_)

    @property
    def profile(self) -> VehicleProfile:
        """The vehicle's profile (:func:`ipi_mav.vehicles.vehicle_profile`)."""
        return vehicle_profile(self.vehicle)


