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
3. integrates the vehicle's plant over the step (:class:`sim.vehicles.base.Plant`, built
   by :func:`sim.vehicles.make_plant` for :attr:`SimConfig.vehicle`): the NPS AUV II by
   one RK4 step of its model backend (:mod:`sim.vehicles.npsauv.plant`), the IPDT plant
   exactly (:mod:`sim.vehicles.ipdt`).

The state is kept as a list of Python floats (no numpy arrays per step: the lockstep
loop's per-call overhead matters).

Time is kept as an integer count of microseconds (``HIL_SENSOR.time_usec``), so it never
drifts; ``advance`` therefore takes whole multiples of the physics step.

Vehicles are registered by their profiles (:data:`ipi_mav.vehicles.VEHICLES`; the table
is in :mod:`sim.vehicles`). :class:`SimConfig` and :class:`LoadDisturbance` live in
:mod:`sim.config` and are importable from here too.
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import cast

import numpy as np
from numpy.typing import NDArray

from ipi_mav.errors import ConfigError, SimulationError
from sim.actuators import ActuatorCommand, Actuators
from sim.config import LoadDisturbance, SimConfig, rpm_for_speed
from sim.sensors import Sensors, SensorSample, euler_to_quaternion
from sim.truth import TruthState, body_to_ned
from sim.vehicles import make_plant
from sim.vehicles.npsauv.params import NpsAuvParams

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

_US_PER_S = 1_000_000
#: |pitch| at which advance() stops: 89.9°, just short of the Euler singularity.
_PITCH_LIMIT_RAD = math.radians(89.9)


def _check_state(x: list[float], t_us: int) -> None:
    """Raise :class:`SimulationError` for a non-finite state or a pitch at ±90° (at sim
    time ``t_us`` [µs], only read for the message)."""
    # one sum is non-finite iff a term is (or the finite terms overflow: then the
    # written-out check decides)
    if not math.isfinite(sum(x)) and not _all_finite(x):
        raise SimulationError(
            f"the simulation diverged at t = {t_us / _US_PER_S:.3f} s (non-finite state "
            f"{x}); reduce physics_dt_s or check the parameters"
        )
    if abs(x[4]) >= _PITCH_LIMIT_RAD:
        raise SimulationError(
            f"pitch reached {math.degrees(x[4]):.2f}° at t = {t_us / _US_PER_S:.3f} s: the zyx "
            "Euler kinematics are singular at ±90°, outside the model's envelope; check "
            "the disturbance and the commands"
        )


def _all_finite(x: list[float]) -> bool:
    isfinite = math.isfinite
    return (isfinite(x[0]) and isfinite(x[1]) and isfinite(x[2]) and isfinite(x[3])
            and isfinite(x[4]) and isfinite(x[5]) and isfinite(x[6]) and isfinite(x[7])
            and isfinite(x[8]) and isfinite(x[9]) and isfinite(x[10]) and isfinite(x[11]))


#: What SimCore.snapshot captures (time, steps, state, command, actuator positions,
#: noise-generator state, cached sample, specific force, the plant's own snapshot).
_Snapshot = tuple[int, int, list[float], ActuatorCommand, tuple[float, float, float, float, float],
                  object, "SensorSample | None", "Vec3", object]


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
        self._plant = make_plant(cfg, self._h_s)  # the vehicle's model (sim.vehicles)
        self._x, stern0, prop_trim = self._plant.start()
        self._step = self._plant.stepper()  # the model's step function (fetched once)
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
        return self._plant.backend

    @property
    def params(self) -> NpsAuvParams | None:
        """The NPS AUV II parameters in use (surge mode applied); None for ``"ipdt"``."""
        params = self._plant.params
        return params if isinstance(params, NpsAuvParams) else None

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
        step = self._step
        for _ in range(n):
            u_model = advance_to(target, h)  # exact mean actuator positions over the step
            disturbed = dist_us is not None and t_us >= dist_us
            if disturbed:
                u_model[1] += self._stern_offset
            env = self._env_disturbed if disturbed else self._env
            x = step(t_us / _US_PER_S, x, u_model, h, env)
            t_us += h_us
            self._t_us = t_us
            self._steps += 1
            self._x = x
        _check_state(x, t_us)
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
        return (self._t_us, self._steps, self._x, self._command, self._actuators.positions,
                self._sensors.snapshot(), self._sample, self._accel_body,
                self._plant.snapshot())

    def restore(self, snapshot: object) -> None:
        """Return to the state captured by :meth:`snapshot` (of this core)."""
        snap = cast(_Snapshot, snapshot)
        (self._t_us, self._steps, self._x, self._command, _, _, self._sample,
         self._accel_body, _) = snap
        self._truth = None
        self._actuators.reset(ActuatorCommand(*snap[4]))  # positions are within the limits
        self._sensors.restore(snap[5])
        self._plant.restore(snap[8])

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
            velocity_ned_m_s=body_to_ned(v_body, phi, theta, psi),
            rates_body_rad_s=(x[9], x[10], x[11]),
            specific_force_body_m_s2=self._specific_force(),
            depth_m=x[2],
            actuators=self._actuators.position_command(),
        )
        return truth

