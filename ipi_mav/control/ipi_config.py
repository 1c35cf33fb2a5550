"""Settings and records of the I + PI controller (:mod:`ipi_mav.control.ipi`).

:class:`IpiConfig` (gains, limits, anti-windup), :class:`IpiStep` (one step with every
term named) and :class:`IpiState` (a snapshot of the controller). Importable from
:mod:`ipi_mav.control.ipi` too.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass

from ipi_mav.control.tuning import IpiTuning
from ipi_mav.errors import ConfigError
from ipi_mav.validate import finite, positive

__all__ = ["IpiConfig", "IpiState", "IpiStep", "nonzero_gain"]


def nonzero_gain(name: str, value: object) -> float:
    """``value`` as a finite, non-zero float, or :class:`ConfigError`."""
    out = finite(name, value)
    if out == 0.0:
        raise ConfigError(f"{name} must be finite and non-zero, got 0.0")
    return out


def _limit(name: str, value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or math.isnan(value):
        raise ConfigError(f"{name} must be a number (may be +-inf for no limit), got {value!r}")
    return float(value)


@dataclass(frozen=True)
class IpiConfig:
    """Settings of an :class:`IpiController`.

    Parameters
    ----------
    kc : float
        Controller gain ``Kc`` (paper eq. (10)), actuator units per output unit (rad/m);
        finite, non-zero, same sign as the process gain.
    ti_s : float
        Integral time ``Ti`` (paper eq. (10)), s; finite, > 0.
    u_min, u_max : float
        Output saturation limits, actuator units; ``u_min < u_max``; ``-inf``/``inf``
        for none. The NPS AUV II's stern planes saturate at +-20 deg = +-0.349 rad.
    rate_limit_per_s : float or None
        Maximum output slew, actuator units per second (> 0), or None for none.
    anti_windup : bool
        Conditional integration against the total limited output (default True).
        False only to demonstrate windup.

    Raises
    ------
    ConfigError
        A field is out of range (the message names it and the valid range).
    """

    kc: float
    ti_s: float
    u_min: float = -math.inf
    u_max: float = math.inf
    rate_limit_per_s: float | None = None
    anti_windup: bool = True

    def __post_init__(self) -> None:
        object.__setattr__(self, "kc", nonzero_gain("kc", self.kc))
        object.__setattr__(self, "ti_s", positive("ti_s", self.ti_s))
        u_min = _limit("u_min", self.u_min)
        u_max = _limit("u_max", self.u_max)
        if not u_min < u_max:
            raise ConfigError(f"need u_min < u_max, got u_min={u_min!r}, u_max={u_max!r}")
        object.__setattr__(self, "u_min", u_min)
        object.__setattr__(self, "u_max", u_max)
        if self.rate_limit_per_s is not None:
            object.__setattr__(
                self, "rate_limit_per_s", positive("rate_limit_per_s", self.rate_limit_per_s)
            )
        if not isinstance(self.anti_windup, bool):
            raise ConfigError(f"anti_windup must be a bool, got {self.anti_windup!r}")

    @classmethod
    def from_tuning(
        cls,
        tuning: IpiTuning,
        *,
        u_limit: float | None = None,
        u_min: float = -math.inf,
        u_max: float = math.inf,
        rate_limit_per_s: float | None = None,
        anti_windup: bool = True,
    ) -> IpiConfig:
        """Build a config from :func:`ipi_mav.control.tuning.tune_ipi`'s result.

        ``u_limit`` (> 0) is a shorthand for symmetric limits ``+-u_limit`` and
        overrides ``u_min``/``u_max``.
        """
        if u_limit is not None:
            lim = positive("u_limit", u_limit)
            u_min, u_max = -lim, lim
        return cls(
            kc=tuning.kc,
            ti_s=tuning.ti_s,
            u_min=u_min,
            u_max=u_max,
            rate_limit_per_s=rate_limit_per_s,
            anti_windup=anti_windup,
        )


@dataclass(frozen=True)
class IpiStep:
    """One controller step, with every term named (actuator units unless stated).

    Attributes
    ----------
    u : float
        Applied output: after saturation and rate limit.
    u_unsat : float
        The output this step would have had without saturation, rate limit and
        anti-windup: ``integral_before + (Kc/Ti)(r - y) dt + fb_p``. The applied
        output is ``u = limit(integral + fb_p)``, equal to ``u_unsat`` when no limit acts.
    ff_i : float
        Feedforward I part of the integral, ``(Kc/Ti) sum(r dt)`` since the last reset/enable.
    fb_p : float
        Feedback P term, ``-Kc y``.
    fb_i : float
        Feedback I part of the integral, ``integral - ff_i``.
    integral : float
        The integral state after this step (``ff_i + fb_i``).
    saturated : bool
        ``u_unsat`` is outside ``[u_min, u_max]`` (a saturation limit is active).
    rate_limited : bool
        ``u_unsat``, saturated, is outside the rate window ``u_prev +- rate dt``.
    enabled : bool
        False when the controller was disabled (the output is then held).
    """

    u: float
    u_unsat: float
    ff_i: float
    fb_p: float
    fb_i: float
    integral: float
    saturated: bool
    rate_limited: bool
    enabled: bool = True


@dataclass(frozen=True)
class IpiState:
    """A snapshot of an :class:`IpiController`'s mutable state (for logs and tests)."""

    kc: float
    ti_s: float
    integral: float
    ff_i: float
    output: float
    last_measurement: float
    enabled: bool
