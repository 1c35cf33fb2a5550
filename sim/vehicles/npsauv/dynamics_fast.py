"""NPS AUV II right-hand side, FAST implementation (pure-Python scalar code).

Same equations, signature semantics and guards as the reference
:func:`sim.vehicles.npsauv.dynamics.rhs` (read its docstring for the model, the state and
input layout, hold-u mode and the singularity guards); a test asserts that
both agree to round-off over random states, inputs, both sign conventions
and both surge modes.

Why pure Python: the lockstep loop integrates 12 states thousands of times
per wall second, where numpy's per-call overhead on 3..6-element arrays
dominates (perf-baselines: ~485 us per RK4 step with numpy against ~52 us in
scalar Python). Everything that does not depend on the state is prepared once
per (params, water density): the prime-scaled coefficients, the inverse mass
matrix (6x6, and the 5x5 lower block for held surge), the cross-flow stations
and the restoring lever arms. :func:`deriv` is the one right-hand side of
both backends: :class:`FastNpsAuv` calls it as Python, :mod:`sim.vehicles.npsauv.dynamics_jit`
compiles the same function with numba (~3-4 us per step), the optional fast
backend; :func:`sim.vehicles.npsauv.model_backend.make_model` picks one.

Use::

    model = FastNpsAuv(params)
    x = list(initial_state(params, depth_m=10.0))
    for _ in range(steps):
        x = model.rk4_step(t, x, u, dt_s, env)
        t += dt_s

Pass plain lists/tuples of Python floats (numpy scalars work but are slower).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from math import cos, sin, sqrt
from typing import Any, NamedTuple

import numpy as np

from ipi_mav.errors import ConfigError, SimulationError
from sim.environment import Environment
from sim.kinematics import COS_THETA_MIN
from sim.vehicles.npsauv.dynamics import U_EPS_M_S, mass_matrix, prime_scales
from sim.vehicles.npsauv.params import NpsAuvParams

__all__ = ["FastNpsAuv", "KernelConstants", "KernelInputs", "deriv", "environment_tuple",
           "kernel_constants", "singular_error"]

_RPM_TO_RAD_S = 2.0 * math.pi / 60.0

#: what FastNpsAuv prepares per environment: deriv's k, env and stations arguments
_Prepared = tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...]]


class KernelConstants(NamedTuple):
    """Everything the NPS AUV II right-hand side needs that does not depend on the state.

    Built once per (parameters, water density) by :func:`kernel_constants`; every field
    but ``stations``, in field order, is :func:`deriv`'s ``k`` (a tuple for the Python
    backend, the head of a float64 array for the numba one,
    :mod:`sim.vehicles.npsauv.dynamics_jit`).
    Names follow the kernel: ``aXvv`` is the prime-scaled hydrodynamic coefficient
    ``q2 · Xvv``, ``b*`` the control coefficients, ``aij`` the entries of the inverse mass
    matrix (the 5x5 block for held surge, zero in row/column 1), ``stations`` the
    cross-flow strip midpoints along the hull (m, from the origin).
    """

    m: float
    xg: float
    yg: float
    zg: float
    ix: float
    iy: float
    iz: float
    ixy: float
    iyz: float
    ixz: float
    mss: bool
    z_sign: float
    m_pr_corr: float
    hold: bool
    u_hold: float
    aXvv: float
    aXww: float
    aXvr: float
    aXwq: float
    aXvp: float
    aXqq: float
    aXrr: float
    aXpr: float
    aXpp: float
    aYv: float
    aYvw: float
    aYp: float
    aYr: float
    aYvq: float
    aYwp: float
    aYwr: float
    aYpq: float
    aYqr: float
    aZw: float
    aZvv: float
    aZq: float
    aZvp: float
    aZvr: float
    aZpp: float
    aZpr: float
    aZrr: float
    aKv: float
    aKvw: float
    aKp: float
    aKr: float
    aKvq: float
    aKwp: float
    aKwr: float
    aKpq: float
    aKqr: float
    aMuw: float
    aMvv: float
    aMuq: float
    aMvp: float
    aMvr: float
    aMpp: float
    aMpr: float
    aMrr: float
    aNv: float
    aNvw: float
    aNp: float
    aNr: float
    aNvq: float
    aNwp: float
    aNwr: float
    aNpq: float
    aNqr: float
    bXrdr: float
    bXqds: float
    bXqdb: float
    bXvdr: float
    bXwds: float
    bXwdb: float
    bXdsds: float
    bXdrdr: float
    bXqdsn: float
    bXwdsn: float
    bXdsdsn: float
    bYdr: float
    bZds: float
    bZdb: float
    bZqn: float
    bZwn: float
    bZdsn: float
    bKpn: float
    bKdb: float
    bKprop: float
    bMds: float
    bMdb: float
    bMqn: float
    bMwn: float
    bMdsn: float
    bNdr: float
    bNprop: float
    k_adv: float
    x_prop_gain: float
    kk: float
    half_c_l2: float
    inv_den_eps: float
    cyh: float
    czb: float
    hrdx: float
    w_b: float
    gx_: float
    gy_: float
    gz_: float
    a11: float
    a12: float
    a13: float
    a14: float
    a15: float
    a16: float
    a21: float
    a22: float
    a23: float
    a24: float
    a25: float
    a26: float
    a31: float
    a32: float
    a33: float
    a34: float
    a35: float
    a36: float
    a41: float
    a42: float
    a43: float
    a44: float
    a45: float
    a46: float
    a51: float
    a52: float
    a53: float
    a54: float
    a55: float
    a56: float
    a61: float
    a62: float
    a63: float
    a64: float
    a65: float
    a66: float
    stations: tuple[float, ...]


def kernel_constants(params: NpsAuvParams, rho: float) -> KernelConstants:
    """The state-independent constants of the right-hand side at water density ``rho`` (kg/m^3)."""
    sqrt = math.sqrt
    c = params.hydro
    q2, q3, q4, q5 = prime_scales(params.length_m, rho)
    m = params.mass_kg
    xg, yg, zg = params.r_g_m
    xb, yb, zb = params.r_b_m
    ix, iy, iz = params.ixx_kg_m2, params.iyy_kg_m2, params.izz_kg_m2
    ixy, iyz, ixz = params.ixy_kg_m2, params.iyz_kg_m2, params.ixz_kg_m2
    mss = params.convention == "mss2024"
    z_sign = -1.0 if mss else 1.0
    m_pr_corr = -2.0 * (iz - ix) if mss else 0.0
    hold = params.hold_u
    u_hold = params.u_hold_m_s

    # hydrodynamic (no control) coefficients, prime-scaled
    aXvv, aXww = q2 * c.Xvv, q2 * c.Xww
    aXvr, aXwq, aXvp = q3 * c.Xvr, q3 * c.Xwq, q3 * c.Xvp
    aXqq, aXrr, aXpr, aXpp = q4 * c.Xqq, q4 * c.Xrr, q4 * c.Xpr, q4 * c.Xpp
    aYv, aYvw = q2 * c.Yv, q2 * c.Yvw
    aYp, aYr, aYvq, aYwp, aYwr = q3 * c.Yp, q3 * c.Yr, q3 * c.Yvq, q3 * c.Ywp, q3 * c.Ywr
    aYpq, aYqr = q4 * c.Ypq, q4 * c.Yqr
    aZw, aZvv = q2 * c.Zw, q2 * c.Zvv
    aZq, aZvp, aZvr = q3 * c.Zq, q3 * c.Zvp, q3 * c.Zvr
    aZpp, aZpr, aZrr = q4 * c.Zpp, q4 * c.Zpr, q4 * c.Zrr
    aKv, aKvw = q3 * c.Kv, q3 * c.Kvw
    aKp, aKr, aKvq, aKwp, aKwr = q4 * c.Kp, q4 * c.Kr, q4 * c.Kvq, q4 * c.Kwp, q4 * c.Kwr
    aKpq, aKqr = q5 * c.Kpq, q5 * c.Kqr
    aMuw, aMvv = q3 * c.Muw, q3 * c.Mvv
    aMuq, aMvp, aMvr = q4 * c.Muq, q4 * c.Mvp, q4 * c.Mvr
    aMpp, aMpr, aMrr = q5 * c.Mpp, q5 * c.Mpr, q5 * c.Mrr
    aNv, aNvw = q3 * c.Nv, q3 * c.Nvw
    aNp, aNr, aNvq, aNwp, aNwr = q4 * c.Np, q4 * c.Nr, q4 * c.Nvq, q4 * c.Nwp, q4 * c.Nwr
    aNpq, aNqr = q5 * c.Npq, q5 * c.Nqr
    # control coefficients
    bXrdr, bXqds, bXqdb = q3 * c.Xrdr, q3 * c.Xqds, q3 * c.Xqdb
    bXvdr, bXwds, bXwdb = q2 * c.Xvdr, q2 * c.Xwds, q2 * c.Xwdb
    bXdsds, bXdrdr = q2 * c.Xdsds, q2 * c.Xdrdr
    bXqdsn, bXwdsn, bXdsdsn = q3 * c.Xqdsn, q2 * c.Xwdsn, q2 * c.Xdsdsn
    bYdr = q2 * c.Ydr
    bZds, bZdb = q2 * c.Zds, q2 * c.Zdb
    bZqn, bZwn, bZdsn = q3 * c.Zqn, q2 * c.Zwn, q2 * c.Zdsn
    bKpn, bKdb, bKprop = q4 * c.Kpn, q3 * c.Kdb, q3 * c.Kprop
    bMds, bMdb = q3 * c.Mds, q3 * c.Mdb
    bMqn, bMwn, bMdsn = q4 * c.Mqn, q3 * c.Mwn, q3 * c.Mdsn
    bNdr, bNprop = q3 * c.Ndr, q3 * c.Nprop
    # propeller
    k_adv = params.prop_advance_m_rad
    x_prop_gain = q2 * params.axial_drag_cd0
    kk = k_adv * k_adv
    half_c_l2 = 0.5 * params.prop_thrust_coeff * params.length_m ** 2
    inv_den_eps = 1.0 / (sqrt(1.0 + half_c_l2) - 1.0)
    # cross-flow strips (midpoint)
    n_strips = params.crossflow_strips
    dx = params.length_m / n_strips
    stations = tuple(-0.5 * params.length_m + (i + 0.5) * dx for i in range(n_strips))
    cyh = params.crossflow_cdy * params.crossflow_height_m
    czb = params.crossflow_cdz * params.crossflow_width_m
    hrdx = 0.5 * rho * dx
    # restoring (buoyancy scales with density)
    wgt = params.weight_n
    buoy = params.buoyancy_n * rho / params.rho_kg_m3
    w_b = wgt - buoy
    gx_ = xg * wgt - xb * buoy
    gy_ = yg * wgt - yb * buoy
    gz_ = zg * wgt - zb * buoy
    # inverse mass matrices as nested tuples of floats
    m_mat = mass_matrix(params, rho)
    if hold:
        inv5 = np.linalg.inv(m_mat[1:, 1:])
        mi = tuple(tuple(float(a) for a in row) for row in inv5)
        (a22, a23, a24, a25, a26), (a32, a33, a34, a35, a36), (a42, a43, a44, a45, a46), \
            (a52, a53, a54, a55, a56), (a62, a63, a64, a65, a66) = mi
        a11 = a12 = a13 = a14 = a15 = a16 = 0.0
        a21 = a31 = a41 = a51 = a61 = 0.0
    else:
        inv6 = np.linalg.inv(m_mat)
        (a11, a12, a13, a14, a15, a16), (a21, a22, a23, a24, a25, a26), \
            (a31, a32, a33, a34, a35, a36), (a41, a42, a43, a44, a45, a46), \
            (a51, a52, a53, a54, a55, a56), (a61, a62, a63, a64, a65, a66) = (
                tuple(tuple(float(a) for a in row) for row in inv6))
    return KernelConstants(m=m, xg=xg, yg=yg, zg=zg, ix=ix, iy=iy, iz=iz, ixy=ixy, iyz=iyz,
        ixz=ixz, mss=mss, z_sign=z_sign, m_pr_corr=m_pr_corr, hold=hold, u_hold=u_hold,
        aXvv=aXvv, aXww=aXww, aXvr=aXvr, aXwq=aXwq, aXvp=aXvp, aXqq=aXqq, aXrr=aXrr, aXpr=aXpr,
        aXpp=aXpp, aYv=aYv, aYvw=aYvw, aYp=aYp, aYr=aYr, aYvq=aYvq, aYwp=aYwp, aYwr=aYwr,
        aYpq=aYpq, aYqr=aYqr, aZw=aZw, aZvv=aZvv, aZq=aZq, aZvp=aZvp, aZvr=aZvr, aZpp=aZpp,
        aZpr=aZpr, aZrr=aZrr, aKv=aKv, aKvw=aKvw, aKp=aKp, aKr=aKr, aKvq=aKvq, aKwp=aKwp,
        aKwr=aKwr, aKpq=aKpq, aKqr=aKqr, aMuw=aMuw, aMvv=aMvv, aMuq=aMuq, aMvp=aMvp, aMvr=aMvr,
        aMpp=aMpp, aMpr=aMpr, aMrr=aMrr, aNv=aNv, aNvw=aNvw, aNp=aNp, aNr=aNr, aNvq=aNvq,
        aNwp=aNwp, aNwr=aNwr, aNpq=aNpq, aNqr=aNqr, bXrdr=bXrdr, bXqds=bXqds, bXqdb=bXqdb,
        bXvdr=bXvdr, bXwds=bXwds, bXwdb=bXwdb, bXdsds=bXdsds, bXdrdr=bXdrdr, bXqdsn=bXqdsn,
        bXwdsn=bXwdsn, bXdsdsn=bXdsdsn, bYdr=bYdr, bZds=bZds, bZdb=bZdb, bZqn=bZqn, bZwn=bZwn,
        bZdsn=bZdsn, bKpn=bKpn, bKdb=bKdb, bKprop=bKprop, bMds=bMds, bMdb=bMdb, bMqn=bMqn,
        bMwn=bMwn, bMdsn=bMdsn, bNdr=bNdr, bNprop=bNprop, k_adv=k_adv, x_prop_gain=x_prop_gain,
        kk=kk, half_c_l2=half_c_l2, inv_den_eps=inv_den_eps, cyh=cyh, czb=czb, hrdx=hrdx,
        w_b=w_b, gx_=gx_, gy_=gy_, gz_=gz_, a11=a11, a12=a12, a13=a13, a14=a14, a15=a15,
        a16=a16, a21=a21, a22=a22, a23=a23, a24=a24, a25=a25, a26=a26, a31=a31, a32=a32,
        a33=a33, a34=a34, a35=a35, a36=a36, a41=a41, a42=a42, a43=a43, a44=a44, a45=a45,
        a46=a46, a51=a51, a52=a52, a53=a53, a54=a54, a55=a55, a56=a56, a61=a61, a62=a62,
        a63=a63, a64=a64, a65=a65, a66=a66, stations=stations)


def deriv(x: Any, act: Any, k: Any, env: Any, stations: Any) -> Any:
    """The NPS AUV II state derivative: the one kernel of both backends.

    Parameters
    ----------
    x : sequence of 12 floats
        ``[x, y, z, phi, theta, psi, u, v, w, p, q, r]``: NED position (m, z positive
        down), zyx Euler angles (rad), body velocities (m/s) and rates (rad/s).
    act : sequence of 5 floats
        ``[delta_r, delta_s, delta_bp, delta_bs]`` (rad) and the propeller ``n`` (rpm).
    k : sequence of 142 floats
        The state-independent constants, the fields of :class:`KernelConstants` up to
        ``a66`` in field order (booleans as 0/1).
    env : sequence of 12 floats
        Current (NED, m/s; 3), external load (body, N and N m; 6), then the guards
        ``U_EPS_M_S``, ``COS_THETA_MIN`` and the rpm-to-rad/s factor.
    stations : sequence of floats
        Cross-flow strip midpoints along the hull (m).

    Returns
    -------
    (xdot, singular_pitch)
        ``xdot`` a 12-tuple in the layout of ``x``; ``singular_pitch`` NaN when the
        zyx kinematics are regular, else the pitch (rad) at which they are singular
        (``xdot`` is then all NaN; the caller raises).

    Notes
    -----
    Plain Python on scalars, called as it is by :class:`FastNpsAuv` and compiled by
    numba in :mod:`sim.vehicles.npsauv.dynamics_jit`, so the two backends run the same source:
    keep it
    to what both accept (scalar float arithmetic, ``math`` functions, tuple
    unpacking, one ``for`` loop). It has the equations, arithmetic order and guards of
    the reference :func:`sim.vehicles.npsauv.dynamics.rhs` (tested to round-off over random states).
    """
    (m, xg, yg, zg, ix, iy, iz, ixy, iyz, ixz, mss, z_sign, m_pr_corr, hold, u_hold, aXvv, aXww,
        aXvr, aXwq, aXvp, aXqq, aXrr, aXpr, aXpp, aYv, aYvw, aYp, aYr, aYvq, aYwp, aYwr, aYpq,
        aYqr, aZw, aZvv, aZq, aZvp, aZvr, aZpp, aZpr, aZrr, aKv, aKvw, aKp, aKr, aKvq, aKwp,
        aKwr, aKpq, aKqr, aMuw, aMvv, aMuq, aMvp, aMvr, aMpp, aMpr, aMrr, aNv, aNvw, aNp, aNr,
        aNvq, aNwp, aNwr, aNpq, aNqr, bXrdr, bXqds, bXqdb, bXvdr, bXwds, bXwdb, bXdsds, bXdrdr,
        bXqdsn, bXwdsn, bXdsdsn, bYdr, bZds, bZdb, bZqn, bZwn, bZdsn, bKpn, bKdb, bKprop, bMds,
        bMdb, bMqn, bMwn, bMdsn, bNdr, bNprop, k_adv, x_prop_gain, kk, half_c_l2, inv_den_eps,
        cyh, czb, hrdx, w_b, gx_, gy_, gz_, a11, a12, a13, a14, a15, a16, a21, a22, a23, a24,
        a25, a26, a31, a32, a33, a34, a35, a36, a41, a42, a43, a44, a45, a46, a51, a52, a53,
        a54, a55, a56, a61, a62, a63, a64, a65, a66) = k
    cn, ce, cd, tx, ty, tz, tk, tm, tn, u_eps, cos_theta_min, rpm_to_rad_s = env
    _, _, _, phi, th, psi, u, v, w, p, q, r = x
    dr, ds, dbp, dbs, n_rpm = act
    cphi, sphi = cos(phi), sin(phi)
    cth, sth = cos(th), sin(th)
    cpsi, spsi = cos(psi), sin(psi)
    r11 = cpsi * cth
    r12 = -spsi * cphi + cpsi * sth * sphi
    r13 = spsi * sphi + cpsi * cphi * sth
    r21 = spsi * cth
    r22 = cpsi * cphi + sphi * sth * spsi
    r23 = -cpsi * sphi + sth * spsi * cphi
    r31 = -sth
    r32 = cth * sphi
    r33 = cth * cphi
    # current in body axes (R^T v_c)
    ucb = r11 * cn + r21 * ce + r31 * cd
    vcb = r12 * cn + r22 * ce + r32 * cd
    wcb = r13 * cn + r23 * ce + r33 * cd
    if hold:
        u = u_hold + ucb
    ur = u - ucb
    vr = v - vcb
    wr = w - wcb

    # --- rigid body (Newton-Euler about CO) ---
    b1 = q * wr - r * vr
    b2 = r * ur - p * wr
    b3 = p * vr - q * ur
    g1 = q * zg - r * yg
    g2 = r * xg - p * zg
    g3 = p * yg - q * xg
    fx = -m * (b1 + (q * g3 - r * g2))
    fy = -m * (b2 + (r * g1 - p * g3))
    fz = -m * (b3 + (p * g2 - q * g1)) * z_sign
    h1 = ix * p - ixy * q - ixz * r
    h2 = -ixy * p + iy * q - iyz * r
    h3 = -ixz * p - iyz * q + iz * r
    mk = -((q * h3 - r * h2) + m * (yg * b3 - zg * b2))
    mm = -((r * h1 - p * h3) + m * (zg * b1 - xg * b3)) + m_pr_corr * p * r
    mn = -((p * h2 - q * h1) + m * (xg * b2 - yg * b1))

    # --- hydrodynamic ---
    uv, uw, up, uq, ur_ = ur * vr, ur * wr, ur * p, ur * q, ur * r
    vv, ww, vw = vr * vr, wr * wr, vr * wr
    vp, vq, vr2, wp, wq, wr2 = vr * p, vr * q, vr * r, wr * p, wr * q, wr * r
    pp, qq, rr, pq, pr, qr = p * p, q * q, r * r, p * q, p * r, q * r
    fx += (aXvv * vv + aXww * ww + aXvr * vr2 + aXwq * wq + aXvp * vp
           + aXqq * qq + aXrr * rr + aXpr * pr + aXpp * pp)
    fy += (aYv * uv + aYvw * vw + aYp * up + aYr * ur_ + aYvq * vq + aYwp * wp
           + aYwr * wr2 + aYpq * pq + aYqr * qr)
    fz += (aZw * uw + aZvv * vv + aZq * uq + aZvp * vp + aZvr * vr2
           + aZpp * pp + aZpr * pr + aZrr * rr)
    mk += (aKv * uv + aKvw * vw + aKp * up + aKr * ur_ + aKvq * vq + aKwp * wp
           + aKwr * wr2 + aKpq * pq + aKqr * qr)
    mm += (aMuw * uw + aMvv * vv + aMuq * uq + aMvp * vp + aMvr * vr2
           + aMpp * pp + aMpr * pr + aMrr * rr)
    mn += (aNv * uv + aNvw * vw + aNp * up + aNr * ur_ + aNvq * vq + aNwp * wp
           + aNwr * wr2 + aNpq * pq + aNqr * qr)

    # --- control surfaces and propeller ---
    db = dbp + dbs
    n = n_rpm * rpm_to_rad_s
    uu = ur * ur
    if hold:
        eps = 0.0
    else:
        sgn_u = 1.0 if ur >= 0.0 else -1.0
        au = -ur if ur < 0.0 else ur
        u_safe = sgn_u * (au if au > u_eps else u_eps)
        eta_p = k_adv * n / u_safe
        ct1 = 1.0 + half_c_l2 * eta_p * (eta_p if eta_p >= 0.0 else -eta_p)
        sgn_n = 1.0 if n > 0.0 else (-1.0 if n < 0.0 else 0.0)
        eps = -1.0 + sgn_n * sgn_u * (sqrt(ct1 if ct1 > 0.0 else 0.0) - 1.0) * inv_den_eps
    an = -n if n < 0.0 else n
    fx += (bXrdr * ur_ * dr + (bXqds * ds + bXqdb * db) * uq
           + bXvdr * uv * dr + (bXwds * ds + bXwdb * db) * uw
           + (bXdsds * ds * ds + bXdrdr * dr * dr) * uu
           + eps * (bXqdsn * uq * ds + bXwdsn * uw * ds + bXdsdsn * uu * ds * ds)
           + x_prop_gain * (kk * n * an - ur * (-ur if ur < 0.0 else ur)))
    fy += bYdr * uu * dr
    fz += uu * (bZds * ds + bZdb * db) + eps * (bZqn * uq + bZwn * uw + bZdsn * uu * ds)
    mk += eps * bKpn * up + bKdb * uu * db + bKprop * uu
    mm += uu * (bMds * ds + bMdb * db) + eps * (bMqn * uq + bMwn * uw + bMdsn * uu * ds)
    mn += uu * (bNdr * dr + bNprop)

    # --- cross-flow drag, midpoint strips ---
    sy = sz = sm = sn = sx2 = 0.0
    for xi in stations:
        vl = vr + xi * r
        wl = wr - xi * q
        v2 = vl * vl
        w2 = wl * wl
        u2 = v2 + w2
        if u2 > 0.0:
            gg = (cyh * v2 + czb * w2) / sqrt(u2)
            gv = gg * vl
            gw = gg * wl
            sy += gv
            sz += gw
            sn += xi * gv
            sm += xi * gw
            if mss:
                sx2 += xi * xi * gg
    fy -= hrdx * sy
    fz -= hrdx * sz
    # MSS: -rho/2 sum x g (w + x q) = -rho/2 (sum x g w_l + 2 q sum x^2 g)
    mm += -hrdx * (sm + 2.0 * q * sx2) if mss else hrdx * sm
    mn -= hrdx * sn

    # --- restoring, -g(eta) ---
    # (w_b cth and gx_ cth once each: the products the written-out terms would form first;
    # (-a) b == -(a b) exactly, so -gx_ cth sphi is -(gx_ cth) sphi)
    wb_cth = w_b * cth
    gx_cth = gx_ * cth
    fx -= w_b * sth
    fy += wb_cth * sphi
    fz += wb_cth * cphi
    mk -= -gy_ * cth * cphi + gz_ * cth * sphi
    mm -= gz_ * sth + gx_cth * cphi
    mn -= -gx_cth * sphi - gy_ * sth

    # --- external load ---
    fx += tx
    fy += ty
    fz += tz
    mk += tk
    mm += tm
    mn += tn

    # --- M^-1 tau (+ current frame rotation) ---
    if hold:
        du = 0.0
        dv = a22 * fy + a23 * fz + a24 * mk + a25 * mm + a26 * mn
        dw = a32 * fy + a33 * fz + a34 * mk + a35 * mm + a36 * mn
        dp = a42 * fy + a43 * fz + a44 * mk + a45 * mm + a46 * mn
        dq = a52 * fy + a53 * fz + a54 * mk + a55 * mm + a56 * mn
        dr_ = a62 * fy + a63 * fz + a64 * mk + a65 * mm + a66 * mn
    else:
        du = a11 * fx + a12 * fy + a13 * fz + a14 * mk + a15 * mm + a16 * mn
        dv = a21 * fx + a22 * fy + a23 * fz + a24 * mk + a25 * mm + a26 * mn
        dw = a31 * fx + a32 * fy + a33 * fz + a34 * mk + a35 * mm + a36 * mn
        dp = a41 * fx + a42 * fy + a43 * fz + a44 * mk + a45 * mm + a46 * mn
        dq = a51 * fx + a52 * fy + a53 * fz + a54 * mk + a55 * mm + a56 * mn
        dr_ = a61 * fx + a62 * fy + a63 * fz + a64 * mk + a65 * mm + a66 * mn
    du -= q * wcb - r * vcb
    dv -= r * ucb - p * wcb
    dw -= p * vcb - q * ucb

    # --- kinematics ---
    if (cth if cth >= 0.0 else -cth) < cos_theta_min:
        z = math.nan
        return (z, z, z, z, z, z, z, z, z, z, z, z), th
    sq_cr = sphi * q + cphi * r
    return (
        r11 * u + r12 * v + r13 * w,
        r21 * u + r22 * v + r23 * w,
        r31 * u + r32 * v + r33 * w,
        p + sq_cr * sth / cth,
        cphi * q - sphi * r,
        sq_cr / cth,
        du, dv, dw, dp, dq, dr_,
    ), math.nan


class FastNpsAuv:
    """The NPS AUV II prepared for fast stepping (pure-Python scalar code).

    Parameters
    ----------
    params : NpsAuvParams
        Fixed for the object's life (rebuild for other parameters). Kernels
        for other water densities (``Environment.rho_kg_m3``) are built on
        first use and cached.

    Notes
    -----
    :meth:`rhs` has the semantics of :func:`sim.vehicles.npsauv.dynamics.rhs` and returns a
    list of 12 floats; :meth:`rk4_step` is one classical RK4 step (the same
    arithmetic as :func:`sim.integrate.rk4_step_list`).
    """

    __slots__ = ("_prepare", "params")

    #: Which implementation this is (:mod:`sim.vehicles.npsauv.model_backend`).
    backend = "python"

    def __init__(self, params: NpsAuvParams) -> None:
        if not isinstance(params, NpsAuvParams):
            raise ConfigError(f"FastNpsAuv needs NpsAuvParams, got {type(params).__name__}")
        self.params = params
        # the bound method: called directly (an instance's __call__ goes through a slot)
        self._prepare = KernelInputs(params).__call__

    def rhs(self, t_s: float, x: Sequence[float], u: Sequence[float],
            env: Environment | None = None) -> list[float]:
        """State derivative (12 floats); see :func:`sim.vehicles.npsauv.dynamics.rhs`.

        ``x`` has 12 entries, ``u`` 5 (``[delta_r, delta_s, delta_bp,
        delta_bs]`` rad, ``n`` rpm); no shape checks beyond unpacking
        (a wrong length raises ``ValueError``).
        """
        k, e, st = self._prepare(env)
        xdot, bad = deriv(x, u, k, e, st)
        if bad == bad:
            raise singular_error(bad)
        return list(xdot)

    def rk4_step(self, t_s: float, x: Sequence[float], u: Sequence[float], dt_s: float,
                 env: Environment | None = None) -> list[float]:
        """One RK4 step of ``dt_s`` (s) with ``u`` held; returns the new state (list)."""
        k, e, st = self._prepare(env)
        h = dt_s
        hh = 0.5 * h
        k1, bad = deriv(x, u, k, e, st)
        if bad == bad:  # NaN when regular
            raise singular_error(bad)
        k2, bad = deriv(_axpy(x, hh, k1), u, k, e, st)
        if bad == bad:
            raise singular_error(bad)
        k3, bad = deriv(_axpy(x, hh, k2), u, k, e, st)
        if bad == bad:
            raise singular_error(bad)
        k4, bad = deriv(_axpy(x, h, k3), u, k, e, st)
        if bad == bad:
            raise singular_error(bad)
        return _rk4_combine(x, h / 6.0, k1, k2, k3, k4)


class KernelInputs:
    """:func:`deriv`'s ``k``, ``env`` and ``stations`` for one vehicle, by environment.

    ``inputs(env)`` (``None``: calm water at the parameters' density) returns the
    three tuples; the constants are built once per water density and the last
    environment's tuples are kept, so a run in one environment builds them once. Both
    backends take their inputs from here (:mod:`sim.vehicles.npsauv.dynamics_jit` lays them out as
    one float64 array).
    """

    __slots__ = ("_calm", "_consts", "_last_env", "_last_prep", "params")

    def __init__(self, params: NpsAuvParams) -> None:
        self.params = params
        self._consts: dict[float, KernelConstants] = {}
        self._calm = Environment()
        self._last_env: Environment | None = None
        self._last_prep: _Prepared | None = None

    def __call__(self, env: Environment | None) -> _Prepared:
        e = self._calm if env is None else env
        if e is self._last_env and self._last_prep is not None:
            return self._last_prep
        rho = self.params.rho_kg_m3 if e.rho_kg_m3 is None else float(e.rho_kg_m3)
        consts = self._consts.get(rho)
        if consts is None:
            consts = kernel_constants(self.params, rho)
            self._consts[rho] = consts
        prep = (tuple(consts[:-1]), environment_tuple(e), consts.stations)
        self._last_env, self._last_prep = e, prep
        return prep


def environment_tuple(env: Environment) -> tuple[float, ...]:
    """:func:`deriv`'s ``env`` argument: current, external load, then the three guards."""
    return (*(float(a) for a in env.current_ned_m_s), *(float(a) for a in env.tau_ext_body),
            U_EPS_M_S, COS_THETA_MIN, _RPM_TO_RAD_S)


def singular_error(theta_rad: float) -> SimulationError:
    """The error :func:`deriv`'s singular pitch is reported with (both backends)."""
    return SimulationError(
        f"Euler-angle kinematics singular at theta = {theta_rad!r} rad (pitch +-90 deg); "
        "the zyx attitude is undefined there: keep |pitch| well below 90 deg"
    )


def _axpy(x: Sequence[float], h: float, k: Sequence[float]) -> list[float]:
    """``x + h k`` for 12-vectors, written out (about twice as fast as zip)."""
    x0, x1, x2, x3, x4, x5, x6, x7, x8, x9, x10, x11 = x
    k0, k1, k2, k3, k4, k5, k6, k7, k8, k9, k10, k11 = k
    return [x0 + h * k0, x1 + h * k1, x2 + h * k2, x3 + h * k3, x4 + h * k4, x5 + h * k5,
            x6 + h * k6, x7 + h * k7, x8 + h * k8, x9 + h * k9, x10 + h * k10, x11 + h * k11]


def _rk4_combine(x: Sequence[float], h6: float, a: Sequence[float], b: Sequence[float],
                 c: Sequence[float], d: Sequence[float]) -> list[float]:
    """``x + h/6 (a + 2b + 2c + d)``, the same arithmetic as :func:`sim.integrate.rk4_step_list`
    (written out, like :func:`_axpy`)."""
    x0, x1, x2, x3, x4, x5, x6, x7, x8, x9, x10, x11 = x
    a0, a1, a2, a3, a4, a5, a6, a7, a8, a9, a10, a11 = a
    b0, b1, b2, b3, b4, b5, b6, b7, b8, b9, b10, b11 = b
    c0, c1, c2, c3, c4, c5, c6, c7, c8, c9, c10, c11 = c
    d0, d1, d2, d3, d4, d5, d6, d7, d8, d9, d10, d11 = d
    return [x0 + h6 * (a0 + 2.0 * b0 + 2.0 * c0 + d0), x1 + h6 * (a1 + 2.0 * b1 + 2.0 * c1 + d1),
            x2 + h6 * (a2 + 2.0 * b2 + 2.0 * c2 + d2), x3 + h6 * (a3 + 2.0 * b3 + 2.0 * c3 + d3),
            x4 + h6 * (a4 + 2.0 * b4 + 2.0 * c4 + d4), x5 + h6 * (a5 + 2.0 * b5 + 2.0 * c5 + d5),
            x6 + h6 * (a6 + 2.0 * b6 + 2.0 * c6 + d6), x7 + h6 * (a7 + 2.0 * b7 + 2.0 * c7 + d7),
            x8 + h6 * (a8 + 2.0 * b8 + 2.0 * c8 + d8), x9 + h6 * (a9 + 2.0 * b9 + 2.0 * c9 + d9),
            x10 + h6 * (a10 + 2.0 * b10 + 2.0 * c10 + d10),
            x11 + h6 * (a11 + 2.0 * b11 + 2.0 * c11 + d11)]
