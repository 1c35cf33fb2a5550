"""What one autopilot run measured: counts, sim and wall times, timing samples."""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import Any

from ipi_mav.stats import latency_stats

__all__ = ["AutopilotRunStats"]

#: Timing samples kept (the most recent), for the median/p99 in the stats file.
_MAX_TIMING_SAMPLES = 200_000


@dataclass
class AutopilotRunStats:
    """What the program measured (wall times of the caller's clock)."""

    sensor_messages: int = 0
    control_updates: int = 0
    first_sim_time_s: float = math.nan
    last_sim_time_s: float = math.nan
    first_sensor_wall_s: float = math.nan
    last_sensor_wall_s: float = math.nan
    hellos_sent: int = 0
    datagrams_in: int = 0
    duplicate_sensors: int = 0
    #: datagrams on the simulator link from another address than the simulator's (dropped)
    foreign_datagrams: int = 0
    #: answers whose frame was packed ahead (the core repeated its output)
    answers_packed_ahead: int = 0
    #: CPU time of the process (user + system) from the first sensor message to the end
    #: [s] (the shell measures it; NaN in memory)
    cpu_s: float = math.nan
    stop_reason: str = ""
    cycle_s: deque[float] = field(default_factory=lambda: deque(maxlen=_MAX_TIMING_SAMPLES))
    #: per sensor message: its datagram received -> the answer sent [wall s] (the
    #: autopilot's share of the lockstep critical path; logging comes after it)
    processing_s: deque[float] = field(
        default_factory=lambda: deque(maxlen=_MAX_TIMING_SAMPLES))

    @property
    def realtime_factor(self) -> float:
        """Sim seconds per wall second between the first and last sensor message."""
        wall = self.last_sensor_wall_s - self.first_sensor_wall_s
        sim = self.last_sim_time_s - self.first_sim_time_s
        return sim / wall if wall > 0.0 else math.nan

    def as_dict(self) -> dict[str, Any]:
        """JSON-friendly summary (timing in µs: median, p99, max)."""
        cyc = latency_stats(self.cycle_s)
        proc = latency_stats(self.processing_s)
        return {
            "sensor_messages": self.sensor_messages,
            "control_updates": self.control_updates,
            "sim_time_s": [self.first_sim_time_s, self.last_sim_time_s],
            "wall_time_s": self.last_sensor_wall_s - self.first_sensor_wall_s,
            "realtime_factor": self.realtime_factor,
            "hellos_sent": self.hellos_sent,
            "datagrams_in": self.datagrams_in,
            "duplicate_sensors": self.duplicate_sensors,
            "foreign_datagrams": self.foreign_datagrams,
            "answers_packed_ahead": self.answers_packed_ahead,
            "cpu_s": self.cpu_s,
            "stop_reason": self.stop_reason,
            "sensor_interval_us": {"median": cyc.median_s * 1e6, "p99": cyc.p99_s * 1e6,
                                   "max": cyc.max_s * 1e6, "count": cyc.count},
            "processing_us": {"median": proc.median_s * 1e6, "p99": proc.p99_s * 1e6,
                              "count": proc.count},
            "sensor_interval_windows": self.interval_windows(),
            "sensor_interval_recent": self.recent_intervals(),
        }

    def recent_intervals(self, count: int = 3000) -> dict[str, Any]:
        """The last ``count`` sensor intervals, each with its end on the shell's clock
        (``time.monotonic``) [whole µs, ``end_us``] and its length [µs, ``us``]: any span
        of the last ~30 s (at 100 Hz) can be judged exactly (a test's flood,
        ``tools/flood.py``). Whole microseconds, not seconds with six decimals: the same
        resolution, and an int is written without the float's shortest-repr search."""
        import numpy as np

        last = self.last_sensor_wall_s
        if not self.cycle_s or last != last:
            return {"clock": "monotonic", "end_us": [], "us": []}
        iv = np.asarray(self.cycle_s, dtype=np.float64)[-count:]
        t = last - (np.cumsum(iv[::-1]) - iv[::-1])[::-1]
        return {"clock": "monotonic", "end_us": np.round(t * 1e6).astype(np.int64).tolist(),
                "us": np.round(iv * 1e6).astype(int).tolist()}

    def interval_windows(self, window_s: float = 1.0) -> dict[str, Any]:
        """The sensor interval per ``window_s`` of wall time: each window's end on the
        shell's clock (``time.monotonic``, the same in every process of the machine, so
        a test can pick the windows of its flood), the p99 and the max [µs].

        The samples' times are rebuilt from the intervals back from the last sensor
        message (the kept samples, :data:`_MAX_TIMING_SAMPLES`)."""
        import numpy as np

        out: dict[str, Any] = {"clock": "monotonic", "window_s": window_s, "end_s": [],
                               "p99_us": [], "max_us": [], "count": []}
        last = self.last_sensor_wall_s
        if not self.cycle_s or last != last:
            return out
        iv = np.asarray(self.cycle_s, dtype=np.float64)
        t = last - (np.cumsum(iv[::-1]) - iv[::-1])[::-1]  # each interval's end
        edges = np.arange(t[0] + window_s, t[-1] + window_s, window_s)
        idx = np.searchsorted(t, edges, side="left")
        start = 0
        for end_s, stop in zip(edges.tolist(), idx.tolist(), strict=True):
            chunk = iv[start:stop]
            start = stop
            if chunk.size == 0:
                continue
            out["end_s"].append(end_s)
            out["p99_us"].append(float(np.percentile(chunk, 99.0)) * 1e6)
            out["max_us"].append(float(chunk.max()) * 1e6)
            out["count"].append(int(chunk.size))
        return out
