"""The design rule of the scheduled I + PI: Kadam's tuning re-derived at each speed.

At the scheduling speed ``u`` the IPDT model is the vehicle's design model (the one the
fixed tuning uses: ``IPI_KP``, ``IPI_DEAD_T``, identified at the schedule's design speed
``u0``) scaled by the schedule's shape (:class:`ipi_mav.control.schedule.IpdtSchedule`)::

    Kp(u) = Kp0 · Kp_s(u) / Kp_s(u0),      d(u) = d0 · d_s(u) / d_s(u0)

(so the design speed gives back the design model *exactly*, and a retuned ``IPI_KP``
scales the whole schedule). The gains are the paper's eq. (10),
``Kc = 2 ζ ωn / Kp(u)``, ``Ti = 2 ζ / ωn``, with ζ the design's and

    ωn(u) = ωn0 · min(1, d0 / d(u))         (ωn0: the design's ωn, given or from eq. (11))

**Why this rule.** With eq. (10) the loop transfer function of the feedback PI on the
IPDT model is ``L(s) = (2ζωn/s + ωn²/s²) e^{-d s}``: ``Kp`` cancels and, with
``σ = s d``, ``L = (2ζ(ωn d)/σ + (ωn d)²/σ²) e^{-σ}`` depends on ``ωn d`` alone. Holding
``ωn d`` at its design value therefore keeps the phase margin, the gain margin and the
step response's shape (in time units of ``d``) **exactly** those of the design at every
speed where ``d(u) >= d0``; where ``d(u) < d0`` (below the design speed on the NPS AUV II)
``ωn`` stays at ``ωn0`` (never a faster loop than designed), ``ωn d`` is smaller and the
phase margin larger. Fixed ζ and ωn would instead keep ``ωn`` while ``d`` doubles
(11.5 s at 0.8 m/s, 24 s at 2 m/s): the default design's 35° margin falls to about 1°.
The paper's k-rule (eq. (11), ``ωn = 4k/(ζ(Ts + d))`` with ``Ts = d/Kp``) ties ωn to
``d (1 + 1/Kp)``, which is ``≈ d`` only for large ``Kp``: at 0.5 m/s (Kp 0.07) it would
slow the loop fifteen-fold for no margin, so its ``Ts`` is not used to schedule.
The stated margin is :func:`schedule_margins` of the design (``tests/test_gain_schedule.py``
computes it at every table speed).
"""

from __future__ import annotations

from dataclasses import dataclass

from ipi_mav.control.analysis import loop_margins
from ipi_mav.control.ipdt import IpdtModel
from ipi_mav.control.schedule import IpdtSchedule
from ipi_mav.control.tuning import tune_ipi
from ipi_mav.errors import ConfigError
from ipi_mav.validate import finite

__all__ = ["DesignPoint", "ScheduledGains", "schedule_margins", "scheduled_gains"]


@dataclass(frozen=True)
class DesignPoint:
    """The fixed tuning the schedule is anchored on (a :class:`DepthLoopConfig`'s tuning part).

    Parameters
    ----------
    model
        The design IPDT model (``IPI_KP``, ``IPI_DEAD_T``), identified at the schedule's
        design speed.
    zeta
        Damping factor ζ (eq. (8)).
    wn_rad_s, k
        ωn [rad/s] or the eq. (11) factor k (exactly one), as for :func:`tune_ipi`.
    """

    model: IpdtModel
    zeta: float
    wn_rad_s: float | None = None
    k: float | None = None

    def __post_init__(self) -> None:
        tune_ipi(self.model, zeta=self.zeta, wn_rad_s=self.wn_rad_s, k=self.k)

    @property
    def wn0_rad_s(self) -> float:
        """The design's ωn [rad/s] (given, or from eq. (11))."""
        return tune_ipi(self.model, zeta=self.zeta, wn_rad_s=self.wn_rad_s, k=self.k).wn_rad_s


@dataclass(frozen=True)
class ScheduledGains:
    """The active depth-loop model and gains at one scheduling speed.

    Attributes
    ----------
    speed_m_s
        The scheduling speed [m/s] (NaN: the fixed design gains, no speed known).
    kp_m_s_per_rad, dead_time_s
        The model ``Kp(u)`` [m/s per rad], ``d(u)`` [s].
    wn_rad_s
        ωn(u) [rad/s] of the rule.
    kc, ti_s
        ``Kc`` [rad/m], ``Ti`` [s] (eq. (10)).
    """

    speed_m_s: float
    kp_m_s_per_rad: float
    dead_time_s: float
    wn_rad_s: float
    kc: float
    ti_s: float


def _design_gains(design: DesignPoint, speed_m_s: float) -> ScheduledGains:
    t = tune_ipi(design.model, zeta=design.zeta, wn_rad_s=design.wn_rad_s, k=design.k)
    return ScheduledGains(speed_m_s, design.model.kp, design.model.dead_time_s,
                          t.wn_rad_s, t.kc, t.ti_s)


def scheduled_gains(schedule: IpdtSchedule | None, design: DesignPoint,
                    speed_m_s: float) -> ScheduledGains:
    """The rule of the module docstring at ``speed_m_s`` [m/s].

    ``schedule`` None or a NaN speed: the design's own gains (the fixed tuning). At the
    schedule's design speed the result equals the fixed tuning bit for bit.

    Raises
    ------
    ConfigError
        The design's ``Kp`` is not positive (a schedule of a diving stern plane needs
        ``Kp > 0``), or the gains leave :func:`ipi_mav.control.tuning.gains_error`'s bounds.
    """
    if schedule is None or speed_m_s != speed_m_s:
        return _design_gains(design, speed_m_s)
    u = finite("speed_m_s", speed_m_s, "m/s")
    m0 = design.model
    if not m0.kp > 0.0:
        raise ConfigError(f"gain scheduling needs a design Kp > 0 (the table's sign), got "
                          f"{m0.kp!r}; set IPI_SCHED 0 for this model")
    s = schedule.model_at(u)
    s0 = schedule.design_model()
    kp = m0.kp * (s.kp / s0.kp)
    d = m0.dead_time_s * (s.dead_time_s / s0.dead_time_s)
    wn0 = design.wn0_rad_s
    wn = wn0 * min(1.0, m0.dead_time_s / d) if d > 0.0 else wn0
    t = tune_ipi(IpdtModel(kp=kp, dead_time_s=d), zeta=design.zeta, wn_rad_s=wn)
    return ScheduledGains(u, kp, d, wn, t.kc, t.ti_s)


def schedule_margins(schedule: IpdtSchedule, design: DesignPoint) -> list[tuple[float, float]]:
    """``(speed [m/s], phase margin [deg])`` of the scheduled loop on ``Kp(u) e^{-d(u)s}/s``
    at every table speed (:func:`ipi_mav.control.analysis.loop_margins`)."""
    out = []
    for u in schedule.speeds_m_s:
        g = scheduled_gains(schedule, design, u)
        model = IpdtModel(kp=g.kp_m_s_per_rad, dead_time_s=g.dead_time_s)
        out.append((u, loop_margins(model, kc=g.kc, ti_s=g.ti_s).phase_margin_deg))
    return out
