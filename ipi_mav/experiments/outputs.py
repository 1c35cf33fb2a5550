"""What a run leaves behind: figure, ``summary.json`` (and the ``.tlog``, written elsewhere).

Telemetry log
-------------
The ``.tlog`` (sim-time stamps, MAVProxy's format) is written and read by
:mod:`ipi_mav.mavlink.tlog`; timing summaries are :mod:`ipi_mav.stats`.

Figure
------
:func:`write_run_plot` draws the paper's two NPS AUV II figures in one PNG
(Kadam, Fig. "Depth responses and corresponding stern plane displacement" and
Fig. "Other parameters comprising the depth dynamics of the AUV"): depth and
its setpoint, stern plane, then pitch θ, pitch rate q and heave velocity w.
Rendered with matplotlib's Agg canvas, without touching pyplot's global state.

Summary
-------
:func:`run_summary` computes the step-response metrics of every step of the
schedule (with :func:`ipi_mav.control.metrics.step_metrics`: rise 10–90 %, settling in
a 2 % band, overshoot against the commanded step) from the ground-truth depth
(the pressure depth when no truth was received), the peak stern plane, and adds
the link statistics the processes measured.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ipi_mav.autopilot.runlog import RunLog
from ipi_mav.autopilot.schedule import DepthSchedule
from ipi_mav.control import metrics
from ipi_mav.errors import ConfigError
from ipi_mav.fileio import atomic_path, atomic_write_json, json_clean

__all__ = [
    "run_summary",
    "write_run_plot",
    "write_summary_json",
]


def run_summary(
    log: RunLog,
    schedule: DepthSchedule,
    *,
    extra: Mapping[str, Any] | None = None,
    settling_band: float = 0.02,
) -> dict[str, Any]:
    """The ``summary.json`` content of a run.

    Parameters
    ----------
    log
        The run's signals.
    schedule
        The depth schedule flown; each step whose target differs from the one
        before gets :class:`ipi_mav.control.metrics.StepMetrics` (the first step is
        measured from the depth at its time, later ones from the previous target).
    extra
        Further keys (link latency, real-time factor, configuration), merged in.
    settling_band
        Settling band as a fraction of the step size.

    Returns
    -------
    dict
        ``status`` (``"ok"``), ``steps`` (per step: ``step_time_s``, ``from_m``, ``to_m``, the
        :class:`ipi_mav.control.metrics.StepMetrics` fields, ``peak_stern_rad``), the
        first real step's metrics at the top level (``rise_s``, ``settling_s``,
        ``overshoot_pct``, ``steady_state_error_m``, ``iae_m_s``),
        ``peak_stern_rad`` / ``peak_stern_deg`` over the whole run, ``duration_s``,
        ``samples``, ``depth_source`` (``true_depth_m``: ground truth where
        received, else the pressure depth), then ``extra``. Non-finite values
        are ``None`` (JSON ``null``).
    """
    has_truth = np.isfinite(log.true_depth_m)
    truth_ok = len(log) > 0 and bool(np.mean(has_truth) > 0.5)
    depth = np.where(has_truth, log.true_depth_m, log.depth_m) if truth_ok else log.depth_m
    end_s = float(log.time_s[-1]) if len(log) else 0.0
    steps = _step_entries(log, schedule, depth, has_truth if truth_ok else None, end_s,
                          settling_band)
    peak_stern = float(np.max(np.abs(log.stern_rad))) if len(log) else math.nan
    out: dict[str, Any] = {  # a failed run says "failed" and why (runner.keep_failed_run)
        "status": "ok", "duration_s": end_s,
        "samples": len(log),
        "depth_source": "true_depth_m" if truth_ok else "depth_m",
        "settling_band": settling_band,
        "schedule": schedule.to_text(),
        "steps": steps,
    }
    first = steps[0] if steps else {}
    for key, src in (("rise_s", "rise_time_s"), ("settling_s", "settling_time_s"),
                     ("overshoot_pct", "overshoot_pct"), ("steady_state_error_m",
                     "steady_state_error"), ("iae_m_s", "iae")):
        out[key] = first.get(src)
    out["peak_stern_rad"] = json_clean(peak_stern)
    out["peak_stern_deg"] = json_clean(math.degrees(peak_stern))
    out["saturated_fraction"] = json_clean(float(np.mean(log.saturated_flag))) if len(log) else None
    if extra:
        out.update(json_clean(dict(extra)))
    return out


def _step_entries(log: RunLog, schedule: DepthSchedule, depth: NDArray[np.float64],
                  has_truth: NDArray[np.bool_] | None, end_s: float,
                  settling_band: float) -> list[dict[str, Any]]:
    """The ``steps`` of :func:`run_summary`: one entry per step of ``schedule`` that moves
    the target (``has_truth``: where the log has ground truth, None if it mostly has not)."""
    steps: list[dict[str, Any]] = []
    prev_target: float | None = None
    for k, st in enumerate(schedule.steps):
        if st.time_s >= end_s:
            break
        nxt = schedule.steps[k + 1].time_s if k + 1 < len(schedule.steps) else math.inf
        sel = (log.time_s >= st.time_s) & (log.time_s <= nxt)
        if prev_target is None:  # the depth at the start; the truth's when the log has it
            first_truth = sel & has_truth if has_truth is not None else sel
            start = float(depth[first_truth if np.any(first_truth) else sel][0])
        else:
            start = prev_target
        prev_target = st.depth_m
        if np.count_nonzero(sel) < 2 or abs(st.depth_m - start) < 1e-9:
            continue
        m = metrics.step_metrics(
            log.time_s[sel], depth[sel], setpoint=st.depth_m, step_time_s=st.time_s,
            initial_value=start, band=settling_band,
        )
        entry: dict[str, Any] = {"step_time_s": st.time_s, "from_m": start, "to_m": st.depth_m}
        entry.update(m.as_dict())
        entry["peak_stern_rad"] = float(np.max(np.abs(log.stern_rad[sel])))
        steps.append(json_clean(entry))
    return steps


def write_summary_json(path: str | os.PathLike[str], summary: Mapping[str, Any]) -> None:
    """Write ``summary`` as indented JSON, atomically (NaN/inf become ``null``;
    :func:`ipi_mav.fileio.atomic_write_json`)."""
    atomic_write_json(path, summary, indent=2)


# --------------------------------------------------------------------------- figure


def write_run_plot(
    log: RunLog, path: str | os.PathLike[str], *, title: str | None = None,
    truth: Mapping[str, NDArray[np.float64]] | None = None,
) -> None:
    """Draw depth/setpoint, speed and Kc, stern plane, θ, q and w against time into a PNG
    (atomically).

    Parameters
    ----------
    log
        The run's signals; angles are drawn in degrees.
    path
        PNG file to write.
    title
        Figure title (default: none).
    truth
        Optional full-precision ground truth by column (the simulator's truth CSV:
        ``time_s``, ``depth_m``, ``pitch_rad``, ``q_rad_s``, ``w_m_s``); when given,
        θ, q and w are drawn from it (the run log's heave velocity comes from
        ``HIL_STATE_QUATERNION``'s 1 cm/s velocities).
    """
    if len(log) == 0:
        raise ConfigError(f"cannot plot {path}: the run log has no samples")
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from ipi_mav.experiments.schedule_plot import draw_speed_gains

    fig = Figure(figsize=(8.0, 11.5), dpi=100)
    FigureCanvasAgg(fig)
    all_axes = fig.subplots(6, 1, sharex=True)
    _draw_depth(all_axes[0], log)
    draw_speed_gains(all_axes[1], log)
    axes = all_axes[1:]
    axes[1].plot(log.time_s, np.degrees(log.stern_rad), "r", lw=1.2)
    axes[1].set_ylabel("stern plane δs [deg]")
    if truth is not None and all(k in truth for k in ("time_s", "pitch_rad", "q_rad_s", "w_m_s")):
        tt, theta, q, w = truth["time_s"], truth["pitch_rad"], truth["q_rad_s"], truth["w_m_s"]
    else:
        tt, theta, q, w = log.time_s, log.pitch_rad, log.pitch_rate_rad_s, log.heave_m_s
    axes[2].plot(tt, np.degrees(theta), "g", lw=1.2)
    axes[2].set_ylabel("pitch θ [deg]")
    axes[3].plot(tt, np.degrees(q), "m", lw=1.2)
    axes[3].set_ylabel("pitch rate q [deg/s]")
    axes[4].plot(tt, w, "c", lw=1.2)
    axes[4].set_ylabel("heave w [m/s]")
    axes[4].set_xlabel("time [s] (sim)")
    for a in all_axes:
        a.grid(True, alpha=0.3)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    target = Path(path)
    with atomic_path(target) as tmp:
        fig.savefig(tmp, format="png")


def _draw_depth(ax: Any, log: RunLog) -> None:
    """The first panel: setpoint, pressure depth and (where received) true depth, down."""
    t = log.time_s
    ax.plot(t, log.setpoint_m, "k--", lw=1.0, label="setpoint")
    ax.plot(t, log.depth_m, color="0.6", lw=0.8, label="depth from pressure")
    if bool(np.any(np.isfinite(log.true_depth_m))):
        ax.plot(t, log.true_depth_m, "b", lw=1.4, label="depth (truth)")
    ax.invert_yaxis()
    ax.set_ylabel("depth [m]")
    ax.legend(loc="best", fontsize=8)
