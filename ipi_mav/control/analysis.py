"""Stability margins of the I + PI loop on an IPDT process (closed forms).

The loop that decides stability is the feedback PI around the plant (paper
eqs. (1), (3), (4)); the feedforward I (eq. (13)) is outside it::

    L(s) = Kc (1 + 1/(Ti s)) Kp e^{-ds} / s.

With ``K = |Kc Kp|`` (the loop needs ``Kc Kp > 0``), on ``s = jw``:

* magnitude ``|L(jw)| = K sqrt(1 + 1/(w Ti)^2) / w``, strictly decreasing in ``w``,
  so there is exactly one **gain crossover**. ``|L| = 1`` gives the quadratic
  ``x^2 - K^2 x - K^2/Ti^2 = 0`` in ``x = w^2``, hence

  .. math:: \\omega_{gc}^2 = \\frac{K^2}{2}\\left(1 + \\sqrt{1 + \\frac{4}{T_i^2 K^2}}\\right);

  for Kadam's tuning (``K = 2 zeta wn``, ``Ti = 2 zeta/wn``, eq. (10)) this is
  ``w_gc = wn sqrt(2 zeta^2 + sqrt(4 zeta^4 + 1))``.
* phase ``arg L(jw) = -pi/2 - atan(1/(w Ti)) - w d``, so the **phase margin** is
  ``PM = pi + arg L(jw_gc) = atan(w_gc Ti) - w_gc d`` and without the delay
  ``PM0 = atan(w_gc Ti)`` (in (0, pi/2)).
* the **critical (total) dead time** is ``d_crit = PM0 / w_gc``: the loop is stable
  for ``0 <= d < d_crit`` (at ``d = 0`` the closed loop ``s^2 + K s + K/Ti`` is
  stable, and closed-loop poles can cross the imaginary axis only at ``w_gc``, which
  first happens at ``d_crit``) and has a pair of poles on the axis at ``d = d_crit``.
* the **delay margin** is the *additional* delay the loop tolerates,
  ``DM = d_crit - d = PM / w_gc`` (negative: unstable).

For Kadam's tuning ``PM0`` depends on ``zeta`` only and ``w_gc`` is proportional to
``wn`` (hence to ``k`` in eq. (11)), which gives :func:`max_stable_k` in closed form.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from ipi_mav.control.ipdt import IpdtModel
from ipi_mav.control.tuning import IpiTuning, tune_ipi
from ipi_mav.errors import ConfigError
from ipi_mav.validate import finite, positive

__all__ = [
    "LoopMargins",
    "critical_dead_time_s",
    "delay_margin_s",
    "gain_crossover_rad_s",
    "ipi_margins",
    "loop_margins",
    "max_stable_k",
    "phase_margin_deg",
]


@dataclass(frozen=True)
class LoopMargins:
    """Margins of ``L(s) = Kc (1 + 1/(Ti s)) Kp e^{-ds}/s``.

    Attributes
    ----------
    gain_crossover_rad_s : float
        ``w_gc`` with ``|L(j w_gc)| = 1``, rad/s.
    phase_margin_rad, phase_margin_deg : float
        ``PM = atan(w_gc Ti) - w_gc d`` (rad; deg), including the dead time.
    phase_margin_no_delay_rad : float
        ``PM0 = atan(w_gc Ti)``, rad.
    critical_dead_time_s : float
        Total dead time at which the loop becomes unstable, ``PM0 / w_gc``, s.
    delay_margin_s : float
        Additional dead time tolerated, ``d_crit - d``, s (< 0: unstable).
    stable : bool
        ``delay_margin_s > 0``.
    """

    gain_crossover_rad_s: float
    phase_margin_rad: float
    phase_margin_deg: float
    phase_margin_no_delay_rad: float
    critical_dead_time_s: float
    delay_margin_s: float
    stable: bool


def _loop_gain(model: IpdtModel, kc: float, ti_s: float) -> tuple[float, float]:
    if not isinstance(model, IpdtModel):
        raise ConfigError(f"model must be an IpdtModel, got {type(model).__name__}")
    kc_f = finite("kc", kc)
    ti = positive("ti_s", ti_s)
    loop = kc_f * model.kp
    if not loop > 0.0:
        raise ConfigError(
            f"the loop gain Kc*Kp must be > 0 for a stabilising PI, "
            f"got Kc={kc_f!r}, Kp={model.kp!r}: "
            "give Kc the sign of Kp"
        )
    return loop, ti


def _crossover(big_k: float, ti: float) -> float:
    x = 0.5 * big_k**2 * (1.0 + math.sqrt(1.0 + 4.0 / (ti * big_k) ** 2))
    return math.sqrt(x)


def loop_margins(model: IpdtModel, *, kc: float, ti_s: float) -> LoopMargins:
    """Gain crossover, phase margin, critical dead time and delay margin of the loop.

    Parameters
    ----------
    model : IpdtModel
        The plant (its dead time is the one in the loop).
    kc : float
        PI gain ``Kc`` (actuator per output units), same sign as ``model.kp``.
    ti_s : float
        Integral time ``Ti``, s (> 0).

    Returns
    -------
    LoopMargins
    """
    big_k, ti = _loop_gain(model, kc, ti_s)
    wgc = _crossover(big_k, ti)
    pm0 = math.atan(wgc * ti)
    pm = pm0 - wgc * model.dead_time_s
    d_crit = pm0 / wgc
    dm = d_crit - model.dead_time_s
    return LoopMargins(
        gain_crossover_rad_s=wgc,
        phase_margin_rad=pm,
        phase_margin_deg=math.degrees(pm),
        phase_margin_no_delay_rad=pm0,
        critical_dead_time_s=d_crit,
        delay_margin_s=dm,
        stable=dm > 0.0,
    )


def _kc_ti(tuning: IpiTuning | None, kc: float | None, ti_s: float | None) -> tuple[float, float]:
    if tuning is not None:
        if kc is not None or ti_s is not None:
            raise ConfigError("give either tuning or kc and ti_s, not both")
        return tuning.kc, tuning.ti_s
    if kc is None or ti_s is None:
        raise ConfigError("give a tuning or both kc and ti_s")
    return kc, ti_s


def gain_crossover_rad_s(
    model: IpdtModel,
    tuning: IpiTuning | None = None,
    *,
    kc: float | None = None,
    ti_s: float | None = None,
) -> float:
    """Gain-crossover frequency ``w_gc`` (``|L(j w_gc)| = 1``), rad/s; closed form (module doc)."""
    kc_v, ti_v = _kc_ti(tuning, kc, ti_s)
    big_k, ti = _loop_gain(model, kc_v, ti_v)
    return _crossover(big_k, ti)


def phase_margin_deg(
    model: IpdtModel,
    tuning: IpiTuning | None = None,
    *,
    kc: float | None = None,
    ti_s: float | None = None,
) -> float:
    """Phase margin of the loop including the dead time, degrees."""
    kc_v, ti_v = _kc_ti(tuning, kc, ti_s)
    return loop_margins(model, kc=kc_v, ti_s=ti_v).phase_margin_deg


def delay_margin_s(
    model: IpdtModel,
    tuning: IpiTuning | None = None,
    *,
    kc: float | None = None,
    ti_s: float | None = None,
) -> float:
    """Additional dead time the loop tolerates, ``PM0/w_gc - d``, s (< 0 means unstable)."""
    kc_v, ti_v = _kc_ti(tuning, kc, ti_s)
    return loop_margins(model, kc=kc_v, ti_s=ti_v).delay_margin_s


def critical_dead_time_s(
    model: IpdtModel,
    tuning: IpiTuning | None = None,
    *,
    kc: float | None = None,
    ti_s: float | None = None,
) -> float:
    """Total dead time at which the loop loses stability, ``d_crit = PM0/w_gc``, s.

    Independent of ``model.dead_time_s`` (only ``Kp``, ``Kc``, ``Ti`` enter).
    """
    kc_v, ti_v = _kc_ti(tuning, kc, ti_s)
    return loop_margins(model, kc=kc_v, ti_s=ti_v).critical_dead_time_s


def max_stable_k(model: IpdtModel, *, zeta: float) -> float:
    """Largest aggressiveness ``k`` (paper eq. (11)) that keeps the loop stable, for ``zeta``.

    The supremum: the loop is stable for ``0 < k < max_stable_k`` and marginally
    stable at it. With ``wn = 4k/(zeta (Ts + d))`` (eqs. (11), (12)) and the
    tuning of eq. (10), ``PM0 = atan(c(zeta) 2 zeta)`` with
    ``c(zeta) = sqrt(2 zeta^2 + sqrt(4 zeta^4 + 1))`` does not depend on ``k``, and
    ``w_gc = c(zeta) wn`` grows linearly with ``k``; ``d < d_crit = PM0 / w_gc`` then
    solves to

        ``k < PM0 zeta (Ts + d) / (4 c(zeta) d)``.

    (The tests confirm this closed form by bisection on the delay margin.) Returns
    ``inf`` for a zero dead time (the ``k`` form of eq. (11) is then undefined, but
    every ``wn`` is stable).

    Raises
    ------
    ConfigError
        ``zeta`` not finite or <= 0, or ``Ts + d <= 0`` (see
        :func:`ipi_mav.control.tuning.tune_ipi`).
    """
    z = positive("zeta", zeta)
    d = model.dead_time_s
    if d == 0.0:
        return math.inf
    c = math.sqrt(2.0 * z * z + math.sqrt(4.0 * z**4 + 1.0))
    pm0 = math.atan(2.0 * z * c)
    # Validates Ts + d > 0 with the same message as the tuning itself.
    t1 = tune_ipi(model, zeta=z, k=1.0)
    assert t1.ts_s is not None
    return pm0 * z * (t1.ts_s + d) / (4.0 * c * d)


def ipi_margins(model: IpdtModel, tuning: IpiTuning) -> LoopMargins:
    """Margins of Kadam's tuning on ``model`` (shorthand for :func:`loop_margins`)."""
    return loop_margins(model, kc=tuning.kc, ti_s=tuning.ti_s)
