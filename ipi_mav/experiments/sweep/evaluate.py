"""One point's result row: run it, judge its stability, add the model's prediction.

For every point the row gets the step metrics the chosen model (``model`` axis) predicts
with the point's link delay (:func:`predict_for_point`: the model's plant simulated under
the same I + PI, :func:`ipi_mav.control.predict.predict_plant_point`), the delay
margins of every delayed loop from the chosen model (``model`` axis, :mod:`.loops`,
:mod:`sim.loop_models`: ``critical_link_delay_s``, ``delay_margin_s``, ``pred_stable``
and each model's boundary), the measured response's stability verdict
(:func:`ipi_mav.control.predict.classify_stability`, rule in that module) and which
loop went unstable first (:func:`.loops.watched_columns`). A failed
point is a row with ``status = "failed"`` and its ``error``, never dropped.
"""

from __future__ import annotations

import math
import os
import time
import traceback
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ipi_mav.errors import ConfigError, IpiMavError
from ipi_mav.experiments.sweep.executors import Measurement, PointExecutor, run_point
from ipi_mav.experiments.sweep.loops import predicted_loop_columns, watched_columns
from ipi_mav.experiments.sweep.point import SweepPoint
from ipi_mav.experiments.sweep.results import MEASURED, finite_or_none

if TYPE_CHECKING:
    from ipi_mav.control.predict import Prediction

__all__ = ["evaluate_point", "predict_for_point"]


def evaluate_point(point: SweepPoint, out_dir: str | os.PathLike[str],
                   executor: PointExecutor | None = None) -> dict[str, Any]:
    """Run one point and return its result row (never raises for a failed run).

    The row has the point's parameters, ``status`` (``ok`` / ``failed``), ``error``,
    the measured metrics, the total ``dead_time_s``, the stability verdict and the
    prediction (:func:`ipi_mav.control.predict.predict_point`). The prediction is made even
    when the run fails (it needs no run); for a real-time point it uses the
    measured transport delay when there is one.
    """
    run = executor if executor is not None else run_point
    p = point.resolved()
    key = p.key()
    row: dict[str, Any] = {"key": key, **p.params(), "status": "failed", "error": ""}
    t0 = time.monotonic()
    meas = _attempt(run, p, Path(out_dir) / "points" / key, row)
    row["wall_time_s"] = time.monotonic() - t0
    assert p.model_dead_time_s is not None
    # The loop's dead time beyond the plant's own d. Lockstep: the link's hold, whole
    # exchange periods (the link reports k). Real time: the simulator's measured transport
    # dead time (sim s from the sensor sample a command answers to the step it is applied
    # in), which includes the link's hold as the sim experienced it (a sim slower than
    # wall x speedup turns the same wall-clock hold into less sim time); the nominal link
    # delay when there is no measurement.
    link_applied: float | None = p.link_delay_applied_s() if p.lockstep else None
    transport = 0.0 if p.lockstep else p.link_delay_s
    if meas is not None:
        metrics = dict(meas.metrics)
        for name in MEASURED:
            row[name] = finite_or_none(metrics.get(name))
        if p.lockstep:
            link_applied = finite_or_none(metrics.get("link_delay_applied_s")) or link_applied
        else:
            measured_t = finite_or_none(metrics.get("transport_delay_s"))
            if measured_t is not None:
                transport = measured_t
        row["run_dir"] = meas.run_dir
        row.update(_stability_columns(p, meas))
        row.update(watched_columns(p, meas.time_s, meas.depth_m - meas.setpoint_m,
                                   row.get("stable"), meas.channels))
    row["link_delay_applied_s"] = link_applied
    row["transport_delay_s"] = None if p.lockstep else transport
    dead = p.model_dead_time_s + (link_applied or 0.0) + transport
    row["dead_time_s"] = dead
    row.update(_prediction_columns(p, (link_applied or 0.0) + transport, _autotuned(p, row)))
    try:
        row.update(predicted_loop_columns(p, (link_applied or 0.0) + transport))
    except IpiMavError as exc:
        row["pred_error"] = f"loop models: {exc}"
    return row


def _attempt(run: PointExecutor, p: SweepPoint, work: Path, row: dict[str, Any]
             ) -> Measurement | None:
    """Run the executor; on success ``row["status"] = "ok"``, on failure ``row["error"]``."""
    try:
        work.mkdir(parents=True, exist_ok=True)
        meas = run(p, work)
    except (IpiMavError, OSError, ValueError, RuntimeError) as exc:
        row["error"] = f"{type(exc).__name__}: {exc}".replace("\n", " ")[:500]
        return None
    except Exception as exc:  # an executor bug: still a recorded row, with the trace's tail
        tb = traceback.format_exception_only(type(exc), exc)[-1].strip()
        row["error"] = f"unexpected {tb}"[:500]
        return None
    row["status"] = "ok"
    return meas


