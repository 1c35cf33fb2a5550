"""Fitting ``G(s) = Kp e^{-ds}/s`` (paper eq. (1)) to a record with *any* input, sans IO.

The auto-tune (:mod:`ipi_mav.autopilot.autotune`) excites the depth with the stern plane
(a doublet or a relay) and records, at each control update, the plane it **commanded**
and the depth it **measured**. Both are the autopilot's own view: whatever lies between
the command and the measurement (the actuator, the vehicle, the sensor, the sampling,
the simulator link in both directions) ends up in the identified dead time ``d``.

The model, for a piecewise-constant input ``u`` (zero-order hold between updates)::

    y(t) = y0 + Kp * ( F(t - d) - ub * (t - t0) ),   F(s) = integral of u up to s,

``ub`` the plane that holds the depth (the trim, not known exactly beforehand). For a
given ``d`` this is linear in ``(y0, Kp, Kp ub)``, so the fit is an exact linear least
squares on a grid of ``d`` (0.2 s), refined on a 0.01 s grid around the best point:
the output-error fit of the whole record, not a graphical construction. Before the
record's first sample the input is taken as its first value.

Units: ``t`` s, ``u`` rad of stern plane (+ = trailing edge down, dives), ``y`` m of
depth (positive down), ``kp`` m/s per rad, ``dead_time_s`` s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ipi_mav.errors import ConfigError

__all__ = ["RecordFit", "fit_ipdt_record"]

FloatArray = NDArray[np.float64]

_COARSE_S = 0.2
_FINE_S = 0.01


@dataclass(frozen=True, slots=True)
class RecordFit:
    """The IPDT fit of a record: the model and how well it explains the record.

    Attributes
    ----------
    kp : float
        Process gain, m/s of depth rate per rad of stern plane.
    dead_time_s : float
        Dead time, s (everything between command and measurement).
    trim_rad : float
        The plane that holds the depth (``ub``), rad.
    rms_m : float
        RMS residual over the fitted record, m.
    r_squared : float
        Coefficient of determination over the fitted record.
    at_bound : bool
        The best ``d`` lies on the upper edge of the searched range (not a minimum).
    """

    kp: float
    dead_time_s: float
    trim_rad: float
    rms_m: float
    r_squared: float
    at_bound: bool


def _integral_of_input(t: FloatArray, u: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Knots ``(s, F(s))`` of the integral of the zero-order-held ``u`` (exact, piecewise
    linear), with a knot far back so that ``F`` extends the first value before the record."""
    dt = np.diff(t)
    f = np.concatenate(([0.0], np.cumsum(u[:-1] * dt)))
    back = 1e4
    s = np.concatenate(([t[0] - back], t, [t[-1] + back]))
    fk = np.concatenate(([-u[0] * back], f, [f[-1] + u[-1] * back]))
    return s, fk


def _solve(s: FloatArray, fk: FloatArray, t: FloatArray, y: FloatArray,
           d: float) -> tuple[float, FloatArray]:
    """Residual sum of squares and ``(y0, Kp, Kp ub)`` of the linear fit at dead time ``d``."""
    f_d = np.interp(t - d, s, fk)
    a = np.column_stack((np.ones_like(t), f_d, -(t - t[0])))
    sol = np.linalg.lstsq(a, y, rcond=None)
    coef: FloatArray = np.asarray(sol[0], dtype=np.float64)
    if int(sol[2]) < 3:
        return math.inf, coef
    r = y - a @ coef
    return float(r @ r), coef


def fit_ipdt_record(time_s: ArrayLike, plane_rad: ArrayLike, depth_m: ArrayLike, *,
                    fit_from_s: float, max_dead_time_s: float) -> RecordFit:
    """Fit the IPDT model to the record from ``fit_from_s`` on (see the module docstring).

    Parameters
    ----------
    time_s, plane_rad, depth_m
        The record: increasing sample times [s], the plane commanded at each [rad]
        (held until the next), the depth measured at each [m]. Samples before
        ``fit_from_s`` give the input's history only.
    fit_from_s
        Where the residual starts (the start of the excitation) [s].
    max_dead_time_s
        Largest dead time searched [s], > 0.

    Raises
    ------
    ConfigError
        Malformed record (lengths, non-finite values, fewer than 20 samples to fit, no
        excitation).
    """
    t = np.asarray(time_s, dtype=np.float64)
    u = np.asarray(plane_rad, dtype=np.float64)
    y = np.asarray(depth_m, dtype=np.float64)
    if not (t.shape == u.shape == y.shape and t.ndim == 1):
        raise ConfigError("time_s, plane_rad and depth_m must be 1-D arrays of one length")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(u)) and np.all(np.isfinite(y))):
        raise ConfigError("the record must be finite")
    if len(t) > 1 and not np.all(np.diff(t) > 0.0):
        raise ConfigError("time_s must increase")
    if not (math.isfinite(max_dead_time_s) and max_dead_time_s > 0.0):
        raise ConfigError(f"max_dead_time_s={max_dead_time_s!r} must be > 0 s")
    sel = t >= fit_from_s
    if int(np.count_nonzero(sel)) < 20:
        raise ConfigError("fewer than 20 samples after the excitation started: nothing to fit")
    if float(np.ptp(u[sel])) == 0.0:
        raise ConfigError("the plane did not move: no excitation to fit")
    s, fk = _integral_of_input(t, u)
    tf, yf = t[sel], y[sel]
    coarse = np.arange(0.0, max_dead_time_s + 0.5 * _COARSE_S, _COARSE_S)
    costs = [(_solve(s, fk, tf, yf, float(d))[0], float(d)) for d in coarse]
    _, d0 = min(costs)
    fine = np.arange(max(0.0, d0 - _COARSE_S), min(max_dead_time_s, d0 + _COARSE_S)
                     + 0.5 * _FINE_S, _FINE_S)
    rss, d_best = min((_solve(s, fk, tf, yf, float(d))[0], float(d)) for d in fine)
    _, coef = _solve(s, fk, tf, yf, d_best)
    kp = float(coef[1])
    ss_tot = float(np.sum((yf - np.mean(yf)) ** 2))
    r2 = 1.0 - rss / ss_tot if ss_tot > 0.0 else 0.0
    trim = float(coef[2]) / kp if kp != 0.0 else math.nan
    at_bound = d_best >= max_dead_time_s - _FINE_S
    return RecordFit(kp=kp, dead_time_s=d_best, trim_rad=trim,
                     rms_m=math.sqrt(rss / len(tf)), r_squared=r2, at_bound=at_bound)
