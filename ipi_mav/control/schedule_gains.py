"""The gain scheduler of the depth loop, sans-IO: speeds in, active gains and guard out.

:class:`GainScheduler` runs once per control update (time as arguments). It

* **filters the scheduling speed**: the surge speed through the water measured from the
  simulator's ground truth (``HIL_STATE_QUATERNION``, :class:`ipi_mav.autopilot.truth.Truth`;
  ``IPI_SCHED`` = 1, the default) or the commanded speed (the surge loop's target, set by
  DO_CHANGE_SPEED, a mission speed item or ``--speed-steps``; ``IPI_SCHED`` = 2), through
  a first-order low-pass ``y += dt/(tau + dt) (x - y)`` with ``tau`` = :attr:`ScheduleConfig.tau_s`
  (5 s: a tenth of the loop's time constant ``1/(ζωn)`` = 48 s at the design speed, so the
  gains follow an acceleration with no more than ~2° of extra phase, while the 1 cm/s steps
  of the measured speed are smoothed; the filter starts at the first speed it sees);
* **retunes** (:func:`ipi_mav.control.schedule_rule.scheduled_gains`) when the filtered speed
  has moved :attr:`ScheduleConfig.retune_step_m_s` (0.01 m/s) from the speed of the active
  gains; the caller applies them bumplessly (``IpiController.set_gains``) and the retune is
  reported (a STATUSTEXT at most every :attr:`ScheduleConfig.report_interval_s` of sim time,
  the latest gains once the interval has passed);
* **guards the low speeds**: below :attr:`ScheduleConfig.guard_speed_m_s` of *measured*
  (filtered) speed the stern plane is too weak, and below the schedule's reversal speed
  (0.40 m/s on the NPS AUV II) it acts the wrong way, so depth hold is not flown on it:
  :attr:`SchedulePoint.guarded` is True until the speed is back above the guard speed
  plus :attr:`ScheduleConfig.guard_hysteresis_m_s`. The guard is on whenever the vehicle
  has a schedule (it knows its reversal), with or without scheduled gains.

Without a schedule (a vehicle with no table, the IPDT plant), with ``IPI_SCHED`` = 0 or with
a design ``Kp <= 0`` the gains are the fixed design tuning and nothing retunes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from ipi_mav.control.schedule import IpdtSchedule
from ipi_mav.control.schedule_rule import DesignPoint, ScheduledGains, scheduled_gains
from ipi_mav.errors import ConfigError
from ipi_mav.validate import in_range, positive

__all__ = ["SCHED_COMMANDED", "SCHED_MEASURED", "SCHED_OFF", "GainScheduler", "ScheduleConfig",
           "SchedulePoint"]

#: ``IPI_SCHED`` values: fixed gains, scheduled on the measured speed, on the commanded speed.
SCHED_OFF, SCHED_MEASURED, SCHED_COMMANDED = 0, 1, 2


@dataclass(frozen=True)
class ScheduleConfig:
    """Settings of the :class:`GainScheduler`.

    Parameters
    ----------
    mode
        ``IPI_SCHED``: 0 fixed gains, 1 scheduled on the measured speed (default),
        2 on the commanded speed.
    guard_speed_m_s
        ``IPI_GUARD_U`` [m/s]: depth hold is not flown below it (0: no guard); when not 0,
        above the schedule's reversal speed (checked by :class:`GainScheduler`).
    guard_hysteresis_m_s
        The guard clears at ``guard_speed_m_s`` + this [m/s].
    tau_s
        Time constant of the speed filter [s], > 0.
    retune_step_m_s
        Speed change [m/s] of the filtered speed that retunes, > 0.
    report_interval_s
        Least sim time between two retune reports [s], > 0.
    """

    mode: int = SCHED_MEASURED
    guard_speed_m_s: float = 0.5
    guard_hysteresis_m_s: float = 0.05
    tau_s: float = 5.0
    retune_step_m_s: float = 0.01
    report_interval_s: float = 10.0

    def __post_init__(self) -> None:
        if self.mode not in (SCHED_OFF, SCHED_MEASURED, SCHED_COMMANDED):
            raise ConfigError(f"gain schedule mode={self.mode!r} is invalid: use 0 (off), "
                              "1 (measured speed) or 2 (commanded speed)")
        in_range("guard_speed_m_s", self.guard_speed_m_s, 0.0, 2.0, "m/s")
        in_range("guard_hysteresis_m_s", self.guard_hysteresis_m_s, 0.0, 1.0, "m/s")
        positive("tau_s", self.tau_s, "s")
        positive("retune_step_m_s", self.retune_step_m_s, "m/s")
        positive("report_interval_s", self.report_interval_s, "s")


@dataclass(frozen=True)
class SchedulePoint:
    """What one :meth:`GainScheduler.update` decided.

    Attributes
    ----------
    gains
        The active gains (after this update).
    retuned
        The gains changed at this update (apply them).
    guarded
        Depth hold must not be flown on the stern plane (speed below the guard).
    reports
        ``(MAV_SEVERITY, text)`` messages for the ground stations.
    """

    gains: ScheduledGains
    retuned: bool
    guarded: bool
    reports: tuple[tuple[int, str], ...] = ()


def _filter(y: float, x: float, dt_s: float, tau_s: float) -> float:
    if not math.isfinite(x):
        return y
    if not math.isfinite(y):
        return x
    return y + dt_s / (tau_s + dt_s) * (x - y)


class GainScheduler:
    """Speed filter, schedule, retunes and low-speed guard (module docstring). Sans-IO.

    Parameters
    ----------
    schedule
        The vehicle's table; None: fixed gains, no guard.
    design
        The fixed tuning the schedule is anchored on.
    config
        Mode, guard, filter and reporting settings.

    Raises
    ------
    ConfigError
        A guard speed at or below the schedule's reversal speed, or a design the rule
        refuses (:func:`scheduled_gains`).
    """

    def __init__(self, schedule: IpdtSchedule | None, design: DesignPoint,
                 config: ScheduleConfig | None = None) -> None:
        self.schedule = schedule
        self.config = config if config is not None else ScheduleConfig()
        self.design = design
        self._check(self.config, design)
        self._gains = scheduled_gains(None, design, math.nan)
        self._measured_f = math.nan
        self._commanded_f = math.nan
        self._guarded = False
        self._last_report_s = -math.inf
        self._report_pending = False
        self._last_ask_s = -math.inf

    def _check(self, config: ScheduleConfig, design: DesignPoint) -> None:
        sch = self.schedule
        g = config.guard_speed_m_s
        if sch is not None and 0.0 < g <= sch.reversal_speed_m_s:
            raise ConfigError(f"guard speed {g:g} m/s is at or below the stern plane's "
                              f"reversal at {sch.reversal_speed_m_s:.3g} m/s: use a higher "
                              "one (or 0 for no guard)")
        if sch is not None and config.mode != SCHED_OFF and design.model.kp > 0.0:
            for u in (sch.speeds_m_s[0], sch.speeds_m_s[-1]):
                scheduled_gains(sch, design, u)  # every speed's gains within bounds

    @property
    def gains(self) -> ScheduledGains:
        """The active gains."""
        return self._gains

    @property
    def guarded(self) -> bool:
        """The low-speed guard holds depth hold off."""
        return self._guarded

    @property
    def active(self) -> bool:
        """Gains follow the speed: a schedule, a mode other than 0 and a design ``Kp > 0``
        (the table's sign; a design with the other sign flies its fixed gains)."""
        return (self.schedule is not None and self.config.mode != SCHED_OFF
                and self.design.model.kp > 0.0)

    def reconfigure(self, design: DesignPoint, config: ScheduleConfig) -> ScheduledGains:
        """New design or settings (a parameter change): checked first (ConfigError: nothing
        changes); returns the gains for the current filtered speed (apply them)."""
        self._check(config, design)
        self.design, self.config = design, config
        self._gains = self._gains_now()
        self._report_pending = True
        return self._gains

    def _speed(self) -> float:
        return (self._commanded_f if self.config.mode == SCHED_COMMANDED
                else self._measured_f)

    def _gains_now(self) -> ScheduledGains:
        if not self.active:
            return scheduled_gains(None, self.design, math.nan)
        return scheduled_gains(self.schedule, self.design, self._speed())

    def update(self, now_s: float, dt_s: float, *, measured_m_s: float, commanded_m_s: float,
               holding_depth: bool) -> SchedulePoint:
        """One control update at sim time ``now_s`` [s], ``dt_s`` [s] after the last.

        ``measured_m_s``: surge through the water (NaN if unknown); ``commanded_m_s``: the
        surge loop's target; ``holding_depth``: the vehicle is in a depth-hold control kind
        (the guard's reports are only sent then).
        """
        tau = self.config.tau_s
        self._measured_f = _filter(self._measured_f, measured_m_s, dt_s, tau)
        self._commanded_f = _filter(self._commanded_f, commanded_m_s, dt_s, tau)
        reports: list[tuple[int, str]] = []
        retuned = False
        if self.active:
            u = self._speed()
            prev = self._gains.speed_m_s
            if math.isfinite(u) and (not math.isfinite(prev)
                                     or abs(u - prev) >= self.config.retune_step_m_s):
                new = scheduled_gains(self.schedule, self.design, u)
                retuned = (new.kc, new.ti_s) != (self._gains.kc, self._gains.ti_s)
                self._gains = new
                self._report_pending = self._report_pending or retuned
        if self._report_pending and now_s - self._last_report_s >= self.config.report_interval_s:
            self._report_pending = False
            self._last_report_s = now_s
            reports.append((6, self._retune_text()))
        self._guard(now_s, holding_depth, reports)
        return SchedulePoint(self._gains, retuned, self._guarded, tuple(reports))

    def _retune_text(self) -> str:
        g = self._gains
        # one STATUSTEXT (50 characters): "Gains @1.50 m/s: Kp 4.8 d 18.8 Kc 0.00534 Ti 76.4"
        return (f"Gains @{g.speed_m_s:.2f} m/s: Kp {g.kp_m_s_per_rad:.3g} d "
                f"{g.dead_time_s:.3g} Kc {g.kc:.3g} Ti {g.ti_s:.3g}")

    def _guard(self, now_s: float, holding_depth: bool, reports: list[tuple[int, str]]) -> None:
        g = self.config.guard_speed_m_s
        u = self._measured_f
        if self.schedule is None or g <= 0.0 or not math.isfinite(u):
            self._guarded = False
            return
        if not self._guarded and u < g:
            self._guarded = True
            self._last_ask_s = -math.inf
        elif self._guarded and u >= g + self.config.guard_hysteresis_m_s:
            self._guarded = False
            if holding_depth:
                reports.append((6, f"Depth hold resumed: {u:.2f} m/s"))
        if self._guarded and holding_depth and now_s - self._last_ask_s >= 30.0:
            self._last_ask_s = now_s
            reports.append((4, f"Depth hold off: {u:.2f} m/s < {g:.2f}; speed up"))
