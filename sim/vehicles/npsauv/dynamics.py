"""NPS AUV II 6-DOF right-hand side: the plain numpy REFERENCE implementation.

Healey & Lienard (1993), IEEE J. Oceanic Eng. 18(3):327-339, as transcribed
in Fossen's MSS ``npsauv.m``; the equations are written out in
``shared/reference/npsauv-model.md`` §2.2 and ``docs/npsauv.md``. This module
is written for clarity, one term group per function, and is the yardstick the
fast implementation (:mod:`sim.vehicles.npsauv.dynamics_fast`) is tested against.

Equations of motion (Fossen 2021, Ch. 10, relative-velocity form for a
constant irrotational current)::

    M nu_r_dot = tau_RB(nu_r) + tau_hyd(nu_r) + tau_ctl(nu_r, delta, n)
                 + tau_cf(nu_r) + tau_g(eta) + tau_ext
    nu_dot     = nu_r_dot + nu_c_dot,    nu_c_dot = [-omega x v_c_body; 0]
    eta_dot    = J(eta) nu

with ``nu_r = nu - [R^T v_c_ned; 0]`` and ``M = M_RB + M_A`` constant.

State and input layout
----------------------
``x`` (12): ``[N, E, D, phi, theta, psi, u, v, w, p, q, r]`` -- eta in NED
(m, rad; D is depth, positive down), then nu in body axes (m/s, rad/s, over
ground). ``u`` (5): the *actual* actuator positions ``[delta_r, delta_s,
delta_bp, delta_bs, n]`` (rad, rad, rad, rad, rpm). ``rhs`` clips nothing:
saturation, lag and rate limits belong to the actuator model.

Signs: delta_s > 0 (stern planes trailing edge down) dives, bow planes > 0
climb, delta_r > 0 turns to port (psi decreases); see the reference §2.1.

Held surge (``params.hold_u``)
------------------------------
The surge speed through the water is ``params.u_hold_m_s`` (a perfect speed
loop): ``x[6]`` is *not read*; the model uses ``u = u_hold + u_c,body`` over
ground. The surge row is dropped and the 5x5 lower block of M is solved for
``v..r`` (the speed loop supplies whatever surge force it takes); the
propeller is at its self-propulsion point, so the wake factor epsilon = 0 and
``n`` is ignored. ``xdot[6]`` is ``nu_c_dot[0]`` (0 without current), so an
``x[6]`` initialised by :func:`initial_state` keeps equal to the ground surge.

Singularity guards (the only deviations from the published formulas)
--------------------------------------------------------------------
* Propeller thrust and drag: the published ``q2 u^2 Cd0 (eta_p|eta_p| - 1)``
  with ``eta_p = k n / u`` is singular at u = 0 (MSS adds 1e-10 to u) and for
  u < 0 flips both thrust and drag. For u > 0 it equals
  ``q2 Cd0 (k^2 n|n| - u^2)``; we use ``q2 Cd0 (k^2 n|n| - u|u|)`` everywhere:
  identical for u > 0, finite at u = 0, drag opposing motion for u < 0.
* Wake factor epsilon: eta_p uses ``u_safe = sgn+(u) max(|u|, U_EPS_M_S)``
  (sgn+(0) = +1), and ``1 + C_t`` is clamped at 0 before the square root
  (strong reverse thrust). Identical to the published formula for
  ``u >= U_EPS_M_S`` and ``1 + C_t >= 0``. In hold-u mode epsilon = 0.
* Cross-flow: a strip with zero local cross-flow speed contributes 0 (the
  limit of ``c v_l / U_cf`` as U_cf -> 0).
* Kinematics: :func:`sim.kinematics.Tzyx` raises at pitch +-90 deg.

The K'prop term is taken as ``q3 u^2 K'prop`` (published: ``u^3``, not
dimensionally a moment); K'prop = 0, so results are unchanged.

The model's envelope is forward flight (u > 0) at moderate angles; the
coefficients' nominal speed is not published (MSS demos run ~1.6 m/s).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ipi_mav.errors import ConfigError
from sim.environment import Environment
from sim.kinematics import Rzyx, Tzyx
from sim.vehicles.npsauv.forces import (
    U_EPS_M_S,
    mass_matrix,
    mass_matrix_shared,
    prime_scales,
    tau_control,
    tau_crossflow,
    tau_hydrodynamic,
    tau_restoring,
    tau_rigid_body,
    wake_factor,
    water_density,
)
from sim.vehicles.npsauv.params import NpsAuvParams

__all__ = [
    "INPUT_NAMES",
    "N_INPUTS",
    "N_STATES",
    "STATE_NAMES",
    "U_EPS_M_S",
    "initial_state",
    "mass_matrix",
    "prime_scales",
    "rhs",
    "rpm_for_speed",
    "speed_for_rpm",
    "tau_control",
    "tau_crossflow",
    "tau_hydrodynamic",
    "tau_restoring",
    "tau_rigid_body",
    "wake_factor",
]

#: Names of the 12 states, unit-suffixed (CSV headers).
STATE_NAMES: tuple[str, ...] = (
    "north_m", "east_m", "down_m", "roll_rad", "pitch_rad", "yaw_rad",
    "u_m_s", "v_m_s", "w_m_s", "p_rad_s", "q_rad_s", "r_rad_s",
)
#: Names of the 5 inputs (actual actuator positions), unit-suffixed.
INPUT_NAMES: tuple[str, ...] = (
    "rudder_rad", "stern_plane_rad", "bow_plane_port_rad", "bow_plane_stbd_rad", "prop_rpm",
)
N_STATES = 12
N_INPUTS = 5

_RPM_TO_RAD_S = 2.0 * math.pi / 60.0

Vec = NDArray[np.float64]


def _as_vector(name: str, a: ArrayLike, n: int) -> Vec:
    arr = np.asarray(a, dtype=np.float64)
    if arr.shape != (n,):
        raise ConfigError(f"{name} must have shape ({n},), got {arr.shape}")
    return arr


def rhs(
    t_s: float,
    x: ArrayLike,
    u: ArrayLike,
    params: NpsAuvParams,
    env: Environment | None = None,
) -> Vec:
    """State derivative of the NPS AUV II (reference implementation).

    Parameters
    ----------
    t_s : float
        Time (s). The model is autonomous; ``t_s`` is accepted for the
        python-control ``updfcn(t, x, u, params)`` signature.
    x : array_like, shape (12,)
        ``[N, E, D, phi, theta, psi, u, v, w, p, q, r]`` (m, rad, m/s, rad/s).
    u : array_like, shape (5,)
        Actual actuator positions ``[delta_r, delta_s, delta_bp, delta_bs]``
        (rad) and ``n`` (rpm). Not clipped.
    params : NpsAuvParams
    env : Environment, optional
        Current, external load, density; default still water.

    Returns
    -------
    ndarray, shape (12,)
        ``[eta_dot, nu_dot]``.

    Raises
    ------
    ConfigError
        If ``x`` or ``u`` has the wrong shape.
    SimulationError
        At pitch +-90 deg (Euler singularity).
    """
    del t_s
    env = Environment() if env is None else env
    xv = _as_vector("x", x, N_STATES)
    act = _as_vector("u", u, N_INPUTS)
    rho = water_density(params, env)
    eta = xv[:6]
    nu = xv[6:].copy()
    phi, theta, psi = float(eta[3]), float(eta[4]), float(eta[5])
    rot = Rzyx(phi, theta, psi)
    v_c_body = rot.T @ np.array(env.current_ned_m_s, dtype=np.float64)
    if params.hold_u:
        nu[0] = params.u_hold_m_s + v_c_body[0]
    nu_r = nu - np.concatenate([v_c_body, np.zeros(3)])
    omega = nu[3:]
    nu_c_dot = np.concatenate([-np.cross(omega, v_c_body), np.zeros(3)])

    tau = (tau_rigid_body(nu_r, params)
           + tau_hydrodynamic(nu_r, params, rho)
           + tau_control(nu_r, act, params, rho)
           + tau_crossflow(nu_r, params, rho)
           + tau_restoring(eta, params, rho)
           + np.array(env.tau_ext_body, dtype=np.float64))
    m_mat = mass_matrix_shared(params, rho)
    nu_r_dot = np.zeros(6, dtype=np.float64)
    if params.hold_u:
        nu_r_dot[1:] = np.linalg.solve(m_mat[1:, 1:], tau[1:])
    else:
        nu_r_dot[:] = np.linalg.solve(m_mat, tau)
    nu_dot = nu_r_dot + nu_c_dot

    eta_dot = np.concatenate([rot @ nu[:3], Tzyx(phi, theta) @ nu[3:]])
    return np.concatenate([eta_dot, nu_dot])


def rpm_for_speed(speed_m_s: float, params: NpsAuvParams | None = None) -> float:
    """Propeller speed (rpm) whose self-propulsion speed is ``speed_m_s``.

    In straight level flight thrust balances axial drag at ``u = k n``
    (n in rad/s, k = ``prop_advance_m_rad`` = 0.012 m/rad): 636.6 rpm for
    0.8 m/s. Not clipped to ``prop_limit_rpm``.
    """
    p = NpsAuvParams() if params is None else params
    if not math.isfinite(speed_m_s):
        raise ConfigError(f"speed_m_s must be finite, got {speed_m_s!r}")
    return speed_m_s / p.prop_advance_m_rad / _RPM_TO_RAD_S


def speed_for_rpm(n_rpm: float, params: NpsAuvParams | None = None) -> float:
    """Straight-line self-propulsion speed (m/s) at ``n_rpm``: ``u = k n``."""
    p = NpsAuvParams() if params is None else params
    if not math.isfinite(n_rpm):
        raise ConfigError(f"n_rpm must be finite, got {n_rpm!r}")
    return p.prop_advance_m_rad * n_rpm * _RPM_TO_RAD_S


def initial_state(
    params: NpsAuvParams,
    *,
    depth_m: float = 0.0,
    speed_m_s: float | None = None,
    heading_rad: float = 0.0,
    pitch_rad: float = 0.0,
    north_m: float = 0.0,
    east_m: float = 0.0,
    env: Environment | None = None,
) -> Vec:
    """A level, straight state vector (12,) at the given depth and speed.

    ``speed_m_s`` is the surge speed through the water; default
    ``params.u_hold_m_s``. The current is added so that ``x[6:9]`` is the
    velocity over ground. At neutral buoyancy with zero planes this is an
    exact equilibrium (see :mod:`sim.vehicles.npsauv.trim` for the general trim).
    """
    env = Environment() if env is None else env
    s = params.u_hold_m_s if speed_m_s is None else float(speed_m_s)
    for name, val in (("depth_m", depth_m), ("speed_m_s", s), ("heading_rad", heading_rad),
                      ("pitch_rad", pitch_rad), ("north_m", north_m), ("east_m", east_m)):
        if not math.isfinite(val):
            raise ConfigError(f"initial_state {name} must be finite, got {val!r}")
    rot = Rzyx(0.0, pitch_rad, heading_rad)
    v_c_body = rot.T @ np.array(env.current_ned_m_s, dtype=np.float64)
    x = np.zeros(N_STATES, dtype=np.float64)
    x[0], x[1], x[2] = north_m, east_m, depth_m
    x[4], x[5] = pitch_rad, heading_rad
    x[6:9] = v_c_body
    x[6] += s
    return x

