"""NPS AUV II right-hand side and RK4 step compiled with numba: the optional fast backend.

The same equations, arithmetic order and guards as the pure-Python kernel of
:mod:`sim.dynamics_fast` (which mirrors the reference :func:`sim.dynamics.rhs`;
read its docstring for the model, the state and input layout, hold-u mode and the
singularity guards), compiled to machine code by numba: one whole RK4 step (four
right-hand-side evaluations) is a single compiled call. A test asserts that both
backends agree (to round-off, in practice bit for bit) over random states, inputs,
both sign conventions, both surge modes, currents and external loads.

Compilation and its cache
-------------------------
Importing this module imports numba (about 0.3 s; with the compiled step loaded, numba
and its LLVM library add about 80-100 MB of shared, file-backed pages and about 35 MB of
private memory to the process: a sim process's peak RSS goes from about 45 to about
165 MB); nothing is compiled at import. The first :class:`JitNpsAuv` of a process
compiles :func:`_rk4` (a few seconds) or, normally, loads it from numba's on-disk
cache (``cache=True``: ``sim/__pycache__/dynamics_jit.*.nbi|nbc`` next to this file,
or numba's user-wide cache directory where that is not writable). numba writes cache
files through a temporary file and an atomic rename, so sweep workers that compile at
the same time are safe (each may compile; every one loads a complete file). The cache
is keyed by this file's modification time, numba's version and the CPU, and every
constant the compiled code depends on is passed in at run time (the coefficient
array), never baked in from another module.

Determinism
-----------
No ``fastmath`` (no reassociation, no fused multiply-add contraction), the same
expression order as the Python kernel, and ``error_model="numpy"`` (no division can
reach zero: every divisor is guarded as in the Python kernel), so a step is a pure
function of its inputs and a run is bit-reproducible run to run.

Use :func:`sim.model_backend.make_model` to pick a backend; this module raises
``ImportError`` when numba is not installed.
"""

from __future__ import annotations

import contextlib
import importlib
import math
import sys
from collections.abc import Callable, Iterator, Sequence
from math import cos, sin, sqrt
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ipi_mav.errors import ConfigError, SimulationError
from sim.dynamics import U_EPS_M_S
from sim.dynamics_fast import KernelConstants, kernel_constants
from sim.environment import Environment
from sim.kinematics import COS_THETA_MIN
from sim.params import NpsAuvParams

__all__ = ["JitNpsAuv"]

# numba has no type information: import it as a plain module (an ImportError here means
# "numba is not installed", which sim.model_backend turns into the pure-Python backend).
numba: Any = importlib.import_module("numba")

_RPM_TO_RAD_S = 2.0 * math.pi / 60.0

#: The float fields of KernelConstants in the order the compiled kernel unpacks them
#: (checked against sim.dynamics_fast at construction: a change there must be made here too).
_CONST_FIELDS = ("m", "xg", "yg", "zg", "ix", "iy", "iz", "ixy", "iyz", "ixz", "mss", "z_sign",
    "m_pr_corr", "hold", "u_hold", "aXvv", "aXww", "aXvr", "aXwq", "aXvp", "aXqq", "aXrr",
    "aXpr", "aXpp", "aYv", "aYvw", "aYp", "aYr", "aYvq", "aYwp", "aYwr", "aYpq", "aYqr", "aZw",
    "aZvv", "aZq", "aZvp", "aZvr", "aZpp", "aZpr", "aZrr", "aKv", "aKvw", "aKp", "aKr", "aKvq",
    "aKwp", "aKwr", "aKpq", "aKqr", "aMuw", "aMvv", "aMuq", "aMvp", "aMvr", "aMpp", "aMpr",
    "aMrr", "aNv", "aNvw", "aNp", "aNr", "aNvq", "aNwp", "aNwr", "aNpq", "aNqr", "bXrdr",
    "bXqds", "bXqdb", "bXvdr", "bXwds", "bXwdb", "bXdsds", "bXdrdr", "bXqdsn", "bXwdsn",
    "bXdsdsn", "bYdr", "bZds", "bZdb", "bZqn", "bZwn", "bZdsn", "bKpn", "bKdb", "bKprop",
    "bMds", "bMdb", "bMqn", "bMwn", "bMdsn", "bNdr", "bNprop", "k_adv", "x_prop_gain", "kk",
    "half_c_l2", "inv_den_eps", "cyh", "czb", "hrdx", "w_b", "gx_", "gy_", "gz_", "a11", "a12",
    "a13", "a14", "a15", "a16", "a21", "a22", "a23", "a24", "a25", "a26", "a31", "a32", "a33",
    "a34", "a35", "a36", "a41", "a42", "a43", "a44", "a45", "a46", "a51", "a52", "a53", "a54",
    "a55", "a56", "a61", "a62", "a63", "a64", "a65", "a66")

