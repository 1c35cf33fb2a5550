"""The stepping simulator core shared by both vehicles: command in, physics, sensors out.

:class:`SimCore` is the sans-IO heart of ``ipi-mav sim``: no sockets, no clock, no
threads. Time advances only when the caller says so (:meth:`SimCore.advance`), and
every random number comes from a generator seeded by :attr:`SimConfig.seed`, so a run is
bit-reproducible for a seed whatever the wall-clock pace of the shell around it.

The loop a shell runs (the lockstep MAVLink process calls it at 100 Hz)::

    core = SimCore(SimConfig(...))
    while ...:
        sample = core.sensors()          # -> HIL_SENSOR (time_usec = sim time)
        truth = core.truth()             # -> HIL_STATE_QUATERNION
        core.set_command(ActuatorCommand(stern_rad=..., prop_rpm=...))  # <- HIL_ACTUATOR_CONTROLS
        core.advance(0.01)

Inside :meth:`~SimCore.advance` the interval is cut into fixed physics steps of
:attr:`SimConfig.physics_dt_s` (independent of the caller's rate). Each physics step

1. moves the actuators toward the held command (:class:`sim.actuators.Actuators`:
   saturation, exact first-order lag, rate limit) and feeds the model the exact time
   average of each actuator's path over the step (held constant through the RK4 stages);
2. adds the load disturbance once its start time is reached (a stern-plane offset and/or
   a body force/moment in :class:`sim.environment.Environment`);
3. integrates the vehicle: the NPS AUV II by one classical RK4 step of the fast
   right-hand side (:meth:`sim.vehicles.npsauv.dynamics_fast.FastNpsAuv.rk4_step`, tested against
   the
   reference :func:`sim.vehicles.npsauv.dynamics.rhs` to round-off, or the same kernel compiled by
   numba,
   :class:`sim.vehicles.npsauv.dynamics_jit.JitNpsAuv`, bit-identical;
   :attr:`SimConfig.model_backend`
   and :mod:`sim.vehicles.npsauv.model_backend` choose), or the pure IPDT plant exactly
   (:class:`sim.vehicles.ipdt.IpdtPlant`).

The state is kept as a list of Python floats (no numpy arrays per step: the lockstep
loop's per-call overhead matters).

Time is kept as an integer count of microseconds (``HIL_SENSOR.time_usec``), so it never
drifts; ``advance`` therefore takes whole multiples of the physics step.

Vehicles
--------
``"npsauv"``
    The NPS AUV II 6-DOF model (:mod:`sim.vehicles.npsauv.dynamics`), from level straight flight at
    :attr:`SimConfig.initial_depth_m` (an exact equilibrium at neutral buoyancy with the
    planes at zero). Surge either held at ``u_m_s`` (``surge="hold"``, the paper's
    constant-speed assumption) or free, driven by the propeller command
    (``surge="free"``; :func:`rpm_for_speed` gives the cruise rpm).
``"ipdt"``
    ``depth' = Kp · δs(t − d)`` (:mod:`sim.vehicles.ipdt`) with the stern-plane actuator
    position as input; position, attitude and rates stay zero/level, the body heave
    velocity is the depth rate.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass, field, replace
from typing import Literal, NamedTuple, cast

import numpy as np
from numpy.typing import NDArray

from ipi_mav.errors import ConfigError, SimulationError
from sim.actuators import ActuatorCommand, ActuatorConfig, Actuators
from sim.environment import Environment
from sim.sensors import SensorConfig, Sensors, SensorSample, euler_to_quaternion, ned_to_body
from sim.vehicles.ipdt import IpdtPlant
from sim.vehicles.npsauv.dynamics import initial_state
from sim.vehicles.npsauv.dynamics import rpm_for_speed as _rpm_for_speed
from sim.vehicles.npsauv.model_backend import MODEL_BACKENDS, ModelBackend, VehicleModel, make_model
from sim.vehicles.npsauv.params import NpsAuvParams
from sim.vehicles.npsauv.trim import trim_level

__all__ = [
    "ActuatorCommand",
    "LoadDisturbance",
    "SimConfig",
    "SimCore",
    "TruthState",
    "rpm_for_speed",
]

Vec3 = tuple[float, float, float]
_Five = tuple[float, float, float, float, float]  # actuator values, model input order
Vehicle = Literal["npsauv", "ipdt"]
SurgeMode = Literal["hold", "free"]

_VEHICLES = ("npsauv", "ipdt")
_SURGE_MODES = ("hold", "free")
_US_PER_S = 1_000_000
#: |pitch| at which advance() stops: 89.9°, just short of the Euler singularity.
_PITCH_LIMIT_RAD = math.radians(89.9)


def rpm_for_speed(u_m_s: float) -> float:
    """Propeller speed (rpm) for a straight-line cruise at ``u_m_s`` (m/s).

    Thrust balances axial drag at ``u = 0.012 · n`` with n in rad/s (reference notes
    §2.2), i.e. ``n_rpm = u / 0.012 · 60 / (2π) ≈ 795.8 · u``: 636.6 rpm at 0.8 m/s.
    Uses the default :class:`~sim.vehicles.npsauv.params.NpsAuvParams` propeller constant.
    """
    return _rpm_for_speed(u_m_s)


def _finite(name: str, value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ConfigError(f"{name}={value!r} is invalid: must be a finite number")
    return float(value)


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
        if _finite("start_s", self.start_s) < 0.0:
            raise ConfigError(f"start_s={self.start_s!r} is invalid: must be >= 0 s")
        _finite("stern_offset_rad", self.stern_offset_rad)
        if len(self.tau_body) != 6:
            raise ConfigError(f"tau_body={self.tau_body!r} is invalid: needs 6 values "
                              "(X, Y, Z in N; K, M, N in N·m)")
        for i, v in enumerate(self.tau_body):
            _finite(f"tau_body[{i}]", v)


@dataclass(frozen=True, slots=True)
class SimConfig:
    """Everything a :class:`SimCore` run depends on (with ``seed``, the whole run).

    Parameters
    ----------
    vehicle
        ``"npsauv"`` (default) or ``"ipdt"``.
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

    vehicle: Vehicle = "npsauv"
    physics_dt_s: float = 0.01
    initial_depth_m: float = 20.0
    heading_rad: float = 0.0
    surge: SurgeMode = "hold"
    u_m_s: float = 0.8
    prop_rpm: float | None = None
    params: NpsAuvParams | None = None
    ipdt_kp: float = 0.0506
    ipdt_dead_time_s: float = 6.0
    actuators: ActuatorConfig = field(default_factory=ActuatorConfig)
    sensors: SensorConfig = field(default_factory=SensorConfig)
    environment: Environment = field(default_factory=Environment)
    disturbance: LoadDisturbance | None = None
    seed: int = 0
    trim: bool = True
    model_backend: ModelBackend = "auto"

    def __post_init__(self) -> None:
        if self.vehicle not in _VEHICLES:
            raise ConfigError(f"vehicle={self.vehicle!r} is invalid: must be one of {_VEHICLES}")
        if self.surge not in _SURGE_MODES:
            raise ConfigError(f"surge={self.surge!r} is invalid: must be one of {_SURGE_MODES}")
        dt = _finite("physics_dt_s", self.physics_dt_s)
        if not 1e-4 <= dt <= 0.1:
            raise ConfigError(f"physics_dt_s={dt!r} is out of range: must be in [1e-4, 0.1] s")
        if abs(dt * _US_PER_S - round(dt * _US_PER_S)) > 1e-6:
            raise ConfigError(f"physics_dt_s={dt!r} is invalid: must be a whole number of µs")
        _finite("initial_depth_m", self.initial_depth_m)
        _finite("heading_rad", self.heading_rad)
        u = _finite("u_m_s", self.u_m_s)
        if not 0.0 < u <= 2.5:
            raise ConfigError(f"u_m_s={u!r} is out of range: must be in (0, 2.5] m/s "
                              "(the model's forward-flight envelope; 1500 rpm ≈ 1.9 m/s)")
        if self.prop_rpm is not None:
            _finite("prop_rpm", self.prop_rpm)
        if self.params is not None and not isinstance(self.params, NpsAuvParams):
            raise ConfigError(f"params must be an NpsAuvParams or None, got "
                              f"{type(self.params).__name__}")
        if _finite("ipdt_kp", self.ipdt_kp) == 0.0:
            raise ConfigError("ipdt_kp=0.0 is invalid: the IPDT plant needs a non-zero gain")
        if _finite("ipdt_dead_time_s", self.ipdt_dead_time_s) < 0.0:
            raise ConfigError(f"ipdt_dead_time_s={self.ipdt_dead_time_s!r} is invalid: "
                              "must be >= 0 s")
        for name, typ in (("actuators", ActuatorConfig), ("sensors", SensorConfig),
                          ("environment", Environment)):
            if not isinstance(getattr(self, name), typ):
                raise ConfigError(f"{name} must be a {typ.__name__}")
        if self.disturbance is not None:
            if not isinstance(self.disturbance, LoadDisturbance):
                raise ConfigError("disturbance must be a LoadDisturbance or None")
            if self.vehicle == "ipdt" and any(v != 0.0 for v in self.disturbance.tau_body):
                raise ConfigError("disturbance.tau_body is invalid for vehicle='ipdt': the "
                                  "IPDT plant takes only stern_offset_rad")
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


