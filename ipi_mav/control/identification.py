"""Identification methods: three models of a step response, fitted to the same record.

The open-loop step test (``ipi-mav identify``; Kadam, section "Application to depth
control of an autonomous underwater vehicle") steps the input by ``step`` at
``step_time_s`` and records the integrating output. Three models of it
(:data:`METHODS`), each a :class:`StepModelFit`:

``tangent``
    ``Kp e^{-ds}/s`` (paper eq. (1)) by the paper's graphical construction: ``Kp`` is the
    end window's least-squares slope over the step, ``d`` where that asymptote meets the
    level at the step (:func:`ipi_mav.control.ipdt_fit.fit_ipdt`). It lumps every lag into
    ``d`` and takes the steady slope as the gain at every frequency: at a loop's crossover
    it over-states both the phase lag and the gain.
``ipdt-lsq``
    The same model by least squares over the whole post-step record (from the tangent
    values). The answer depends on the record length: the early curved part pulls ``d``
    down and ``Kp`` below the steady slope; the longer the record the closer to the tangent.
``ipdt-lag``
    ``Kp e^{-Ls}/(s (T s + 1))``: integrator, first-order lag and dead time, by least
    squares over the post-step record (from ``L = T = d_tangent / 2``). Its step response is
    ``y0 + Kp step (tau - T (1 - e^{-tau/T}))`` for ``tau = t - t_step - L > 0``; the
    tangent of that curve meets the start level at ``L + T``, so the tangent method sees
    ``d = L + T`` (exactly, on a record long enough for ``e^{-tau/T}`` to have died out).

Every fit reports its quality over the post-step record (RMS residual ``fit_rmse`` in
output units and R²) and the record length it used (``record_s``, s after the step).
Pure arithmetic on the arrays (numpy; scipy's ``least_squares`` imported lazily): the
simulator side (:mod:`sim.identify`) runs the test, anything else (an auto-tune on the
autopilot side) can fit its own record with :func:`fit_step_model`.

Units: ``kp`` in output units/s per input unit (m/s of depth rate per rad of stern
plane), ``dead_time_s`` and ``lag_s`` in s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ipi_mav.control.ipdt_fit import TangentFit, fit_ipdt, ipdt_step_response
from ipi_mav.errors import ConfigError

__all__ = ["METHODS", "StepModelFit", "fit_all_methods", "fit_ipdt_lag", "fit_step_model",
           "ipdt_lag_step_response"]

FloatArray = NDArray[np.float64]

#: The identification methods, in the order they are reported.
METHODS: tuple[str, ...] = ("tangent", "ipdt-lsq", "ipdt-lag")


@dataclass(frozen=True, slots=True)
class StepModelFit:
    """One identified model ``Kp e^{-ds}/s`` or ``Kp e^{-ds}/(s (T s + 1))`` and its quality.

    Attributes
    ----------
    method
        One of :data:`METHODS`.
    kp
        Integrator gain, output units/s per input unit (m/s per rad).
    dead_time_s
        Dead time ``d`` (``L`` of the lag model), s.
    lag_s
        First-order lag ``T``, s; None for the pure IPDT models.
    fit_rmse
        RMS of (record − model) over the post-step record, output units (m).
    r_squared
        Coefficient of determination of the model over the post-step record.
    record_s
        Length of the record used, s after the step.
    """

    method: str
    kp: float
    dead_time_s: float
    lag_s: float | None
    fit_rmse: float
    r_squared: float
    record_s: float

    def response(self, time_s: ArrayLike, *, y0: float, step: float,
                 step_time_s: float) -> FloatArray:
        """The model's response to ``step`` at ``step_time_s`` from ``y0`` at ``time_s``."""
        t = np.asarray(time_s, dtype=np.float64)
        if self.lag_s is None:
            return ipdt_step_response(t, y0=y0, kp=self.kp, dead_time_s=max(self.dead_time_s,
                                                                             0.0),
                                      step=step, step_time_s=step_time_s)
        return ipdt_lag_step_response(t, y0=y0, kp=self.kp, dead_time_s=self.dead_time_s,
                                      lag_s=self.lag_s, step=step, step_time_s=step_time_s)

    def to_dict(self) -> dict[str, float | str | None]:
        """Plain-JSON form (``ipi-mav identify --method M --json``), SI units in the keys."""
        return {"method": self.method, "kp": self.kp, "dead_time_s": self.dead_time_s,
                "lag_s": self.lag_s, "fit_rmse": self.fit_rmse, "r_squared": self.r_squared,
                "record_s": self.record_s}


