"""NPS AUV II reference model: the force and moment terms, one group per function.

The terms of the equations of motion written out in :mod:`sim.vehicles.npsauv.dynamics`
(Healey & Lienard 1993; Fossen 2021, Ch. 10; ``shared/reference/npsauv-model.md`` §2.2):
the mass matrix ``M = M_RB + M_A``, ``tau_RB`` (rigid-body Coriolis), ``tau_hyd``
(hydrodynamic derivatives), ``tau_ctl`` (planes, rudder and propeller, with the wake
factor), ``tau_cf`` (cross-flow drag) and ``tau_g`` (restoring). Body axes, SI units,
prime-system scales ``q_k = rho L^k / 2``. The right-hand side that sums them is
:func:`sim.vehicles.npsauv.dynamics.rhs`; the fast implementation is tested against it.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np
from numpy.typing import NDArray

from sim.environment import Environment
from sim.kinematics import Smtrx
from sim.vehicles.npsauv.params import NpsAuvParams

__all__ = [
    "U_EPS_M_S",
    "mass_matrix",
    "mass_matrix_shared",
    "prime_scales",
    "tau_control",
    "tau_crossflow",
    "tau_hydrodynamic",
    "tau_restoring",
    "tau_rigid_body",
    "wake_factor",
    "water_density",
]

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


def water_density(params: NpsAuvParams, env: Environment) -> float:
    """The water density [kg/m^3] the model uses: the environment's, else the vehicle's."""
    return params.rho_kg_m3 if env.rho_kg_m3 is None else float(env.rho_kg_m3)


@lru_cache(maxsize=64)
def mass_matrix_shared(params: NpsAuvParams, rho_kg_m3: float) -> Vec:
    """The mass matrix of :func:`mass_matrix`, cached and read-only (shared: do not write)."""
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
    return np.array(mass_matrix_shared(params, rho), dtype=np.float64)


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
