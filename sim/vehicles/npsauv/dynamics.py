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
from functools import lru_cache

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ipi_mav.errors import ConfigError
from sim.environment import Environment
from sim.kinematics import Rzyx, Smtrx, Tzyx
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

#: Smallest |u| (m/s) used in the propeller advance ratio (singularity guard).
U_EPS_M_S = 1e-3

_RPM_TO_RAD_S = 2.0 * math.pi / 60.0

Vec = NDArray[np.float64]


def prime_scales(length_m: float, rho_kg_m3: float) -> tuple[float, float, float, float]:
    """Prime-system scale factors ``q_k = rho L^k / 2`` for k = 2..5.

    Units kg/m, kg, kg m, kg m^2 (reference note §2.2).
    """
    h = 0.5 * rho_kg_m3
    return (h * length_m**2, h * length_m**3, h * length_m**4, h * length_m**5)


def _rho(params: NpsAuvParams, env: Environment) -> float:
    return params.rho_kg_m3 if env.rho_kg_m3 is None else float(env.rho_kg_m3)


@lru_cache(maxsize=64)
def _mass_matrix_cached(params: NpsAuvParams, rho_kg_m3: float) -> Vec:
    hc = params.hydro
    _, q3, q4, q5 = prime_scales(params.length_m, rho_kg_m3)
    m = params.mass_kg
    rg = np.array(params.r_g_m, dtype=np.float64)
    ix, iy, iz = params.ixx_kg_m2, params.iyy_kg_m2, params.izz_kg_m2
    ixy, iyz, ixz = params.ixy_kg_m2, params.iyz_kg_m2, params.ixz_kg_m2
    i_o = np.array([[ix, -ixy, -ixz], [-ixy, iy, -iyz], [-ixz, -iyz, iz]], dtype=np.float64)
    s_g = Smtrx(rg)
    m_rb = np.block([[m * np.eye(3), -m * s_g], [m * s_g, i_o]])
    m_a = -np.array([
        [q3 * hc.Xudot, 0.0, 0.0, 0.0, 0.0, 0.0],
        [0.0, q3 * hc.Yvdot, 0.0, q4 * hc.Ypdot, 0.0, q4 * hc.Yrdot],
        [0.0, 0.0, q3 * hc.Zwdot, 0.0, q4 * hc.Zqdot, 0.0],
        [0.0, q4 * hc.Kvdot, 0.0, q5 * hc.Kpdot, 0.0, q5 * hc.Krdot],
        [0.0, 0.0, q4 * hc.Mwdot, 0.0, q5 * hc.Mqdot, 0.0],
        [0.0, q4 * hc.Nvdot, 0.0, q5 * hc.Npdot, 0.0, q5 * hc.Nrdot],
    ], dtype=np.float64)
    out: Vec = m_rb + m_a
    out.setflags(write=False)
    return out


def mass_matrix(params: NpsAuvParams, rho_kg_m3: float | None = None) -> Vec:
    """Constant 6x6 mass matrix ``M = M_RB + M_A`` (kg, kg m, kg m^2).

    ``M_RB = [[m I, -m S(r_G)], [m S(r_G), I_o]]`` (Fossen 2021, Ch. 3) and
    ``M_A`` from the acceleration derivatives (reference §2.2). A fresh copy.
    """
    rho = params.rho_kg_m3 if rho_kg_m3 is None else float(rho_kg_m3)
    return np.array(_mass_matrix_cached(params, rho), dtype=np.float64)


def tau_rigid_body(nu_r: Vec, params: NpsAuvParams) -> Vec:
    """Rigid-body Coriolis-centripetal load moved to the right-hand side (N, N m).

    Newton-Euler about CO (Fossen 2021, Ch. 3)::

        f = -m [w x v + w x (w x r_G)]
        m = -[w x (I_o w) + m r_G x (w x v)]

    with v, w the linear and angular parts of ``nu_r``. ``convention
    "mss2024"`` flips the whole heave term and the ``(Iz - Ix) p r`` pitch term.
    """
    m = params.mass_kg
    v = nu_r[:3]
    w = nu_r[3:]
    rg = np.array(params.r_g_m, dtype=np.float64)
    ix, iy, iz = params.ixx_kg_m2, params.iyy_kg_m2, params.izz_kg_m2
    ixy, iyz, ixz = params.ixy_kg_m2, params.iyz_kg_m2, params.ixz_kg_m2
    i_o = np.array([[ix, -ixy, -ixz], [-ixy, iy, -iyz], [-ixz, -iyz, iz]], dtype=np.float64)
    force = -m * (np.cross(w, v) + np.cross(w, np.cross(w, rg)))
    moment = -(np.cross(w, i_o @ w) + m * np.cross(rg, np.cross(w, v)))
    if params.convention == "mss2024":
        force[2] = -force[2]
        moment[1] -= 2.0 * (iz - ix) * w[0] * w[2]
    return np.concatenate([force, moment])


