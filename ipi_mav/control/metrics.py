"""Step-response and load-disturbance metrics with stated definitions.

These are the numbers the paper's Table compares (rise time, settling time,
overshoot) plus the usual integral criteria. Every function takes a sampled
response (``time_s``, ``y``) and returns a frozen result object; nothing here
simulates anything.

Definitions (setpoint response, :func:`step_metrics`)
------------------------------------------------------
Let the step happen at ``step_time_s`` (default: the first sample), let
``y0`` be the output at that instant (default: the first sample at or after
the step) and ``r`` the new setpoint. The *reference amplitude* ``A`` is

* ``reference="target"`` (default): ``A = r - y0``, the commanded step size;
* ``reference="final"``: ``A = y_final - y0``, the step the output actually
  made, with ``y_final = y[-1]`` (the last sample). This is the convention of
  MATLAB's ``stepinfo`` and python-control's ``step_info`` for response data.

The *reference value* is ``y_ref = y0 + A`` (``r`` or ``y_final``). Then

* **rise time** ``rise_time_s``: time between the first crossings of
  ``y0 + 0.1 A`` and ``y0 + 0.9 A`` (limits are a parameter), each crossing
  located by linear interpolation between samples. NaN if the response never
  reaches a level.
* **settling time** ``settling_time_s``: measured from the step; the time of
  the first sample after the last sample with ``|y - y_ref| >= band * |A|``
  (``band`` = 0.02 by default). Zero if no sample is ever outside the band;
  NaN if the last sample is outside the band (the response has not settled
  within the record). Resolution: one sample.
* **overshoot** ``overshoot_pct``: ``100 * max(0, s * (y_peak - y_ref)) / |A|``
  where ``s = sign(A)`` and ``y_peak`` is the extreme of ``y`` in the step's
  direction after the step.
* **peak** ``peak_value`` and ``peak_time_s`` (from the step): that extreme and
  the first time it occurs.
* **steady-state error** ``steady_state_error``: ``r - y[-1]`` (always against
  the setpoint, whatever ``reference`` is).
* **IAE, ISE, ITAE**: integrals over the samples after the step of ``|e|``,
  ``e**2`` and ``(t - t_step) |e|`` with ``e = r - y``, by the trapezoidal
  rule. Units: output·s, output²·s, output·s².

Definitions (load-disturbance response, :func:`disturbance_metrics`)
--------------------------------------------------------------------
With the disturbance entering at ``disturbance_time_s`` and the loop meant
to hold the setpoint ``r``, the deviation is ``e(t) = y(t) - r``:

* **peak deviation** ``peak_deviation``: the signed deviation of largest
  magnitude after the disturbance, at ``peak_time_s`` (from the disturbance);
* **recovery time** ``recovery_time_s``: from the disturbance, the time of the
  first sample after the last sample with ``|e| >= tolerance`` *after the peak*;
  ``tolerance`` is absolute (output units) and defaults to
  ``band * |peak_deviation|`` (``band`` = 0.02). NaN if the last sample is
  outside the tolerance;
* **residual error** ``residual_error``: ``y[-1] - r``;
* **IAE, ISE, ITAE** of ``e`` after the disturbance, ITAE weighted by the time
  since the disturbance.

Bad input (mismatched lengths, non-increasing time, non-finite samples, no
step) raises :class:`~ipi_mav.errors.ConfigError`.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Literal

import numpy as np
import numpy.typing as npt

from ipi_mav.control.response import (
    FloatArray,
    as_arrays,
    error_integrals,
    exit_time,
    first_crossing,
    samples_from,
)
from ipi_mav.errors import ConfigError
from ipi_mav.validate import finite

__all__ = [
    "DisturbanceMetrics",
    "StepMetrics",
    "disturbance_metrics",
    "step_metrics",
]

@dataclass(frozen=True)
class StepMetrics:
    """Setpoint-step response metrics; see the module docstring for definitions.

    Attributes
    ----------
    rise_time_s : float
        Rise time between the rise limits (default 10–90 %), s; NaN if never reached.
    settling_time_s : float
        Time from the step into the ``band`` around the reference value, s; NaN if unsettled.
    overshoot_pct : float
        Overshoot beyond the reference value, percent of the reference amplitude.
    peak_value : float
        Extreme output in the step's direction, output units.
    peak_time_s : float
        Time of the peak from the step, s.
    steady_state_error : float
        Setpoint minus the last sample, output units.
    iae : float
        Integral of the absolute error, output·s.
    ise : float
        Integral of the squared error, output²·s.
    itae : float
        Integral of time-weighted absolute error, output·s².
    initial_value : float
        Output at the step, output units.
    reference_value : float
        Value the rise/settling/overshoot are measured against (setpoint or final value).
    final_value : float
        Last sample, output units.
    band : float
        Settling band as a fraction of the reference amplitude.
    reference : str
        ``"target"`` (against the setpoint step) or ``"final"`` (against the final value).
    """

    rise_time_s: float
    settling_time_s: float
    overshoot_pct: float
    peak_value: float
    peak_time_s: float
    steady_state_error: float
    iae: float
    ise: float
    itae: float
    initial_value: float
    reference_value: float
    final_value: float
    band: float
    reference: str

    def as_dict(self) -> dict[str, float | str]:
        """Return the metrics as a plain dict (field name -> value)."""
        return dict(asdict(self))


@dataclass(frozen=True)
class DisturbanceMetrics:
    """Load-disturbance response metrics; see the module docstring for definitions.

    Attributes
    ----------
    peak_deviation : float
        Signed deviation ``y - r`` of largest magnitude after the disturbance, output units.
    peak_time_s : float
        Time of the peak deviation from the disturbance, s.
    recovery_time_s : float
        Time from the disturbance until ``|y - r|`` stays below ``tolerance``, s; NaN if never.
    residual_error : float
        ``y[-1] - r``, output units.
    iae : float
        Integral of ``|y - r|`` after the disturbance, output·s.
    ise : float
        Integral of ``(y - r)**2`` after the disturbance, output²·s.
    itae : float
        Integral of ``(t - t_d) |y - r|`` after the disturbance, output·s².
    tolerance : float
        Absolute recovery tolerance used, output units.
    """

    peak_deviation: float
    peak_time_s: float
    recovery_time_s: float
    residual_error: float
    iae: float
    ise: float
    itae: float
    tolerance: float

    def as_dict(self) -> dict[str, float]:
        """Return the metrics as a plain dict (field name -> value)."""
        return {k: float(v) for k, v in asdict(self).items()}


def step_metrics(
    time_s: npt.ArrayLike,
    y: npt.ArrayLike,
    *,
    setpoint: float = 1.0,
    step_time_s: float | None = None,
    initial_value: float | None = None,
    band: float = 0.02,
    rise_limits: tuple[float, float] = (0.1, 0.9),
    reference: Literal["target", "final"] = "target",
) -> StepMetrics:
    """Metrics of a setpoint-step response (definitions in the module docstring).

    Parameters
    ----------
    time_s, y : array_like
        Strictly increasing sample times, s, and the output samples (same length, finite).
    setpoint : float
        The setpoint after the step, output units.
    step_time_s : float, optional
        When the step happened, s; default the first sample time.
    initial_value : float, optional
        Output before the step; default the first sample at or after ``step_time_s``.
    band : float
        Settling band as a fraction of ``|A|``, in (0, 1).
    rise_limits : (float, float)
        Lower and upper rise levels as fractions of ``A``, ``0 <= lo < hi <= 1``.
    reference : {"target", "final"}
        Measure against the commanded step (``"target"``) or the step actually made (``"final"``).

    Returns
    -------
    StepMetrics

    Raises
    ------
    ConfigError
        Bad arrays, parameters out of range, or a zero reference amplitude.
    """
    t, yy = as_arrays(time_s, y)
    r = finite("setpoint", setpoint)
    lo, hi = _step_options(band, rise_limits, reference)
    t_step = float(t[0]) if step_time_s is None else finite("step_time_s", step_time_s)
    tk, yk = samples_from(t, yy, t_step, "step_time_s")
    y0 = float(yk[0]) if initial_value is None else finite("initial_value", initial_value)
    y_final = float(yk[-1])
    amplitude = _step_amplitude(r, y0, y_final, reference)
    return _measure_step(tk, yk, r, t_step, y0, amplitude, (lo, hi), band, reference)


def _step_options(band: float, rise_limits: tuple[float, float],
                  reference: str) -> tuple[float, float]:
    """Check :func:`step_metrics`' options; return the rise limits as floats."""
    if not 0.0 < band < 1.0:
        raise ConfigError(f"band must be in (0, 1), got {band!r}")
    lo, hi = (float(rise_limits[0]), float(rise_limits[1]))
    if not 0.0 <= lo < hi <= 1.0:
        raise ConfigError(f"rise_limits must satisfy 0 <= lo < hi <= 1, got {rise_limits!r}")
    if reference not in ("target", "final"):
        raise ConfigError(f"reference must be 'target' or 'final', got {reference!r}")
    return lo, hi