class TruthState(NamedTuple):
    """Ground truth at one sim time (what ``HIL_STATE_QUATERNION`` carries; immutable).

    A named tuple rather than a frozen dataclass, like :class:`sim.sensors.SensorSample`:
    it is built at the truth rate, and a tuple is built several times faster.

    Attributes
    ----------
    time_usec
        Sim time, µs.
    position_ned_m
        (north, east, down) position, m; down = depth.
    euler_rad
        (φ, θ, ψ) zyx Euler angles, rad; θ > 0 nose up.
    quaternion
        Attitude (w, x, y, z), body to NED.
    velocity_body_m_s
        (u, v, w) velocity over ground in body axes, m/s.
    velocity_ned_m_s
        The same in NED, m/s (the third component is the depth rate).
    rates_body_rad_s
        (p, q, r), rad/s.
    specific_force_body_m_s2
        Acceleration minus gravity in body axes, m/s² (the mean acceleration over the last
        :meth:`SimCore.advance` plus ω × v; (0, 0, −g) at rest).
    depth_m
        Depth, m, positive down.
    actuators
        *Actual* actuator positions (rad, rpm) after saturation, lag and rate limit,
        without the disturbance offset.
    """

    time_usec: int
    position_ned_m: Vec3
    euler_rad: Vec3
    quaternion: tuple[float, float, float, float]
    velocity_body_m_s: Vec3
    velocity_ned_m_s: Vec3
    rates_body_rad_s: Vec3
    specific_force_body_m_s2: Vec3
    depth_m: float
    actuators: ActuatorCommand

    @property
    def time_s(self) -> float:
        """Sim time, s."""
        return self.time_usec / _US_PER_S