def tau_hydrodynamic(nu_r: Vec, params: NpsAuvParams, rho_kg_m3: float) -> Vec:
    """Hydrodynamic load without control terms (N, N m), reference §2.2."""
    c = params.hydro
    q2, q3, q4, q5 = prime_scales(params.length_m, rho_kg_m3)
    u, v, w, p, q, r = (float(a) for a in nu_r)
    x_h = (q2 * (c.Xvv * v * v + c.Xww * w * w)
           + q3 * (c.Xvr * v * r + c.Xwq * w * q + c.Xvp * v * p)
           + q4 * (c.Xqq * q * q + c.Xrr * r * r + c.Xpr * p * r + c.Xpp * p * p))
    y_h = (q2 * (c.Yv * u * v + c.Yvw * v * w)
           + q3 * (c.Yp * u * p + c.Yr * u * r + c.Yvq * v * q + c.Ywp * w * p + c.Ywr * w * r)
           + q4 * (c.Ypq * p * q + c.Yqr * q * r))
    z_h = (q2 * (c.Zw * u * w + c.Zvv * v * v)
           + q3 * (c.Zq * u * q + c.Zvp * v * p + c.Zvr * v * r)
           + q4 * (c.Zpp * p * p + c.Zpr * p * r + c.Zrr * r * r))
    k_h = (q3 * (c.Kv * u * v + c.Kvw * v * w)
           + q4 * (c.Kp * u * p + c.Kr * u * r + c.Kvq * v * q + c.Kwp * w * p + c.Kwr * w * r)
           + q5 * (c.Kpq * p * q + c.Kqr * q * r))
    m_h = (q3 * (c.Muw * u * w + c.Mvv * v * v)
           + q4 * (c.Muq * u * q + c.Mvp * v * p + c.Mvr * v * r)
           + q5 * (c.Mpp * p * p + c.Mpr * p * r + c.Mrr * r * r))
    n_h = (q3 * (c.Nv * u * v + c.Nvw * v * w)
           + q4 * (c.Np * u * p + c.Nr * u * r + c.Nvq * v * q + c.Nwp * w * p + c.Nwr * w * r)
           + q5 * (c.Npq * p * q + c.Nqr * q * r))
    return np.array([x_h, y_h, z_h, k_h, m_h, n_h], dtype=np.float64)


def wake_factor(u_r_m_s: float, n_rad_s: float, params: NpsAuvParams) -> float:
    """Propeller wake factor epsilon (-) (reference §2.2, with the guards above).

    ``eps = -1 + sgn(n) sgn(u) (sqrt(1 + C_t) - 1) / (sqrt(1 + C_t1) - 1)``,
    ``C_t = (c/2) L^2 eta_p |eta_p|``, ``C_t1 = (c/2) L^2``, ``eta_p = k n / u``.
    0 at the self-propulsion point ``u = k n``.
    """
    if params.hold_u:
        return 0.0
    sgn_u = 1.0 if u_r_m_s >= 0.0 else -1.0
    u_safe = sgn_u * max(abs(u_r_m_s), U_EPS_M_S)
    eta_p = params.prop_advance_m_rad * n_rad_s / u_safe
    half_c_l2 = 0.5 * params.prop_thrust_coeff * params.length_m**2
    ct = half_c_l2 * eta_p * abs(eta_p)
    ct1 = half_c_l2
    sgn_n = float(np.sign(n_rad_s))
    return -1.0 + sgn_n * sgn_u * (math.sqrt(max(1.0 + ct, 0.0)) - 1.0) / (
        math.sqrt(1.0 + ct1) - 1.0)


