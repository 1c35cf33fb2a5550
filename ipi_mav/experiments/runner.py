"""Orchestration: start ``ipi-mav sim`` and ``ipi-mav autopilot`` as two OS processes.

:func:`run_sitl` is the engine of ``ipi-mav run`` / ``demo`` (and of each point
of a sweep): it starts the simulator on a free loopback port (the simulator
binds port 0 and reports the port in its ready file), starts the autopilot
pointed at it, waits with timeouts for both to be ready, lets the autopilot fly
the schedule for ``duration_s`` of sim time, stops both **by PID** (SIGTERM,
then SIGKILL after a grace period), and collects their outputs:

``run.tlog``
    the simulator link as the autopilot saw it, sim-time stamps (pymavlink's
    ``mavlogdump.py`` reads it);
``run.csv``
    one row per control update (:mod:`ipi_mav.autopilot.runlog`);
``run.png``
    depth / stern plane / θ, q, w figure;
``truth.csv``
    the simulator's ground truth at full precision (its ``--truth-csv``);
``link.json``
    with a link emulator in the loop: its statistics (``ipi-mav link --stats-json``);
``summary.json``
    step metrics, peak stern plane, measured link latency and real-time factor.

Outputs are written to a private directory inside ``out_dir`` and renamed
into place when the run ends (``summary.json`` last,
:func:`ipi_mav.experiments.publish.publish_run`). **A failed run keeps what it
wrote** (issue 14): when a child dies, the run overruns, or SIGINT/SIGTERM stops
it, everything the children wrote (``run.csv``, ``run.tlog``, ``truth.csv`` --
salvaged from a killed simulator's temporary file --, their ``*.err`` / ``*.out``
logs, statistics and setup files) is moved into ``out_dir`` and ``summary.json``
says ``"status": "failed"`` and why (``reason``; ``failed_child``: which child,
its PID, exit code or signal, the last line of its stderr). A successful run's
summary says ``"status": "ok"``.
:class:`~ipi_mav.experiments.processes.SitlProcesses` is the lower-level handle (also
behind :mod:`ipi_mav.api` and ``ipi-mav up``): the child processes with their ports,
logs and a clean ``stop()``.

**Configuration**: the :class:`~ipi_mav.experiments.specs.RunSpec` becomes each
process's typed setup in one step (:func:`ipi_mav.experiments.specs.flight_configs`),
written as JSON into the work directory and passed as ``ipi-mav sim --config
sim.config.json`` (``autopilot.config.json``, ``link.config.json``), with
``RunSpec.sim_args`` / ``autopilot_args`` beside it (they override what they set). The
in-process flight builds its cores from the same setups with the same builders.

This module keeps the names it always had (``RunSpec``, ``LinkSpec``, ``RunResult``,
``SitlProcesses``, ``idlest_cpu``, ``link_argv``); they live in
:mod:`~ipi_mav.experiments.specs`, :mod:`~ipi_mav.experiments.processes`,
:mod:`~ipi_mav.experiments.publish` and :mod:`ipi_mav.affinity`.

**Link emulator in the loop** (``RunSpec.link``, a :class:`LinkSpec`): a third
process, ``ipi-mav link``, between the autopilot and the simulator. Start-up
order, every port chosen by the kernel (port 0 + ready files): the simulator,
then the link forwarding to the port the simulator reported, then the
autopilot pointed at the port the link reported. The link's statistics
(datagrams in / out / dropped / reordered per direction) go into
``summary.json`` under ``link``.

**Start-up**: the autopilot (and the link) are *pre-started* together with the
simulator: their interpreters import their modules at once and get their command
lines (their setup files, with the port of their peer) as soon as that peer is ready
(a 20 s lockstep ipdt run: 0.93 s of wall time against 1.24 s started one after the other, medians
of 6 interleaved; most of a short sweep point is start-up).

**CPU pinning** (``RunSpec.cpu``, Linux only): ``"none"`` (default) leaves the
children to the scheduler; an integer pins them to that CPU; ``"auto"`` places a
lockstep run's children as measured once per host (:mod:`ipi_mav.placement`: both on
the idlest CPU, or one CPU each; ``summary.json`` ``placement``) (a real-time run
is not pinned by ``"auto"``: its simulator and link busy-wait to hold the wall
clock and want a core each). Pinning changes no output (lockstep is
bit-reproducible whatever the timing). When it pays: for **parallel** runs (a
sweep pins worker *i*'s runs to CPU *i* mod *n*: 2 workers gave 1.80x the
throughput of one, against 1.47x unpinned, measured interleaved on this 2-core
machine); **not** for a single run on an otherwise idle machine, where the
shells' work that is off the serial critical path (log writes after each answer)
overlaps with the peer's on the second core (NPS AUV II lockstep, 100 s: 47-59x
real time unpinned against 32-34x pinned, interleaved, same load).

Latency: the simulator measures the per-cycle round trip from the sensor
``time_usec`` the autopilot echoes in ``HIL_ACTUATOR_CONTROLS`` and reports it
in its statistics file; the autopilot reports its processing time (sensor in to
actuator out) and the sensor inter-arrival time. The **lockstep real-time
factor** is the simulated time divided by the wall time between the first and
the last sensor message the autopilot received (start-up excluded).
"""