def _body_to_ned(v: Vec3, phi: float, theta: float, psi: float) -> Vec3:
    cphi, sphi = math.cos(phi), math.sin(phi)
    cth, sth = math.cos(theta), math.sin(theta)
    cpsi, spsi = math.cos(psi), math.sin(psi)
    x, y, z = v
    # R_zyx(φ, θ, ψ) · v (Fossen 2021, eq. 2.18)
    return (
        cpsi * cth * x + (cpsi * sth * sphi - spsi * cphi) * y
        + (cpsi * sth * cphi + spsi * sphi) * z,
        spsi * cth * x + (spsi * sth * sphi + cpsi * cphi) * y
        + (spsi * sth * cphi - cpsi * sphi) * z,
        -sth * x + cth * sphi * y + cth * cphi * z,
    )


def _all_finite(x: list[float]) -> bool:
    isfinite = math.isfinite
    return (isfinite(x[0]) and isfinite(x[1]) and isfinite(x[2]) and isfinite(x[3])
            and isfinite(x[4]) and isfinite(x[5]) and isfinite(x[6]) and isfinite(x[7])
            and isfinite(x[8]) and isfinite(x[9]) and isfinite(x[10]) and isfinite(x[11]))


def _needs_trim(params: NpsAuvParams, env: Environment) -> bool:
    """False when level flight with zero planes is exactly an equilibrium."""
    xg, yg, _ = params.r_g_m
    xb, yb, _ = params.r_b_m
    return (params.weight_n != params.buoyancy_n or xg != 0.0 or yg != 0.0 or xb != 0.0
            or yb != 0.0 or any(v != 0.0 for v in env.tau_ext_body)
            or (env.rho_kg_m3 is not None and env.rho_kg_m3 != params.rho_kg_m3))


