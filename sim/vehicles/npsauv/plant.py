"""The NPS AUV II as a :class:`sim.vehicles.base.Plant`: its model backend and its start.

The model is the 6-DOF right-hand side of :mod:`sim.vehicles.npsauv.dynamics`, stepped
by one classical RK4 step of the fast kernel
(:meth:`sim.vehicles.npsauv.dynamics_fast.FastNpsAuv.rk4_step`, tested against the
reference :func:`sim.vehicles.npsauv.dynamics.rhs` to round-off) or the same kernel
compiled by numba (:class:`sim.vehicles.npsauv.dynamics_jit.JitNpsAuv`, bit-identical);
:attr:`sim.config.SimConfig.model_backend` and :mod:`sim.vehicles.npsauv.model_backend`
choose. It starts from level straight flight at ``SimConfig.initial_depth_m`` (an exact
equilibrium at neutral buoyancy with the planes at zero), or from the straight level
trim of :func:`sim.vehicles.npsauv.trim.trim_level` when that is not an equilibrium.
Surge is held at ``u_m_s`` (``surge="hold"``) or free, driven by the propeller.
"""

from __future__ import annotations

from dataclasses import replace

from sim.config import SimConfig
from sim.environment import Environment
from sim.sensors import ned_to_body
from sim.vehicles.base import PlantStart, StepFunction
from sim.vehicles.npsauv.dynamics import initial_state
from sim.vehicles.npsauv.model_backend import VehicleModel, make_model
from sim.vehicles.npsauv.params import NpsAuvParams
from sim.vehicles.npsauv.trim import trim_level

__all__ = ["NpsAuvPlant", "make_plant"]


def _needs_trim(params: NpsAuvParams, env: Environment) -> bool:
    """False when level flight with zero planes is exactly an equilibrium."""
    xg, yg, _ = params.r_g_m
    xb, yb, _ = params.r_b_m
    return (params.weight_n != params.buoyancy_n or xg != 0.0 or yg != 0.0 or xb != 0.0
            or yb != 0.0 or any(v != 0.0 for v in env.tau_ext_body)
            or (env.rho_kg_m3 is not None and env.rho_kg_m3 != params.rho_kg_m3))


def initial_npsauv(cfg: SimConfig, params: NpsAuvParams) -> PlantStart:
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


class NpsAuvPlant:
    """The NPS AUV II plant of one run (the model is stateless: snapshots are empty)."""

    def __init__(self, config: SimConfig) -> None:
        self._config = config
        self._params = config.vehicle_params()
        self._start = initial_npsauv(config, self._params)
        self._model: VehicleModel = make_model(self._params, config.model_backend)

    @property
    def backend(self) -> str:
        """``"python"`` or ``"numba"``."""
        return self._model.backend

    @property
    def params(self) -> NpsAuvParams:
        """The parameters in use (surge mode applied)."""
        return self._params

    def start(self) -> PlantStart:
        """The initial state, trim stern plane and trim propeller."""
        x, stern, prop = self._start
        return list(x), stern, prop

    def stepper(self) -> StepFunction:
        """The backend's RK4 step (a bound method: no call in between)."""
        return self._model.rk4_step

    def snapshot(self) -> object:
        """None: the model holds no state between steps."""
        return None

    def restore(self, snapshot: object) -> None:
        """Nothing to restore."""


def make_plant(config: SimConfig, dt_s: float) -> NpsAuvPlant:
    """The plant factory of ``"npsauv"`` (``dt_s`` is not needed: RK4 takes it per step)."""
    return NpsAuvPlant(config)
