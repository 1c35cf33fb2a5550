"""The discrete I + PI controller of Kadam's paper, with the safeguards a real loop needs.

Structure (paper Fig. 1, eqs. (2), (3), (13)): a feedforward I on the setpoint plus
a feedback PI on the measurement,

.. math:: U(s) = \\frac{K_c}{T_i s} R(s) - K_c\\left(1 + \\frac{1}{T_i s}\\right) Y(s)
         = \\frac{K_c}{T_i}\\frac{1}{s}\\,(R - Y) - K_c Y,

i.e. an integral of the error plus a proportional term on the measurement only
(so a setpoint step never kicks the output). Discretisation: at each call the
integral is advanced by ``(Kc/Ti) (r - y) dt_s`` (the error sampled at this call,
"integrate then output", a backward-Euler step of the integrator) and the output is
``u = integral - Kc y``. The integral is kept in *output* units (it is the
I term itself, not the integral of the error), which makes a gain change bumpless
in ``Ti`` for free and in ``Kc`` by a one-line correction.

One integrator, two reported parts: the paper draws two integrators (the
feedforward ``Kc/(Ti s) r`` and the feedback ``-Kc/(Ti s) y``). Each grows without
bound while ``r = y != 0``, only their sum is meaningful, and anti-windup or
bumpless transfer cannot be defined on them separately; so the controller holds
one integral ``integral = ff_i + fb_i`` and reports its two parts for observability:
``ff_i`` is the feedforward integral accumulated since the last ``reset``/``enable``
(``(Kc/Ti) sum(r dt)``, scaled down with the same factor when anti-windup stops
part of a step), ``fb_i = integral - ff_i`` the feedback integral plus the
initialisation. While no limit acts, the output is identical to the paper's
two-integrator form.

Anti-windup: **conditional integration (clamping) against the total limited output**.
When the tentative output ``integral + Kc/Ti e dt - Kc y`` would leave the allowed
window (the saturation limits, narrowed by the rate limit around the last applied
output) *and* this step's integration pushes it further out, the integral is
advanced only up to the point where the total output reaches the limit (never
beyond, and it is never pulled back either). Chosen over back-calculation because
it needs no tracking time constant to tune, it treats magnitude and rate limits
the same way (the integrator stays consistent with what the actuator can do), and
with the proportional term on the measurement the integral is the only state that
can wind up. ``IpiConfig(anti_windup=False)`` turns it off (for comparison only).
On the paper's benchmark (``0.0506 e^{-6s}/s``, ``zeta = 0.7``, ``k = 1``, output
limited to +-0.2) a unit step overshoots 1.8 % with it and 53 % without
(``tests/test_ipi.py``).

Enable/disable: while disabled, :meth:`IpiController.step` holds the last output
and the integral tracks it; :meth:`IpiController.enable` re-seeds the integral so
the output continues from the actuator's current value (bumpless).

Non-finite inputs: :meth:`IpiController.step` raises :class:`ConfigError` for a
non-finite or non-positive ``dt_s`` and for a non-finite ``measurement`` or
``setpoint``, and leaves the controller's state exactly as it was. A caller in a
loop (the autopilot) catches it and holds the last output
(:attr:`IpiController.output`).

Units: ``u`` in actuator units (rad of stern plane), ``y``/``r`` in output units
(m of depth), ``Kc`` in actuator per output units (rad/m), ``Ti`` in s.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

from ipi_mav.control.ipi_config import IpiConfig, IpiState, IpiStep, nonzero_gain
from ipi_mav.errors import ConfigError
from ipi_mav.validate import finite, positive

__all__ = ["Controller", "ControllerStep", "IpiConfig", "IpiController", "IpiState", "IpiStep"]


@runtime_checkable
class ControllerStep(Protocol):
    """What a controller step returns: at least the applied output ``u``."""

    @property
    def u(self) -> float:
        """Applied output (actuator units)."""
        ...


class Controller(Protocol):
    """A sampled controller: sans-IO, time given as ``dt_s``.

    ``step`` returns an object with attribute ``u`` (the applied output); if it is a
    dataclass, its other numeric/bool fields are recorded by the loop simulator as
    named terms. ``reset`` re-initialises so the output continues from ``output``.
    """

    def step(self, measurement: float, setpoint: float, dt_s: float) -> ControllerStep:
        """Advance one sample: measurement ``y``, setpoint ``r``, period ``dt_s`` (s)."""
        ...

    def reset(self, output: float = 0.0, measurement: float = 0.0) -> None:
        """Re-initialise so the next output continues from ``output`` at ``measurement``."""
        ...


class IpiController:
    """Discrete I + PI controller (paper Fig. 1): ``u = (Kc/Ti) int(r - y) dt - Kc y``.

    Sans-IO: no clock; time enters only as ``dt_s``. Starts enabled, with output 0
    and measurement 0 (call :meth:`reset` or :meth:`enable` to start elsewhere).

    Parameters
    ----------
    config : IpiConfig
        Gains and limits. Gains may later change with :meth:`set_gains`.

    Examples
    --------
    >>> from ipi_mav.control.ipdt import IpdtModel
    >>> from ipi_mav.control.tuning import tune_ipi
    >>> t = tune_ipi(IpdtModel(kp=0.7918, dead_time_s=2.0), zeta=0.7, wn_rad_s=0.03)
    >>> ctl = IpiController(IpiConfig.from_tuning(t, u_limit=0.349))
    >>> s = ctl.step(measurement=0.0, setpoint=5.0, dt_s=0.1)
    >>> s.fb_p, s.saturated
    (-0.0, False)
    """

    def __init__(self, config: IpiConfig) -> None:
        if not isinstance(config, IpiConfig):
            raise ConfigError(f"config must be an IpiConfig, got {type(config).__name__}")
        self._config = config
        self._kc = config.kc
        self._ti_s = config.ti_s
        self._integral = 0.0
        self._ff_i = 0.0
        self._u_prev = 0.0
        self._y_prev = 0.0
        self._enabled = True

    # -- read-only views -------------------------------------------------
    @property
    def config(self) -> IpiConfig:
        """The configuration (its gains are the initial ones; see :attr:`kc`, :attr:`ti_s`)."""
        return self._config

    @property
    def kc(self) -> float:
        """Current controller gain ``Kc`` (actuator units per output unit)."""
        return self._kc

    @property
    def ti_s(self) -> float:
        """Current integral time ``Ti``, s."""
        return self._ti_s

    @property
    def enabled(self) -> bool:
        """Whether :meth:`step` integrates (True) or holds the output (False)."""
        return self._enabled

    @property
    def output(self) -> float:
        """The last applied output (what to hold if a step is rejected)."""
        return self._u_prev

    @property
    def integral(self) -> float:
        """The integral state (output units)."""
        return self._integral

    def state(self) -> IpiState:
        """Return a snapshot of the mutable state."""
        return IpiState(
            kc=self._kc,
            ti_s=self._ti_s,
            integral=self._integral,
            ff_i=self._ff_i,
            output=self._u_prev,
            last_measurement=self._y_prev,
            enabled=self._enabled,
        )

    # -- state changes ---------------------------------------------------
    def _clip(self, value: float) -> float:
        return min(max(value, self._config.u_min), self._config.u_max)

    def reset(self, output: float = 0.0, measurement: float = 0.0) -> None:
        """Re-initialise so the next output continues from ``output`` at ``measurement``.

        Sets ``integral = output + Kc measurement`` (so ``integral - Kc y = output``),
        clears the feedforward part and makes ``output`` the rate limiter's reference.
        ``output`` is clipped to ``[u_min, u_max]``. The enabled flag is unchanged.

        Raises
        ------
        ConfigError
            ``output`` or ``measurement`` not finite (state unchanged).
        """
        u0 = self._clip(finite("output", output))
        y0 = finite("measurement", measurement)
        self._integral = u0 + self._kc * y0
        self._ff_i = 0.0
        self._u_prev = u0
        self._y_prev = y0

    def enable(
        self, *, measurement: float, last_output: float, setpoint: float | None = None
    ) -> None:
        """Engage bumplessly: the next output continues from the actuator's ``last_output``.

        Equivalent to ``reset(last_output, measurement)`` plus enabling. ``setpoint``
        is only validated: with the proportional term on the measurement the output
        does not depend on the setpoint directly, so nothing needs aligning to it.

        Raises
        ------
        ConfigError
            A non-finite argument (state unchanged).
        """
        if setpoint is not None:
            finite("setpoint", setpoint)
        self.reset(output=last_output, measurement=measurement)
        self._enabled = True

    def disable(self) -> None:
        """Disengage: :meth:`step` holds the last output and its integral tracks it."""
        self._enabled = False

    def set_gains(self, kc: float, ti_s: float, *, measurement: float | None = None) -> None:
        """Change ``Kc`` and ``Ti`` without a jump in the output.

        The integral is in output units, so changing ``Ti`` alone leaves the output
        unchanged; for ``Kc`` the integral absorbs the change of the proportional
        term: ``integral += (Kc_new - Kc_old) y``, with ``y`` the given measurement
        or, if None, the last one seen.

        Raises
        ------
        ConfigError
            Bad gain or non-finite measurement (state unchanged).
        """
        kc_new = nonzero_gain("kc", kc)
        ti_new = positive("ti_s", ti_s)
        y = self._y_prev if measurement is None else finite("measurement", measurement)
        self._integral += (kc_new - self._kc) * y
        self._kc = kc_new
        self._ti_s = ti_new
        self._y_prev = y

    def step(self, measurement: float, setpoint: float, dt_s: float) -> IpiStep:
        """Advance one sample and return the output with its terms.

        Parameters
        ----------
        measurement : float
            Process output ``y`` at this sample (output units, e.g. depth m).
        setpoint : float
            Reference ``r`` (output units).
        dt_s : float
            Time since the previous step, s; finite, > 0.

        Returns
        -------
        IpiStep

        Raises
        ------
        ConfigError
            ``dt_s`` not finite or <= 0, or ``measurement``/``setpoint`` not finite.
            The state is left exactly as it was; hold :attr:`output`.
        """
        dt = finite("dt_s", dt_s)
        if dt <= 0.0:
            raise ConfigError(f"dt_s must be > 0 s, got {dt!r}")
        y = finite("measurement", measurement)
        r = finite("setpoint", setpoint)
        fb_p = -self._kc * y
        if not self._enabled:
            return self._hold(y, fb_p)
        return self._advance(y, r, dt, fb_p)

    def _hold(self, y: float, fb_p: float) -> IpiStep:
        """A step while disabled: hold the output, the integral tracking it (so that a
        later enable without re-seeding is bumpless)."""
        self._integral = self._u_prev - fb_p
        self._ff_i = 0.0
        self._y_prev = y
        return IpiStep(
            u=self._u_prev,
            u_unsat=self._u_prev,
            ff_i=0.0,
            fb_p=fb_p,
            fb_i=self._integral,
            integral=self._integral,
            saturated=False,
            rate_limited=False,
            enabled=False,
        )

    def _advance(self, y: float, r: float, dt: float, fb_p: float) -> IpiStep:
        """An enabled step: integrate, limit, and apply the anti-windup (module docstring)."""
        cfg = self._config
        ki = self._kc / self._ti_s
        d_ff = ki * r * dt
        inc = d_ff - ki * y * dt
        integral_old = self._integral
        integral = integral_old + inc

        # The window the applied output may take this step (saturation ∩ rate limit).
        lo, hi = cfg.u_min, cfg.u_max
        rate = cfg.rate_limit_per_s
        if rate is not None:
            lo = max(lo, self._u_prev - rate * dt)
            hi = min(hi, self._u_prev + rate * dt)

        u_try = integral + fb_p  # the output without limits and without anti-windup
        if cfg.anti_windup:
            if u_try > hi and inc > 0.0:
                integral = min(integral, max(integral_old, hi - fb_p))
            elif u_try < lo and inc < 0.0:
                integral = max(integral, min(integral_old, lo - fb_p))
        taken = 1.0 if inc == 0.0 else (integral - integral_old) / inc
        ff_i = self._ff_i + d_ff * taken

        u_try_sat = min(max(u_try, cfg.u_min), cfg.u_max)
        # = limit(integral + fb_p) in exact arithmetic (the clamp puts the integral exactly
        # at the window edge); clipping u_try avoids the rounding of (hi - fb_p) + fb_p.
        u = min(max(u_try, lo), hi)
        saturated = u_try_sat != u_try
        rate_limited = rate is not None and not lo <= u_try_sat <= hi

        self._integral = integral
        self._ff_i = ff_i
        self._u_prev = u
        self._y_prev = y
        return IpiStep(
            u=u,
            u_unsat=u_try,
            ff_i=ff_i,
            fb_p=fb_p,
            fb_i=integral - ff_i,
            integral=integral,
            saturated=saturated,
            rate_limited=rate_limited,
            enabled=True,
        )
