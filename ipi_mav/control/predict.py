"""Theory beside measurement: what the identified IPDT model predicts for a sweep point.

For a point of a latency sweep (:mod:`ipi_mav.experiments.sweep`) the controller is tuned on
an identified IPDT model ``Kp e^{-d s}/s`` (paper eq. (1)) with Kadam's rule
(eqs. (10)-(12)), while the loop it actually runs in has a **total dead time**

.. math:: d_{tot} = d_{plant} + d_{link} \\; (+ d_{transport})

* ``d_plant``: the plant's own dead time: the ``ipdt`` vehicle's ``d`` exactly,
  or, for the NPS AUV II, the dead time of its identified IPDT model (the pitch
  dynamics seen as a delay, ``ipi-mav identify``);
* ``d_link``: the delay the link emulator adds to the loop (both directions
  together). In lockstep it is a whole number of sim steps, ``k h`` with
  ``k = round(link_delay_s / h)`` and ``h`` the sim's exchange period
  (0.01 s at the default 100 Hz), so the realised delay is ``k h``;
* ``d_transport``: in real time only, the measured transport round trip
  (sensor out to actuator in, wall seconds) times the speed-up. In lockstep
  it is zero by construction: the command answering the sensor sample of
  ``t_n`` is applied over the step that starts at ``t_n``.

**Sampling.** The controller runs at ``rate_hz`` (default 10 Hz) and its
output is held between updates. The step-response prediction simulates that
exactly (:func:`ipi_mav.control.loopsim.simulate_ipdt_loop` with ``dt_s = 1/rate_hz``
and the same I + PI, with the same stern-plane limit and anti-windup as the
autopilot). The stability margins are the continuous-time closed forms of
:mod:`ipi_mav.control.analysis`, so the hold is accounted for there by its usual
first-order equivalent, a delay of half a control period
(``sampling_delay_s = 0.5 / rate_hz``)::

    delay_margin_s = critical_dead_time_s - (dead_time_s + sampling_delay_s)
    stable         = delay_margin_s > 0

(``critical_dead_time_s`` = ``PM0 / w_gc`` depends on ``Kp``, ``Kc``, ``Ti``
only.) The predicted *link* delay at which the loop goes unstable is therefore
``critical_dead_time_s - d_plant - sampling_delay_s`` (10.02 s for the paper's
benchmark ``Kp = 0.0506, d = 6`` with ``zeta = 0.7, k = 1`` at 10 Hz).

**Stability of a response** (measured or simulated), :func:`classify_stability`:
with ``e = y - r`` after the step of size ``A`` at ``t_step`` and the record to
``t_end`` split into thirds by time, let ``E_mid`` and ``E_last`` be the largest
``|e|`` in the middle and the last third and ``rho = E_last / E_mid`` (the
*envelope ratio*). The response is

* **unstable** (``diverged``) if ``|e|`` ever exceeds ``bound_factor |A|``
  (default 10), or the run was aborted by the vehicle leaving its valid range;
* **stable** (``settled``) if ``E_last <= band |A|`` (default band 2 %, the
  settling band of :mod:`ipi_mav.control.metrics`);
* else **stable** (``decaying``) if ``rho < ratio_threshold`` (default 0.9),
  and **unstable** (``growing`` if ``rho > 1``, ``sustained`` otherwise): an
  oscillation that does not decay by at least 10 % between the thirds is a
  growing one held back by the stern-plane limit (a limit cycle) or a marginal
  one. For the benchmark over 900 s the 0.9 threshold moves the boundary by
  about 1 % of the critical dead time towards "unstable" (loopsim: rho = 0.61
  at d = 15.5 s, 0.99 at 16.0 s, 1.55 at 16.5 s; d_crit = 16.07 s).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from ipi_mav.control.analysis import loop_margins
from ipi_mav.control.ipdt import IpdtModel
from ipi_mav.control.ipi import IpiConfig, IpiController
from ipi_mav.control.loopsim import LoopResult, simulate_ipdt_loop
from ipi_mav.control.metrics import step_metrics
from ipi_mav.control.plant_loopsim import PlantLoopRun, simulate_plant_loop
from ipi_mav.control.sampled_loop import LinearPlant, ipi_feedback, sampled_loop_margin
from ipi_mav.control.tuning import IpiTuning
from ipi_mav.errors import ConfigError, SimulationError
from ipi_mav.validate import finite, nonnegative, positive

__all__ = ["Prediction", "StabilityVerdict", "classify_stability", "predict_plant_point",
           "predict_point"]

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class StabilityVerdict:
    """The stability rule's verdict on one response (rule: module docstring).

    Attributes
    ----------
    stable : bool
        The verdict.
    reason : str
        ``settled``, ``decaying``, ``sustained``, ``growing``, ``diverged`` or ``aborted``.
    envelope_ratio : float
        ``E_last / E_mid`` (NaN when ``E_mid`` is 0 or the record is too short).
    mid_envelope, last_envelope : float
        Largest ``|y - r|`` in the middle and the last third after the step, output units.
    """

    stable: bool
    reason: str
    envelope_ratio: float
    mid_envelope: float
    last_envelope: float


def classify_stability(
    time_s: npt.ArrayLike,
    y: npt.ArrayLike,
    setpoint: npt.ArrayLike,
    *,
    step_time_s: float,
    step: float,
    band: float = 0.02,
    ratio_threshold: float = 0.9,
    bound_factor: float = 10.0,
) -> StabilityVerdict:
    """Classify a step response as stable or not by the envelope rule of the module docstring.

    Parameters
    ----------
    time_s, y, setpoint : array_like
        Sample times (s, increasing), output and setpoint (output units, e.g. depth m).
    step_time_s : float
        Time of the step, s.
    step : float
        Step size ``A`` (output units), non-zero.
    band : float
        Settled band as a fraction of ``|A|``, in (0, 1).
    ratio_threshold : float
        ``rho`` below which a non-settled response counts as decaying, in (0, 1].
    bound_factor : float
        ``|e| > bound_factor |A|`` anywhere after the step means diverged (> 1).

    Returns
    -------
    StabilityVerdict

    Raises
    ------
    ConfigError
        Mismatched arrays, fewer than 6 samples after the step, bad parameters.
    """
    t, yy, rr = _records(time_s, y, setpoint)
    a = _nonzero_step(step)
    _check_rule(band, ratio_threshold, bound_factor)
    tk, e = _error_after_step(t, yy, rr, finite("step_time_s", step_time_s))
    if not np.all(np.isfinite(e)):
        return StabilityVerdict(False, "diverged", math.nan, math.nan, math.nan)
    ae = np.abs(e)
    e_mid, e_last = _envelopes(tk, ae)
    ratio = e_last / e_mid if e_mid > 0.0 else math.nan
    if float(np.max(ae)) > bound_factor * abs(a):
        return StabilityVerdict(False, "diverged", ratio, e_mid, e_last)
    if e_last <= band * abs(a):
        return StabilityVerdict(True, "settled", ratio, e_mid, e_last)
    if ratio < ratio_threshold:
        return StabilityVerdict(True, "decaying", ratio, e_mid, e_last)
    return StabilityVerdict(False, "growing" if ratio > 1.0 else "sustained", ratio, e_mid,
                            e_last)


def _records(time_s: npt.ArrayLike, y: npt.ArrayLike,
             setpoint: npt.ArrayLike) -> tuple[FloatArray, FloatArray, FloatArray]:
    """The three records as float arrays, 1-D and of one length."""
    t = np.asarray(time_s, dtype=np.float64)
    yy = np.asarray(y, dtype=np.float64)
    rr = np.asarray(setpoint, dtype=np.float64)
    if not (t.ndim == yy.ndim == rr.ndim == 1 and t.size == yy.size == rr.size):
        raise ConfigError(
            f"time_s, y and setpoint must be 1-D of one length, got {t.shape}, {yy.shape}, "
            f"{rr.shape}"
        )
    return t, yy, rr


def _error_after_step(t: FloatArray, yy: FloatArray, rr: FloatArray,
                      t_step: float) -> tuple[FloatArray, FloatArray]:
    """The times and errors ``y - r`` from the step on (at least 6 samples)."""
    keep = t >= t_step
    if np.count_nonzero(keep) < 6:
        raise ConfigError(
            f"need at least 6 samples after step_time_s={t_step!r}, got {np.count_nonzero(keep)}"
        )
    return t[keep], yy[keep] - rr[keep]


def _nonzero_step(step: float) -> float:
    a = finite("step", step)
    if a == 0.0:
        raise ConfigError("step must be non-zero (the size of the setpoint step)")
    return a


def _check_rule(band: float, ratio_threshold: float, bound_factor: float) -> None:
    """Check the stability rule's parameters (ranges in :func:`classify_stability`)."""
    if not 0.0 < band < 1.0:
        raise ConfigError(f"band={band!r} is out of range: use (0, 1)")
    if not 0.0 < ratio_threshold <= 1.0:
        raise ConfigError(f"ratio_threshold={ratio_threshold!r} is out of range: use (0, 1]")
    if not bound_factor > 1.0:
        raise ConfigError(f"bound_factor={bound_factor!r} is out of range: use > 1")