from __future__ import annotations

import os
import shutil
import tempfile
import time
from pathlib import Path
from typing import Any

from ipi_mav.affinity import idlest_cpu
from ipi_mav.errors import ConfigError, SimulationError
from ipi_mav.experiments.processes import SitlProcesses, load_json, tail
from ipi_mav.experiments.publish import (
    RunResult,
    emulator_summary,
    link_summary,
    publish_run,
    spec_summary,
)
from ipi_mav.experiments.specs import LinkSpec, RunSpec, flight_configs, link_argv
from ipi_mav.fileio import atomic_write_json, remove_stale_temps, salvage_temp

__all__ = ["LinkSpec", "RunResult", "RunSpec", "SitlProcesses", "idlest_cpu", "link_argv",
           "run_sitl"]


def run_sitl(spec: RunSpec, out_dir: str | os.PathLike[str], *, plot: bool = True,
             title: str | None = None) -> RunResult:
    """Fly ``spec`` with two real processes over UDP loopback; write the outputs to ``out_dir``.

    Returns
    -------
    RunResult
        Paths and the summary (also written as ``summary.json``).

    Raises
    ------
    LinkTimeout, SimulationError
        A process did not start, failed, or the run overran its wall budget. What
        the children wrote is kept in ``out_dir`` with a failed ``summary.json``
        (:func:`keep_failed_run`).
    """
    if spec.schedule is None or spec.duration_s is None:
        raise ConfigError("run_sitl needs a depth schedule and a duration "
                          "(use SitlProcesses for an open-ended session)")
    out = Path(out_dir)
    flight_configs(spec, work=out)  # every child's setup is valid before anything is created
    out.mkdir(parents=True, exist_ok=True)
    remove_stale_temps(out)
    work = Path(tempfile.mkdtemp(prefix=".ipi-mav-run-", dir=out))
    procs = SitlProcesses(spec, work, duration_s=spec.duration_s)
    t0 = time.monotonic()
    try:
        with procs:
            procs.wait_autopilot(spec.wall_budget_s())
            # The simulator ends one exchange after the autopilot's last answer; let it
            # finish its ground-truth file itself rather than be stopped mid-write. Through
            # a link in lockstep it waits for an answer that cannot come (it runs longer than
            # the autopilot, see specs.sim_setup): stop it (it writes its files on SIGTERM).
            procs.wait_sim(0.2 if spec.link is not None and spec.lockstep else 10.0)
        wall_s = time.monotonic() - t0
        link_stats = procs.link_stats()
        if spec.link is not None and link_stats is None:
            raise SimulationError("the link emulator wrote no statistics: "
                                  f"{tail(work / 'link.err') or 'no error output'}")
        sim_stats = load_json(work / "sim.json")
        ap_stats = load_json(work / "autopilot.json")
        extra = {**spec_summary(spec), "run_wall_time_s": wall_s, "cpu": procs.cpu,
                 "placement": procs.placement,
                 **link_summary(sim_stats, ap_stats)}
        if spec.link is not None and link_stats is not None:
            extra["link"] = emulator_summary(spec, link_stats)
        if "autotune" in ap_stats:
            extra["autotune"] = ap_stats["autotune"]
        return publish_run(spec, work, out, extra=extra, plot=plot, title=title)
    except BaseException as exc:
        procs.stop()
        keep_failed_run(spec, procs, out, reason=_reason(exc),
                        wall_s=time.monotonic() - t0)
        raise
    finally:
        shutil.rmtree(work, ignore_errors=True)


def _reason(exc: BaseException) -> str:
    if isinstance(exc, KeyboardInterrupt):
        return f"interrupted ({exc or 'SIGINT'})"
    return f"{type(exc).__name__}: {exc}" if not str(exc) else str(exc)


def keep_failed_run(spec: RunSpec, procs: SitlProcesses, out: Path, *, reason: str,
                    wall_s: float) -> dict[str, Any]:
    """Move what a failed run's children wrote into ``out`` and write its ``summary.json``.

    Kept: every file of the work directory (a killed simulator's truth rows are salvaged
    from its temporary file first, :func:`ipi_mav.fileio.salvage_temp`), ready files
    aside. The summary: ``status`` ``"failed"``, ``reason``, ``failed_child``
    (:meth:`~ipi_mav.experiments.processes._Child.failure_info` of the child whose end
    stopped the run; None if none did), ``files`` (kept), the run's settings and wall time.
    """
    work = procs.work_dir
    if procs.sim is not None and not (work / "truth.csv").exists():
        salvage_temp(work / "truth.csv", procs.sim.pid)
    remove_stale_temps(work)
    kept: list[str] = []
    for path in sorted(work.iterdir()) if work.is_dir() else []:
        if path.is_file() and not path.name.startswith(".") and path.suffix != ".ready":
            os.replace(path, out / path.name)
            kept.append(path.name)
    failed = procs.failed.failure_info() if procs.failed is not None else None
    summary = {"status": "failed", "reason": reason, "failed_child": failed,
               "files": kept, **spec_summary(spec), "run_wall_time_s": wall_s}
    atomic_write_json(out / "summary.json", summary, indent=2)
    return summary
