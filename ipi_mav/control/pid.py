"""A discrete PID in the ideal (ISA "standard", non-interacting) form, for the paper's peers.

:class:`PidController` has a first-order derivative filter, setpoint weights and
saturation with conditional-integration anti-windup; :class:`PidSettings` holds its
gains, from the ideal form directly, from parallel gains
(:meth:`PidSettings.from_parallel`) or from a series/interacting PID
(:func:`series_to_ideal`, an exact identity). That covers the forms the peer methods
of Kadam's Table use (:mod:`ipi_mav.control.peers`, which re-exports these names).
With ``b = c = 0`` and ``Td = 0`` it *is* Kadam's I + PI structure (integral of the
error, proportional on the measurement), which the tests use as a cross-check against
:class:`ipi_mav.control.ipi.IpiController`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from ipi_mav.errors import ConfigError
from ipi_mav.validate import finite, nonnegative, positive

__all__ = ["PidController", "PidSettings", "PidStep", "series_to_ideal"]


@dataclass(frozen=True)
class PidSettings:
    """Settings of an ideal-form PID with derivative filter and setpoint weights.

    Control law (Laplace form; ``r`` setpoint, ``y`` measurement, ``e = r - y``)::

        U = Kc [ (b R - Y) + E / (Ti s) + Td s (c R - Y) / (1 + Td s / N) ]

    Parameters
    ----------
    kc : float
        Proportional gain ``Kc``, actuator units per output unit; finite, non-zero.
    ti_s : float
        Integral time ``Ti``, s; > 0, or ``inf`` for no integral action.
    td_s : float
        Derivative time ``Td``, s; >= 0 (0: no derivative).
    n_filter : float
        Derivative filter ratio ``N`` (filter time constant ``Td/N``); > 0, ``inf`` for an
        unfiltered (pure) derivative.
    b : float
        Setpoint weight on the proportional term (1: error feedback, 0: P on measurement).
    c : float
        Setpoint weight on the derivative term (0: derivative on measurement).

    Raises
    ------
    ConfigError
        A field out of range (the message names it).
    """

    kc: float
    ti_s: float
    td_s: float = 0.0
    n_filter: float = math.inf
    b: float = 1.0
    c: float = 1.0

    def __post_init__(self) -> None:
        kc = finite("kc", self.kc)
        if kc == 0.0:
            raise ConfigError("kc must be finite and non-zero, got 0.0")
        if isinstance(self.ti_s, bool) or not isinstance(self.ti_s, int | float):
            raise ConfigError(f"ti_s must be > 0 s or inf, got {self.ti_s!r}")
        ti = float(self.ti_s)
        if math.isnan(ti) or ti <= 0.0:
            raise ConfigError(f"ti_s must be > 0 s or inf, got {ti!r}")
        td = nonnegative("td_s", self.td_s, "s")
        if isinstance(self.n_filter, bool) or not isinstance(self.n_filter, int | float):
            raise ConfigError(f"n_filter must be > 0 or inf, got {self.n_filter!r}")
        n = float(self.n_filter)
        if math.isnan(n) or n <= 0.0:
            raise ConfigError(f"n_filter must be > 0 or inf, got {n!r}")
        object.__setattr__(self, "kc", kc)
        object.__setattr__(self, "ti_s", ti)
        object.__setattr__(self, "td_s", td)
        object.__setattr__(self, "n_filter", n)
        object.__setattr__(self, "b", finite("b", self.b))
        object.__setattr__(self, "c", finite("c", self.c))

    @classmethod
    def from_parallel(
        cls,
        kp: float,
        ki_per_s: float,
        kd_s: float = 0.0,
        *,
        n_filter: float = math.inf,
        b: float = 1.0,
        c: float = 1.0,
    ) -> PidSettings:
        """Build from parallel gains ``Kp + Ki/s + Kd s``.

        ``Kc = Kp``, ``Ti = Kp/Ki``, ``Td = Kd/Kp``.

        ``ki_per_s = 0`` gives ``Ti = inf`` (no integral action).
        """
        kc = finite("kp", kp)
        ki = finite("ki_per_s", ki_per_s)
        kd = finite("kd_s", kd_s)
        if kc == 0.0:
            raise ConfigError("kp must be non-zero to convert to the ideal form")
        ti = math.inf if ki == 0.0 else kc / ki
        return cls(kc=kc, ti_s=ti, td_s=kd / kc, n_filter=n_filter, b=b, c=c)


def series_to_ideal(kc_series: float, ti_series_s: float, td_series_s: float) -> PidSettings:
    """Convert a series (interacting) PID ``Kc' (1 + 1/(Ti' s)) (1 + Td' s)`` to the ideal form.

    Exact identity: ``Kc = Kc' (1 + Td'/Ti')``, ``Ti = Ti' + Td'``, ``Td = Ti' Td'/(Ti' + Td')``
    (e.g. Astrom & Hagglund, *Advanced PID Control*, 2006, sec. 3.4). The result has
    ``b = c = 1`` and no derivative filter; adjust with :func:`dataclasses.replace`.

    Raises
    ------
    ConfigError
        ``ti_series_s`` <= 0 or ``td_series_s`` < 0 or a non-finite argument.
    """
    kc_s = finite("kc_series", kc_series)
    ti_s = positive("ti_series_s", ti_series_s, "s")
    td_s = nonnegative("td_series_s", td_series_s, "s")
    return PidSettings(
        kc=kc_s * (1.0 + td_s / ti_s),
        ti_s=ti_s + td_s,
        td_s=ti_s * td_s / (ti_s + td_s),
    )


@dataclass(frozen=True)
class PidStep:
    """One :class:`PidController` step (actuator units).

    Attributes
    ----------
    u : float
        Applied output, after saturation.
    u_unsat : float
        ``p + i + d`` before saturation.
    p, i, d : float
        Proportional, integral and (filtered) derivative terms.
    saturated : bool
        The limits cut ``u_unsat``.
    """

    u: float
    u_unsat: float
    p: float
    i: float
    d: float
    saturated: bool


class PidController:
    """Discrete ideal-form PID with derivative filter, setpoint weights and saturation.

    Implements the ``Controller`` protocol of :mod:`ipi_mav.control.ipi`
    (``step(measurement, setpoint, dt_s) -> obj with .u``; ``reset(output, measurement)``).

    Discretisation (one call = one sample ``k``, ``dt = dt_s``):

    * P: ``p_k = Kc (b r_k - y_k)``;
    * I: backward Euler, integrate then output (as :class:`ipi_mav.control.ipi.IpiController`):
      ``i_k = i_{k-1} + (Kc/Ti) (r_k - y_k) dt``;
    * D: backward difference of the filtered derivative
      ``d_k = Tf/(Tf + dt) d_{k-1} + Kc Td/(Tf + dt) (v_k - v_{k-1})``,
      ``v = c r - y``, ``Tf = Td/N`` (``Tf = 0`` for ``N = inf``: a pure difference);
    * saturation to ``[u_min, u_max]`` with anti-windup by conditional integration:
      the integral is not advanced while the output is saturated and the error
      would drive it further out.

    Non-finite ``measurement``/``setpoint`` or ``dt_s <= 0`` raise
    :class:`~ipi_mav.errors.ConfigError` and leave the state unchanged. The first
    step after construction or :meth:`reset` has no derivative kick (``v_{k-1}`` is
    taken as ``c r_k - y_k``).

    Parameters
    ----------
    settings : PidSettings
    u_min, u_max : float
        Output limits, actuator units (``-inf``/``inf`` for none), ``u_min < u_max``.
    """

    def __init__(
        self, settings: PidSettings, *, u_min: float = -math.inf, u_max: float = math.inf
    ) -> None:
        if not isinstance(settings, PidSettings):
            raise ConfigError(f"settings must be PidSettings, got {type(settings).__name__}")
        lo, hi = float(u_min), float(u_max)
        if math.isnan(lo) or math.isnan(hi) or not lo < hi:
            raise ConfigError(f"need u_min < u_max, got u_min={u_min!r}, u_max={u_max!r}")
        self._s = settings
        self._u_min = lo
        self._u_max = hi
        self._i = 0.0
        self._d = 0.0
        self._v_prev: float | None = None
        self._u = 0.0

    @property
    def settings(self) -> PidSettings:
        """The PID settings."""
        return self._s

    @property
    def output(self) -> float:
        """The last applied output."""
        return self._u

    def reset(self, output: float = 0.0, measurement: float = 0.0) -> None:
        """Re-initialise so that, at setpoint = ``measurement``, the output continues at ``output``.

        Sets the integral to ``output - Kc (b - 1) measurement`` and clears the
        derivative state (the next step has no derivative kick).

        Raises
        ------
        ConfigError
            A non-finite argument (state unchanged).
        """
        u0 = finite("output", output)
        y0 = finite("measurement", measurement)
        u0 = min(max(u0, self._u_min), self._u_max)
        self._i = u0 - self._s.kc * (self._s.b - 1.0) * y0
        self._d = 0.0
        self._v_prev = None
        self._u = u0

    def step(self, measurement: float, setpoint: float, dt_s: float) -> PidStep:
        """Advance one sample; see the class docstring for the discretisation.

        Parameters
        ----------
        measurement : float
            Process output ``y`` (output units).
        setpoint : float
            Reference ``r`` (output units).
        dt_s : float
            Sample interval, s; > 0.

        Returns
        -------
        PidStep

        Raises
        ------
        ConfigError
            Non-finite input or ``dt_s <= 0`` (state unchanged).
        """
        dt = positive("dt_s", dt_s, "s")
        y = finite("measurement", measurement)
        r = finite("setpoint", setpoint)
        s = self._s
        p = s.kc * (s.b * r - y)
        v = s.c * r - y
        if s.td_s > 0.0:
            v_prev = v if self._v_prev is None else self._v_prev
            tf = 0.0 if math.isinf(s.n_filter) else s.td_s / s.n_filter
            d = (tf * self._d + s.kc * s.td_s * (v - v_prev)) / (tf + dt)
        else:
            d = 0.0
        i_new = self._i
        if not math.isinf(s.ti_s):
            inc = s.kc / s.ti_s * (r - y) * dt
            i_try = self._i + inc
            u_try = p + i_try + d
            winding = (u_try > self._u_max and inc > 0.0) or (u_try < self._u_min and inc < 0.0)
            if not winding:
                i_new = i_try
        u_unsat = p + i_new + d
        u = min(max(u_unsat, self._u_min), self._u_max)
        self._i = i_new
        self._d = d
        self._v_prev = v
        self._u = u
        return PidStep(u=u, u_unsat=u_unsat, p=p, i=i_new, d=d, saturated=u != u_unsat)