def _step_amplitude(r: float, y0: float, y_final: float, reference: str) -> float:
    """The reference amplitude ``A`` (module docstring); a zero one is a ConfigError."""
    amplitude = (r - y0) if reference == "target" else (y_final - y0)
    if amplitude == 0.0:
        raise ConfigError(
            f"reference amplitude is zero (initial {y0!r}, reference "
            f"{r if reference == 'target' else y_final!r}); there is no step to measure"
        )
    return amplitude


def _measure_step(tk: FloatArray, yk: FloatArray, r: float, t_step: float, y0: float,
                  amplitude: float, rise_limits: tuple[float, float], band: float,
                  reference: str) -> StepMetrics:
    """The step metrics of the samples ``tk``, ``yk`` after the step (checked arguments)."""
    lo, hi = rise_limits
    y_final = float(yk[-1])
    sign = 1.0 if amplitude > 0 else -1.0
    y_ref = y0 + amplitude

    t_lo = first_crossing(tk, yk, y0 + lo * amplitude, sign)
    t_hi = first_crossing(tk, yk, y0 + hi * amplitude, sign)
    rise = t_hi - t_lo if math.isfinite(t_lo) and math.isfinite(t_hi) else math.nan

    outside = np.abs(yk - y_ref) >= band * abs(amplitude)
    t_exit = exit_time(tk, outside)
    settling = t_exit - t_step if math.isfinite(t_exit) else math.nan

    i_peak = int(np.argmax(sign * yk))
    peak_value = float(yk[i_peak])
    overshoot = 100.0 * max(0.0, sign * (peak_value - y_ref)) / abs(amplitude)

    iae, ise, itae = error_integrals(tk, r - yk, t_step)
    return StepMetrics(
        rise_time_s=float(rise),
        settling_time_s=float(settling),
        overshoot_pct=float(overshoot),
        peak_value=peak_value,
        peak_time_s=float(tk[i_peak]) - t_step,
        steady_state_error=r - y_final,
        iae=iae,
        ise=ise,
        itae=itae,
        initial_value=y0,
        reference_value=float(y_ref),
        final_value=y_final,
        band=float(band),
        reference=reference,
    )


