"""Real-time pacing: ``ipi-mav sim --realtime`` at 100 Hz answered by this process.

This process is the sim's autopilot (an
:class:`~ipi_mav.autopilot.core.AutopilotCore` answering every sensor message),
sleeping until 2 ms before each expected HIL_SENSOR and then busy-polling so
that its own wake-up latency stays out: period error = |arrival interval −
sim-time interval|; lateness = arrival − the sim-time schedule anchored at the
earliest arrival. Both include one loopback hop.
"""

from __future__ import annotations

import itertools
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from ipi_mav.errors import SimulationError
from ipi_mav.experiments.bench.common import RssTracker, dist, stop_child, wait_file
from ipi_mav.experiments.bench.config import PERIOD_S, RATE_HZ, BenchConfig

__all__ = ["measure_realtime"]


def measure_realtime(cfg: BenchConfig, work: Path, rss: RssTracker) -> dict[str, Any]:
    """``realtime_period_error_us``, ``realtime_lateness_us``, and both again with the
    sim's spin window at 5 ms (``..._spin5ms_us``)."""
    rt = _realtime(work, cfg.realtime_s, rss)
    res = {"realtime_period_error_us": rt["period_error_us"],
           "realtime_lateness_us": rt["lateness_us"]}
    # the same with the sim's sleep-then-spin window at its maximum (5 ms of each
    # 10 ms period busy): covers wake-ups from idle longer than the default adaptive
    # window (at most 3 ms) allows
    rt5 = _realtime(work, cfg.realtime_s, rss, ("--realtime-spin-us", "5000"))
    res["realtime_period_error_spin5ms_us"] = rt5["period_error_us"]
    res["realtime_lateness_spin5ms_us"] = rt5["lateness_us"]
    return res


def _realtime(work: Path, duration_s: float, rss: RssTracker,
              sim_args: Sequence[str] = ()) -> dict[str, Any]:
    """``ipi-mav sim --realtime`` at 100 Hz, answered by an in-process AutopilotCore."""
    from sim.pacing import set_timer_slack

    set_timer_slack(1000)  # this process's own sleeps end when asked, as the sim's
    tag = "-".join(a.strip("-") for a in sim_args) or "default"
    ready = work / f"rt-sim-{tag}.ready"
    ready.unlink(missing_ok=True)
    argv = [sys.executable, "-m", "ipi_mav", "sim", "--port", "0", "--ready-file", str(ready),
            "--realtime", "--speedup", "1", "--rate-hz", repr(RATE_HZ),
            "--duration-s", repr(duration_s), "--connect-timeout-s", "30", *sim_args]
    with open(work / f"rt-sim-{tag}.err", "wb") as err:
        proc = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                stderr=err)
    try:
        info = wait_file(ready, proc, 120.0)
        arrivals = _answer(proc, int(info["port"]), duration_s, rss)
    finally:
        stop_child(proc)
    if len(arrivals) < 20:
        raise SimulationError(f"real-time run: only {len(arrivals)} sensor messages arrived")
    arrivals = arrivals[5:]  # the sim's start-up phase
    period_err = [abs((b[1] - a[1]) - (b[0] - a[0]) / 1e6) * 1e6
                  for a, b in itertools.pairwise(arrivals)]
    offsets = [t_arr - t_us / 1e6 for t_us, t_arr in arrivals]
    base = min(offsets)
    lateness = [(o - base) * 1e6 for o in offsets]
    return {"period_error_us": dist(period_err), "lateness_us": dist(lateness)}


def _answer(proc: subprocess.Popen[bytes], port: int, duration_s: float,
            rss: RssTracker) -> list[tuple[int, float]]:
    """Be the sim's autopilot until it ends; return each HIL_SENSOR's (sim µs, arrival s)."""
    from ipi_mav.autopilot.core import AutopilotConfig, AutopilotCore
    from ipi_mav.mavlink.codec import MavCodec
    from ipi_mav.mavlink.transport import UdpTransport

    arrivals: list[tuple[int, float]] = []
    core = AutopilotCore(AutopilotConfig(lockstep=False))
    codec = MavCodec(system_id=1, component_id=1)
    clock = time.perf_counter
    with UdpTransport(port=0, peer=("127.0.0.1", port)) as tr:
        for m in core.hello():
            tr.send(codec.encode(m))
        start = last_hello = clock()
        end = start + duration_s + 30.0
        t0_wall: float | None = None
        t0_us = 0
        next_us = 0
        window = 0.002
        while proc.poll() is None and clock() < end:
            now = clock()
            if t0_wall is None:
                got = tr.recv(0.05)
                if got is None and now - last_hello > 0.2:
                    for m in core.hello():
                        tr.send(codec.encode(m))
                    last_hello = now
            else:
                # anchored on the earliest arrival so far (sim time -> wall), so that
                # one late wake-up cannot shift the busy-poll windows after it
                expect = t0_wall + (next_us - t0_us) / 1e6
                got = tr.recv(expect - now - window) if expect - now > window else tr.recv(0.0)
            if got is None:
                continue
            t_arr = clock()
            for msg in codec.feed(got[0]):
                if msg.get_type() == "HIL_SENSOR":
                    t_us = int(msg.time_usec)
                    if t0_wall is None or t_arr - t_us / 1e6 < t0_wall - t0_us / 1e6:
                        t0_wall, t0_us = t_arr, t_us
                    arrivals.append((t_us, t_arr))
                    next_us = t_us + round(PERIOD_S * 1e6)
                for reply in core.handle(msg):
                    tr.send(codec.encode(reply))
            core.drain_records()
            if len(arrivals) % 50 == 1:
                rss.sample("realtime_sim", proc.pid)
    rss.sample("realtime_sim", proc.pid)
    return arrivals
