"""Did the machine keep time? For the tests that run in real time (issue 14 item 9).

A test whose result depends on the wall clock (a real-time flight's physics, a timestamp's
accuracy) measures whether the machine kept time while it ran and, when it did not, retries
once and then skips **with the measured reason**, instead of failing on a loaded 2-core
machine. When the machine kept time the test's assertions hold as always: a genuine
regression still fails.

Measures:

- :func:`sleep_lateness_s`: how late short sleeps come back (the scheduler's delay now);
- :func:`realtime_run_problem`: a real-time run's own pacing statistics (the simulator's
  overruns, the real-time factor against the speed-up asked, the autopilot's sensor
  interval against the nominal one).

:func:`fmt` formats a figure that may be missing (``None``: "n/a"), for messages.
"""

from __future__ import annotations

import math
import time
from typing import Any

__all__ = ["LATE_SLEEP_S", "fmt", "realtime_run_problem", "sleep_lateness_s"]

#: A sleep this late [s] means the machine is not keeping time for a real-time test.
LATE_SLEEP_S = 0.005


def fmt(value: Any, spec: str = ".3g") -> str:
    """``value`` formatted with ``spec``, or "n/a" if it is None or not finite."""
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "n/a"
    try:
        return format(value, spec)
    except (TypeError, ValueError):
        return str(value)


def sleep_lateness_s(samples: int = 20, sleep_s: float = 0.002) -> float:
    """The largest lateness [s] of ``samples`` sleeps of ``sleep_s`` (bounded: < 1 s of work
    unless the machine is far behind)."""
    worst = 0.0
    for _ in range(samples):
        t0 = time.perf_counter()
        time.sleep(sleep_s)
        worst = max(worst, time.perf_counter() - t0 - sleep_s)
    return worst


def realtime_run_problem(summary: dict[str, Any], *, speedup: float, rate_hz: float) -> str:
    """Why a real-time run's timing cannot be trusted ("" if it kept time).

    From its ``summary.json``: the simulator fell behind the wall clock and skipped ahead
    (``sim_overruns`` > 0), its real-time factor is more than 5 % off the speed-up, or the
    autopilot's sensor interval reached 4 nominal periods (p99) or 50 ms of wall time (max).
    """
    problems = []
    overruns = summary.get("sim_overruns")
    if overruns:
        problems.append(f"the simulator fell behind the wall clock {overruns} times")
    rtf = summary.get("sim_realtime_factor")
    if not isinstance(rtf, int | float) or abs(rtf - speedup) > 0.05 * speedup:
        problems.append(f"real-time factor {fmt(rtf)}x against x{speedup:g} asked")
    nominal_us = 1e6 / (rate_hz * speedup)
    iv = summary.get("sensor_interval_us") or {}
    p99, worst = iv.get("p99"), iv.get("max")
    if isinstance(p99, int | float) and p99 > 4.0 * nominal_us:
        problems.append(f"sensor interval p99 {p99 / 1e3:.1f} ms against "
                        f"{nominal_us / 1e3:.2f} ms nominal")
    if isinstance(worst, int | float) and worst > 5e4:
        problems.append(f"sensor interval max {worst / 1e3:.0f} ms")
    return "; ".join(problems)
