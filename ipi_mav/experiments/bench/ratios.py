"""Issue 19's figures: the in-process flight *with the programs' logs*, and the ratio rows.

``inprocess_logs_*``: :func:`ipi_mav.experiments.inprocess.run_inprocess` flies the
lockstep trial's spec (NPS AUV II, 100 Hz, the same schedule, seeds and model backend
as the programs' trials) in this process and writes the same ``run.csv``, ``run.tlog``
and ``truth.csv`` byte for byte: the cost of the cores, the codec and the logs
without sockets, processes or wake-ups. Its CPU per exchange is the denominator of
``programs_cpu_over_inprocess_logs``, so the shells' own cost is what that ratio
shows. The ratio rows divide figures of this one bench run only, so a figure of one
host is never read against another's.
"""

from __future__ import annotations

import math
import shutil
from pathlib import Path
from typing import Any

from ipi_mav.experiments.bench.common import spread
from ipi_mav.experiments.bench.config import RATE_HZ, BenchConfig

__all__ = ["issue19_rows", "issue19_targets", "measure_inprocess_logs", "ratio_figures"]


def measure_inprocess_logs(cfg: BenchConfig, work: Path,
                           model_backend: str | None) -> dict[str, Any]:
    """``inprocess_logs_rtf`` and ``inprocess_logs_cpu_per_cycle_us`` (median and spread
    over ``cfg.trials`` flights, the lockstep trials' specs and seeds)."""
    from ipi_mav.autopilot.schedule import parse_depth_steps
    from ipi_mav.experiments.inprocess import run_inprocess
    from ipi_mav.experiments.runner import RunSpec

    rtf: list[float] = []
    cpu: list[float] = []
    for i in range(cfg.trials):
        spec = RunSpec(schedule=parse_depth_steps("0:20,5:30"), duration_s=cfg.lockstep_sim_s,
                       vehicle="npsauv", lockstep=True, seed=i, sim_rate_hz=RATE_HZ,
                       model_backend=model_backend or None)
        out = work / f"inprocess-logs-{i}"
        result = run_inprocess(spec, out, plot=False)
        summary = result.summary
        rtf.append(float(summary.get("realtime_factor") or math.nan))
        exchanges = cfg.lockstep_sim_s * RATE_HZ
        cpu.append(float(summary.get("cpu_s") or math.nan) / exchanges * 1e6)
        shutil.rmtree(out, ignore_errors=True)
    res = {"inprocess_logs_rtf": spread(rtf), "inprocess_logs_cpu_per_cycle_us": spread(cpu)}
    res["inprocess_logs_rtf"]["note"] = (
        "ipi_mav.experiments.inprocess.run_inprocess of the lockstep trials' specs: the "
        f"same run.csv, run.tlog, truth.csv; model backend {model_backend or 'default'}")
    return res


def _med(res: dict[str, Any], key: str) -> float:
    value = res.get(key)
    return float(value["median"]) if isinstance(value, dict) and "median" in value else math.nan


def ratio_figures(res: dict[str, Any]) -> dict[str, Any]:
    """The ratio rows of this run (each a plain number; NaN where a part is missing)."""
    prog = _med(res, "lockstep_cpu_in_flight_per_cycle_us")
    spin = _med(res, "lockstep_spin_per_cycle_us")
    inproc = _med(res, "inprocess_logs_cpu_per_cycle_us")
    rtf = res.get("lockstep_rtf", {})
    return {
        "lockstep_cycle_over_raw": _med(res, "lockstep_cycle_over_raw"),
        "lockstep_rtf_p90_over_p10": (rtf["p90"] / rtf["p10"] if rtf.get("p10") else math.nan),
        "programs_cpu_over_inprocess_logs": prog / inproc if inproc > 0 else math.nan,
        "programs_cpu_without_spin_over_inprocess_logs": (
            (prog - spin) / inproc if inproc > 0 and math.isfinite(spin) else math.nan),
        "inprocess_logs_rtf": _med(res, "inprocess_logs_rtf"),
        "inprocess_rtf": _med(res, "inprocess_rtf"),
        "lockstep_placement": res.get("lockstep_placement", {}).get("placement", ""),
    }


def issue19_targets(res: dict[str, Any]) -> dict[str, tuple[float, float, bool]]:
    """Issue 19's must-show lines: (value, bound, at least)."""
    r = res["ratios"]
    rt99 = res.get("realtime_period_error_us", {}).get("p99", math.nan)
    return {
        "lockstep_rtf >= 60 (default install)": (_med(res, "lockstep_rtf"), 60.0, True),
        "lockstep rtf spread p90/p10 <= 1.3": (r["lockstep_rtf_p90_over_p10"], 1.3, False),
        "lockstep cycle <= 4 raw RTT": (r["lockstep_cycle_over_raw"], 4.0, False),
        "programs' CPU per exchange <= 1.5 x in-process with the same logs": (
            r["programs_cpu_over_inprocess_logs"], 1.5, False),
        "in-process (bytes) >= 150x": (r["inprocess_rtf"], 150.0, True),
        "realtime period error p99 < 500 us (issue 19)": (float(rt99), 500.0, False),
    }


def issue19_rows(res: dict[str, Any]) -> list[tuple[str, str]]:
    """(label, value) rows for the table and the Markdown."""
    r = res.get("ratios")
    if not r:
        return []
    place = res.get("lockstep_placement", {})
    spin = res.get("lockstep_spin_window_us", {})

    def sp(key: str, fmt: str = ".1f") -> str:
        d = res.get(key) or {}
        if "median" not in d:
            return "-"
        return f"{d['median']:{fmt}} ({d['p10']:{fmt}}–{d['p90']:{fmt}})"

    cyc = place.get("cycle_us") or {}
    return [
        ("placement of the lockstep programs (ipi_mav.placement; source)",
         f"{place.get('placement', '-')} ({place.get('source', '-')}; calibration cycle "
         + ", ".join(f"{k} {v:.0f} µs" for k, v in cyc.items()) + ")"),
        ("adaptive receive spin window at the end, sim / autopilot [µs]",
         f"{spin.get('sim', math.nan):.0f} / {spin.get('autopilot', math.nan):.0f}"),
        ("busy-poll time per exchange, both programs [µs]", sp("lockstep_spin_per_cycle_us")),
        ("in-process with the programs' logs (tlog, CSV, truth CSV): sim s per wall s",
         sp("inprocess_logs_rtf", ".0f")),
        ("in-process with the programs' logs: CPU per exchange [µs]",
         sp("inprocess_logs_cpu_per_cycle_us")),
        ("ratio: lockstep cycle / raw round trip", f"{r['lockstep_cycle_over_raw']:.2f}"),
        ("ratio: lockstep RTF p90 / p10 over trials", f"{r['lockstep_rtf_p90_over_p10']:.2f}"),
        ("ratio: programs' CPU per exchange / in-process with the same logs",
         f"{r['programs_cpu_over_inprocess_logs']:.2f} (without the busy-poll "
         f"{r['programs_cpu_without_spin_over_inprocess_logs']:.2f})"),
        ("in-process (bytes) RTF / with logs RTF",
         f"{r['inprocess_rtf']:.0f} / {r['inprocess_logs_rtf']:.0f}"),
    ]

