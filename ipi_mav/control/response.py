"""The sampled-response arithmetic of :mod:`ipi_mav.control.metrics`.

Checked arrays (:func:`as_arrays`), the samples after an event (:func:`samples_from`),
the first crossing of a level by linear interpolation (:func:`first_crossing`), the
first sample after the last one outside a band (:func:`exit_time`) and the
trapezoidal error integrals (:func:`error_integrals`). The definitions they serve are
in :mod:`ipi_mav.control.metrics`.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from ipi_mav.errors import ConfigError

__all__ = ["as_arrays", "error_integrals", "exit_time", "first_crossing", "samples_from"]

FloatArray = npt.NDArray[np.float64]


def as_arrays(time_s: npt.ArrayLike, y: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
    """``time_s`` and ``y`` as float arrays: 1-D, one length >= 2, finite, time increasing.

    Raises
    ------
    ConfigError
        Otherwise (the message says which rule failed).
    """
    t = np.asarray(time_s, dtype=np.float64)
    yy = np.asarray(y, dtype=np.float64)
    if t.ndim != 1 or yy.ndim != 1:
        raise ConfigError(
            f"time_s and y must be 1-D arrays, got shapes {t.shape} and {yy.shape}"
        )
    if t.size != yy.size:
        raise ConfigError(
            f"time_s and y must have the same length, got {t.size} and {yy.size}"
        )
    if t.size < 2:
        raise ConfigError(f"need at least 2 samples, got {t.size}")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(yy))):
        raise ConfigError("time_s and y must be finite (a diverged run has no metrics)")
    if np.any(np.diff(t) <= 0.0):
        raise ConfigError("time_s must be strictly increasing")
    return t, yy


def first_crossing(t: FloatArray, y: FloatArray, level: float, sign: float) -> float:
    """Time of the first crossing of ``level`` in direction ``sign``, by interpolation."""
    reached = np.nonzero(sign * (y - level) >= 0.0)[0]
    if reached.size == 0:
        return math.nan
    i = int(reached[0])
    if i == 0:
        return float(t[0])
    y_a, y_b = float(y[i - 1]), float(y[i])
    t_a, t_b = float(t[i - 1]), float(t[i])
    if y_b == y_a:
        return t_b
    return t_a + (level - y_a) * (t_b - t_a) / (y_b - y_a)


def exit_time(t: FloatArray, outside: npt.NDArray[np.bool_]) -> float:
    """Time of the first sample after the last ``outside`` one (``t[0]`` if none, NaN if last)."""
    idx = np.nonzero(outside)[0]
    if idx.size == 0:
        return float(t[0])
    last = int(idx[-1])
    if last + 1 >= t.size:
        return math.nan
    return float(t[last + 1])


def error_integrals(t: FloatArray, e: FloatArray, t0: float) -> tuple[float, float, float]:
    """IAE, ISE and ITAE (weighted by ``t - t0``) of the error ``e`` by the trapezoidal rule."""
    ae = np.abs(e)
    iae = float(np.trapezoid(ae, t))
    ise = float(np.trapezoid(e * e, t))
    itae = float(np.trapezoid((t - t0) * ae, t))
    return iae, ise, itae


def samples_from(t: FloatArray, y: FloatArray, t0: float,
                 name: str) -> tuple[FloatArray, FloatArray]:
    """The samples at or after ``t0`` (the step or the disturbance, named ``name``).

    Raises
    ------
    ConfigError
        If fewer than 2 samples remain.
    """
    keep = t >= t0
    if np.count_nonzero(keep) < 2:
        raise ConfigError(
            f"{name}={t0!r} leaves fewer than 2 samples (record ends at {t[-1]!r})"
        )
    return t[keep], y[keep]
