"""Where a sweep's points run: this process, a local process pool, or a Dask cluster.

In-process when ``workers == 1``, else a local pool of ``workers`` processes
(spawned, worker i's points pinned to usable CPU i % n), or, with a scheduler
address, a Dask distributed cluster (``pip install 'ipi-mav[dask]'``; imported
lazily). Each yields the result rows in the order the points finish.
"""

from __future__ import annotations

import os
from collections.abc import Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from pathlib import Path
from typing import Any

from ipi_mav.errors import ConfigError, LinkError
from ipi_mav.experiments.sweep.evaluate import evaluate_point
from ipi_mav.experiments.sweep.executors import PointExecutor, init_worker
from ipi_mav.experiments.sweep.point import SweepPoint

__all__ = ["dask_client", "default_workers", "iter_dask", "iter_local"]


def default_workers() -> int:
    """Usable cores (``os.sched_getaffinity`` where available)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


def iter_local(points: Sequence[SweepPoint], out_dir: Path, executor: PointExecutor | None,
               workers: int) -> Iterator[dict[str, Any]]:
    """The rows of ``points``: in this process (``workers == 1``) or a pool of ``workers``."""
    if workers == 1:
        for point in points:
            yield evaluate_point(point, out_dir, executor)
        return
    import multiprocessing

    ctx = multiprocessing.get_context("spawn")  # no fork of a process with threads
    # worker i pins its (lockstep) points to usable CPU i % n, so that two parallel points
    # do not fight over one core while the other idles (nor migrate between them)
    cpus = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
    with ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=init_worker,
                             initargs=(ctx.Value("i", 0), cpus)) as pool:
        pending: set[Future[dict[str, Any]]] = {
            pool.submit(evaluate_point, p, out_dir, executor) for p in points}
        while pending:
            done, pending = wait(pending, return_when=FIRST_COMPLETED)
            for fut in done:
                yield fut.result()


def dask_client(scheduler: str, timeout_s: float) -> Any:
    """A Dask ``distributed.Client`` of ``scheduler`` (``tcp://host:port``).

    Raises
    ------
    ConfigError
        Dask is not installed.
    LinkError
        The scheduler cannot be reached within ``timeout_s``.
    """
    try:
        import distributed
    except ImportError:
        raise ConfigError("--scheduler needs Dask: pip install 'ipi-mav[dask]'") from None
    dist: Any = distributed  # untyped library
    try:
        return dist.Client(scheduler, timeout=timeout_s)
    except (OSError, ValueError) as exc:
        raise LinkError(f"--scheduler {scheduler}: cannot connect within {timeout_s:g} s "
                        f"({exc}); is the scheduler running?") from None


def iter_dask(points: Sequence[SweepPoint], out_dir: Path, executor: PointExecutor | None,
              client: Any) -> Iterator[dict[str, Any]]:
    """The rows of ``points``, run on the workers of the Dask ``client``."""
    import distributed

    dist: Any = distributed
    futures = [client.submit(evaluate_point, p, out_dir, executor, pure=False) for p in points]
    for fut in dist.as_completed(futures):
        row: dict[str, Any] = fut.result()
        yield row