def _stability_columns(p: SweepPoint, meas: Measurement) -> dict[str, Any]:
    """The stability verdict of a measured response (a failed row if the rule refuses it)."""
    from ipi_mav.control.predict import classify_stability

    assert p.step_m is not None
    if meas.aborted:
        return {"stable": False, "stability_reason": "aborted", "envelope_ratio": None}
    try:
        v = classify_stability(meas.time_s, meas.depth_m, meas.setpoint_m,
                               step_time_s=p.step_time_s, step=p.step_m)
    except ConfigError as exc:
        return {"status": "failed", "error": f"stability rule: {exc}", "stable": None}
    return {"stable": v.stable, "stability_reason": v.reason,
            "envelope_ratio": finite_or_none(v.envelope_ratio)}


def _autotuned(p: SweepPoint, row: dict[str, Any]) -> tuple[float, float] | None:
    """``(Kp [m/s/rad], d [s])`` an ``autotune = "on"`` row identified and tuned its
    controller on (issue 18, docs/autotune.md "Sweep"), else None."""
    kp, d = row.get("autotune_kp"), row.get("autotune_dead_time_s")
    if p.autotune != "on" or kp is None or d is None:
        return None
    return float(kp), float(d)


def _prediction_columns(p: SweepPoint, extra_delay_s: float,
                        tuned_on: tuple[float, float] | None = None) -> dict[str, Any]:
    """The predicted columns of a row: the point's chosen depth model (``model`` axis,
    :func:`sim.loop_models.vehicle_depth_plant`) under the point's I + PI with
    ``extra_delay_s`` of link (and transport) delay (:func:`predict_for_point`); an
    auto-tuned row's I + PI is tuned on what it identified (``tuned_on``)."""
    try:
        pred = predict_for_point(p, extra_delay_s, tuned_on=tuned_on)
    except IpiMavError as exc:
        return {"pred_error": str(exc)}
    num = finite_or_none
    return {
        "pred_rise_s": num(pred.rise_s), "pred_settling_s": num(pred.settling_s),
        "pred_overshoot_pct": num(pred.overshoot_pct), "pred_iae": num(pred.iae),
        "pred_stable": pred.stable, "pred_sim_stable": pred.sim_stable,
        "pred_envelope_ratio": num(pred.envelope_ratio),
        "pred_peak_stern_deg": num(math.degrees(pred.peak_u_rad)),
        "critical_dead_time_s": pred.critical_dead_time_s,
        "critical_link_delay_s": pred.critical_link_delay_s,
        "delay_margin_s": pred.delay_margin_s, "sampling_delay_s": pred.sampling_delay_s,
    }


def predict_for_point(p: SweepPoint, extra_delay_s: float,
                      tuned_on: tuple[float, float] | None = None) -> Prediction:
    """What the point's chosen model predicts with ``extra_delay_s`` beyond the plant's own
    dead time: the controller tuned on ``model_kp``, ``model_dead_time_s`` (or on
    ``tuned_on = (Kp, d)``: an auto-tuned point's identified model, link included), the plant
    ``tangent`` / ``ipdt-lsq`` (``Kp e^{-ds}/s`` as identified at the speed), ``ipdt-lag``
    (integrator + lag + dead time) or ``linear`` (the linearised heave-pitch loop with the
    actuator lag); for the ``ipdt`` vehicle the plant itself behind the actuator lag.

    Raises
    ------
    IpiMavError
        A bad point or a model that cannot be built.
    """
    from ipi_mav.autopilot.core import DepthLoopConfig
    from ipi_mav.control.predict import predict_plant_point
    from sim.loop_models import vehicle_depth_plant

    p = p.resolved()
    assert p.model_kp is not None and p.model_dead_time_s is not None and p.model is not None
    assert p.step_m is not None and p.duration_s is not None
    kp, d = (p.model_kp, p.model_dead_time_s) if tuned_on is None else tuned_on
    loop = DepthLoopConfig(kp_m_s_per_rad=kp, dead_time_s=d,
                           zeta=p.zeta, wn_rad_s=p.wn_rad_s, k=p.k, rate_hz=p.rate_hz)
    plant = vehicle_depth_plant(vehicle=p.vehicle, model=p.model, speed_m_s=p.speed_m_s,
                                ipdt_kp=p.model_kp, ipdt_dead_time_s=p.model_dead_time_s)
    return predict_plant_point(plant, loop.tuning(), extra_delay_s=extra_delay_s,
                               step=p.step_m, duration_s=p.duration_s - p.step_time_s,
                               rate_hz=p.rate_hz, u_limit=loop.stern_limit_rad)