def _initial_npsauv(cfg: SimConfig, params: NpsAuvParams) -> tuple[list[float], float,
                                                                   float | None]:
    """Initial state, stern plane and (free surge) trim rpm of the NPS AUV II."""
    env = cfg.environment
    if not (cfg.trim and _needs_trim(params, env)):
        x0 = initial_state(params, depth_m=cfg.initial_depth_m, speed_m_s=cfg.u_m_s,
                           heading_rad=cfg.heading_rad, env=env)
        return [float(v) for v in x0], 0.0, None
    still = replace(env, current_ned_m_s=(0.0, 0.0, 0.0))
    tp = trim_level(params, depth_m=cfg.initial_depth_m, speed_m_s=cfg.u_m_s,
                    heading_rad=cfg.heading_rad, env=still)
    x = [float(v) for v in tp.x]
    vc = ned_to_body(env.current_ned_m_s, 0.0, tp.pitch_rad, cfg.heading_rad)
    x[6] += vc[0]
    x[7] += vc[1]
    x[8] += vc[2]
    return x, tp.stern_plane_rad, (None if params.hold_u else tp.prop_rpm)


#: What SimCore.snapshot captures (time, steps, state, command, actuator positions,
#: noise-generator state, cached sample, specific force, IPDT plant copy).
_Snapshot = tuple[int, int, list[float], ActuatorCommand, tuple[float, float, float, float, float],
                  object, "SensorSample | None", "Vec3", "IpdtPlant | None"]


def _copy_ipdt(plant: IpdtPlant) -> IpdtPlant:
    """An independent copy of an IPDT plant (its delay line is its only mutable member)."""
    dup = copy.copy(plant)
    dup._buf = copy.copy(plant._buf)
    return dup