def _envelopes(tk: FloatArray, ae: FloatArray) -> tuple[float, float]:
    """``E_mid`` and ``E_last``: the largest ``|e|`` in the middle and last third after the step."""
    t0, t1 = float(tk[0]), float(tk[-1])
    third = (t1 - t0) / 3.0
    mid = (tk >= t0 + third) & (tk < t0 + 2.0 * third)
    last = tk >= t0 + 2.0 * third
    if not (np.any(mid) and np.any(last)):
        raise ConfigError("the record after the step is too short to split into thirds")
    return float(np.max(ae[mid])), float(np.max(ae[last]))


@dataclass(frozen=True)
class Prediction:
    """What the identified IPDT model predicts for one point (definitions: module docstring).

    Attributes
    ----------
    dead_time_s : float
        Total dead time of the loop simulated, ``d_plant + d_link (+ d_transport)``, s.
    sampling_delay_s : float
        Half a control period, the hold's equivalent delay used in the margins, s.
    critical_dead_time_s : float
        Total (continuous-time) dead time at which the loop loses stability, s.
    delay_margin_s : float
        ``critical_dead_time_s - dead_time_s - sampling_delay_s``, s (< 0: unstable).
    critical_link_delay_s : float
        ``critical_dead_time_s - d_plant - sampling_delay_s``: the link delay the
        theory puts at the stability boundary, s.
    stable : bool
        ``delay_margin_s > 0`` (linear theory).
    sim_stable : bool
        The stability rule applied to the simulated response (saturation included).
    sim_reason : str
        The rule's reason for ``sim_stable``.
    envelope_ratio : float
        ``E_last / E_mid`` of the simulated response.
    rise_s, settling_s, overshoot_pct, iae : float
        Step metrics of the simulated response (:mod:`ipi_mav.control.metrics`; NaN if
        undefined), s, s, %, output·s.
    peak_u_rad : float
        Largest ``|u|`` of the simulated response (stern plane), rad.
    """

    dead_time_s: float
    sampling_delay_s: float
    critical_dead_time_s: float
    delay_margin_s: float
    critical_link_delay_s: float
    stable: bool
    sim_stable: bool
    sim_reason: str
    envelope_ratio: float
    rise_s: float
    settling_s: float
    overshoot_pct: float
    iae: float
    peak_u_rad: float

    def as_dict(self) -> dict[str, Any]:
        """Field name -> value."""
        return dict(asdict(self))


