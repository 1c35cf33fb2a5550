"""The auto-tune experiment (issue 18), sans IO: the vehicle identifies its own depth IPDT.

An :class:`AutotuneSession` lives in the shared ``VehicleState.autotune``: the
ground-station side starts and aborts it (``MAV_CMD_DO_AUTOTUNE_ENABLE``,
:mod:`ipi_mav.gcs.commands`), announces it and applies its result
(:mod:`ipi_mav.autopilot.autotune_apply`); the control side drives it at every control
update (one hook in ``AutopilotCore._control_update``). It never writes the mode, the
arming or a target (the commander does); it only replaces the depth loop's stern plane
while it excites the vehicle, and the loop re-engages bumplessly from that plane.

The experiment, around the depth held when it starts (``y_ref``, the ALT_HOLD target):

1. **trim** (``trim_s``, loop closed): the mean stern plane the loop needs, ``u0``; the
   depth must be within a quarter of the band, else it fails ("not holding depth").
2. **pulse** (``ATUN_METHOD`` = 0, the default): a doublet, open loop: ``u0 + a`` until
   the depth has left ``y_ref`` by half the band (or ``pulse_max_s``), then ``u0 - a``
   for as long, then ``u0`` for ``settle_s``. For an IPDT a symmetric doublet ends
   where it started, at rest (the two ramps cancel), so the vehicle comes back by
   itself; the peak excursion is about ``band/2 + Kp a d``.
   **relay** (``ATUN_METHOD`` = 1): Åström-Hägglund relay feedback with hysteresis:
   ``u0 - a`` when the depth is deeper than ``y_ref + h``, ``u0 + a`` when shallower
   than ``y_ref - h`` (``h`` a tenth of the band), for ``relay_switches`` switches.
3. **fit**: the IPDT of :func:`ipi_mav.autopilot.autotune_fit.fit_ipdt_record` on the
   commanded plane and the measured depth from the start of the excitation, so the
   sampling and the link's delays land in ``d``.

Bounds (ATUN_* parameters): ``band_m`` (any ``|y - y_ref| > band_m`` aborts),
``plane_rad`` (the excitation amplitude ``a``), ``tmax_s`` (the whole experiment).
It also aborts when the vehicle leaves ALT_HOLD, is disarmed, a failsafe latches, the
abort command comes, or the pilot moves a stick that ALT_HOLD flies (yaw, forward,
throttle; :mod:`ipi_mav.autopilot.autotune_rules`); an abort changes no gain (the loop
resumes with exactly the gains it had). Times are sim-time seconds passed in.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Mapping
from dataclasses import dataclass

from ipi_mav.autopilot.autotune_fit import RecordFit, fit_ipdt_record
from ipi_mav.autopilot.autotune_rules import stop_reason
from ipi_mav.autopilot.intent import Intent
from ipi_mav.autopilot.pilot import Sticks
from ipi_mav.errors import ConfigError
from ipi_mav.validate import in_range, positive

__all__ = ["AutotuneConfig", "AutotuneEvent", "AutotuneMethod", "AutotunePhase",
           "AutotuneResult", "AutotuneSession"]

#: Smallest R² of the fit that is accepted as an IPDT.
MIN_R_SQUARED = 0.95


class AutotuneMethod(enum.IntEnum):
    """``ATUN_METHOD``: the excitation."""

    PULSE = 0
    RELAY = 1


class AutotunePhase(enum.IntEnum):
    """Where the experiment is (NAMED_VALUE_FLOAT ``ATUN_PH`` carries the number)."""

    IDLE = 0
    TRIM = 1
    PULSE_UP = 2
    PULSE_DOWN = 3
    SETTLE = 4
    RELAY = 5
    DONE = 6
    FAILED = 7


@dataclass(frozen=True)
class AutotuneConfig:
    """The experiment's bounds and shape (the first three are the ATUN_* parameters).

    Parameters
    ----------
    band_m
        Depth band around the start depth [m] (``ATUN_BAND_M``); leaving it aborts.
    plane_rad
        Excitation amplitude of the stern plane around its trim [rad] (``ATUN_PLANE_DEG``).
    tmax_s
        Longest experiment [s of sim time] (``ATUN_TMAX_S``).
    method
        Doublet or relay (``ATUN_METHOD``).
    trim_s, pulse_max_s, settle_s
        Trim measurement, longest half-doublet, hold after the doublet [s].
    relay_switches
        Relay switches recorded (2 per period).
    max_dead_time_s
        Largest dead time the fit searches [s].
    """

    band_m: float = 2.0
    plane_rad: float = math.radians(1.0)
    tmax_s: float = 600.0
    method: AutotuneMethod = AutotuneMethod.PULSE
    trim_s: float = 20.0
    pulse_max_s: float = 150.0
    settle_s: float = 40.0
    relay_switches: int = 7
    max_dead_time_s: float = 60.0

    def __post_init__(self) -> None:
        in_range("band_m", positive("band_m", self.band_m, "m"), 0.0, 100.0, "m")
        in_range("plane_rad", positive("plane_rad", self.plane_rad, "rad"), 0.0, 0.35, "rad")
        for name in ("tmax_s", "trim_s", "pulse_max_s", "settle_s", "max_dead_time_s"):
            positive(name, getattr(self, name), "s")
        if not 2 <= self.relay_switches <= 100:
            raise ConfigError(f"relay_switches={self.relay_switches!r} must be in 2..100")
        AutotuneMethod(self.method)


@dataclass(frozen=True)
class AutotuneResult:
    """What the experiment identified (:class:`RecordFit`) and how."""

    fit: RecordFit
    method: AutotuneMethod
    duration_s: float
    samples: int

    @property
    def kp(self) -> float:
        """Identified Kp [m/s per rad]."""
        return self.fit.kp

    @property
    def dead_time_s(self) -> float:
        """Identified d [s]."""
        return self.fit.dead_time_s


@dataclass(frozen=True)
class AutotuneEvent:
    """An announcement for the ground stations: a phase entered, or the end.

    ``text`` is the STATUSTEXT (begins with ``Autotune:``); ``phase`` the phase entered;
    ``result`` is set on success (the ground-station side applies it and sends the
    ``done`` text itself, with the gains).
    """

    phase: AutotunePhase
    text: str
    result: AutotuneResult | None = None


class AutotuneSession:
    """One auto-tune at a time (see the module docstring). Sans IO."""

    def __init__(self) -> None:
        #: A scripted start (``RunSpec.autotune_at_s``) at this sim time [s]; None: none.
        self.start_at_s: float | None = None
        self._phase = AutotunePhase.IDLE
        self._events: list[AutotuneEvent] = []
        self._abort = ""
        self._cfg = AutotuneConfig()
        self._report: dict[str, object] | None = None
        self._reset_run()

    def _reset_run(self) -> None:
        self._t: list[float] = []
        self._u: list[float] = []
        self._y: list[float] = []
        self._t0 = math.nan
        self._t_phase = math.nan
        self._t_excite = math.nan
        self._half_s = 0.0
        self._y_ref = math.nan
        self._u0 = 0.0
        self._relay_sign = 0.0
        self._switches = 0

    # ------------------------------------------------------------------ reading
    @property
    def phase(self) -> AutotunePhase:
        """The current phase."""
        return self._phase

    @property
    def active(self) -> bool:
        """True from :meth:`start` until the experiment ends (done, failed or aborted)."""
        return self._phase not in (AutotunePhase.IDLE, AutotunePhase.DONE, AutotunePhase.FAILED)

    @property
    def needs_ground_side(self) -> bool:
        """True while the ground-station side has something to do: a scripted start waits,
        or announcements are pending (a headless ground-station core ticks only then)."""
        return self.start_at_s is not None or bool(self._events)

    def report(self) -> dict[str, object] | None:
        """The last experiment's outcome for the run's statistics (None: none ran):
        ``text`` (the last announcement), ``phase``, and on success the fit (``kp``,
        ``dead_time_s``, ``r_squared``, ``rms_m``, ``trim_rad``, ``duration_s``) plus what the
        ground-station side applied (:meth:`note`)."""
        return None if self._report is None else dict(self._report)

    def note(self, **values: object) -> None:
        """Add ``values`` to :meth:`report` (the applied tuning, its text)."""
        if self._report is not None:
            self._report.update(values)

    def drain(self) -> list[AutotuneEvent]:
        """Return and clear the announcements since the last call."""
        out, self._events = self._events, []
        return out

    def due(self, now_s: float) -> bool:
        """True once, at the first call at or after :attr:`start_at_s` (a scripted start, which
        the ground-station side then makes as if the command had come)."""
        if self.start_at_s is None or now_s < self.start_at_s:
            return False
        self.start_at_s = None
        return True

    # ------------------------------------------------------------------ requests
    def start(self, config: AutotuneConfig) -> str:
        """Start an experiment (the control side begins at its next update); "" or why not."""
        if self.active:
            return "already running"
        self._cfg = config
        self._abort = ""
        self._reset_run()
        self._phase = AutotunePhase.TRIM
        name = "pulse" if config.method is AutotuneMethod.PULSE else "relay"
        self._announce(f"started ({name}, {config.band_m:g} m, "
                       f"{math.degrees(config.plane_rad):.3g} deg, {config.tmax_s:g} s)")
        return ""

    def abort(self, reason: str) -> bool:
        """Ask the running experiment to stop (at the control side's next update, or now if
        it has not begun); False if none runs."""
        if not self.active:
            return False
        if math.isnan(self._t0):
            self._fail(reason)
        else:
            self._abort = reason
        return True

    # ------------------------------------------------------------------ the control side
    def update(self, now_s: float, depth_m: float, intent: Intent,
               failsafes: Mapping[str, str], loop_plane_rad: float,
               manual: Sticks | None = None) -> float | None:
        """One control update: the stern plane to command [rad], or None to let the depth
        loop's ``loop_plane_rad`` stand (trim, or no experiment running).

        ``intent`` is the commander's snapshot of this update (read only); ``failsafes``
        the active latches; ``manual`` the pilot's inputs (None: no pilot). Any reason to
        stop ends the experiment here (and returns None).
        """
        if not self.active:
            return None
        why = self._abort or stop_reason(intent, failsafes, depth_m, manual, now_s)
        if not why and math.isnan(self._t0):
            self._t0 = self._t_phase = now_s
            self._y_ref = float(intent.depth_target_m)  # type: ignore[arg-type]
        if not why:
            why = self._bounds(now_s, depth_m)
        if why:
            self._fail(why)
            return None
        plane = self._excite(now_s, depth_m, loop_plane_rad)
        self._t.append(now_s)
        self._u.append(loop_plane_rad if plane is None else plane)
        self._y.append(depth_m)
        if self._phase is AutotunePhase.FAILED or self._phase is AutotunePhase.DONE:
            return None
        return plane

    def _bounds(self, now_s: float, depth_m: float) -> str:
        cfg = self._cfg
        err = depth_m - self._y_ref
        if abs(err) > cfg.band_m:
            return f"band violation: depth {depth_m:.2f} m, {err:+.2f} m from {self._y_ref:.2f}"
        if now_s - self._t0 > cfg.tmax_s:
            return f"timeout after {now_s - self._t0:.0f} s (ATUN_TMAX_S {cfg.tmax_s:g})"
        return ""

    def _excite(self, now_s: float, depth_m: float, loop_plane: float) -> float | None:
        cfg = self._cfg
        a = cfg.plane_rad
        err = depth_m - self._y_ref
        in_phase = now_s - self._t_phase
        ph = self._phase
        if ph is AutotunePhase.TRIM:
            if in_phase < cfg.trim_s:
                return None
            return self._end_trim(now_s, err, loop_plane)
        if ph is AutotunePhase.PULSE_UP:
            if abs(err) >= 0.5 * cfg.band_m or in_phase >= cfg.pulse_max_s:
                self._half_s = in_phase
                self._enter(AutotunePhase.PULSE_DOWN, now_s,
                            f"pulse {-math.degrees(a):+.3g} deg for {in_phase:.0f} s")
                return self._u0 - a
            return self._u0 + a
        if ph is AutotunePhase.PULSE_DOWN:
            if in_phase >= self._half_s:
                self._enter(AutotunePhase.SETTLE, now_s, f"settle {cfg.settle_s:g} s")
                return self._u0
            return self._u0 - a
        if ph is AutotunePhase.SETTLE:
            if in_phase >= cfg.settle_s:
                self._finish(now_s)
                return None
            return self._u0
        return self._relay(now_s, err)

    def _end_trim(self, now_s: float, err: float, loop_plane: float) -> float | None:
        cfg = self._cfg
        if abs(err) > 0.25 * cfg.band_m:
            self._fail(f"not holding depth: {err:+.2f} m from the target after "
                       f"{cfg.trim_s:g} s (ATUN_BAND_M/4 = {0.25 * cfg.band_m:g} m)")
            return None
        n = max(1, sum(1 for t in self._t if t >= now_s - cfg.trim_s))
        self._u0 = sum(self._u[-n:]) / n if self._u else loop_plane
        self._t_excite = now_s
        a = cfg.plane_rad
        if cfg.method is AutotuneMethod.PULSE:
            self._enter(AutotunePhase.PULSE_UP, now_s,
                        f"trim {math.degrees(self._u0):+.3g} deg; pulse "
                        f"{math.degrees(a):+.3g} deg")
            return self._u0 + a
        self._relay_sign = -1.0 if err > 0.0 else 1.0
        self._enter(AutotunePhase.RELAY, now_s,
                    f"trim {math.degrees(self._u0):+.3g} deg; relay +-{math.degrees(a):.3g} "
                    f"deg, hysteresis {0.1 * cfg.band_m:g} m")
        return self._u0 + self._relay_sign * a

    def _relay(self, now_s: float, err: float) -> float | None:
        cfg = self._cfg
        h = 0.1 * cfg.band_m
        if (self._relay_sign > 0.0 and err > h) or (self._relay_sign < 0.0 and err < -h):
            self._relay_sign = -self._relay_sign
            self._switches += 1
            if self._switches >= cfg.relay_switches:
                self._finish(now_s)
                return None
        return self._u0 + self._relay_sign * cfg.plane_rad

    def _finish(self, now_s: float) -> None:
        cfg = self._cfg
        try:
            fit = fit_ipdt_record(self._t, self._u, self._y, fit_from_s=self._t_excite,
                                  max_dead_time_s=cfg.max_dead_time_s)
        except ConfigError as exc:
            self._fail(f"fit: {exc}")
            return
        why = ""
        if not (math.isfinite(fit.kp) and fit.kp != 0.0):
            why = f"no gain identified (Kp {fit.kp!r})"
        elif fit.at_bound:
            why = f"dead time beyond {cfg.max_dead_time_s:g} s"
        elif fit.r_squared < MIN_R_SQUARED:
            why = f"not an IPDT: R2 {fit.r_squared:.3f} < {MIN_R_SQUARED}"
        if why:
            self._fail(why)
            return
        result = AutotuneResult(fit=fit, method=cfg.method, duration_s=now_s - self._t0,
                                samples=len(self._t))
        self._phase = AutotunePhase.DONE
        self._report = {"phase": "done", "method": cfg.method.name.lower(), "kp": fit.kp,
                        "dead_time_s": fit.dead_time_s, "r_squared": fit.r_squared,
                        "rms_m": fit.rms_m, "trim_rad": fit.trim_rad,
                        "duration_s": result.duration_s, "samples": result.samples}
        self._events.append(AutotuneEvent(
            AutotunePhase.DONE, f"Autotune: fit Kp={fit.kp:.4g} d={fit.dead_time_s:.3g} "
            f"R2={fit.r_squared:.4f}", result))

    # ------------------------------------------------------------------ internals
    def _enter(self, phase: AutotunePhase, now_s: float, text: str) -> None:
        self._phase = phase
        self._t_phase = now_s
        self._announce(text)

    def _announce(self, text: str) -> None:
        self._events.append(AutotuneEvent(self._phase, f"Autotune: {text}"))

    def _fail(self, reason: str) -> None:
        self._phase = AutotunePhase.FAILED
        self._abort = ""
        text = f"Autotune: failed: {reason}"
        self._report = {"phase": "failed", "method": self._cfg.method.name.lower(), "text": text}
        self._events.append(AutotuneEvent(AutotunePhase.FAILED, text))

