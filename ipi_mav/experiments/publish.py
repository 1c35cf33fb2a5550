"""The outputs of a run: ``summary.json``'s parts and the move of the files into place.

:func:`publish_run` summarises a flight's work directory (``run.csv``, ``run.tlog``,
``truth.csv``, ``link.json``) and renames the files into the output directory,
``summary.json`` last (its presence means the run is complete); the programs' runs
(:func:`ipi_mav.experiments.runner.run_sitl`) and the in-process flight
(:func:`ipi_mav.experiments.inprocess.run_inprocess`) both end with it.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ipi_mav.experiments.specs import RunSpec

__all__ = ["RunResult", "emulator_summary", "link_summary", "publish_run", "read_truth",
           "spec_summary"]


@dataclass(frozen=True)
class RunResult:
    """What :func:`run_sitl` produced."""

    out_dir: Path
    tlog_path: Path
    csv_path: Path
    png_path: Path | None
    summary_path: Path
    summary: dict[str, Any]
    truth_path: Path | None = None


def link_summary(sim_stats: dict[str, Any], ap_stats: dict[str, Any]) -> dict[str, Any]:
    """What ``summary.json`` says about the sim link: latency, processing, real-time factor
    (from the simulator's and the autopilot's statistics files)."""
    out: dict[str, Any] = {
        "link_latency_us": {
            "median": sim_stats.get("rtt_median_us"),
            "p90": sim_stats.get("rtt_p90_us"),
            "p99": sim_stats.get("rtt_p99_us"),
        },
        "link_latency_source": (
            "measured by the simulator: wall time from sending each HIL_SENSOR to receiving "
            "the HIL_ACTUATOR_CONTROLS that echoes its time_usec (the per-cycle round trip)"),
        "actuator_age_median_us": sim_stats.get("age_median_us"),
        "autopilot_processing_us": ap_stats.get("processing_us"),
        "sensor_interval_us": ap_stats.get("sensor_interval_us"),
        "realtime_factor": ap_stats.get("realtime_factor"),
        "realtime_factor_source": (
            "sim seconds / wall seconds between the first and the last HIL_SENSOR the "
            "autopilot received (process start-up excluded)"),
        "sim_realtime_factor": sim_stats.get("real_time_factor"),
        "flight_wall_time_s": ap_stats.get("wall_time_s"),
        # datagrams from strangers on the sim link, dropped (issue 14)
        "autopilot_foreign_datagrams": ap_stats.get("foreign_datagrams"),
    }
    for key in ("steps", "timeouts", "resends", "stale_actuators", "overruns",
                "rejected_values", "stop_reason", "model_backend", "foreign_datagrams",
                "peers_adopted"):
        if key in sim_stats:
            out[f"sim_{key}"] = sim_stats[key]
    # placement and the adaptive busy-poll of each program (ipi_mav.mavlink.spin)
    for role, stats in (("sim", sim_stats), ("autopilot", ap_stats)):
        for key in ("receive_spin", "cpus"):
            if key in stats:
                out[f"{role}_{key}"] = stats[key]
    return out


def emulator_summary(spec: RunSpec, stats: dict[str, Any]) -> dict[str, Any]:
    """The link emulator's part of ``summary.json``: its settings and what it did."""
    assert spec.link is not None
    link = spec.link
    out: dict[str, Any] = {
        "mode": "lockstep" if spec.lockstep else "realtime",
        "delay_s": link.delay_s, "jitter_s": link.jitter_s, "loss": link.loss,
        "reorder": link.reorder,
        "reorder_delay_s": link.applied_reorder_delay_s(spec) if link.reorder > 0.0 else None,
        "seed": spec.seed if link.seed is None else link.seed,
        "times": "sim seconds per direction" + (
            "" if spec.lockstep else f"; held as wall seconds / {spec.speedup:g}"),
    }
    for name in ("up", "down"):
        d = stats.get(name)
        if isinstance(d, dict):
            out[name] = d
    out["lockstep"] = stats.get("lockstep")
    out["shell"] = stats.get("shell")
    return out


def read_truth(path: Path) -> dict[str, Any] | None:
    """The simulator's ground-truth CSV as arrays by column name (None if absent/empty)."""
    import numpy as np

    try:
        with open(path, encoding="utf-8") as fh:
            header = fh.readline().strip().split(",")
            data = np.loadtxt(fh, delimiter=",", ndmin=2)
    except (FileNotFoundError, ValueError):
        return None
    if data.size == 0 or data.shape[1] != len(header):
        return None
    return {name: data[:, i] for i, name in enumerate(header)}


def spec_summary(spec: RunSpec) -> dict[str, Any]:
    """What ``summary.json`` says about the run's settings (vehicle, timing, controller)."""
    d = spec.depth_loop
    t = d.tuning()
    return {
        "vehicle": spec.vehicle,
        "timing": "lockstep" if spec.lockstep else f"realtime x{spec.speedup:g}",
        "seed": spec.seed,
        "surge_speed_m_s": spec.surge_speed_m_s,
        "controller": {"kp_m_s_per_rad": d.kp_m_s_per_rad, "dead_time_s": d.dead_time_s,
                       "zeta": d.zeta, "wn_rad_s": t.wn_rad_s, "k": d.k, "kc": t.kc,
                       "ti_s": t.ti_s, "rate_hz": d.rate_hz,
                       "stern_limit_deg": math.degrees(d.stern_limit_rad),
                       "gain_schedule": d.gain_schedule,
                       "guard_speed_m_s": d.guard_speed_m_s},
        "speed_schedule": (None if spec.speed_schedule is None
                           else spec.speed_schedule.to_text()),
    }


def publish_run(spec: RunSpec, work: Path, out: Path, *, extra: dict[str, Any], plot: bool,
                title: str | None) -> RunResult:
    """Summarise the flight in ``work`` (run.csv, run.tlog, truth.csv, link.json) and move
    the files into ``out``, ``summary.json`` last (its presence means the run is complete)."""
    from ipi_mav.autopilot.runlog import RunLog
    from ipi_mav.experiments.outputs import run_summary, write_run_plot, write_summary_json

    assert spec.schedule is not None
    log = RunLog.from_csv(work / "run.csv")
    summary = run_summary(log, spec.schedule, extra=extra)
    if plot:
        write_run_plot(log, work / "run.png", title=title, truth=read_truth(work / "truth.csv"))
    write_summary_json(work / "summary.json", summary)
    names = ["run.tlog", "run.csv"]
    if (work / "truth.csv").exists():
        names.append("truth.csv")
    if (work / "link.json").exists():
        names.append("link.json")
    names += (["run.png"] if plot else []) + ["summary.json"]
    for name in names:
        os.replace(work / name, out / name)
    return RunResult(out_dir=out, tlog_path=out / "run.tlog", csv_path=out / "run.csv",
                     png_path=out / "run.png" if plot else None,
                     summary_path=out / "summary.json", summary=summary,
                     truth_path=out / "truth.csv" if "truth.csv" in names else None)
