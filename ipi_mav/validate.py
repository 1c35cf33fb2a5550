"""The one place values are checked: finite numbers, positive ones, ranges, probabilities.

Every config and parameter check in ipi-mav goes through these, so a bad value gets the
same kind of message wherever it enters (a CLI option, a PARAM_SET, a config file):
the name, the value, and what would be valid. Each raises
:class:`ipi_mav.errors.ConfigError` (a ``ValueError``) and returns the value as a
``float`` on success. ``bool`` is refused wherever a number is expected.
"""

from __future__ import annotations

import math
import numbers

from ipi_mav.errors import ConfigError

__all__ = ["finite", "finite_tuple", "in_range", "nonnegative", "positive", "probability"]


def finite(name: str, value: object, unit: str = "") -> float:
    """``value`` as a finite float, or :class:`ConfigError` naming ``name``.

    Accepts any real number (int, float, numpy scalars), not bool.
    """
    if type(value) is float and math.isfinite(value):  # the hot path of a controller step
        return value
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ConfigError(f"{name} must be a finite number{_in(unit)}, got {value!r}")
    out = float(value)
    if not math.isfinite(out):
        raise ConfigError(f"{name} must be a finite number{_in(unit)}, got {out!r}")
    return out


def positive(name: str, value: object, unit: str = "") -> float:
    """``value`` as a finite float > 0, or :class:`ConfigError`."""
    out = finite(name, value, unit)
    if out <= 0.0:
        raise ConfigError(f"{name} must be > 0{_unit(unit)} (finite), got {out!r}")
    return out


def nonnegative(name: str, value: object, unit: str = "") -> float:
    """``value`` as a finite float >= 0, or :class:`ConfigError`."""
    out = finite(name, value, unit)
    if out < 0.0:
        raise ConfigError(f"{name} must be >= 0{_unit(unit)} (finite), got {out!r}")
    return out


def in_range(name: str, value: object, lo: float, hi: float, unit: str = "", *,
             lo_open: bool = False) -> float:
    """``value`` as a finite float in ``[lo, hi]`` (``(lo, hi]`` with ``lo_open``), or
    :class:`ConfigError` giving the range."""
    out = finite(name, value, unit)
    if not ((lo < out) if lo_open else (lo <= out)) or not out <= hi:
        lo_s = f"above {lo:g} up to " if lo_open else f"{lo:g}.."
        raise ConfigError(f"{name}={out!r} is out of range: use {lo_s}{hi:g}{_unit(unit)}")
    return out


def probability(name: str, value: object) -> float:
    """``value`` as a probability in ``[0, 1]``, or :class:`ConfigError`."""
    return in_range(name, value, 0.0, 1.0)


def finite_tuple(name: str, value: object, n: int, unit: str = "") -> tuple[float, ...]:
    """``value`` as a tuple of ``n`` finite floats, or :class:`ConfigError`.

    ``value`` must be a tuple (configs are frozen and hashable); the message names the
    bad component as ``name[i]``.
    """
    if not isinstance(value, tuple) or len(value) != n:
        raise ConfigError(f"{name} must be a tuple of {n} finite numbers{_in(unit)}, "
                          f"got {value!r}")
    return tuple(finite(f"{name}[{i}]", c, unit) for i, c in enumerate(value))


def _unit(unit: str) -> str:
    return f" {unit}" if unit else ""


def _in(unit: str) -> str:
    return f" (in {unit})" if unit else ""
