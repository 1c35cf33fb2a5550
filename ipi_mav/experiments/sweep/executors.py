"""Point executors: run one sweep point and measure it (:class:`Measurement`).

:func:`run_point_sitl` is one ``ipi-mav run``: simulator and autopilot (and the
link emulator when the point has link impairments) as OS processes on their own
free loopback ports. The default, :func:`run_point`, flies a lockstep point
in-process instead (:mod:`ipi_mav.experiments.inprocess`: the same cores, MAVLink
bytes, byte-identical results, one CPU per point) and a real-time point as
:func:`run_point_sitl` does. Any picklable callable ``(point, work_dir) ->
Measurement`` is an executor (tests inject their own).
"""

from __future__ import annotations

import contextlib
import math
import os
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from ipi_mav.errors import ConfigError
from ipi_mav.experiments.sweep.point import AUTOTUNE_AT_S, SweepPoint
from ipi_mav.experiments.sweep.results import finite_or_none

__all__ = ["Measurement", "PointExecutor", "init_worker", "link_argv", "link_spec",
           "run_point", "run_point_sitl"]


@dataclass(frozen=True, eq=False)
class Measurement:
    """What a point executor measured.

    Attributes
    ----------
    metrics : Mapping[str, float or None]
        ``rise_s``, ``settling_s``, ``overshoot_pct``, ``iae`` (m·s) of the step,
        and optionally ``peak_stern_deg``, ``latency_median_s``, ``latency_p99_s``
        (transport round trip, wall s), ``realtime_factor``, ``transport_delay_s``
        (the round trip in sim seconds, real time), ``link_delay_applied_s``.
    time_s, depth_m, setpoint_m : NDArray
        The response (sim s, m, m) for the stability rule.
    aborted : bool
        The run ended early because the vehicle left its valid range (unstable).
    run_dir : str
        Where the run's artefacts are ("" if none).
    channels : Mapping[str, NDArray]
        The other loops' records on ``time_s``, for
        :func:`ipi_mav.experiments.sweep.loops.watched_columns`: ``stern_rad``,
        ``rudder_rad`` (commands), ``heading_error_rad`` (wrapped), ``surge_error_m_s``.
    """

    metrics: Mapping[str, Any]
    time_s: npt.NDArray[np.float64]
    depth_m: npt.NDArray[np.float64]
    setpoint_m: npt.NDArray[np.float64]
    aborted: bool = False
    run_dir: str = ""
    channels: Mapping[str, npt.NDArray[np.float64]] = field(default_factory=dict)


#: ``executor(point, work_dir) -> Measurement``; picklable for the pool and Dask.
PointExecutor = Callable[[SweepPoint, Path], Measurement]


def link_spec(p: SweepPoint) -> Any:
    """The :class:`ipi_mav.experiments.runner.LinkSpec` of point ``p`` (None when it has no link).

    The link delay is split evenly over the two directions (``up``: autopilot ->
    sim, actuator commands; ``down``: sim -> autopilot, sensor messages), the
    jitter as ``link_jitter_s / sqrt(2)`` per direction (so the round trip's
    standard deviation is ``link_jitter_s``), the loss applies to each direction;
    the link's seed is the point's. The runner turns these sim-time figures into
    the link's options: lockstep ``--mode lockstep --step-s h`` (``h =
    1/sim_rate_hz``; the hold is ``round(link_delay_s / h)`` exchange periods),
    real time every delay divided by the speed-up (sim seconds to wall seconds).
    """
    from ipi_mav.experiments.runner import LinkSpec

    if not p.has_link():
        return None
    return LinkSpec(delay_s=0.5 * p.link_delay_s, jitter_s=p.link_jitter_s / math.sqrt(2.0),
                    loss=p.link_loss, seed=p.seed)


def link_argv(p: SweepPoint, *, forward_port: int, ready_path: Path, stats_path: Path
              ) -> list[str]:
    """Command line of the link emulator (``ipi-mav link``) for point ``p``
    (:func:`link_spec` through :func:`ipi_mav.experiments.runner.link_argv`)."""
    from ipi_mav.experiments import runner

    spec = _run_spec(p)
    if spec.link is None:
        raise ConfigError("link_argv: the point has no link impairment")
    return runner.link_argv(spec, forward_port=forward_port, ready_path=ready_path,
                            stats_path=stats_path)


