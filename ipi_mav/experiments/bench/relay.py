"""Delay error of the link emulator, and sweep throughput with 1 and 2 workers.

``link_delay_error_us``: ``ipi-mav link`` at D = 1, 10, 100 ms
(:func:`ipi_mav.link.accuracy.measure_relay`: error = arrival − send − D, two
loopback hops included). ``sweep_per_min``: :func:`ipi_mav.experiments.sweep.run_sweep`
of short lockstep IPDT points with 1 and with 2 workers, experiments per wall minute.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from ipi_mav.errors import SimulationError

__all__ = ["measure_link", "measure_sweep"]


def measure_link(work: Path, count: int) -> dict[str, Any]:
    """The link emulator's delay error at D = 1, 10, 100 ms (``count`` datagrams each)."""
    from ipi_mav.link import accuracy as acc

    out: dict[str, Any] = {}
    for d_ms in (1.0, 10.0, 100.0):
        row = acc.measure_relay(d_ms * 1e-3, count=count, interval_s=0.004, spin_us=1000.0,
                                workdir=work)
        out[f"{d_ms:g}ms"] = {"p50": float(row["p50_us"]), "p99": float(row["p99_us"]),
                              "max": float(row["max_us"]), "n": int(row["n"]),
                              "lost": int(row["lost"]),
                              # arrival = the kernel's receive timestamp at the measuring end
                              "receiver": str(row.get("receiver", "")),
                              "hold_p99_us": row.get("hold_p99_us")}
    return out


def measure_sweep(work: Path, points: int, sim_s: float, *,
                  programs: bool = False) -> dict[str, Any]:
    """Experiments per minute with 1 and 2 workers: the default executor (lockstep points
    in-process), or with ``programs`` every point as sim + autopilot processes."""
    from ipi_mav.experiments.sweep import SweepPoint, run_point_sitl, run_sweep

    out: dict[str, Any] = {"executor": "programs" if programs else "default (in-process)"}
    tag = "-programs" if programs else ""
    for workers in (1, 2):
        grid = [SweepPoint(vehicle="ipdt", duration_s=sim_s, step_time_s=min(5.0, sim_s / 4),
                           seed=100 * workers + i) for i in range(points)]
        t0 = time.perf_counter()
        result = run_sweep(grid, work / f"sweep{tag}-w{workers}", workers=workers,
                           executor=run_point_sitl if programs else None)
        wall = time.perf_counter() - t0
        failed = result.failed()
        if failed:
            raise SimulationError(f"sweep benchmark: {len(failed)} point(s) failed: "
                                  f"{failed[0].get('error')}")
        out[f"workers_{workers}"] = points / wall * 60.0
    out["speedup_2_over_1"] = out["workers_2"] / out["workers_1"]
    out["points"] = points
    out["sim_s_per_point"] = sim_s
    return out