def predict_point(
    model: IpdtModel,
    tuning: IpiTuning,
    *,
    dead_time_s: float,
    step: float,
    duration_s: float,
    rate_hz: float = 10.0,
    u_limit: float | None = math.radians(20.0),
) -> Prediction:
    """Predict a step response and the stability of the I + PI loop with the total dead time.

    Parameters
    ----------
    model : IpdtModel
        The identified model the controller was tuned on; ``model.dead_time_s`` is
        ``d_plant`` (only used for ``critical_link_delay_s``).
    tuning : IpiTuning
        The controller's Kadam tuning (eq. (10)).
    dead_time_s : float
        Total dead time of the real loop (plant + link (+ transport)), s, >= 0.
    step : float
        Setpoint step, output units (m), non-zero; the response starts at rest at 0.
    duration_s : float
        Length of the simulated record after the step, s (> 0): use the measured
        run's so that IAE and the stability rule see the same window.
    rate_hz : float
        Controller rate, Hz (> 0): the simulation's sample period is ``1/rate_hz``.
    u_limit : float or None
        Symmetric actuator limit (rad; default the NPS AUV II's 20°), with the
        controller's anti-windup as in the autopilot; None: unlimited (linear).

    Returns
    -------
    Prediction
    """
    d_tot = nonnegative("dead_time_s", dead_time_s, "s")
    a = _nonzero_step(step)
    dur = positive("duration_s", duration_s)
    dt = 1.0 / positive("rate_hz", rate_hz)
    half = 0.5 * dt
    d_crit = loop_margins(model, kc=tuning.kc, ti_s=tuning.ti_s).critical_dead_time_s
    dm = d_crit - d_tot - half
    ctrl = IpiController(IpiConfig.from_tuning(tuning, u_limit=u_limit))
    try:
        res: LoopResult | None = simulate_ipdt_loop(model, ctrl, t_end_s=dur, dt_s=dt,
                                                    setpoint=a, real_dead_time_s=d_tot)
    except SimulationError:
        res = None  # diverged
    return _prediction(res, a, d_tot=d_tot, half=half, d_crit=d_crit, dm=dm,
                       d_plant=model.dead_time_s)