class SimCore:
    """Stepping simulator: actuators, vehicle (NPS AUV II or IPDT), disturbance, sensors.

    Parameters
    ----------
    config
        The run's configuration; default :class:`SimConfig()`.

    Notes
    -----
    Deterministic: the same config (seed included) and the same sequence of calls give
    bit-identical results. :meth:`sensors` draws noise once per sim time: repeated calls
    without an :meth:`advance` in between return the same sample.
    """

    def __init__(self, config: SimConfig | None = None) -> None:
        cfg = config if config is not None else SimConfig()
        self._config = cfg
        self._h_us = cfg.physics_dt_us
        self._h_s = self._h_us / _US_PER_S
        self._t_us = 0
        self._steps = 0
        self._dt_ok_s = math.nan  # the last validated advance() interval, and its steps
        self._dt_ok_n = 0
        prop0 = cfg.initial_prop_rpm()
        stern0 = 0.0
        self._x: list[float]
        self._params: NpsAuvParams | None = None
        if cfg.vehicle == "npsauv":
            self._params = cfg.vehicle_params()
            self._x, stern0, prop_trim = _initial_npsauv(cfg, self._params)
            if prop_trim is not None and cfg.prop_rpm is None:
                prop0 = prop_trim
        self._command = ActuatorCommand(stern_rad=stern0, prop_rpm=prop0)
        # the last command advanced under and its saturation (a command holds for many steps)
        self._saturated: tuple[ActuatorCommand, _Five] | None = None
        self._actuators = Actuators(cfg.actuators, initial=self._command)
        self._sensors = Sensors(cfg.sensors, seed=cfg.seed)
        self._sample: SensorSample | None = None
        self._truth: TruthState | None = None  # truth() of the current sim time, once built
        self._gravity_m_s2 = cfg.sensors.gravity_m_s2
        dist = cfg.disturbance
        self._dist_start_us = (None if dist is None
                               else math.ceil(dist.start_s * _US_PER_S - 1e-6))
        self._stern_offset = 0.0 if dist is None else dist.stern_offset_rad
        self._env = cfg.environment
        self._env_disturbed = cfg.environment
        if dist is not None and any(v != 0.0 for v in dist.tau_body):
            tau = tuple(a + b for a, b in zip(cfg.environment.tau_ext_body, dist.tau_body,
                                              strict=True))
            self._env_disturbed = replace(cfg.environment, tau_ext_body=tau)  # type: ignore[arg-type]
        self._accel_body: Vec3 = (0.0, 0.0, 0.0)
        self._plant: IpdtPlant | None = None
        self._model: VehicleModel | None = None
        if cfg.vehicle == "ipdt":
            self._plant = IpdtPlant(kp=cfg.ipdt_kp, dead_time_s=cfg.ipdt_dead_time_s,
                                    dt_s=self._h_s, initial_output=cfg.initial_depth_m)
            self._x = [0.0] * 12
            self._x[2] = cfg.initial_depth_m
            self._x[5] = cfg.heading_rad
        else:
            assert self._params is not None
            self._model = make_model(self._params, cfg.model_backend)

    # -- read-only views -------------------------------------------------------------
    @property
    def config(self) -> SimConfig:
        """The configuration of this run."""
        return self._config

    @property
    def t_s(self) -> float:
        """Sim time, s."""
        return self._t_us / _US_PER_S

    @property
    def time_usec(self) -> int:
        """Sim time, whole µs (``HIL_SENSOR.time_usec``)."""
        return self._t_us

    @property
    def physics_steps(self) -> int:
        """Physics steps taken since t = 0."""
        return self._steps

    @property
    def command(self) -> ActuatorCommand:
        """The command currently held."""
        return self._command

    @property
    def model_backend(self) -> str | None:
        """The backend stepping the NPS AUV II (``"python"`` or ``"numba"``); None for IPDT."""
        return None if self._model is None else self._model.backend

    @property
    def params(self) -> NpsAuvParams | None:
        """The NPS AUV II parameters in use (surge mode applied); None for ``"ipdt"``."""
        return self._params

    def state_vector(self) -> NDArray[np.float64]:
        """A copy of the 12 states ``[N, E, D, φ, θ, ψ, u, v, w, p, q, r]`` (model layout)."""
        return np.array(self._x, dtype=np.float64)

    # -- inputs ----------------------------------------------------------------------
    def set_command(self, cmd: ActuatorCommand) -> None:
        """Hold ``cmd`` from now on (until the next call). Out-of-range values saturate."""
        if not isinstance(cmd, ActuatorCommand):
            raise ConfigError(f"cmd must be an ActuatorCommand, got {type(cmd).__name__}")
        self._command = cmd

    # -- stepping --------------------------------------------------------------------
    def _steps_for(self, dt_s: float) -> int:
        """Physics steps in ``dt_s`` (validated; remembered for the next call)."""
        if not (isinstance(dt_s, (int, float)) and math.isfinite(dt_s) and dt_s > 0.0):
            raise ConfigError(f"dt_s={dt_s!r} is invalid: must be finite and > 0 s")
        dt_us = round(dt_s * _US_PER_S)
        n, rem = divmod(dt_us, self._h_us)
        if n == 0 or rem != 0 or abs(dt_s * _US_PER_S - dt_us) > 1e-3:
            raise ConfigError(
                f"dt_s={dt_s!r} is invalid: must be a whole multiple of physics_dt_s="
                f"{self._config.physics_dt_s} s"
            )
        self._dt_ok_s, self._dt_ok_n = float(dt_s), n
        return n

    def advance(self, dt_s: float) -> None:
        """Advance sim time by ``dt_s`` in fixed physics steps.

        Parameters
        ----------
        dt_s
            Interval, s; a positive whole multiple of ``physics_dt_s`` (to 1 µs).

        Raises
        ------
        ConfigError
            If ``dt_s`` is not a positive multiple of the physics step.
        SimulationError
            If the state becomes non-finite or leaves the model's envelope (pitch ±90°).
        """
        # the interval of the previous call (a plain float) is already validated
        n = (self._dt_ok_n if type(dt_s) is float and dt_s == self._dt_ok_s
             else self._steps_for(dt_s))
        x = self._x
        v_start = (x[6], x[7], x[8])
        act = self._actuators
        advance_to = act.advance_to
        h, h_us = self._h_s, self._h_us
        t_us = self._t_us
        # (the command is validated when built; saturated once per command object)
        cmd, sat = self._command, self._saturated
        if sat is None or sat[0] is not cmd:
            sat = self._saturated = (cmd, act.saturate(cmd))
        target = sat[1]
        dist_us = self._dist_start_us
        plant, model = self._plant, self._model
        for _ in range(n):
            u_model = advance_to(target, h)  # exact mean actuator positions over the step
            disturbed = dist_us is not None and t_us >= dist_us
            if plant is not None:
                stern = u_model[1]
                if disturbed:
                    stern += self._stern_offset
                x = list(x)
                x[2] = plant.step(stern)
                x[8] = plant.rate
            else:
                assert model is not None
                if disturbed:
                    u_model[1] += self._stern_offset
                env = self._env_disturbed if disturbed else self._env
                x = model.rk4_step(t_us / _US_PER_S, x, u_model, h, env)
            t_us += h_us
            self._t_us = t_us
            self._steps += 1
            self._x = x
        # one sum is non-finite iff a term is (or the finite terms overflow: then the
        # written-out check below decides)
        if not math.isfinite(sum(x)) and not _all_finite(x):
            raise SimulationError(
                f"the simulation diverged at t = {self.t_s:.3f} s (non-finite state "
                f"{x}); reduce physics_dt_s or check the parameters"
            )
        if abs(x[4]) >= _PITCH_LIMIT_RAD:
            raise SimulationError(
                f"pitch reached {math.degrees(x[4]):.2f}° at t = {self.t_s:.3f} s: the zyx "
                "Euler kinematics are singular at ±90°, outside the model's envelope; check "
                "the disturbance and the commands"
            )
        self._sample = self._truth = None
        # specific force: mean kinematic acceleration over the interval (body derivative
        # plus omega x v) minus gravity, in body axes
        inv = 1.0 / (n * h)
        u_, v_, w_ = x[6], x[7], x[8]
        p_, q_, r_ = x[9], x[10], x[11]
        self._accel_body = (
            (u_ - v_start[0]) * inv + q_ * w_ - r_ * v_,
            (v_ - v_start[1]) * inv + r_ * u_ - p_ * w_,
            (w_ - v_start[2]) * inv + p_ * v_ - q_ * u_,
        )

    # -- snapshots (lockstep speculation, sim/sitl_core.py) ----------------------------
    def snapshot(self) -> object:
        """An opaque copy of everything :meth:`set_command`, :meth:`advance` and
        :meth:`sensors` change (state, time, actuator positions, noise generator).

        :meth:`restore` puts it back, so that advancing, restoring and advancing again
        gives bit-identical results to advancing once. Cheap (no deep copies: the state
        list is replaced, never mutated, by :meth:`advance`).
        """
        plant = self._plant
        ipdt = None if plant is None else _copy_ipdt(plant)
        return (self._t_us, self._steps, self._x, self._command, self._actuators.positions,
                self._sensors.snapshot(), self._sample, self._accel_body, ipdt)

    def restore(self, snapshot: object) -> None:
        """Return to the state captured by :meth:`snapshot` (of this core)."""
        snap = cast(_Snapshot, snapshot)
        (self._t_us, self._steps, self._x, self._command, _, _, self._sample,
         self._accel_body, _) = snap
        self._truth = None
        self._actuators.reset(ActuatorCommand(*snap[4]))  # positions are within the limits
        self._sensors.restore(snap[5])
        if snap[8] is not None:
            self._plant = _copy_ipdt(snap[8])

    # -- outputs ---------------------------------------------------------------------
    def _specific_force(self) -> Vec3:
        x = self._x
        phi, theta = x[3], x[4]
        g = self._gravity_m_s2
        cth = math.cos(theta)
        a = self._accel_body
        return (a[0] + g * math.sin(theta), a[1] - g * cth * math.sin(phi),
                a[2] - g * cth * math.cos(phi))

    def sensors(self) -> SensorSample:
        """The sensor sample at the current sim time (noise drawn once per sim time)."""
        sample = self._sample
        if sample is None:
            x = self._x
            phi, theta = x[3], x[4]
            g = self._gravity_m_s2
            cth = math.cos(theta)
            a = self._accel_body
            # the specific force of _specific_force(), inline
            sample = self._sample = self._sensors.read(
                self._t_us, x[2], phi, theta, x[5], x[9], x[10], x[11],
                a[0] + g * math.sin(theta), a[1] - g * cth * math.sin(phi),
                a[2] - g * cth * math.cos(phi))
        return sample

    def truth(self) -> TruthState:
        """Ground truth at the current sim time (built once per sim time, like
        :meth:`sensors`: the SITL sends it and writes it to the truth CSV)."""
        truth = self._truth
        if truth is not None:
            return truth
        x = self._x
        phi, theta, psi = x[3], x[4], x[5]
        v_body = (x[6], x[7], x[8])
        truth = self._truth = TruthState(
            time_usec=self._t_us,
            position_ned_m=(x[0], x[1], x[2]),
            euler_rad=(phi, theta, psi),
            quaternion=euler_to_quaternion(phi, theta, psi),
            velocity_body_m_s=v_body,
            velocity_ned_m_s=_body_to_ned(v_body, phi, theta, psi),
            rates_body_rad_s=(x[9], x[10], x[11]),
            specific_force_body_m_s2=self._specific_force(),
            depth_m=x[2],
            actuators=self._actuators.position_command(),
        )
        return truth

