"""The simulator's configuration: :class:`SimConfig` (with ``seed``, the whole run) and
:class:`LoadDisturbance`.

Frozen dataclasses validated in ``__post_init__`` (raising
:class:`ipi_mav.errors.ConfigError`). The vehicle is a name registered in
:data:`ipi_mav.vehicles.VEHICLES` (``--vehicle`` choices come from there); its plant is
built by :func:`sim.vehicles.make_plant`. Importable from :mod:`sim.core` too.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Literal

from ipi_mav.errors import ConfigError
from ipi_mav.validate import finite
from ipi_mav.vehicles import DEFAULT_VEHICLE, IPDT, vehicle_names, vehicle_profile
from sim.actuators import ActuatorConfig
from sim.environment import Environment
from sim.sensors import SensorConfig
from sim.vehicles.npsauv.dynamics import rpm_for_speed as _rpm_for_speed
from sim.vehicles.npsauv.model_backend import MODEL_BACKENDS, ModelBackend
from sim.vehicles.npsauv.params import NpsAuvParams

__all__ = ["LoadDisturbance", "SimConfig", "SurgeMode", "rpm_for_speed"]

SurgeMode = Literal["hold", "free"]

_SURGE_MODES = ("hold", "free")
_US_PER_S = 1_000_000


def rpm_for_speed(u_m_s: float) -> float:
    """Propeller speed (rpm) for a straight-line cruise at ``u_m_s`` (m/s).

    Thrust balances axial drag at ``u = 0.012 · n`` with n in rad/s (reference notes
    §2.2), i.e. ``n_rpm = u / 0.012 · 60 / (2π) ≈ 795.8 · u``: 636.6 rpm at 0.8 m/s.
    Uses the default :class:`~sim.vehicles.npsauv.params.NpsAuvParams` propeller constant.
    """
    return _rpm_for_speed(u_m_s)



@dataclass(frozen=True, slots=True)
class LoadDisturbance:
    """A load disturbance switched on at a time, for regulatory (disturbance-rejection) tests.

    Parameters
    ----------
    start_s
        Sim time it switches on, s, >= 0 (applied from the first physics step that starts
        at or after it).
    stern_offset_rad
        Equivalent stern-plane offset, rad, added to the actual stern position the model
        sees: the paper's input disturbance D(s) added to U(s) (Kadam, eq. (4)). Works for
        both vehicles.
    tau_body
        Body force X, Y, Z (N) and moment K, M, N (N·m) added to the environment's
        ``tau_ext_body`` (NPS AUV II only), e.g. a heave force of a dropped weight.
    """

    start_s: float = 0.0
    stern_offset_rad: float = 0.0
    tau_body: tuple[float, float, float, float, float, float] = (0.0,) * 6

    def __post_init__(self) -> None:
        if finite("start_s", self.start_s) < 0.0:
            raise ConfigError(f"start_s={self.start_s!r} is invalid: must be >= 0 s")
        finite("stern_offset_rad", self.stern_offset_rad)
        if len(self.tau_body) != 6:
            raise ConfigError(f"tau_body={self.tau_body!r} is invalid: needs 6 values "
                              "(X, Y, Z in N; K, M, N in N·m)")
        for i, v in enumerate(self.tau_body):
            finite(f"tau_body[{i}]", v)


@dataclass(frozen=True, slots=True)
class SimConfig:
    """Everything a :class:`SimCore` run depends on (with ``seed``, the whole run).

    Parameters
    ----------
    vehicle
        A registered vehicle (:func:`ipi_mav.vehicles.vehicle_names`): ``"npsauv"``
        (default) or ``"ipdt"``.
    physics_dt_s
        Physics step, s, in [1e-4, 0.1]; a whole number of microseconds. Default 0.01 s
        (100 Hz), as ``docs/npsauv.md`` §6 recommends: the vehicle's fastest mode is ~1 rad/s,
        the 0.1 s actuator lag is solved exactly outside RK4 and fed as its mean over each
        step; a 60 s manoeuvre (5.7° stern, 2.9° rudder) differs from the 5 ms solution by
        6e-8 (3e-7 at 0.02 s, second order: the actuator-mean hold dominates). It also
        equals the lockstep exchange period.
    initial_depth_m
        Depth at t = 0, m. Default 20 m: deep enough that the demo's 10 m step and a
        10 m rise stay well below the surface (the model has no free-surface effects)
        while staying on the scale of the paper's depth figures.
    heading_rad
        Initial heading ψ, rad. Default 0 (north).
    surge
        ``"hold"`` (default): surge speed through the water held at ``u_m_s`` (a perfect
        speed loop; the propeller command is then ignored by the model), as the paper
        assumes. ``"free"``: 6-DOF surge driven by the propeller command, starting at
        ``u_m_s`` with the propeller at ``prop_rpm``.
    u_m_s
        Held (or initial) surge speed through the water, m/s, in (0, 2.5]. Default 0.8.
    prop_rpm
        Initial propeller command and position, rpm; None (default) = ``rpm_for_speed(u_m_s)``,
        the self-propulsion point, so free surge starts in equilibrium.
    params
        NPS AUV II parameters; None = defaults. Its ``hold_u``/``u_hold_m_s`` are replaced
        from ``surge``/``u_m_s``. Ignored for ``"ipdt"``.
    ipdt_kp, ipdt_dead_time_s
        The IPDT plant (``"ipdt"`` only): gain, m/s of depth rate per rad of stern plane,
        non-zero; dead time, s, >= 0. Defaults: the paper's example 0.0506 and 6 s (eq. (14)).
    actuators
        Saturation, lag, rate limit (these limits govern the simulation).
    sensors
        Sensor noise, bias, quantization.
    environment
        Ocean current, external load, water density (NPS AUV II only).
    disturbance
        A load disturbance switched on at a time, or None.
    seed
        Seed of the sensor-noise generator.
    trim
        NPS AUV II only: start from the straight level trim of
        :func:`sim.vehicles.npsauv.trim.trim_level`
        (pitch, heave, stern plane, and in free surge the propeller) when the vehicle is not
        trivially in equilibrium with the planes at zero (weight ≠ buoyancy, G or B off the
        vertical through the origin, an external load, or a density override). The stern
        plane then starts, and is commanded, at its trim deflection. Default True; with
        False (or in the trivial case) the start is level with all planes at zero.
    model_backend
        NPS AUV II only: which implementation steps the model, ``"python"``, ``"numba"``
        or ``"auto"`` (default: the environment variable ``IPI_MAV_MODEL``, else numba
        when installed, else Python; :mod:`sim.vehicles.npsauv.model_backend`). Both give
        bit-identical
        states; numba steps about 10x faster after about 0.5 s of start-up per process.
    """

    vehicle: str = DEFAULT_VEHICLE
    physics_dt_s: float = 0.01
    initial_depth_m: float = 20.0
    heading_rad: float = 0.0
    surge: SurgeMode = "hold"
    u_m_s: float = 0.8
    prop_rpm: float | None = None
    params: NpsAuvParams | None = None
    ipdt_kp: float = IPDT.depth_kp_m_s_per_rad
    ipdt_dead_time_s: float = IPDT.depth_dead_time_s
    actuators: ActuatorConfig = field(default_factory=ActuatorConfig)
    sensors: SensorConfig = field(default_factory=SensorConfig)
    environment: Environment = field(default_factory=Environment)
    disturbance: LoadDisturbance | None = None
    seed: int = 0
    trim: bool = True
    model_backend: ModelBackend = "auto"

    def __post_init__(self) -> None:
        if self.vehicle not in vehicle_names():
            raise ConfigError(f"vehicle={self.vehicle!r} is invalid: must be one of "
                              f"{vehicle_names()}")
        if self.surge not in _SURGE_MODES:
            raise ConfigError(f"surge={self.surge!r} is invalid: must be one of {_SURGE_MODES}")
        dt = finite("physics_dt_s", self.physics_dt_s)
        if not 1e-4 <= dt <= 0.1:
            raise ConfigError(f"physics_dt_s={dt!r} is out of range: must be in [1e-4, 0.1] s")
        if abs(dt * _US_PER_S - round(dt * _US_PER_S)) > 1e-6:
            raise ConfigError(f"physics_dt_s={dt!r} is invalid: must be a whole number of µs")
        finite("initial_depth_m", self.initial_depth_m)
        finite("heading_rad", self.heading_rad)
        u = finite("u_m_s", self.u_m_s)
        if not 0.0 < u <= 2.5:
            raise ConfigError(f"u_m_s={u!r} is out of range: must be in (0, 2.5] m/s "
                              "(the model's forward-flight envelope; 1500 rpm ≈ 1.9 m/s)")
        if self.prop_rpm is not None:
            finite("prop_rpm", self.prop_rpm)
        if self.params is not None and not isinstance(self.params, NpsAuvParams):
            raise ConfigError(f"params must be an NpsAuvParams or None, got "
                              f"{type(self.params).__name__}")
        if finite("ipdt_kp", self.ipdt_kp) == 0.0:
            raise ConfigError("ipdt_kp=0.0 is invalid: the IPDT plant needs a non-zero gain")
        if finite("ipdt_dead_time_s", self.ipdt_dead_time_s) < 0.0:
            raise ConfigError(f"ipdt_dead_time_s={self.ipdt_dead_time_s!r} is invalid: "
                              "must be >= 0 s")
        for name, typ in (("actuators", ActuatorConfig), ("sensors", SensorConfig),
                          ("environment", Environment)):
            if not isinstance(getattr(self, name), typ):
                raise ConfigError(f"{name} must be a {typ.__name__}")
        if self.disturbance is not None:
            if not isinstance(self.disturbance, LoadDisturbance):
                raise ConfigError("disturbance must be a LoadDisturbance or None")
            if (not vehicle_profile(self.vehicle).has_attitude
                    and any(v != 0.0 for v in self.disturbance.tau_body)):
                raise ConfigError(f"disturbance.tau_body is invalid for vehicle="
                                  f"{self.vehicle!r}: a plant without attitude takes only "
                                  "stern_offset_rad")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ConfigError(f"seed={self.seed!r} is invalid: must be an integer >= 0")
        if not isinstance(self.trim, bool):
            raise ConfigError(f"trim={self.trim!r} is invalid: must be a bool")
        if self.model_backend not in MODEL_BACKENDS:
            raise ConfigError(f"model_backend={self.model_backend!r} is invalid: must be one "
                              f"of {MODEL_BACKENDS}")

    @property
    def physics_dt_us(self) -> int:
        """Physics step in whole microseconds."""
        return round(self.physics_dt_s * _US_PER_S)

    def vehicle_params(self) -> NpsAuvParams:
        """The NPS AUV II parameters with the surge mode of this config applied."""
        base = self.params if self.params is not None else NpsAuvParams()
        return replace(base, hold_u=(self.surge == "hold"), u_hold_m_s=self.u_m_s)

    def initial_prop_rpm(self) -> float:
        """Initial propeller command and position, rpm."""
        return self.prop_rpm if self.prop_rpm is not None else rpm_for_speed(self.u_m_s)