def disturbance_metrics(
    time_s: npt.ArrayLike,
    y: npt.ArrayLike,
    *,
    setpoint: float,
    disturbance_time_s: float,
    tolerance: float | None = None,
    band: float = 0.02,
) -> DisturbanceMetrics:
    """Metrics of a load-disturbance response (definitions in the module docstring).

    Parameters
    ----------
    time_s, y : array_like
        Strictly increasing sample times, s, and the output samples.
    setpoint : float
        The value the loop holds, output units.
    disturbance_time_s : float
        When the disturbance entered, s.
    tolerance : float, optional
        Absolute recovery tolerance, output units (> 0); default ``band * |peak_deviation|``.
    band : float
        Fraction of the peak deviation used when ``tolerance`` is not given, in (0, 1).

    Returns
    -------
    DisturbanceMetrics

    Raises
    ------
    ConfigError
        Bad arrays or parameters, or no deviation at all after the disturbance.
    """
    t, yy = as_arrays(time_s, y)
    r = finite("setpoint", setpoint)
    t_d = finite("disturbance_time_s", disturbance_time_s)
    if not 0.0 < band < 1.0:
        raise ConfigError(f"band must be in (0, 1), got {band!r}")
    tk, yk = samples_from(t, yy, t_d, "disturbance_time_s")
    e = yk - r
    i_peak = int(np.argmax(np.abs(e)))
    peak = float(e[i_peak])
    if peak == 0.0:
        raise ConfigError("the output never leaves the setpoint after the disturbance")
    tol = band * abs(peak) if tolerance is None else _tolerance(tolerance)
    after = tk[i_peak:]
    outside = np.abs(e[i_peak:]) >= tol
    t_exit = exit_time(after, outside)
    recovery = t_exit - t_d if math.isfinite(t_exit) else math.nan
    iae, ise, itae = error_integrals(tk, e, t_d)
    return DisturbanceMetrics(
        peak_deviation=peak,
        peak_time_s=float(tk[i_peak]) - t_d,
        recovery_time_s=float(recovery),
        residual_error=float(e[-1]),
        iae=iae,
        ise=ise,
        itae=itae,
        tolerance=float(tol),
    )


def _tolerance(tolerance: float) -> float:
    tol = finite("tolerance", tolerance)
    if tol <= 0.0:
        raise ConfigError(f"tolerance must be > 0 (output units), got {tolerance!r}")
    return tol
