"""Fitting ``G(s) = Kp e^{−ds}/s`` (paper eq. (1)) to a recorded step response.

Two fits of the same record (:func:`fit_ipdt`), pure arithmetic on the arrays (no
simulator: :mod:`sim.identify` runs the step test and calls this):

* **Tangent** (the paper's graphical method): ``Kp`` is the steady depth rate divided by
  the step, the steady rate being the least-squares slope over the last
  ``steady_window_s`` of the record; ``d`` is where that steady-slope asymptote crosses
  the depth level at the step time, measured from the step.
* **Least squares** (a cross-check): ``scipy.optimize.least_squares`` on (Kp, d) of the
  ideal IPDT step response ``y0 + Kp·δ·max(0, t − t_step − d)`` over the whole record
  after the step (d >= 0), started from the tangent values.

Both report their fit quality over the post-step record: RMS residual (m) and R².
Units: ``kp`` in m/s of depth rate per rad of stern plane, ``dead_time_s`` in s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ipi_mav.errors import ConfigError, SimulationError

__all__ = ["IpdtFit", "TangentFit", "fit_ipdt", "ipdt_step_response"]

FloatArray = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class IpdtFit:
    """One IPDT fit of a step response and its quality.

    Attributes
    ----------
    kp
        Process gain, m/s of depth rate per rad of stern plane.
    dead_time_s
        Dead time, s.
    rms_residual_m
        RMS of (record − model) over the post-step record, m.
    r_squared
        Coefficient of determination of the model over the post-step record.
    """

    kp: float
    dead_time_s: float
    rms_residual_m: float
    r_squared: float

    def to_dict(self) -> dict[str, float]:
        """Plain-JSON form with unit-bearing keys."""
        return {"kp": self.kp, "dead_time_s": self.dead_time_s,
                "rms_residual_m": self.rms_residual_m, "r_squared": self.r_squared}


def ipdt_step_response(time_s: FloatArray, *, y0: float, kp: float, dead_time_s: float,
                       step: float, step_time_s: float) -> FloatArray:
    """Ideal IPDT response to a step at ``step_time_s``: ``y0 + kp·step·max(0, t − t_s − d)``."""
    out: FloatArray = y0 + kp * step * np.maximum(0.0, time_s - step_time_s - dead_time_s)
    return out


def _quality(time_s: FloatArray, depth_m: FloatArray, model: FloatArray) -> tuple[float, float]:
    res = depth_m - model
    ss_res = float(np.sum(res * res))
    ss_tot = float(np.sum((depth_m - np.mean(depth_m)) ** 2))
    rms = math.sqrt(ss_res / len(res))
    r2 = 1.0 - ss_res / ss_tot if ss_tot > 0.0 else (1.0 if ss_res == 0.0 else 0.0)
    del time_s
    return rms, r2


def _slope(t: FloatArray, y: FloatArray) -> tuple[float, float]:
    """Least-squares line y = a + b t; returns (a, b)."""
    b, a = np.polyfit(t, y, 1)
    return float(a), float(b)


@dataclass(frozen=True, slots=True)
class TangentFit:
    """The tangent (steady-slope asymptote) construction, with its pieces."""

    fit: IpdtFit
    steady_rate_m_s: float
    intercept_time_s: float
    asymptote_offset_m: float
    slope_change: float


def fit_ipdt(time_s: ArrayLike, depth_m: ArrayLike, *, step_time_s: float, step: float,
             steady_window_s: float) -> tuple[TangentFit, IpdtFit]:
    """Fit ``Kp e^{−ds}/s`` to a step response by the tangent method and by least squares.

    Parameters
    ----------
    time_s, depth_m
        The record (s, m), increasing time; it must extend at least
        ``2·steady_window_s`` past the step.
    step_time_s
        Time of the input step, s.
    step
        Step size (rad of stern plane), non-zero.
    steady_window_s
        Length of the end window whose least-squares slope is the steady rate, s.

    Returns
    -------
    (TangentFit, IpdtFit)
        The tangent construction (with its IPDT fit) and the least-squares fit.

    Raises
    ------
    ConfigError
        If the record is too short or malformed.
    SimulationError
        If the response has no steady slope (zero dive rate).
    """
    t = np.asarray(time_s, dtype=np.float64)
    y = np.asarray(depth_m, dtype=np.float64)
    _check_record(t, y, step_time_s=step_time_s, step=step, steady_window_s=steady_window_s)
    i0 = int(np.searchsorted(t, step_time_s, side="left"))
    i0 = min(max(i0, 0), len(t) - 1)
    y0 = float(np.interp(step_time_s, t, y))
    tangent = _tangent_fit(t, y, i0=i0, y0=y0, step_time_s=step_time_s, step=step,
                           steady_window_s=steady_window_s)
    return tangent, _least_squares_fit(t[i0:], y[i0:], y0=y0, step_time_s=step_time_s,
                                       step=step, start=tangent.fit)


def _check_record(t: FloatArray, y: FloatArray, *, step_time_s: float, step: float,
                  steady_window_s: float) -> None:
    """Refuse a record :func:`fit_ipdt` cannot fit (ConfigError saying why)."""
    if t.shape != y.shape or t.ndim != 1 or len(t) < 10:
        raise ConfigError("time_s and depth_m must be 1-D arrays of the same length (>= 10)")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(y))):
        raise ConfigError("time_s and depth_m must be finite")
    if step == 0.0 or not math.isfinite(step):
        raise ConfigError(f"step={step!r} is invalid: must be finite and non-zero")
    if t[-1] - step_time_s < 2.0 * steady_window_s:
        raise ConfigError(
            f"the record ends {t[-1] - step_time_s:g} s after the step: it must extend at "
            f"least 2·steady_window_s = {2 * steady_window_s:g} s (lengthen the duration)"
        )


def _tangent_fit(t: FloatArray, y: FloatArray, *, i0: int, y0: float, step_time_s: float,
                 step: float, steady_window_s: float) -> TangentFit:
    """The tangent construction: the end window's slope and where it meets the start level.

    ``i0`` is the first sample at or after the step, ``y0`` the depth at the step.
    """
    t_end = float(t[-1])
    last = t >= t_end - steady_window_s
    prev = (t >= t_end - 2.0 * steady_window_s) & ~last
    a, b = _slope(t[last], y[last])
    _, b_prev = _slope(t[prev], y[prev])
    if b == 0.0:
        raise SimulationError("the depth does not change after the step: no IPDT to fit")
    slope_change = abs(b - b_prev) / abs(b)
    kp_tan = b / step
    t_int = (y0 - a) / b
    d_tan = t_int - step_time_s
    post_t, post_y = t[i0:], y[i0:]
    tan_model = ipdt_step_response(post_t, y0=y0, kp=kp_tan, dead_time_s=max(d_tan, 0.0),
                                   step=step, step_time_s=step_time_s)
    rms_t, r2_t = _quality(post_t, post_y, tan_model)
    return TangentFit(
        fit=IpdtFit(kp=kp_tan, dead_time_s=d_tan, rms_residual_m=rms_t, r_squared=r2_t),
        steady_rate_m_s=b, intercept_time_s=t_int, asymptote_offset_m=a - y0,
        slope_change=slope_change,
    )


def _least_squares_fit(post_t: FloatArray, post_y: FloatArray, *, y0: float,
                       step_time_s: float, step: float, start: IpdtFit) -> IpdtFit:
    """Kp and d by least squares on the record after the step, from the tangent fit."""
    from scipy.optimize import least_squares

    def residual(p: FloatArray) -> FloatArray:
        return ipdt_step_response(post_t, y0=y0, kp=float(p[0]), dead_time_s=float(p[1]),
                                  step=step, step_time_s=step_time_s) - post_y

    span = float(post_t[-1] - step_time_s)
    d_start = min(max(start.dead_time_s, 0.0), 0.9 * span)
    sol = least_squares(residual, x0=np.array([start.kp, d_start]),
                        bounds=([-np.inf, 0.0], [np.inf, span]), x_scale="jac")
    kp_ls, d_ls = float(sol.x[0]), float(sol.x[1])
    ls_model = ipdt_step_response(post_t, y0=y0, kp=kp_ls, dead_time_s=d_ls, step=step,
                                  step_time_s=step_time_s)
    rms_l, r2_l = _quality(post_t, post_y, ls_model)
    return IpdtFit(kp=kp_ls, dead_time_s=d_ls, rms_residual_m=rms_l, r_squared=r2_l)
