"""Summaries of timing samples (round trips, inter-arrival times, processing times)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

__all__ = ["LatencyStats", "latency_stats"]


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
