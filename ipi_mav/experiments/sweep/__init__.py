"""Latency-vs-performance sweeps: a grid of ``run`` experiments, measured beside theory.

A sweep is the Cartesian product of values of named **axes**
(:data:`AXES`: link delay, jitter and loss, ``zeta``, ``k`` or ``wn``, speed,
setpoint step, vehicle, timing mode, ...). Each point is resolved
(:meth:`SweepPoint.resolved`: vehicle-dependent defaults filled in, settings
that do not apply to the point normalised away, so that equal experiments are
equal points), keyed by a stable hash of its parameters (:meth:`SweepPoint.key`),
and run by a **point executor**: a picklable callable ``(point, work_dir) ->
Measurement``. :func:`run_point_sitl` is one ``ipi-mav run``: simulator and
autopilot (and the link emulator when the point has link impairments) as OS
processes on their own free loopback ports. The default, :func:`run_point`, flies
a lockstep point in-process instead (:mod:`ipi_mav.experiments.inprocess`: the same cores,
MAVLink bytes, byte-identical results, one CPU per point) and a real-time point
as :func:`run_point_sitl` does. Tests inject their own executors.

For every point the row also gets the prediction of the identified IPDT model
with the total dead time (:mod:`ipi_mav.control.predict`: simulated metrics, critical
dead time, delay margin) and the measured response's stability verdict
(:func:`ipi_mav.control.predict.classify_stability`, rule in that module).

Results: ``OUT/results.json`` (metadata: versions of ipi-mav, pymavlink, numpy,
python; the grid; the rows keyed by point) and ``OUT/results.csv`` (one row per
point, columns :data:`CSV_COLUMNS`, unit-suffixed names), both rewritten
atomically (temp file + ``os.replace``) after every finished point. **Resuming**:
a rerun with the same ``OUT`` skips every point whose key already has a row with
``status == "ok"``; failed points are run again; rows of points that are not in
the current grid are kept (so a grid can be refined around a boundary without
losing earlier points). A failed point is a row with ``status = "failed"`` and
its ``error``, never dropped. Run artefacts of point KEY go to
``OUT/points/KEY/`` (``run.csv``, ``run.tlog``, ``truth.csv``, ``summary.json``;
``run.png`` with ``plots=True``).

Execution: in-process when ``workers == 1``, else a local process pool of
``workers`` processes (default: the usable cores; a lockstep point keeps one core
busy in-process, about one and a half as programs; worker i's points run on CPU
i % ncpu), or, with ``scheduler``, a
Dask distributed cluster (``pip install 'ipi-mav[dask]'``; imported lazily).
On a multi-machine cluster ``OUT`` must be on a file system the workers share
for the per-point artefacts; the rows themselves come back to the client.

Modules: :mod:`~ipi_mav.experiments.sweep.axes` (the axes),
:mod:`~ipi_mav.experiments.sweep.point` (:class:`SweepPoint`, its key),
:mod:`~ipi_mav.experiments.sweep.grid` (:class:`SweepGrid`, ``--set``, TOML),
:mod:`~ipi_mav.experiments.sweep.executors` (:func:`run_point`, :func:`run_point_sitl`),
:mod:`~ipi_mav.experiments.sweep.evaluate` (one point's row),
:mod:`~ipi_mav.experiments.sweep.pool` (this process, a local pool, Dask),
:mod:`~ipi_mav.experiments.sweep.run` (:func:`run_sweep`, resuming),
:mod:`~ipi_mav.experiments.sweep.results` (``results.json``, ``results.csv``),
:mod:`~ipi_mav.experiments.sweep.analysis` (:func:`stability_boundary`,
:func:`compare_at_dead_time`).
"""

from ipi_mav.experiments.sweep.analysis import compare_at_dead_time, stability_boundary
from ipi_mav.experiments.sweep.axes import AXES, Axis
from ipi_mav.experiments.sweep.evaluate import evaluate_point
from ipi_mav.experiments.sweep.executors import (
    Measurement,
    PointExecutor,
    link_argv,
    link_spec,
    run_point,
    run_point_sitl,
)
from ipi_mav.experiments.sweep.grid import SweepGrid, load_grid_toml, parse_set
from ipi_mav.experiments.sweep.point import KEY_SCHEMA, SweepPoint
from ipi_mav.experiments.sweep.pool import default_workers
from ipi_mav.experiments.sweep.results import CSV_COLUMNS, SweepResult
from ipi_mav.experiments.sweep.run import run_sweep

__all__ = [
    "AXES",
    "CSV_COLUMNS",
    "KEY_SCHEMA",
    "Axis",
    "Measurement",
    "PointExecutor",
    "SweepGrid",
    "SweepPoint",
    "SweepResult",
    "compare_at_dead_time",
    "default_workers",
    "evaluate_point",
    "link_argv",
    "link_spec",
    "load_grid_toml",
    "parse_set",
    "run_point",
    "run_point_sitl",
    "run_sweep",
    "stability_boundary",
]