def _run_spec(p: SweepPoint, *, cpu: int | str = "none") -> Any:
    from ipi_mav.autopilot.core import DepthLoopConfig
    from ipi_mav.autopilot.schedule import parse_depth_steps
    from ipi_mav.experiments import runner

    assert p.step_m is not None and p.duration_s is not None and p.model_kp is not None
    assert p.model_dead_time_s is not None
    d0, d1 = p.initial_depth_m, p.initial_depth_m + p.step_m
    schedule = parse_depth_steps(f"0:{d0!r},{p.step_time_s!r}:{d1!r}")
    loop = DepthLoopConfig(kp_m_s_per_rad=p.model_kp, dead_time_s=p.model_dead_time_s,
                           zeta=p.zeta, wn_rad_s=p.wn_rad_s, k=p.k, rate_hz=p.rate_hz,
                           gain_schedule={"off": 0, "on": 1, "commanded": 2}[
                               p.gain_schedule or "off"])
    return runner.RunSpec(schedule=schedule, duration_s=p.duration_s, vehicle=p.vehicle,
                          lockstep=p.lockstep, speedup=p.speedup or 1.0, seed=p.seed,
                          depth_loop=loop, surge_speed_m_s=p.speed_m_s or 0.8,
                          initial_depth_m=p.initial_depth_m, sim_rate_hz=p.sim_rate_hz,
                          link=link_spec(p), cpu=cpu, heading_loop=p.heading_loop == "on",
                          autotune_at_s=AUTOTUNE_AT_S if p.autotune == "on" else None)


#: The CPU this sweep worker process pins its points to (set by the pool's initializer).
_WORKER_CPU: int | None = None


def init_worker(counter: Any, cpus: Sequence[int]) -> None:
    """Pool initializer: worker i (in start order) pins its points to ``cpus[i % len]``."""
    global _WORKER_CPU
    with counter.get_lock():
        index = int(counter.value)
        counter.value += 1
    _WORKER_CPU = cpus[index % len(cpus)] if cpus else None


def run_point_sitl(point: SweepPoint, work_dir: Path, *, plot: bool = False) -> Measurement:
    """The real executor: one ``ipi-mav run`` of the point
    (:func:`ipi_mav.experiments.runner.run_sitl`).

    Schedule: hold ``initial_depth_m`` from t = 0, step to ``initial_depth_m +
    step_m`` at ``step_time_s``. When the point has a link impairment the link
    emulator (``ipi-mav link``, :func:`link_spec`) is a third process between
    autopilot and simulator; the runner starts the simulator on a port of the
    kernel's choice, the link forwarding to the port the simulator reports, and
    the autopilot pointed at the port the link reports (no port is picked
    beforehand, so parallel points cannot race for one). The link's statistics
    are in the run's ``summary.json`` under ``link``. Metrics are the run's
    ``summary.json`` (ground-truth depth); the latency is the simulator's
    measured round trip (sensor out -> echoed actuator in, wall s).

    In a local pool of several workers a lockstep point runs on its worker's CPU
    (see :func:`ipi_mav.experiments.sweep.run_sweep`); in-process (``workers=1``), on Dask
    and in real time it is not pinned.
    ``plot``: also write ``run.png`` (off by default: a sweep point's figure is for
    humans, and matplotlib costs a large share of a short point's wall time).
    """
    from ipi_mav.experiments import runner

    p = point.resolved()
    assert p.duration_s is not None
    # real-time points are never pinned: their simulator and link busy-wait to the wall clock
    pin = _WORKER_CPU if _WORKER_CPU is not None and p.lockstep else None
    spec = _run_spec(p, cpu="none" if pin is None else pin)
    work_dir.mkdir(parents=True, exist_ok=True)
    result = runner.run_sitl(spec, work_dir, plot=plot, title=_title(p))
    return _measurement(p, result, work_dir)


def run_point(point: SweepPoint, work_dir: Path, *, plot: bool = False) -> Measurement:
    """The default executor: a lockstep point in this process, a real-time point as programs.

    A lockstep point is flown by :func:`ipi_mav.experiments.inprocess.run_inprocess`: the sim, link
    and autopilot cores of :func:`run_point_sitl`'s three programs, MAVLink bytes between
    them, no sockets. Its ``run.csv``, ``run.tlog``, ``truth.csv`` and metrics are byte
    for byte those of :func:`run_point_sitl` (a lockstep run depends on the message
    sequence alone), while it keeps one CPU busy instead of about one and a half, so
    workers scale with the cores. What it lacks is the wall-clock transport figures
    (``latency_median_s``, ``latency_p99_s``: no UDP round trip to measure), which do
    not enter a lockstep result. A real-time point needs the wall clock and the
    transport: :func:`run_point_sitl`.
    """
    p = point.resolved()
    if not p.lockstep:
        return run_point_sitl(p, work_dir, plot=plot)
    from ipi_mav.experiments.inprocess import run_inprocess

    if _WORKER_CPU is not None and hasattr(os, "sched_setaffinity"):
        with contextlib.suppress(OSError):
            os.sched_setaffinity(0, {_WORKER_CPU})  # this worker flies the point itself
    work_dir.mkdir(parents=True, exist_ok=True)
    result = run_inprocess(_run_spec(p), work_dir, plot=plot, title=_title(p))
    return _measurement(p, result, work_dir)


