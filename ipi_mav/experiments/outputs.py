"""What a run leaves behind: telemetry log (``.tlog``), figure, ``summary.json``.

Telemetry log
-------------
The ``.tlog`` format of MAVProxy / QGroundControl / pymavlink's
``mavutil.mavlogfile``: a plain concatenation of records, each an 8-byte
**big-endian** unsigned timestamp in microseconds followed by one raw MAVLink
frame (``struct.pack(">Q", t_us) + msg.get_msgbuf()``). pymavlink's
``mavlogdump.py`` reads it.

ipi-mav writes **sim time** as the timestamp (microseconds since the sim's
t = 0, i.e. since the Unix epoch for tools that print dates: a run starts on
1970-01-01). Wall-clock stamps would make two runs of the same lockstep
experiment differ; sim-time stamps keep the log bit-identical for a given seed.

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
import struct
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import numpy as np
from numpy.typing import NDArray

from ipi_mav.autopilot.runlog import RunLog
from ipi_mav.autopilot.schedule import DepthSchedule
from ipi_mav.control import metrics
from ipi_mav.errors import ConfigError
from ipi_mav.fileio import StreamingFile, atomic_path, atomic_write_json, json_clean

__all__ = [
    "LatencyStats",
    "TlogWriter",
    "latency_stats",
    "read_tlog",
    "run_summary",
    "write_run_plot",
    "write_summary_json",
]

_TLOG_STAMP = struct.Struct(">Q")


# --------------------------------------------------------------------------- files



class TlogWriter(StreamingFile):
    """Append MAVLink frames to a ``.tlog`` with sim-time stamps.

    Parameters
    ----------
    path
        File to create (truncated if it exists).

    Notes
    -----
    Records are buffered; the owner calls :meth:`flush` at least once per
    wall-clock second so that a killed run leaves a log readable up to the last
    flush (a record cut short at the end is skipped by :func:`read_tlog` and by
    pymavlink).
    """

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        self._fh: IO[bytes] | None = open(self.path, "wb")  # noqa: SIM115
        self.records = 0

    def write(self, time_us: int, frame: bytes) -> None:
        """Append one record: ``time_us`` (sim time, µs, >= 0) then one raw MAVLink frame."""
        if self._fh is None:
            raise ValueError(f"TlogWriter({self.path}) is closed")
        self._fh.write(_TLOG_STAMP.pack(time_us) + frame)
        self.records += 1

    def write_frames(self, time_us: int, frames: Sequence[bytes]) -> None:
        """Append one record per frame, all stamped ``time_us`` (sim time, µs, >= 0).

        The same bytes as :meth:`write` of each, in one call to the file (a sensor
        message and its answer: one buffered write per lockstep cycle).
        """
        if self._fh is None:
            raise ValueError(f"TlogWriter({self.path}) is closed")
        if not frames:
            return
        stamp = _TLOG_STAMP.pack(time_us)
        self._fh.write(stamp + stamp.join(frames))
        self.records += len(frames)



def read_tlog(path: str | os.PathLike[str]) -> Iterator[tuple[int, Any]]:
    """Yield ``(time_us, message)`` from a ``.tlog`` written by :class:`TlogWriter`.

    Frames are decoded with :class:`ipi_mav.mavlink.codec.MavCodec`; a truncated last
    record ends the iteration. Meant for tests and tools (pymavlink's
    ``mavutil.mavlink_connection(path)`` reads the same files).
    """
    from ipi_mav.mavlink.codec import MavCodec

    data = Path(path).read_bytes()
    codec = MavCodec(system_id=255, component_id=0)
    pos, n = 0, len(data)
    while pos + _TLOG_STAMP.size + 1 < n:
        (t_us,) = _TLOG_STAMP.unpack_from(data, pos)
        pos += _TLOG_STAMP.size
        length = _frame_length(data, pos)
        if length <= 0 or pos + length > n:
            return
        msgs = codec.feed(data[pos : pos + length])
        pos += length
        for msg in msgs:
            yield int(t_us), msg


def _frame_length(data: bytes, pos: int) -> int:
    marker = data[pos]
    if marker == 0xFD and pos + 3 <= len(data):
        return int(data[pos + 1]) + 12 + (13 if data[pos + 2] & 0x01 else 0)
    if marker == 0xFE and pos + 2 <= len(data):
        return int(data[pos + 1]) + 8
    return -1


# --------------------------------------------------------------------------- metrics


@dataclass(frozen=True)
class LatencyStats:
    """Summary of per-cycle round trips [s]: count, median, p99, max."""

    count: int
    median_s: float
    p99_s: float
    max_s: float


def latency_stats(samples_s: Sequence[float] | NDArray[np.float64]) -> LatencyStats:
    """Median, 99th percentile and maximum of round-trip samples [s] (NaN if none)."""
    arr = np.asarray(samples_s, dtype=np.float64)
    arr = arr[np.isfinite(arr)]
    if arr.size == 0:
        return LatencyStats(0, math.nan, math.nan, math.nan)
    return LatencyStats(
        count=int(arr.size),
        median_s=float(np.median(arr)),
        p99_s=float(np.percentile(arr, 99.0)),
        max_s=float(np.max(arr)),
    )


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
        ``steps`` (per step: ``step_time_s``, ``from_m``, ``to_m``, the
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
    out: dict[str, Any] = {
        "duration_s": end_s,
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
    """Draw depth/setpoint, stern plane, θ, q and w against time into a PNG (atomically).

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

    fig = Figure(figsize=(8.0, 10.0), dpi=100)
    FigureCanvasAgg(fig)
    axes = fig.subplots(5, 1, sharex=True)
    _draw_depth(axes[0], log)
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
    for a in axes:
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