def tau_control(nu_r: Vec, act: Vec, params: NpsAuvParams, rho_kg_m3: float) -> Vec:
    """Control-surface and propeller load (N, N m), reference §2.2.

    ``act = [delta_r, delta_s, delta_bp, delta_bs, n_rpm]``; ``delta_b =
    delta_bp + delta_bs``. Propeller axial force ``q2 Cd0 (k^2 n|n| - u|u|)``
    (see the module docstring). In hold-u mode the X row is computed but unused.
    """
    c = params.hydro
    q2, q3, q4, _ = prime_scales(params.length_m, rho_kg_m3)
    u, v, w, p, q, r = (float(a) for a in nu_r)
    dr, ds, dbp, dbs, n_rpm = (float(a) for a in act)
    db = dbp + dbs
    n = n_rpm * _RPM_TO_RAD_S
    eps = wake_factor(u, n, params)
    k = params.prop_advance_m_rad
    x_prop = q2 * params.axial_drag_cd0 * (k * k * n * abs(n) - u * abs(u))
    uu = u * u
    x_c = (q3 * (c.Xrdr * u * r * dr + (c.Xqds * ds + c.Xqdb * db) * u * q)
           + q2 * (c.Xvdr * u * v * dr + (c.Xwds * ds + c.Xwdb * db) * u * w
                   + (c.Xdsds * ds * ds + c.Xdrdr * dr * dr) * uu)
           + eps * (q3 * c.Xqdsn * u * q * ds
                    + q2 * (c.Xwdsn * u * w * ds + c.Xdsdsn * uu * ds * ds))
           + x_prop)
    y_c = q2 * c.Ydr * uu * dr
    z_c = (q2 * uu * (c.Zds * ds + c.Zdb * db)
           + eps * (q3 * c.Zqn * u * q + q2 * (c.Zwn * u * w + c.Zdsn * uu * ds)))
    k_c = eps * q4 * c.Kpn * u * p + q3 * uu * c.Kdb * db + q3 * uu * c.Kprop
    m_c = (q3 * uu * (c.Mds * ds + c.Mdb * db)
           + eps * (q4 * c.Mqn * u * q + q3 * (c.Mwn * u * w + c.Mdsn * uu * ds)))
    n_c = q3 * uu * (c.Ndr * dr + c.Nprop)
    return np.array([x_c, y_c, z_c, k_c, m_c, n_c], dtype=np.float64)


def tau_crossflow(nu_r: Vec, params: NpsAuvParams, rho_kg_m3: float) -> Vec:
    """Cross-flow drag by strip theory, midpoint rule (N, N m), reference §2.2.

    At station x (m, from -L/2 to L/2): ``v_l = v + x r``, ``w_l = w - x q``,
    ``U = sqrt(v_l^2 + w_l^2)``, ``c = Cdy h v_l^2 + Cdz b w_l^2``::

        Y = -rho/2 int c v_l / U dx      Z = -rho/2 int c w_l / U dx
        M = +rho/2 int x c w_l / U dx    N = -rho/2 int x c v_l / U dx

    (the strip force opposes the local cross-flow; ``M = -x F_z``,
    ``N = x F_y``). ``"mss2024"``: ``M = -rho/2 int x c (w + x q)/U dx``.
    """
    _, v, w, _, q, r = (float(a) for a in nu_r)
    n_strips = params.crossflow_strips
    length = params.length_m
    dx = length / n_strips
    xs = -0.5 * length + (np.arange(n_strips, dtype=np.float64) + 0.5) * dx
    v_l = v + xs * r
    w_l = w - xs * q
    u_cf = np.sqrt(v_l * v_l + w_l * w_l)
    c = (params.crossflow_cdy * params.crossflow_height_m * v_l * v_l
         + params.crossflow_cdz * params.crossflow_width_m * w_l * w_l)
    safe = u_cf > 0.0
    g = np.zeros(n_strips, dtype=np.float64)
    g[safe] = c[safe] / u_cf[safe]
    half_rho_dx = 0.5 * rho_kg_m3 * dx
    y_cf = -half_rho_dx * float(np.sum(g * v_l))
    z_cf = -half_rho_dx * float(np.sum(g * w_l))
    if params.convention == "mss2024":
        m_cf = -half_rho_dx * float(np.sum(xs * g * (w + xs * q)))
    else:
        m_cf = half_rho_dx * float(np.sum(xs * g * w_l))
    n_cf = -half_rho_dx * float(np.sum(xs * g * v_l))
    return np.array([0.0, y_cf, z_cf, 0.0, m_cf, n_cf], dtype=np.float64)


def tau_restoring(eta: Vec, params: NpsAuvParams, rho_kg_m3: float) -> Vec:
    """Restoring load ``-g(eta)`` (N, N m), Fossen 2021 Ch. 4 (MSS ``gvect``).

    Buoyancy scales with the water density: ``B = buoyancy_n * rho /
    params.rho_kg_m3``.
    """
    phi, theta = float(eta[3]), float(eta[4])
    wgt = params.weight_n
    buoy = params.buoyancy_n * rho_kg_m3 / params.rho_kg_m3
    xg, yg, zg = params.r_g_m
    xb, yb, zb = params.r_b_m
    sth, cth = math.sin(theta), math.cos(theta)
    sphi, cphi = math.sin(phi), math.cos(phi)
    g = np.array([
        (wgt - buoy) * sth,
        -(wgt - buoy) * cth * sphi,
        -(wgt - buoy) * cth * cphi,
        -(yg * wgt - yb * buoy) * cth * cphi + (zg * wgt - zb * buoy) * cth * sphi,
        (zg * wgt - zb * buoy) * sth + (xg * wgt - xb * buoy) * cth * cphi,
        -(xg * wgt - xb * buoy) * cth * sphi - (yg * wgt - yb * buoy) * sth,
    ], dtype=np.float64)
    return -g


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
    rho = _rho(params, env)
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
    m_mat = _mass_matrix_cached(params, rho)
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

