"""CPU affinity (Linux ``sched_setaffinity``): pin a process, pin this process, find an idle CPU.

Used by the runner (it pins its children, ``RunSpec.cpu``) and by the programs themselves
(``ipi-mav sim --cpu N``, ``ipi-mav autopilot --cpu N``). Where the platform has no
affinity API, pinning another process does nothing and pinning this one is refused.
"""

from __future__ import annotations

import contextlib
import os
import time

from ipi_mav.errors import ConfigError

__all__ = ["allowed_cpus", "idlest_cpu", "pin", "pin_self"]


def allowed_cpus(pid: int = 0) -> list[int] | None:
    """The CPUs process ``pid`` (0: this one) may run on, ascending (None: unknown)."""
    try:
        return sorted(os.sched_getaffinity(pid))
    except (OSError, AttributeError):
        return None


def pin(pid: int, cpu: int | None) -> None:
    """Run process ``pid`` on ``cpu`` only (None, a vanished process, no Linux: nothing)."""
    if cpu is None:
        return
    with contextlib.suppress(OSError, AttributeError):
        os.sched_setaffinity(pid, {cpu})


def pin_self(cpu: int | None) -> None:
    """Run this process on ``cpu`` only (None: leave it to the scheduler).

    Raises
    ------
    ConfigError
        If the CPU is not one this process may use (or affinity is not supported).
    """
    if cpu is None:
        return
    if not hasattr(os, "sched_setaffinity"):
        raise ConfigError("--cpu is not supported on this platform (no sched_setaffinity)")
    allowed = sorted(os.sched_getaffinity(0))
    if cpu not in allowed:
        raise ConfigError(f"--cpu {cpu} is not available: this process may use CPUs "
                          f"{','.join(map(str, allowed))}")
    os.sched_setaffinity(0, {cpu})


def _cpu_times() -> dict[int, tuple[int, int]]:
    """Per CPU: (idle + iowait jiffies, all jiffies), from /proc/stat ({} if unreadable)."""
    out: dict[int, tuple[int, int]] = {}
    try:
        with open("/proc/stat", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("cpu") and line[3:4].isdigit():
                    name, *vals = line.split()
                    nums = [int(v) for v in vals]
                    out[int(name[3:])] = (nums[3] + nums[4], sum(nums[:8]))
    except (OSError, ValueError, IndexError):
        return {}
    return out


def idlest_cpu(*, sample_s: float = 0.05) -> int | None:
    """The CPU, among those this process may run on, that was idlest over ``sample_s``.

    None where CPU affinity is not supported. With one usable CPU, that one (no sample).
    """
    if not hasattr(os, "sched_getaffinity"):
        return None
    allowed = sorted(os.sched_getaffinity(0))
    if len(allowed) <= 1:
        return allowed[0] if allowed else None
    t0 = _cpu_times()
    time.sleep(sample_s)
    t1 = _cpu_times()

    def idle_share(cpu: int) -> float:
        if cpu not in t0 or cpu not in t1:
            return 0.0
        total = t1[cpu][1] - t0[cpu][1]
        return (t1[cpu][0] - t0[cpu][0]) / total if total > 0 else 0.0

    # ties (a sample too short to see a difference) go to the highest-numbered CPU:
    # interrupts and housekeeping tend to land on CPU 0
    return max(reversed(allowed), key=idle_share)
