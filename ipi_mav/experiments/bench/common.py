"""The bench's statistics (percentiles, spread over trials) and process probes (CPU, RSS)."""

from __future__ import annotations

import contextlib
import json
import math
import os
import platform
import resource
import subprocess
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from ipi_mav.errors import LinkTimeout, SimulationError

__all__ = ["RssTracker", "children_cpu_s", "cpu_s", "dist", "machine", "pct", "spread",
           "stop_child", "vm_hwm_mb", "wait_file"]


def pct(values: Sequence[float], q: float) -> float:
    """Percentile ``q`` in [0, 100] by linear interpolation (NaN when empty)."""
    xs = sorted(float(v) for v in values if math.isfinite(v))
    if not xs:
        return math.nan
    pos = (len(xs) - 1) * q / 100.0
    lo = math.floor(pos)
    hi = min(lo + 1, len(xs) - 1)
    return xs[lo] + (xs[hi] - xs[lo]) * (pos - lo)


def spread(values: Sequence[float]) -> dict[str, Any]:
    """Median and p10/p90 of per-trial values, plus the values themselves."""
    return {"median": pct(values, 50.0), "p10": pct(values, 10.0),
            "p90": pct(values, 90.0), "trials": [float(v) for v in values]}


def dist(samples: Sequence[float]) -> dict[str, Any]:
    """p50/p99/max of a sample distribution (e.g. latencies)."""
    return {"p50": pct(samples, 50.0), "p99": pct(samples, 99.0),
            "max": max(samples) if samples else math.nan, "n": len(samples)}


# ----------------------------------------------------------------------------- processes


def vm_hwm_mb(pid: int) -> float | None:
    """Peak resident set (VmHWM) of ``pid`` in MB, or None if unreadable."""
    try:
        with open(f"/proc/{pid}/status", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024.0
    except (OSError, ValueError, IndexError):
        return None
    return None


def cpu_s(pid: int) -> float:
    """User + system CPU time of ``pid`` so far [s] (``/proc/PID/stat``; 0 if gone)."""
    try:
        with open(f"/proc/{pid}/stat", encoding="ascii") as fh:
            fields = fh.read().rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        return 0.0
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def children_cpu_s() -> float:
    """User + system CPU time of every waited-for child of this process so far [s]."""
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ru.ru_utime + ru.ru_stime


class RssTracker:
    """Largest VmHWM seen per role (sim, autopilot, ...), in MB."""

    def __init__(self) -> None:
        self.peak: dict[str, float] = {}

    def sample(self, role: str, pid: int) -> None:
        """Note ``pid``'s VmHWM under ``role`` if it is the largest seen."""
        mb = vm_hwm_mb(pid)
        if mb is not None and mb > self.peak.get(role, 0.0):
            self.peak[role] = mb


def wait_file(path: Path, proc: subprocess.Popen[bytes], timeout_s: float) -> dict[str, Any]:
    """The JSON object a child writes to its ready file ``path``.

    Raises
    ------
    SimulationError
        The child exited first.
    LinkTimeout
        No ready file within ``timeout_s``.
    """
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        with contextlib.suppress(FileNotFoundError, json.JSONDecodeError):
            data = json.loads(path.read_text(encoding="utf-8"))
            if isinstance(data, dict):
                return data
        if proc.poll() is not None:
            raise SimulationError(f"bench child {proc.args!r} exited early "
                                  f"(code {proc.returncode})")
        time.sleep(0.02)
    raise LinkTimeout(f"bench child {proc.args!r} was not ready within {timeout_s:g} s")


def stop_child(proc: subprocess.Popen[bytes], grace_s: float = 5.0) -> None:
    """Terminate ``proc`` if it still runs (kill after ``grace_s``), and reap it."""
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=grace_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=grace_s)


def machine() -> dict[str, Any]:
    """The machine and software the figures were taken on, and the date."""
    cpu = "unknown"
    with contextlib.suppress(OSError), open("/proc/cpuinfo", encoding="utf-8",
                                            errors="replace") as fh:
        for line in fh:
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    try:
        from importlib.metadata import version
        pymav = version("pymavlink")
    except Exception:  # metadata missing: not fatal for a benchmark
        pymav = "unknown"
    return {"nproc": os.cpu_count(), "usable_cpus": len(os.sched_getaffinity(0)),
            "cpu_model": cpu, "python": platform.python_version(),
            "implementation": platform.python_implementation(), "pymavlink": pymav,
            "date_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}