_N_CONST = 142
# coefficient array layout: [constants (142) | current NED (3) | tau_ext body (6) |
# U_EPS_M_S, COS_THETA_MIN, rpm -> rad/s | cross-flow stations (n)]
_I_ENV = _N_CONST
_I_GUARDS = _N_CONST + 9
_I_STATIONS = _N_CONST + 12


def _deriv(x: Any, act: Any, coef: Any) -> Any:
    """State derivative (a 12-tuple) and the pitch at a singularity (NaN when regular).

    numba-compiled (``_deriv_jit``); the body is the Python kernel of
    :mod:`sim.dynamics_fast` with the constants read from ``coef``.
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
        a54, a55, a56, a61, a62, a63, a64, a65, a66) = coef[0:142]
    cn, ce, cd, tx, ty, tz, tk, tm, tn = coef[_I_ENV:_I_GUARDS]
    u_eps, cos_theta_min, rpm_to_rad_s = coef[_I_GUARDS:_I_STATIONS]
    stations = coef[_I_STATIONS:]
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
    fx -= w_b * sth
    fy += w_b * cth * sphi
    fz += w_b * cth * cphi
    mk -= -gy_ * cth * cphi + gz_ * cth * sphi
    mm -= gz_ * sth + gx_ * cth * cphi
    mn -= -gx_ * cth * sphi - gy_ * sth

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


def _rk4(x: Any, u: Any, coef: Any, h: float) -> Any:
    """One classical RK4 step: the new state (12) and the singular pitch (NaN when regular).

    The arithmetic of :meth:`sim.dynamics_fast.FastNpsAuv.rk4_step` (``_axpy`` for the
    stage states, ``x + h/6 (k1 + 2 k2 + 2 k3 + k4)``); numba-compiled (``_rk4_jit``).
    """
    z = math.nan
    hh = 0.5 * h
    a, bad = _deriv_jit(x, u, coef)
    if bad == bad:
        return (z, z, z, z, z, z, z, z, z, z, z, z, bad)
    x2 = (x[0] + hh * a[0], x[1] + hh * a[1], x[2] + hh * a[2], x[3] + hh * a[3],
          x[4] + hh * a[4], x[5] + hh * a[5], x[6] + hh * a[6], x[7] + hh * a[7],
          x[8] + hh * a[8], x[9] + hh * a[9], x[10] + hh * a[10], x[11] + hh * a[11])
    b, bad = _deriv_jit(x2, u, coef)
    if bad == bad:
        return (z, z, z, z, z, z, z, z, z, z, z, z, bad)
    x3 = (x[0] + hh * b[0], x[1] + hh * b[1], x[2] + hh * b[2], x[3] + hh * b[3],
          x[4] + hh * b[4], x[5] + hh * b[5], x[6] + hh * b[6], x[7] + hh * b[7],
          x[8] + hh * b[8], x[9] + hh * b[9], x[10] + hh * b[10], x[11] + hh * b[11])
    c, bad = _deriv_jit(x3, u, coef)
    if bad == bad:
        return (z, z, z, z, z, z, z, z, z, z, z, z, bad)
    x4 = (x[0] + h * c[0], x[1] + h * c[1], x[2] + h * c[2], x[3] + h * c[3],
          x[4] + h * c[4], x[5] + h * c[5], x[6] + h * c[6], x[7] + h * c[7],
          x[8] + h * c[8], x[9] + h * c[9], x[10] + h * c[10], x[11] + h * c[11])
    d, bad = _deriv_jit(x4, u, coef)
    if bad == bad:
        return (z, z, z, z, z, z, z, z, z, z, z, z, bad)
    h6 = h / 6.0
    return (x[0] + h6 * (a[0] + 2.0 * b[0] + 2.0 * c[0] + d[0]),
            x[1] + h6 * (a[1] + 2.0 * b[1] + 2.0 * c[1] + d[1]),
            x[2] + h6 * (a[2] + 2.0 * b[2] + 2.0 * c[2] + d[2]),
            x[3] + h6 * (a[3] + 2.0 * b[3] + 2.0 * c[3] + d[3]),
            x[4] + h6 * (a[4] + 2.0 * b[4] + 2.0 * c[4] + d[4]),
            x[5] + h6 * (a[5] + 2.0 * b[5] + 2.0 * c[5] + d[5]),
            x[6] + h6 * (a[6] + 2.0 * b[6] + 2.0 * c[6] + d[6]),
            x[7] + h6 * (a[7] + 2.0 * b[7] + 2.0 * c[7] + d[7]),
            x[8] + h6 * (a[8] + 2.0 * b[8] + 2.0 * c[8] + d[8]),
            x[9] + h6 * (a[9] + 2.0 * b[9] + 2.0 * c[9] + d[9]),
            x[10] + h6 * (a[10] + 2.0 * b[10] + 2.0 * c[10] + d[10]),
            x[11] + h6 * (a[11] + 2.0 * b[11] + 2.0 * c[11] + d[11]),
            z)


def _rhs(x: Any, u: Any, coef: Any) -> Any:
    """The state derivative (12) and the singular pitch (NaN when regular), as one tuple."""
    a, bad = _deriv_jit(x, u, coef)
    return (a[0], a[1], a[2], a[3], a[4], a[5], a[6], a[7], a[8], a[9], a[10], a[11], bad)


_T = numba.types
_F8 = numba.float64
_STATE = _T.UniTuple(_F8, 12)
_INPUT = _T.UniTuple(_F8, 5)
_OUT = _T.UniTuple(_F8, 13)
_COEF = _F8[::1]
_SIGNATURES = {"rk4": _OUT(_STATE, _INPUT, _COEF, _F8), "rhs": _OUT(_STATE, _INPUT, _COEF)}

# dispatchers, made on first use (nothing is compiled at import); _rk4 and _rhs call the
# module global _deriv_jit, which numba resolves when it compiles them
_deriv_jit: Any = None
_compiled: dict[str, Callable[..., tuple[float, ...]]] = {}
#: numba options; "cache": True is added on first use unless numba has no cache directory
_OPTIONS: dict[str, Any] = {"error_model": "numpy", "nogil": True}


@contextlib.contextmanager
def _without_scipy_blas() -> Iterator[None]:
    """Keep numba from importing ``scipy.linalg`` while it loads its CPU target.

    When scipy is installed, numba's first compilation (or cache load) in a process
    imports ``scipy.linalg.cython_blas`` only to find a BLAS for ``np.dot`` and friends,
    which this kernel does not use: about 0.4 s of the start-up of every sim process.
    Marking the module absent for that moment makes numba skip BLAS support. Done only
    when ``scipy.linalg`` is not loaded yet (otherwise the cost is paid and numba finds it
    as usual); the entry is removed afterwards, so scipy imports normally later. The
    side effect: numba code compiled later in the same process has no BLAS-backed
    ``np.dot``/``np.linalg`` (nothing in ipi-mav uses them).
    """
    name = "scipy.linalg.cython_blas"
    if "scipy.linalg" in sys.modules or name in sys.modules:
        yield
        return
    sys.modules[name] = None  # type: ignore[assignment]
    try:
        yield
    finally:
        if sys.modules.get(name, 0) is None:
            del sys.modules[name]


def _compiled_fn(name: str) -> Callable[..., tuple[float, ...]]:
    """The compiled ``_rk4`` or ``_rhs`` (compiled, or loaded from the cache, on first use)."""
    global _deriv_jit
    fn = _compiled.get(name)
    if fn is None:
        with _without_scipy_blas():
            if _deriv_jit is None:
                try:  # (lazy dispatcher: this compiles nothing yet)
                    _deriv_jit = numba.njit(cache=True, **_OPTIONS)(_deriv)
                    _OPTIONS["cache"] = True
                except RuntimeError:  # numba found no writable cache directory
                    _deriv_jit = numba.njit(**_OPTIONS)(_deriv)
            py_fn = _rk4 if name == "rk4" else _rhs
            fn = numba.njit(_SIGNATURES[name], **_OPTIONS)(py_fn)
        assert fn is not None
        _compiled[name] = fn
    return fn


def _singular(th: float) -> SimulationError:
    return SimulationError(
        f"Euler-angle kinematics singular at theta = {th!r} rad (pitch +-90 deg); "
        "the zyx attitude is undefined there: keep |pitch| well below 90 deg"
    )


def coefficient_array(consts: KernelConstants, env: Environment) -> NDArray[np.float64]:
    """The compiled kernel's float64 input: constants, environment, guards, stations."""
    fields = KernelConstants._fields
    if fields[:-1] != _CONST_FIELDS or fields[-1] != "stations":
        raise ConfigError(
            "sim.dynamics_fast.KernelConstants changed its fields; update _CONST_FIELDS and "
            "the unpacking in sim/dynamics_jit.py to match (the compiled kernel reads them "
            "by position)"
        )
    values = [float(v) for v in consts[:-1]]
    values += [float(v) for v in env.current_ned_m_s]
    values += [float(v) for v in env.tau_ext_body]
    values += [U_EPS_M_S, COS_THETA_MIN, _RPM_TO_RAD_S]
    values += [float(v) for v in consts.stations]
    return np.ascontiguousarray(values, dtype=np.float64)


