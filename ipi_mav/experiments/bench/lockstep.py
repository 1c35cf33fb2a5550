"""The lockstep loop as two processes over UDP, interleaved with the raw floor's trials.

Each lockstep trial is what ``ipi-mav run`` starts
(:class:`ipi_mav.experiments.runner.SitlProcesses`: NPS AUV II, lockstep, 100 Hz
exchange, tlog, CSV and truth CSV written); each is preceded by a raw-floor trial
(:class:`~ipi_mav.experiments.bench.raw.Echo`), so that every cycle is divided by
the round trip measured just before it. With two usable CPUs or more the trial is
repeated with both processes pinned to one CPU, with the sim on the other model step
than its default (numba installed: ``lockstep_numba_*`` when the trial's default is the
Python model, ``lockstep_python_*`` when it is numba, as for a flight of 60 s or more:
:func:`sim.vehicles.npsauv.model_backend.default_process_backend`), and with the
adaptive receive spin of both programs off
(``--lockstep-spin-max-us 0`` / ``--spin-max-us 0``: the CPU each program spends on its
own work per exchange, comparable with a build that has no busy-poll).
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ipi_mav.errors import LinkTimeout, SimulationError
from ipi_mav.experiments.bench.common import (
    RssTracker,
    children_cpu_s,
    cpu_s,
    dist,
    pct,
    spread,
)
from ipi_mav.experiments.bench.config import RATE_HZ, BenchConfig
from ipi_mav.experiments.bench.raw import Echo

if TYPE_CHECKING:
    from ipi_mav.experiments.runner import SitlProcesses
    from sim.vehicles.npsauv.model_backend import ModelBackend

__all__ = ["lockstep_trial", "measure_lockstep"]


def lockstep_trial(work: Path, sim_s: float, seed: int, rss: RssTracker, *,
                   pin_cpu: int | None = None,
                   model_backend: ModelBackend | None = None,
                   cpu: int | str = "auto", spin: bool = True) -> dict[str, Any]:
    """One ``ipi-mav run``-style lockstep flight; ``pin_cpu``: both processes on that CPU;
    ``model_backend``: the sim's model step (None: the sim's default; its RSS is then
    tracked as ``sim``, otherwise as ``sim_<backend>``); ``cpu``: ``RunSpec.cpu`` (default
    ``"auto"``, the host's measured placement, as ``ipi-mav run``); ``spin``: False turns
    both programs' adaptive receive spin off (their command-line options over the
    setup files)."""
    from ipi_mav.autopilot.schedule import parse_depth_steps
    from ipi_mav.experiments.runner import RunSpec, SitlProcesses

    spec = RunSpec(schedule=parse_depth_steps("0:20,5:30"), duration_s=sim_s,
                   vehicle="npsauv", lockstep=True, seed=seed, sim_rate_hz=RATE_HZ,
                   model_backend=model_backend, cpu="none" if pin_cpu is not None else cpu,
                   sim_args=() if spin else ("--lockstep-spin-max-us", "0"),
                   autopilot_args=() if spin else ("--spin-max-us", "0"))
    sim_role = "sim_numba" if _backend_of(model_backend, sim_s) == "numba" else "sim"
    # start-up is not measured: a loaded host may take long to import (ready in 120 s)
    procs = SitlProcesses(spec, work, duration_s=sim_s, ready_timeout_s=120.0)
    cpu_before = children_cpu_s()
    procs.start()
    try:
        cpu_startup = _fly(procs, sim_s, rss, sim_role, pin_cpu)
    finally:
        procs.stop()
    figures = _trial_figures(work, children_cpu_s() - cpu_before - cpu_startup)
    figures["placement"] = procs.placement
    return figures


def _backend_of(model_backend: ModelBackend | None, sim_s: float) -> str:
    """The model step a lockstep trial of ``sim_s`` flies (None: the sim's default)."""
    from sim.vehicles.npsauv.model_backend import (
        default_process_backend,
        resolve_model_backend,
    )

    return resolve_model_backend(model_backend or default_process_backend(
        lockstep=True, duration_s=sim_s))


def _fly(procs: SitlProcesses, sim_s: float, rss: RssTracker, sim_role: str,
         pin_cpu: int | None) -> float:
    """Wait for the started flight to end (sampling RSS); return the start-up CPU [s]."""
    assert procs.sim is not None and procs.autopilot is not None
    sim_pid, ap_pid = procs.sim.pid, procs.autopilot.pid
    if pin_cpu is not None:
        for pid in (sim_pid, ap_pid):
            with contextlib.suppress(OSError):  # exited already: nothing to pin
                os.sched_setaffinity(pid, {pin_cpu})
    cpu_startup = cpu_s(sim_pid) + cpu_s(ap_pid)  # imports etc., before the flight
    deadline = time.monotonic() + 60.0 + sim_s
    while procs.autopilot.poll() is None:
        rss.sample(sim_role, sim_pid)
        rss.sample("autopilot", ap_pid)
        if time.monotonic() > deadline:
            raise LinkTimeout(f"lockstep trial did not finish {sim_s:g} s of sim time "
                              "within its wall budget")
        if procs.sim.poll() not in (None, 0):
            raise SimulationError(f"lockstep trial failed: {procs.sim.failure()}")
        time.sleep(0.05)
    if procs.autopilot.proc.returncode != 0:
        raise SimulationError(f"lockstep trial failed: {procs.autopilot.failure()}")
    with contextlib.suppress(subprocess.TimeoutExpired):
        procs.sim.proc.wait(timeout=10.0)
    return cpu_startup


def _trial_figures(work: Path, cpu_flight: float) -> dict[str, Any]:
    """One trial's figures from the two processes' reports (``autopilot.json``, ``sim.json``)."""
    ap = json.loads((work / "autopilot.json").read_text(encoding="utf-8"))
    sim = json.loads((work / "sim.json").read_text(encoding="utf-8"))
    rtf = float(ap["realtime_factor"])
    steps = int(sim.get("steps", 0))
    proc_us = ap.get("processing_us") or {}
    return {
        "rtf": rtf,
        "cycle_us": 1e6 / (RATE_HZ * rtf),
        "interval_median_us": float(ap["sensor_interval_us"]["median"]),
        "sim_rtt_median_us": float(sim["rtt_median_us"]),
        "ap_processing_p50_us": float(proc_us.get("median", math.nan)),
        "ap_processing_p99_us": float(proc_us.get("p99", math.nan)),
        "timeouts": float(sim.get("timeouts", 0)),
        # CPU of both processes per cycle (start-up excluded; ends of the run included)
        "cpu_per_cycle_us": cpu_flight / steps * 1e6 if steps > 0 else math.nan,
        # the same from each shell's own process_time from its first exchange to its end
        "cpu_in_flight_per_cycle_us": (
            (float(sim.get("cpu_s") or math.nan) + float(ap.get("cpu_s") or math.nan))
            / steps * 1e6 if steps > 0 else math.nan),
        "sim_cpu_per_cycle_us": (float(sim.get("cpu_s") or math.nan) / steps * 1e6
                                 if steps > 0 else math.nan),
        "ap_cpu_per_cycle_us": (float(ap.get("cpu_s") or math.nan) / steps * 1e6
                                if steps > 0 else math.nan),
        "model_backend": sim.get("model_backend", ""),
        # the adaptive busy-poll of both programs (ipi_mav.mavlink.spin): time spun per
        # exchange (part of the CPU above) and the windows at the end
        "spin_per_cycle_us": (sum(float((x.get("receive_spin") or {}).get("spin_time_s", 0.0))
                                  for x in (sim, ap)) / steps * 1e6 if steps > 0 else math.nan),
        "spin_window_sim_us": float((sim.get("receive_spin") or {}).get("window_us", math.nan)),
        "spin_window_ap_us": float((ap.get("receive_spin") or {}).get("window_us", math.nan)),
        # neither program had an adaptive spin (spin max 0, or a fixed --spin-us)
        "spin_off": sim.get("receive_spin") is None and ap.get("receive_spin") is None,
    }


@dataclass
class _Trials:
    """What the interleaved raw and lockstep trials measured."""

    pin_cpu: int | None
    raw_medians: list[float] = field(default_factory=list)
    raw_all: list[float] = field(default_factory=list)
    raw_after: float = math.nan
    ls: list[dict[str, Any]] = field(default_factory=list)
    pinned: list[dict[str, Any]] = field(default_factory=list)
    #: the trials with the sim on the other model step than the default (:attr:`other_backend`)
    other: list[dict[str, Any]] = field(default_factory=list)
    other_backend: str = ""
    nospin: list[dict[str, Any]] = field(default_factory=list)


def measure_lockstep(cfg: BenchConfig, work: Path, rss: RssTracker) -> dict[str, Any]:
    """The raw floor and the lockstep loop, interleaved trial by trial: their figures
    (``raw_rtt_us``, ``lockstep_*``, ``autopilot_latency_us``, ...), in report order."""
    t = _interleaved_trials(cfg, work, rss)
    res: dict[str, Any] = {"raw_rtt_us": spread(t.raw_medians)}
    res["raw_rtt_us"]["after_last_lockstep"] = t.raw_after
    res["raw_rtt_us"]["samples"] = {k: v * 1e6 if k != "n" else v
                                    for k, v in dist(t.raw_all).items()}
    ls = t.ls
    res["lockstep_rtf"] = spread([x["rtf"] for x in ls])
    res["lockstep_cycle_us"] = spread([x["cycle_us"] for x in ls])
    res["lockstep_cycle_median_interval_us"] = spread([x["interval_median_us"] for x in ls])
    res["lockstep_cycle_over_raw"] = spread(
        [x["cycle_us"] / r for x, r in zip(ls, t.raw_medians, strict=True)])
    if t.pinned:
        res.update(_pinned_figures(t))
    if t.other:
        res.update(_other_backend_figures(t))
    res.update(_cpu_figures(ls))
    res.update(_nospin_figures(t.nospin))
    res["lockstep_placement"] = ls[0]["placement"] if ls else {}
    res["lockstep_spin_per_cycle_us"] = spread([x["spin_per_cycle_us"] for x in ls])
    res["lockstep_spin_window_us"] = {
        "sim": pct([x["spin_window_sim_us"] for x in ls], 50.0),
        "autopilot": pct([x["spin_window_ap_us"] for x in ls], 50.0)}
    return res


def _interleaved_trials(cfg: BenchConfig, work: Path, rss: RssTracker) -> _Trials:
    from sim.vehicles.npsauv.model_backend import numba_available

    echo = Echo(work, rss)
    cpus = sorted(os.sched_getaffinity(0))
    t = _Trials(pin_cpu=cpus[-1] if len(cpus) > 1 else None)
    if _backend_of(None, cfg.lockstep_sim_s) == "numba":
        t.other_backend = "python"
    elif numba_available():
        t.other_backend = "numba"
    try:
        echo.trial(200)  # warm-up
        for i in range(cfg.trials):
            rtts = echo.trial(cfg.raw_round_trips)
            t.raw_all += rtts
            t.raw_medians.append(pct(rtts, 50.0) * 1e6)
            t.ls.append(lockstep_trial(work / f"lockstep-{i}", cfg.lockstep_sim_s, i, rss))
            if t.pin_cpu is not None:
                t.pinned.append(lockstep_trial(work / f"lockstep-pinned-{i}",
                                               cfg.lockstep_sim_s, i, rss, pin_cpu=t.pin_cpu))
            t.nospin.append(lockstep_trial(work / f"lockstep-nospin-{i}", cfg.lockstep_sim_s,
                                           i, rss, spin=False))
            if t.other_backend:
                t.other.append(lockstep_trial(
                    work / f"lockstep-{t.other_backend}-{i}", cfg.lockstep_sim_s, i, rss,
                    model_backend=t.other_backend))  # type: ignore[arg-type]
        rtts = echo.trial(cfg.raw_round_trips)  # after the last lockstep trial, too
        t.raw_all += rtts
        t.raw_after = pct(rtts, 50.0) * 1e6
    finally:
        echo.close()
    return t


def _pinned_figures(t: _Trials) -> dict[str, Any]:
    pinned = t.pinned
    res: dict[str, Any] = {"lockstep_pinned_rtf": spread([x["rtf"] for x in pinned])}
    res["lockstep_pinned_rtf"]["cpu"] = t.pin_cpu
    res["lockstep_pinned_rtf"]["note"] = (
        "as lockstep_rtf with sim and autopilot pinned to one CPU "
        "(os.sched_setaffinity after start-up): warm caches, no migrations")
    res["lockstep_pinned_cycle_over_raw"] = spread(
        [1e4 / x["rtf"] / r for x, r in zip(pinned, t.raw_medians, strict=True)])
    res["lockstep_pinned_cpu_per_cycle_us"] = spread(
        [x["cpu_per_cycle_us"] for x in pinned])
    res["autopilot_latency_pinned_us"] = {
        "p50": pct([x["ap_processing_p50_us"] for x in pinned], 50.0),
        "p99": pct([x["ap_processing_p99_us"] for x in pinned], 50.0)}
    return res


def _other_backend_figures(t: _Trials) -> dict[str, Any]:
    other, b = t.other, t.other_backend
    res: dict[str, Any] = {f"lockstep_{b}_rtf": spread([x["rtf"] for x in other])}
    res[f"lockstep_{b}_rtf"]["note"] = (
        f"as lockstep_rtf with the sim process on the {b} model step "
        f"(ipi-mav run --model-backend {b}); same bytes"
        + (", more memory" if b == "numba" else ", less memory"))
    res[f"lockstep_{b}_cycle_over_raw"] = spread(
        [x["cycle_us"] / r for x, r in zip(other, t.raw_medians, strict=True)])
    res[f"lockstep_{b}_sim_cpu_per_cycle_us"] = spread(
        [x["sim_cpu_per_cycle_us"] for x in other])
    res[f"lockstep_{b}_ap_cpu_per_cycle_us"] = spread(
        [x["ap_cpu_per_cycle_us"] for x in other])
    return res


def _nospin_figures(nospin: list[dict[str, Any]]) -> dict[str, Any]:
    res: dict[str, Any] = {"lockstep_nospin_rtf": spread([x["rtf"] for x in nospin])}
    res["lockstep_nospin_rtf"]["note"] = (
        "as lockstep_rtf with both programs' adaptive receive spin off "
        "(--lockstep-spin-max-us 0, --spin-max-us 0): each waits in the kernel at once")
    res["lockstep_nospin_sim_cpu_per_cycle_us"] = spread(
        [x["sim_cpu_per_cycle_us"] for x in nospin])
    res["lockstep_nospin_ap_cpu_per_cycle_us"] = spread(
        [x["ap_cpu_per_cycle_us"] for x in nospin])
    # True when the options took effect in both programs of every trial
    res["lockstep_nospin_spin_off"] = bool(nospin) and all(x["spin_off"] for x in nospin)
    return res


def _cpu_figures(ls: list[dict[str, Any]]) -> dict[str, Any]:
    res: dict[str, Any] = {
        "lockstep_sim_cpu_per_cycle_us": spread([x["sim_cpu_per_cycle_us"] for x in ls]),
        "lockstep_ap_cpu_per_cycle_us": spread([x["ap_cpu_per_cycle_us"] for x in ls]),
        "lockstep_cpu_in_flight_per_cycle_us": spread(
            [x["cpu_in_flight_per_cycle_us"] for x in ls]),
        "lockstep_model_backend": ls[0]["model_backend"] if ls else "",
        "lockstep_cpu_per_cycle_us": spread([x["cpu_per_cycle_us"] for x in ls]),
    }
    res["lockstep_cpu_per_cycle_us"]["note"] = (
        "user+system CPU of sim and autopilot per exchange, start-up excluded (10 ms "
        "tick resolution on the start-up part); free-core cycle estimate: this plus the "
        "wake-up part of the raw round trip")
    res["lockstep_sim_rtt_us"] = spread([x["sim_rtt_median_us"] for x in ls])
    res["lockstep_timeouts"] = sum(int(x["timeouts"]) for x in ls)
    res["autopilot_latency_us"] = {
        "p50": pct([x["ap_processing_p50_us"] for x in ls], 50.0),
        "p99": pct([x["ap_processing_p99_us"] for x in ls], 50.0),
        "source": "autopilot process, lockstep trials (median over trials)"}
    return res
