"""Parallel sweep points with the link emulator in the loop: real processes, no port race.

With the programs executor (:func:`ipi_mav.experiments.sweep.run_point_sitl`) each point is
``ipi-mav sim`` + ``ipi-mav link`` + ``ipi-mav autopilot``; every
port is the kernel's choice (port 0, reported in ready files), so points running
side by side cannot collide. Worker i pins its lockstep points to CPU i % n.
"""

from __future__ import annotations

import functools
import json
import os
from pathlib import Path

import pytest

from ipi_mav.experiments.sweep import SweepPoint, run_point_sitl, run_sweep


def _points(delays: tuple[float, ...]) -> list[SweepPoint]:
    return [SweepPoint(vehicle="ipdt", link_delay_s=d, duration_s=30.0, step_time_s=5.0,
                       sim_rate_hz=10.0, seed=i) for i, d in enumerate(delays)]


@pytest.mark.integration
def test_parallel_link_points_run_on_their_own_ports_and_cpus(tmp_path: Path) -> None:
    delays = (0.2, 0.4, 0.6, 0.8)
    result = run_sweep(_points(delays), tmp_path, workers=2, executor=run_point_sitl)
    assert not result.failed(), [r["error"] for r in result.failed()]
    rows = sorted(result.rows.values(), key=lambda r: r["link_delay_s"])
    usable = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
    cpus = set()
    for row, delay in zip(rows, delays, strict=True):
        run_dir = Path(row["run_dir"])
        summary = json.loads((run_dir / "summary.json").read_text())
        link = summary["link"]
        # the link held the actuator commands round(delay / 0.1 s) exchange periods
        assert link["lockstep"]["k_steps"] == round(delay / 0.1)
        assert row["link_delay_applied_s"] == pytest.approx(delay)
        assert link["shell"]["foreign_drops"] == 0 and link["shell"]["no_peer_drops"] == 0
        # (no assertion on summary["sim_timeouts"]: a lockstep timeout is the sim waiting
        # 1 s of wall time for an answer on a loaded machine, and with --on-timeout wait it
        # changes no output; what a port race would show is counted above as drops)
        assert not (run_dir / "run.png").exists()  # no figure unless asked
        assert row["stable"] is True
        if usable:
            assert summary["cpu"] in usable
            cpus.add(summary["cpu"])
    if len(usable) >= 2:
        assert len(cpus) == 2  # the two workers did not share a CPU


@pytest.mark.integration
def test_plots_draw_each_points_figure_and_one_worker_does_not_pin(tmp_path: Path) -> None:
    result = run_sweep(_points((0.2,)), tmp_path, workers=1,
                       executor=functools.partial(run_point_sitl, plot=True))
    assert not result.failed(), [r["error"] for r in result.failed()]
    (row,) = result.rows.values()
    run_dir = Path(row["run_dir"])
    assert (run_dir / "run.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert json.loads((run_dir / "summary.json").read_text())["cpu"] is None


@pytest.mark.integration
def test_the_default_executor_flies_lockstep_points_in_process_with_the_same_results(
        tmp_path: Path) -> None:
    """Two workers, the default executor: each lockstep point is flown in its worker (no
    child process, one CPU), and its row and files are those of the programs."""
    delays = (0.2, 0.6)
    inproc = run_sweep(_points(delays), tmp_path / "inproc", workers=2)
    progs = run_sweep(_points(delays), tmp_path / "progs", workers=2, executor=run_point_sitl)
    assert not inproc.failed() and not progs.failed()
    for key, row in inproc.rows.items():
        other = progs.rows[key]
        run_dir, other_dir = Path(row["run_dir"]), Path(other["run_dir"])
        assert json.loads((run_dir / "summary.json").read_text())["executor"] == "in-process"
        for name in ("run.csv", "run.tlog", "truth.csv"):
            assert (run_dir / name).read_bytes() == (other_dir / name).read_bytes(), name
        for col in ("rise_s", "settling_s", "overshoot_pct", "iae", "peak_stern_deg",
                    "link_delay_applied_s", "dead_time_s", "stable"):
            assert row[col] == other[col], col
        assert row["latency_median_s"] is None and other["latency_median_s"] is not None


@pytest.mark.integration
def test_a_failed_start_leaves_no_prestarted_child(tmp_path: Path) -> None:
    """The autopilot and link are pre-started with the simulator; when the simulator fails
    at start-up they are ended (by PID) and the error names the simulator."""
    from ipi_mav.autopilot.schedule import parse_depth_steps
    from ipi_mav.errors import SimulationError
    from ipi_mav.experiments.runner import LinkSpec, RunSpec, SitlProcesses

    spec = RunSpec(schedule=parse_depth_steps("0:20"), duration_s=5.0, vehicle="ipdt",
                   link=LinkSpec(loss=0.1), sim_args=("--truth-rate-hz", "-1"))
    procs = SitlProcesses(spec, tmp_path, duration_s=5.0)
    with pytest.raises(SimulationError, match="sim"):
        procs.start()
    assert procs.sim is not None and procs.autopilot is not None and procs.link is not None
    for child in (procs.sim, procs.autopilot, procs.link):
        assert child.poll() is not None  # all ended
