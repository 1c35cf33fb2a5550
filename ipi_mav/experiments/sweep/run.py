"""``run_sweep``: run every point of a grid not already done, saving after each point.

**Resuming**: a rerun with the same ``OUT`` skips every point whose key already
has a row with ``status == "ok"``; failed points are run again; rows of points
that are not in the current grid are kept (so a grid can be refined around a
boundary without losing earlier points).
"""

from __future__ import annotations

import functools
import os
import sys
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import IO, Any

from ipi_mav.errors import ConfigError
from ipi_mav.experiments.sweep.executors import PointExecutor, run_point
from ipi_mav.experiments.sweep.grid import SweepGrid
from ipi_mav.experiments.sweep.point import KEY_SCHEMA, SweepPoint
from ipi_mav.experiments.sweep.pool import dask_client, default_workers, iter_dask, iter_local
from ipi_mav.experiments.sweep.results import SweepResult, versions

__all__ = ["run_sweep"]


class _Progress:
    """A one-line progress report on a stream (``\\r``-rewritten on a terminal)."""

    def __init__(self, total: int, stream: IO[str] | None) -> None:
        self.total = total
        self.stream = stream
        self.done = 0
        self.failed = 0
        self.t0 = time.monotonic()
        self.tty = bool(stream is not None and getattr(stream, "isatty", lambda: False)())

    def update(self, row: Mapping[str, Any]) -> None:
        self.done += 1
        if row.get("status") != "ok":
            self.failed += 1
        if self.stream is None:
            return
        elapsed = time.monotonic() - self.t0
        eta = elapsed / self.done * (self.total - self.done)
        stable = row.get("stable")
        verdict = "" if stable is None else (" stable" if stable else " UNSTABLE")
        line = (f"sweep: {self.done}/{self.total} points ({self.failed} failed), "
                f"{elapsed:.0f} s, eta {eta:.0f} s; last {row.get('key')} "
                f"link {row.get('link_delay_s')} s {row.get('status')}{verdict}")
        end = "" if self.tty and self.done < self.total else "\n"
        self.stream.write(("\r" if self.tty else "") + line + end)
        self.stream.flush()


def run_sweep(
    grid: SweepGrid | Sequence[SweepPoint],
    out_dir: str | os.PathLike[str],
    *,
    executor: PointExecutor | None = None,
    workers: int | None = None,
    scheduler: str | None = None,
    progress: IO[str] | None = None,
    connect_timeout_s: float = 30.0,
    plots: bool = False,
) -> SweepResult:
    """Run every point of ``grid`` not already done in ``out_dir``; save after each point.

    Parameters
    ----------
    grid : SweepGrid or sequence of SweepPoint
        The experiments.
    out_dir : path
        ``results.json``, ``results.csv`` and ``points/KEY/`` go here (created).
    executor : PointExecutor, optional
        Runs one point; default :func:`.executors.run_point` (lockstep points in-process,
        real-time points as programs; ``run_point_sitl``: every point as programs); a
        module-level function when ``workers > 1`` or with ``scheduler`` (picklable).
    workers : int, optional
        Local processes (default: the usable cores); 1 runs in this process.
    scheduler : str, optional
        Address of a Dask distributed scheduler (``tcp://host:port``); the points run
        on its workers instead of locally.
    progress : text stream, optional
        Where the progress line goes (e.g. ``sys.stderr``); None: silent.
    connect_timeout_s : float
        Bound on connecting to the Dask scheduler [s].
    plots : bool
        With the default executor: also write each point's ``run.png`` (off by default).

    Returns
    -------
    SweepResult
        All rows in ``out_dir`` (earlier runs' included), with ``ran`` / ``skipped``.

    Raises
    ------
    ConfigError
        Bad grid, ``workers < 1``, unreadable earlier results, Dask not installed.
    LinkError
        The Dask scheduler cannot be reached in ``connect_timeout_s`` (nothing written).
    """
    points = grid.points() if isinstance(grid, SweepGrid) else [p.resolved() for p in grid]
    if executor is None and plots:
        executor = functools.partial(run_point, plot=True)
    if workers is not None and workers < 1:
        raise ConfigError(f"--workers {workers}: must be >= 1")
    out = Path(out_dir)
    result = SweepResult.load(out)
    client = None if scheduler is None else dask_client(scheduler, connect_timeout_s)
    try:
        return _run(points, grid, result, out, executor, workers, client, scheduler, progress)
    finally:
        if client is not None:
            client.close()


def _run(points: list[SweepPoint], grid: SweepGrid | Sequence[SweepPoint], result: SweepResult,
         out: Path, executor: PointExecutor | None, workers: int | None, client: Any,
         scheduler: str | None, progress: IO[str] | None) -> SweepResult:
    out.mkdir(parents=True, exist_ok=True)
    todo = [p for p in points if result.rows.get(p.key(), {}).get("status") != "ok"]
    result.skipped = len(points) - len(todo)
    result.meta = {
        "tool": "ipi-mav sweep",
        "versions": versions(),
        "grid": grid.as_dict() if isinstance(grid, SweepGrid) else None,
        "points": [p.key() for p in points],
        "seeds": sorted({p.seed for p in points}),
        "key_schema": KEY_SCHEMA,
        "started_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "command": " ".join(sys.argv),
        "scheduler": scheduler,
    }
    result.save()
    bar = _Progress(len(todo), progress)
    if todo:
        if client is not None:
            rows = iter_dask(todo, out, executor, client)
        else:
            n = min(workers or default_workers(), len(todo))
            rows = iter_local(todo, out, executor, n)
        for row in rows:
            result.rows[row["key"]] = row
            result.ran += 1
            result.save()
            bar.update(row)
    result.meta["finished_utc"] = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
    result.save()
    return result