def _title(p: SweepPoint) -> str:
    return f"sweep point {p.key()}: link {p.link_delay_s:g} s, {p.mode}"


def _measurement(p: SweepPoint, result: Any, work_dir: Path) -> Measurement:
    """The sweep's figures of one finished run (:class:`ipi_mav.experiments.runner.RunResult`)."""
    from ipi_mav.autopilot.runlog import RunLog

    assert p.duration_s is not None
    s = result.summary
    log = RunLog.from_csv(result.csv_path)
    has_truth = np.isfinite(log.true_depth_m)
    depth = np.where(has_truth, log.true_depth_m, log.depth_m)
    metrics: dict[str, Any] = {
        "rise_s": s.get("rise_s"), "settling_s": s.get("settling_s"),
        "overshoot_pct": s.get("overshoot_pct"), "iae": s.get("iae_m_s"),
        "peak_stern_deg": s.get("peak_stern_deg"), "realtime_factor": s.get("realtime_factor"),
    }
    metrics.update(_autotune_metrics(p, s))
    lat = s.get("link_latency_us")
    if isinstance(lat, dict):
        med, p99 = finite_or_none(lat.get("median")), finite_or_none(lat.get("p99"))
        metrics["latency_median_s"] = None if med is None else med * 1e-6
        metrics["latency_p99_s"] = None if p99 is None else p99 * 1e-6
        if med is not None and not p.lockstep:
            metrics["transport_delay_s"] = med * 1e-6 * (p.speedup or 1.0)
    age = finite_or_none(s.get("actuator_age_median_us"))
    if age is not None and not p.lockstep:
        # the simulator's own measure (sim time from the sensor sample a command answers to
        # the step it is applied in): the transport dead time, link hold included
        metrics["transport_delay_s"] = age * 1e-6
    link_stats = s.get("link")
    if isinstance(link_stats, dict) and p.lockstep:
        with contextlib.suppress(KeyError, TypeError, ValueError):
            k_steps = link_stats["lockstep"]["k_steps"]
            metrics["link_delay_applied_s"] = int(k_steps) * p.sim_step_s
    end = float(log.time_s[-1]) if len(log) else 0.0
    aborted = end < p.duration_s - 1.0 - 2.0 / p.rate_hz
    f64 = np.float64
    yaw = np.asarray(log.heading_rad, dtype=f64) - np.asarray(log.heading_setpoint_rad, dtype=f64)
    channels = {"stern_rad": np.asarray(log.stern_rad, dtype=f64),
                "rudder_rad": np.asarray(log.rudder_rad, dtype=f64),
                "heading_error_rad": (yaw + math.pi) % (2.0 * math.pi) - math.pi}
    if p.vehicle == "npsauv" and p.speed_m_s is not None:
        channels["surge_error_m_s"] = np.asarray(log.surge_m_s, dtype=f64) - p.speed_m_s
    return Measurement(metrics=metrics, time_s=np.asarray(log.time_s, dtype=np.float64),
                       depth_m=np.asarray(depth, dtype=np.float64),
                       setpoint_m=np.asarray(log.setpoint_m, dtype=np.float64),
                       aborted=aborted, run_dir=str(work_dir), channels=channels)


def _autotune_metrics(p: SweepPoint, summary: Mapping[str, Any]) -> dict[str, Any]:
    """The identified Kp and d of an ``autotune = "on"`` point (SimulationError: it failed)."""
    if p.autotune != "on":
        return {}
    from ipi_mav.errors import SimulationError

    at = summary.get("autotune")
    if not isinstance(at, dict) or at.get("phase") != "done" or not at.get("applied"):
        text = at.get("text") if isinstance(at, dict) else "the auto-tune did not run"
        raise SimulationError(f"auto-tune: {text}")
    return {"autotune_kp": finite_or_none(at.get("kp")),
            "autotune_dead_time_s": finite_or_none(at.get("dead_time_s"))}