def predict_plant_point(plant: LinearPlant, tuning: IpiTuning, *, extra_delay_s: float,
                        step: float, duration_s: float, rate_hz: float = 10.0,
                        u_limit: float | None = math.radians(20.0)) -> Prediction:
    """:func:`predict_point` on any linear plant (a sweep's chosen model, ``sim.loop_models``):
    the same I + PI simulated on ``plant`` behind the hold with ``extra_delay_s`` (the link's)
    beyond the plant's own dead time (:func:`ipi_mav.control.plant_loopsim.simulate_plant_loop`),
    the margins exact (:func:`ipi_mav.control.sampled_loop.sampled_loop_margin`, hold and
    plant lags included). ``critical_dead_time_s`` is ``d_plant + critical_link_delay_s +
    sampling_delay_s``, so the module's relations between the fields still hold."""
    extra = nonnegative("extra_delay_s", extra_delay_s, "s")
    a = _nonzero_step(step)
    dur = positive("duration_s", duration_s)
    dt = 1.0 / positive("rate_hz", rate_hz)
    crit = sampled_loop_margin(plant, ipi_feedback(tuning.kc, tuning.ti_s, dt),
                               dt).delay_margin_s
    ctrl = IpiController(IpiConfig.from_tuning(tuning, u_limit=u_limit))
    res: PlantLoopRun | None
    try:
        res = simulate_plant_loop(plant, ctrl, t_end_s=dur, dt_s=dt, setpoint=a,
                                  extra_delay_s=extra)
    except SimulationError:
        res = None
    d_plant, half = plant.dead_time_s, 0.5 * dt
    return _prediction(res, a, d_tot=d_plant + extra, half=half, d_crit=d_plant + crit + half,
                       dm=crit - extra, d_plant=d_plant)


def _prediction(res: LoopResult | PlantLoopRun | None, a: float, *, d_tot: float, half: float,
                d_crit: float, dm: float, d_plant: float) -> Prediction:
    """Theory and simulation together; ``res`` None: the simulated loop diverged."""
    nan = math.nan
    if res is None:
        return Prediction(d_tot, half, d_crit, dm, d_crit - d_plant - half, dm > 0.0,
                          False, "diverged", nan, nan, nan, nan, nan, nan)
    verdict = classify_stability(res.time_s, res.y, res.setpoint, step_time_s=0.0, step=a)
    if np.all(np.isfinite(res.y)):
        m = step_metrics(res.time_s, res.y, setpoint=a, initial_value=0.0)
        rise, settling, overshoot, iae = m.rise_time_s, m.settling_time_s, m.overshoot_pct, m.iae
    else:  # pragma: no cover - simulate_ipdt_loop raises first
        rise = settling = overshoot = iae = nan
    return Prediction(
        dead_time_s=d_tot,
        sampling_delay_s=half,
        critical_dead_time_s=d_crit,
        delay_margin_s=dm,
        critical_link_delay_s=d_crit - d_plant - half,
        stable=dm > 0.0,
        sim_stable=verdict.stable,
        sim_reason=verdict.reason,
        envelope_ratio=verdict.envelope_ratio,
        rise_s=rise,
        settling_s=settling,
        overshoot_pct=overshoot,
        iae=iae,
        peak_u_rad=float(np.max(np.abs(res.u))),
    )
