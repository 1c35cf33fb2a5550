"""Trim, linearisation and the hand-derived steady dive of the NPS AUV II.

* :func:`trim_level` -- straight, level flight at a depth and speed: solves
  for pitch, heave velocity, stern plane (and, in free surge, the propeller
  speed) such that the vehicle neither accelerates nor changes depth.
* :func:`linearize` -- central-difference Jacobians ``A = df/dx``,
  ``B = df/du`` of :func:`sim.vehicles.npsauv.dynamics.rhs` about any point.
* :func:`dive_rate_gain` and :func:`steady_dive` -- the steady depth rate after
  a stern-plane step at held speed, derived by hand from the Z and M
  equations (``docs/npsauv.md`` §4): the IPDT gain Kp of the depth loop.

Everything here uses the plain reference model; scipy is imported lazily.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ipi_mav.errors import ConfigError, SimulationError
from sim.environment import Environment
from sim.vehicles.npsauv.dynamics import (
    N_INPUTS,
    N_STATES,
    initial_state,
    prime_scales,
    rhs,
    rpm_for_speed,
)
from sim.vehicles.npsauv.params import NpsAuvParams

__all__ = [
    "LinearModel",
    "SteadyDive",
    "TrimPoint",
    "dive_rate_gain",
    "linearize",
    "steady_dive",
    "trim_level",
]

Vec = NDArray[np.float64]


@dataclass(frozen=True)
class TrimPoint:
    """A straight, level equilibrium.

    Attributes
    ----------
    x : ndarray (12,)
        State (see :data:`sim.vehicles.npsauv.dynamics.STATE_NAMES`).
    u : ndarray (5,)
        Actuator positions ``[delta_r, delta_s, delta_bp, delta_bs]`` (rad),
        ``n`` (rpm).
    pitch_rad, heave_m_s, stern_plane_rad, prop_rpm : float
        The solved trim values (``prop_rpm`` is 0 in hold-u mode, where it is
        unused).
    residual : float
        max |x_dot| over the velocity rows and the depth rate at the solution
        (m/s^2, rad/s^2, m/s).
    """

    x: Vec
    u: Vec
    pitch_rad: float
    heave_m_s: float
    stern_plane_rad: float
    prop_rpm: float
    residual: float


def trim_level(
    params: NpsAuvParams,
    *,
    depth_m: float = 0.0,
    speed_m_s: float | None = None,
    heading_rad: float = 0.0,
    bow_planes_rad: float = 0.0,
    env: Environment | None = None,
    tol: float = 1e-9,
) -> TrimPoint:
    """Trim the vehicle for straight, level flight.

    Unknowns: pitch theta, stern plane delta_s and (free surge) propeller
    speed n; the heave velocity follows from level flight,
    ``D_dot = -u sin(theta) + w cos(theta) = 0`` -> ``w = u tan(theta)``
    (no current). Equations: ``w_dot = q_dot = 0`` (and ``u_dot = 0``). Roll,
    sway and the turn rates are zero; the rudder is 0.

    At neutral buoyancy with r_G straight below r_B the answer is exactly
    theta = w = delta_s = 0 (the Munk moment, the plane forces and the
    restoring moment all vanish at zero incidence).

    Parameters
    ----------
    params : NpsAuvParams
    depth_m : float
        Depth of the trim point (m); the model does not depend on it.
    speed_m_s : float, optional
        Surge speed through the water (m/s); default ``params.u_hold_m_s``.
        In hold-u mode it must equal ``params.u_hold_m_s``.
    heading_rad : float
    bow_planes_rad : float
        Fixed deflection of each bow plane (rad), default 0.
    env : Environment, optional
        Density and external load are honoured; the current must be zero.
    tol : float
        Residual tolerance of the solver.

    Raises
    ------
    ConfigError
        Inconsistent speed, a current, or non-finite inputs.
    SimulationError
        If no trim is found, or it needs a stern plane or propeller speed beyond
        ``params.deflection_limit_rad`` / ``prop_limit_rpm`` (the load is too
        large for the planes at this speed).
    """
    from scipy.optimize import root

    env = Environment() if env is None else env
    if any(c != 0.0 for c in env.current_ned_m_s):
        raise ConfigError("trim_level: env.current_ned_m_s must be zero (trim is through still "
                          "water); trim without current and add the current afterwards")
    speed = params.u_hold_m_s if speed_m_s is None else float(speed_m_s)
    if not (math.isfinite(speed) and speed > 0.0):
        raise ConfigError(f"trim_level: speed_m_s must be finite and > 0 m/s, got {speed_m_s!r}")
    if params.hold_u and not math.isclose(speed, params.u_hold_m_s, rel_tol=0, abs_tol=1e-12):
        raise ConfigError(
            f"trim_level: speed_m_s={speed} differs from params.u_hold_m_s="
            f"{params.u_hold_m_s} in hold-u mode; set u_hold_m_s instead"
        )
    for name, val in (("depth_m", depth_m), ("heading_rad", heading_rad),
                      ("bow_planes_rad", bow_planes_rad)):
        if not math.isfinite(val):
            raise ConfigError(f"trim_level: {name} must be finite, got {val!r}")

    def state_input(z: Vec) -> tuple[Vec, Vec]:
        theta, ds = float(z[0]), float(z[1])
        n_rpm = float(z[2]) if not params.hold_u else 0.0
        x = initial_state(params, depth_m=depth_m, speed_m_s=speed, heading_rad=heading_rad,
                          pitch_rad=theta)
        x[6] = speed
        x[8] = speed * math.tan(theta)
        u = np.array([0.0, ds, bow_planes_rad, bow_planes_rad, n_rpm], dtype=np.float64)
        return x, u

    def residual(z: Vec) -> Vec:
        x, u = state_input(z)
        xd = rhs(0.0, x, u, params, env)
        if params.hold_u:
            return np.array([xd[8], xd[10]], dtype=np.float64)
        return np.array([xd[6], xd[8], xd[10]], dtype=np.float64)

    z0 = [0.0, 0.0] if params.hold_u else [0.0, 0.0, rpm_for_speed(speed, params)]
    sol: Any = root(residual, np.array(z0, dtype=np.float64), method="hybr", tol=tol * 1e-3)
    z = np.asarray(sol.x, dtype=np.float64)
    x, u = state_input(z)
    xd = rhs(0.0, x, u, params, env)
    res = float(np.max(np.abs(np.concatenate([xd[6:] if not params.hold_u else xd[7:],
                                              xd[2:3]]))))
    if not (np.all(np.isfinite(z)) and res < max(tol, 1e-9) * 1e3 and abs(z[0]) < math.pi / 2):
        raise SimulationError(
            f"trim_level found no level trim at {speed} m/s (residual {res:.3g}); "
            "the planes may not balance the buoyancy/load: reduce the load or raise the speed"
        )
    if abs(z[1]) > params.deflection_limit_rad or abs(u[4]) > params.prop_limit_rpm:
        raise SimulationError(
            f"trim_level: level flight at {speed} m/s needs stern plane {z[1]:.4g} rad and "
            f"{u[4]:.4g} rpm, beyond the limits (+-{params.deflection_limit_rad:.4g} rad, "
            f"+-{params.prop_limit_rpm:.4g} rpm): reduce the load or raise the speed"
        )
    return TrimPoint(x=x, u=u, pitch_rad=float(z[0]), heave_m_s=float(x[8]),
                     stern_plane_rad=float(z[1]), prop_rpm=float(u[4]), residual=res)


@dataclass(frozen=True)
class LinearModel:
    """Linearisation ``dx_dot = A dx + B du`` about ``(x0, u0)``.

    ``a`` is 12x12 (per state), ``b`` 12x5 (per actuator: rad, rpm); rows and
    columns follow :data:`sim.vehicles.npsauv.dynamics.STATE_NAMES` / ``INPUT_NAMES``.
    """

    a: Vec
    b: Vec
    x0: Vec
    u0: Vec


def linearize(
    params: NpsAuvParams,
    x0: ArrayLike,
    u0: ArrayLike,
    *,
    env: Environment | None = None,
    rel_step: float = 1e-6,
) -> LinearModel:
    """Central-difference Jacobians of :func:`sim.vehicles.npsauv.dynamics.rhs` at ``(x0, u0)``.

    Column j uses the step ``h_j = rel_step * max(1, |z_j|)`` (rpm inputs get
    a step relative to their size); truncation error O(h^2).
    """
    if not (math.isfinite(rel_step) and 0.0 < rel_step < 1e-2):
        raise ConfigError(f"linearize: rel_step must be in (0, 0.01), got {rel_step!r}")
    x = np.asarray(x0, dtype=np.float64).reshape(N_STATES)
    u = np.asarray(u0, dtype=np.float64).reshape(N_INPUTS)
    a = np.zeros((N_STATES, N_STATES), dtype=np.float64)
    b = np.zeros((N_STATES, N_INPUTS), dtype=np.float64)
    for j in range(N_STATES):
        h = rel_step * max(1.0, abs(x[j]))
        xp, xm = x.copy(), x.copy()
        xp[j] += h
        xm[j] -= h
        a[:, j] = (rhs(0.0, xp, u, params, env) - rhs(0.0, xm, u, params, env)) / (2.0 * h)
    for j in range(N_INPUTS):
        h = rel_step * max(1.0, abs(u[j]))
        up, um = u.copy(), u.copy()
        up[j] += h
        um[j] -= h
        b[:, j] = (rhs(0.0, x, up, params, env) - rhs(0.0, x, um, params, env)) / (2.0 * h)
    return LinearModel(a=a, b=b, x0=x, u0=u)


def _check_dive_params(params: NpsAuvParams, speed: float) -> float:
    if not (math.isfinite(speed) and speed > 0.0):
        raise ConfigError(f"speed_m_s must be finite and > 0 m/s, got {speed!r}")
    xg, yg, zg = params.r_g_m
    xb, yb, zb = params.r_b_m
    wgt, buoy = params.weight_n, params.buoyancy_n
    if wgt != buoy or xg * wgt != xb * buoy or yg * wgt != yb * buoy:
        raise ConfigError(
            "the hand-derived steady dive assumes neutral buoyancy (weight_n == buoyancy_n) "
            "and r_G straight below r_B; use trim_level and a simulation otherwise"
        )
    bg_w = zg * wgt - zb * buoy
    if not bg_w > 0.0:
        raise ConfigError(
            f"the steady dive needs a positive righting arm (zG W - zB B > 0), got {bg_w}"
        )
    return bg_w


def dive_rate_gain(params: NpsAuvParams, speed_m_s: float | None = None) -> float:
    """Hand-derived steady depth rate per radian of stern plane, Kp (m/s/rad).

    For a small stern-plane step at held speed u (``docs/npsauv.md`` §4), the
    steady state has q = 0 and constant w and theta, with::

        Z:  q2 Z'w u w + q2 Z'ds u^2 ds = 0
        M:  q3 M'uw u w + q3 M'ds u^2 ds - (zG W - zB B) sin(theta) = 0
        D_dot = -u sin(theta) + w cos(theta)

    so that, to first order in ds::

        Kp = -(Z'ds / Z'w) u - q3 u^3 (M'ds - M'uw Z'ds / Z'w) / (zG W - zB B)

    (0.589 m/s/rad at 0.8 m/s with the default parameters; it changes sign
    near 0.40 m/s, below which the stern planes act the wrong way).
    """
    speed = params.u_hold_m_s if speed_m_s is None else float(speed_m_s)
    bg_w = _check_dive_params(params, speed)
    c = params.hydro
    _, q3, _, _ = prime_scales(params.length_m, params.rho_kg_m3)
    zr = c.Zds / c.Zw
    return -zr * speed - q3 * speed**3 * (c.Mds - c.Muw * zr) / bg_w


@dataclass(frozen=True)
class SteadyDive:
    """Steady straight dive at held speed after a stern-plane step.

    ``heave_m_s`` w (m/s), ``pitch_rad`` theta (rad), ``depth_rate_m_s``
    D_dot (m/s, positive = deeper), ``gain_m_s_rad`` = D_dot / delta_s.
    """

    heave_m_s: float
    pitch_rad: float
    depth_rate_m_s: float
    gain_m_s_rad: float


def steady_dive(
    params: NpsAuvParams,
    *,
    stern_plane_rad: float,
    speed_m_s: float | None = None,
) -> SteadyDive:
    """Exact steady dive of the vertical-plane equations, solved by hand.

    The same balance as :func:`dive_rate_gain` keeping the two nonlinear
    terms that survive at q = 0: the cross-flow heave drag
    ``-(rho/2) Cdz b L w|w|`` (the strip sum of a constant is exact) and the
    exact ``sin``/``cos``. With ``a = rho/2 Cdz b L``, the Z equation
    ``q2 Z'w u w - a w|w| = -q2 Z'ds u^2 ds`` is a quadratic in w (one real
    root with the sign of ``-Z'ds ds / Z'w``); then
    ``sin(theta) = q3 u (M'uw w + M'ds u ds) / (zG W - zB B)``.
    The pitch cross-flow moment vanishes at q = 0 (odd integrand).

    Raises
    ------
    ConfigError
        Non-neutral buoyancy, bad speed, or a stern plane so large that no
        steady pitch exists (|sin(theta)| > 1).
    """
    speed = params.u_hold_m_s if speed_m_s is None else float(speed_m_s)
    bg_w = _check_dive_params(params, speed)
    if not math.isfinite(stern_plane_rad):
        raise ConfigError(f"stern_plane_rad must be finite, got {stern_plane_rad!r}")
    c = params.hydro
    rho = params.rho_kg_m3
    q2, q3, _, _ = prime_scales(params.length_m, rho)
    ds = float(stern_plane_rad)
    a = 0.5 * rho * params.crossflow_cdz * params.crossflow_width_m * params.length_m
    # Z:  lin w - a w|w| + const = 0  with lin = q2 Z'w u < 0, const = q2 Z'ds u^2 ds.
    # w has the sign s of const; y = |w| solves a y^2 + |lin| y - |const| = 0, whose
    # positive root is written in the cancellation-free form below.
    lin = q2 * c.Zw * speed
    const = q2 * c.Zds * speed**2 * ds
    if not lin < 0.0:
        raise ConfigError(f"the steady dive needs heave damping Z'w < 0, got {c.Zw}")
    y = 2.0 * abs(const) / (abs(lin) + math.sqrt(lin * lin + 4.0 * a * abs(const)))
    w = math.copysign(y, const)
    sin_th = q3 * speed * (c.Muw * w + c.Mds * speed * ds) / bg_w
    if abs(sin_th) >= 1.0:
        raise ConfigError(
            f"no steady dive: stern plane {ds} rad at {speed} m/s would need |sin(pitch)| >= 1"
        )
    theta = math.asin(sin_th)
    d_dot = -speed * sin_th + w * math.cos(theta)
    gain = d_dot / ds if ds != 0.0 else dive_rate_gain(params, speed)
    return SteadyDive(heave_m_s=w, pitch_rad=theta, depth_rate_m_s=d_dot, gain_m_s_rad=gain)