def ipdt_lag_step_response(time_s: FloatArray, *, y0: float, kp: float, dead_time_s: float,
                           lag_s: float, step: float, step_time_s: float) -> FloatArray:
    """Step response of ``Kp e^{-Ls}/(s (T s + 1))``: ``y0 + Kp step (tau - T (1 - e^{-tau/T}))``
    with ``tau = max(0, t - t_step - L)``."""
    tau = np.maximum(0.0, time_s - step_time_s - dead_time_s)
    out: FloatArray = y0 + kp * step * (tau - lag_s * -np.expm1(-tau / lag_s))
    return out


def _quality(post_y: FloatArray, model: FloatArray) -> tuple[float, float]:
    res = post_y - model
    ss_res = float(np.sum(res * res))
    ss_tot = float(np.sum((post_y - np.mean(post_y)) ** 2))
    r2 = 1.0 - ss_res / ss_tot if ss_tot > 0.0 else (1.0 if ss_res == 0.0 else 0.0)
    return math.sqrt(ss_res / len(res)), r2


def fit_ipdt_lag(time_s: ArrayLike, y: ArrayLike, *, step_time_s: float, step: float,
                 start: TangentFit | None = None, steady_window_s: float = 50.0
                 ) -> StepModelFit:
    """Least-squares ``Kp e^{-Ls}/(s (T s + 1))`` on the record after the step.

    ``start``: the tangent construction of the same record (computed if None), whose ``Kp``
    and ``d`` seed the fit (``L = T = d / 2``). Bounds: ``0 <= L <= span``,
    ``1e-6 s <= T <= span`` (span: the post-step record).

    Raises
    ------
    ConfigError
        The record is too short or malformed (as :func:`ipi_mav.control.ipdt_fit.fit_ipdt`).
    """
    from scipy.optimize import least_squares

    t = np.asarray(time_s, dtype=np.float64)
    yy = np.asarray(y, dtype=np.float64)
    if start is None:
        start, _ = fit_ipdt(t, yy, step_time_s=step_time_s, step=step,
                            steady_window_s=steady_window_s)
    i0 = min(max(int(np.searchsorted(t, step_time_s, side="left")), 0), len(t) - 1)
    y0 = float(np.interp(step_time_s, t, yy))
    post_t, post_y = t[i0:], yy[i0:]
    span = float(post_t[-1] - step_time_s)

    def model(p: FloatArray) -> FloatArray:
        return ipdt_lag_step_response(post_t, y0=y0, kp=float(p[0]), dead_time_s=float(p[1]),
                                      lag_s=float(p[2]), step=step, step_time_s=step_time_s)

    d0 = min(max(start.fit.dead_time_s, 0.2), 0.9 * span)
    sol = least_squares(lambda p: model(p) - post_y, x0=np.array([start.fit.kp, d0 / 2, d0 / 2]),
                        bounds=([-np.inf, 0.0, 1e-6], [np.inf, span, span]), x_scale="jac",
                        xtol=1e-12, ftol=1e-12, gtol=1e-12)
    rmse, r2 = _quality(post_y, model(sol.x))
    return StepModelFit(method="ipdt-lag", kp=float(sol.x[0]), dead_time_s=float(sol.x[1]),
                        lag_s=float(sol.x[2]), fit_rmse=rmse, r_squared=r2, record_s=span)


def fit_all_methods(time_s: ArrayLike, y: ArrayLike, *, step_time_s: float, step: float,
                    steady_window_s: float = 50.0) -> dict[str, StepModelFit]:
    """Every method of :data:`METHODS` on one record: method -> fit (see the module doc).

    Raises
    ------
    ConfigError
        The record is too short or malformed.
    SimulationError
        The output does not change after the step.
    """
    t = np.asarray(time_s, dtype=np.float64)
    yy = np.asarray(y, dtype=np.float64)
    tangent, lsq = fit_ipdt(t, yy, step_time_s=step_time_s, step=step,
                            steady_window_s=steady_window_s)
    span = float(t[-1] - step_time_s)
    tan = tangent.fit
    return {
        "tangent": StepModelFit("tangent", tan.kp, tan.dead_time_s, None, tan.rms_residual_m,
                                tan.r_squared, span),
        "ipdt-lsq": StepModelFit("ipdt-lsq", lsq.kp, lsq.dead_time_s, None, lsq.rms_residual_m,
                                 lsq.r_squared, span),
        "ipdt-lag": fit_ipdt_lag(t, yy, step_time_s=step_time_s, step=step, start=tangent),
    }


def fit_step_model(time_s: ArrayLike, y: ArrayLike, *, step_time_s: float, step: float,
                   method: str, steady_window_s: float = 50.0) -> StepModelFit:
    """One method's fit of a step response (``method`` in :data:`METHODS`).

    Raises
    ------
    ConfigError
        Unknown method, or the record is too short or malformed.
    """
    if method not in METHODS:
        raise ConfigError(f"method={method!r} is invalid: use one of {', '.join(METHODS)}")
    fits = fit_all_methods(time_s, y, step_time_s=step_time_s, step=step,
                           steady_window_s=steady_window_s)
    return fits[method]