class JitNpsAuv:
    """The NPS AUV II stepped by numba-compiled code (same interface as ``FastNpsAuv``).

    Parameters
    ----------
    params : NpsAuvParams
        Fixed for the object's life. Coefficient arrays for other environments (water
        density, current, external load) are built on first use and cached.

    Notes
    -----
    :meth:`rhs` has the semantics of :func:`sim.dynamics.rhs` and returns a list of 12
    floats; :meth:`rk4_step` is one classical RK4 step, the arithmetic of
    :meth:`sim.dynamics_fast.FastNpsAuv.rk4_step`. The first instance in a process
    compiles the step or loads it from numba's cache (module docstring). Inputs are
    converted to float64 (ints and numpy scalars are accepted).
    """

    __slots__ = ("_consts", "_last_coef", "_last_env", "_rk4", "params")

    #: Which implementation this is (:mod:`sim.model_backend`).
    backend = "numba"

    def __init__(self, params: NpsAuvParams) -> None:
        if not isinstance(params, NpsAuvParams):
            raise ConfigError(f"JitNpsAuv needs NpsAuvParams, got {type(params).__name__}")
        self.params = params
        self._consts: dict[float, KernelConstants] = {}
        self._last_env: Environment | None = None
        self._last_coef: NDArray[np.float64] | None = None
        self._rk4 = _compiled_fn("rk4")

    def _coef(self, env: Environment | None) -> NDArray[np.float64]:
        e = _CALM if env is None else env
        if e is self._last_env and self._last_coef is not None:
            return self._last_coef
        rho = self.params.rho_kg_m3 if e.rho_kg_m3 is None else float(e.rho_kg_m3)
        consts = self._consts.get(rho)
        if consts is None:
            consts = kernel_constants(self.params, rho)
            self._consts[rho] = consts
        coef = coefficient_array(consts, e)
        self._last_env, self._last_coef = e, coef
        return coef

    def rhs(self, t_s: float, x: Sequence[float], u: Sequence[float],
            env: Environment | None = None) -> list[float]:
        """State derivative (12 floats); see :func:`sim.dynamics.rhs`.

        ``x`` has 12 entries, ``u`` 5 (``[delta_r, delta_s, delta_bp, delta_bs]`` rad,
        ``n`` rpm); a wrong length raises ``TypeError``.
        """
        out = _compiled_fn("rhs")(tuple(x), tuple(u), self._coef(env))
        bad = out[12]
        if bad == bad:
            raise _singular(bad)
        return list(out[:12])

    def rk4_step(self, t_s: float, x: Sequence[float], u: Sequence[float], dt_s: float,
                 env: Environment | None = None) -> list[float]:
        """One RK4 step of ``dt_s`` (s) with ``u`` held; returns the new state (list)."""
        out = self._rk4(tuple(x), tuple(u), self._coef(env), dt_s)
        bad = out[12]
        if bad == bad:
            raise _singular(bad)
        return list(out[:12])


_CALM = Environment()
