"""``run_bench``: every measurement in one process run, as a sequence of named parts."""

from __future__ import annotations

import os
import resource
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from ipi_mav.experiments.bench.common import RssTracker, machine
from ipi_mav.experiments.bench.config import BenchConfig
from ipi_mav.experiments.bench.inprocess import measure_inprocess
from ipi_mav.experiments.bench.lockstep import measure_lockstep
from ipi_mav.experiments.bench.micro import measure_micro
from ipi_mav.experiments.bench.ratios import measure_inprocess_logs, ratio_figures
from ipi_mav.experiments.bench.realtime import measure_realtime
from ipi_mav.experiments.bench.relay import measure_link, measure_sweep
from ipi_mav.experiments.bench.report import targets

__all__ = ["run_bench"]


class _Parts:
    """Wall time of each named part (from its note to the next), and the progress notes."""

    def __init__(self, progress: Callable[[str], None] | None) -> None:
        self.progress = progress
        self.wall_s: dict[str, float] = {}
        self._since = time.perf_counter()
        self._name = ""

    def note(self, text: str) -> None:
        """End the current part, start part ``text`` ("" ends the last one)."""
        now = time.perf_counter()
        if self._name:
            self.wall_s[self._name] = now - self._since
        self._since, self._name = now, text
        if self.progress is not None and text:
            self.progress(text)


def run_bench(config: BenchConfig | None = None, *,
              progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Measure everything (see :mod:`ipi_mav.experiments.bench`); return a JSON-ready dict.

    Parameters
    ----------
    config
        What to measure; default :class:`BenchConfig()` (the full run, < 2 min).
    progress
        Called with a short note as each part starts (e.g. ``print`` to stderr).

    Raises
    ------
    LinkTimeout, SimulationError
        A child process did not start, answer or finish.
    """
    cfg = config if config is not None else BenchConfig()
    t_start = time.perf_counter()
    parts = _Parts(progress)
    res: dict[str, Any] = {"config": {k: getattr(cfg, k) for k in cfg.__dataclass_fields__},
                           "machine": machine(), "load_avg_start": list(os.getloadavg())}
    rss = RssTracker()
    with tempfile.TemporaryDirectory(prefix="ipi-mav-bench-") as tmp:
        work = Path(tmp)
        parts.note("raw floor + lockstep loop")  # interleaved, trial by trial
        res.update(measure_lockstep(cfg, work, rss))
        parts.note("in-process loop")
        res.update(measure_inprocess(cfg))
        parts.note("in-process loop with the programs' logs")
        res.update(measure_inprocess_logs(cfg, work, res.get("lockstep_model_backend")))
        parts.note("model step and codec")
        res.update(measure_micro(cfg))
        parts.note("real-time pacing at 100 Hz")
        res.update(measure_realtime(cfg, work, rss))
        parts.note("link emulator delay error")
        res["link_delay_error_us"] = measure_link(work, cfg.link_count)
        parts.note("sweep throughput")
        res["sweep_per_min"] = measure_sweep(work, cfg.sweep_points, cfg.sweep_sim_s)
        # the same points as programs (2 of them: the bench's two-minute budget)
        res["sweep_programs_per_min"] = measure_sweep(work, 2, cfg.sweep_sim_s, programs=True)
    parts.note("")
    res["part_wall_s"] = parts.wall_s
    rss.peak["bench"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    rss.peak["children_max"] = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024.0
    res["rss_mb"] = rss.peak
    res["load_avg_end"] = list(os.getloadavg())
    res["wall_time_s"] = time.perf_counter() - t_start
    res["ratios"] = ratio_figures(res)
    res["targets"] = targets(res)
    return res
