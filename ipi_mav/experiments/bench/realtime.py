"""Real-time pacing: ``ipi-mav sim --realtime`` at 100 Hz answered by this process.

This process is the sim's autopilot (an
:class:`~ipi_mav.autopilot.core.AutopilotCore` answering every sensor message). It
sleeps in ``recv`` and times each HIL_SENSOR by the kernel's receive timestamp
(``SO_TIMESTAMPNS``, :meth:`~ipi_mav.mavlink.transport.UdpTransport.recv_stamped`;
on loopback the kernel stamps the datagram as the sim sends it), so neither its own
wake-up nor a busy-poll of its own is in the figure: period error = |arrival
interval − sim-time interval|; lateness = arrival − the sim-time schedule anchored
at the earliest arrival. Both include one loopback hop.

Why not a busy-polling receiver (the first version of this measurement, kept as
``receiver="spin"``): on a VM whose vCPUs share the host's cores, a busy vCPU delays
the other vCPU's wake-ups from idle. Measured on a 2-vCPU AMD EPYC host (an 8 ms
``select`` on CPU 1, 500 sleeps): p99 lateness 0.36 ms with CPU 0 idle, 2.4 ms with
CPU 0 in a busy loop; the receiver's 2 ms spin before each sensor message made the
sim's own sleeps overshoot by 1-3.5 ms at p90 and the measured period error p99
2.9-4.4 ms, against 0.4-1.8 ms with the stamped, sleeping receiver in the same hour.
Where the kernel does not stamp (not Linux), the receiver spins as before.

The run is repeated ``trials`` times (``BenchConfig.realtime_trials``): the host's
wake-up latency changes from minute to minute, so one 5 s run's p99 (its 5th-worst
period) is not a figure; the result is the pooled distribution and each trial's p99.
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
from ipi_mav.experiments.bench.common import RssTracker, dist, pct, stop_child, wait_file
from ipi_mav.experiments.bench.config import PERIOD_S, RATE_HZ, BenchConfig

__all__ = ["measure_realtime"]

_Arrivals = list[tuple[int, float]]  # (HIL_SENSOR time_usec, arrival [s, perf_counter])


def measure_realtime(cfg: BenchConfig, work: Path, rss: RssTracker) -> dict[str, Any]:
    """``realtime_period_error_us``, ``realtime_lateness_us`` (pooled over the trials,
    with each trial's p99 and the receiver used), and both again with the sim's spin
    window at 5 ms (``..._spin5ms_us``, one trial)."""
    trials = [_realtime(work, cfg.realtime_s, rss) for _ in range(cfg.realtime_trials)]
    res = {"realtime_period_error_us": _pooled(trials, "period_error"),
           "realtime_lateness_us": _pooled(trials, "lateness")}
    # the same with the sim's sleep-then-spin window at its maximum (5 ms of each
    # 10 ms period busy): covers wake-ups from idle longer than the default adaptive
    # window (at most 3 ms) allows
    rt5 = _realtime(work, cfg.realtime_s, rss, ("--realtime-spin-us", "5000"))
    res["realtime_period_error_spin5ms_us"] = _pooled([rt5], "period_error")
    res["realtime_lateness_spin5ms_us"] = _pooled([rt5], "lateness")
    return res


def _pooled(trials: list[dict[str, Any]], key: str) -> dict[str, Any]:
    """The trials' samples of ``key`` pooled (p50, p99, max, n), each trial's p99, their
    median, and the receiver."""
    out: dict[str, Any] = dist([v for t in trials for v in t[key]])
    p99s = [pct(t[key], 99.0) for t in trials]
    out["trial_p99"] = p99s
    out["trial_p99_median"] = pct(p99s, 50.0)
    out["receiver"] = trials[0]["receiver"]
    return out


def _realtime(work: Path, duration_s: float, rss: RssTracker,
              sim_args: Sequence[str] = ()) -> dict[str, Any]:
    """``ipi-mav sim --realtime`` at 100 Hz, answered by an in-process AutopilotCore:
    the samples of period error and lateness [µs] and the receiver used."""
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
        arrivals, receiver = _answer(proc, int(info["port"]), duration_s, rss)
    finally:
        stop_child(proc)
    if len(arrivals) < 20:
        raise SimulationError(f"real-time run: only {len(arrivals)} sensor messages arrived")
    arrivals = arrivals[5:]  # the sim's start-up phase
    period_err = [abs((b[1] - a[1]) - (b[0] - a[0]) / 1e6) * 1e6
                  for a, b in itertools.pairwise(arrivals)]
    offsets = [t_arr - t_us / 1e6 for t_us, t_arr in arrivals]
    base = min(offsets)
    return {"period_error": period_err, "lateness": [(o - base) * 1e6 for o in offsets],
            "receiver": receiver}


def _answer(proc: subprocess.Popen[bytes], port: int, duration_s: float,
            rss: RssTracker) -> tuple[_Arrivals, str]:
    """Be the sim's autopilot until it ends; return each HIL_SENSOR's (sim µs, arrival
    s) and the receiver: ``"kernel timestamps"`` or ``"spin"`` (no stamps here)."""
    from ipi_mav.autopilot.core import AutopilotConfig, AutopilotCore
    from ipi_mav.mavlink.codec import MavCodec
    from ipi_mav.mavlink.transport import UdpTransport

    arrivals: _Arrivals = []
    core = AutopilotCore(AutopilotConfig(lockstep=False))
    codec = MavCodec(system_id=1, component_id=1)
    clock = time.perf_counter
    with UdpTransport(port=0, peer=("127.0.0.1", port), kernel_timestamps=True) as tr:
        stamped = tr.kernel_timestamps
        for m in core.hello():
            tr.send(codec.encode(m))
        last_hello = clock()
        end = last_hello + duration_s + 30.0
        t0_wall: float | None = None
        t0_us = 0
        next_us = 0
        while proc.poll() is None and clock() < end:
            now = clock()
            if t0_wall is None or stamped:
                timeout = 0.05
            else:  # no kernel stamps: sleep to 2 ms before the next one, then spin
                expect = t0_wall + (next_us - t0_us) / 1e6
                timeout = expect - now - 0.002 if expect - now > 0.002 else 0.0
            got = tr.recv_stamped(timeout)
            if got is None:
                if t0_wall is None and now - last_hello > 0.2:
                    for m in core.hello():
                        tr.send(codec.encode(m))
                    last_hello = now
                continue
            data, _source, t_arr = got
            for msg in codec.feed(data):
                if msg.get_type() == "HIL_SENSOR":
                    t_us = int(msg.time_usec)
                    # anchored on the earliest arrival so far (sim time -> wall)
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
    return arrivals, "kernel timestamps" if stamped else "spin"
