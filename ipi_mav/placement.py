"""Where the two lockstep programs run: both on one CPU, or one CPU each, by measurement.

A lockstep exchange is serial (sim → autopilot → sim), with side work on each side
off the critical path (the sim's speculative step, the autopilot's logs and the
answer packed ahead). On one CPU the two never wait for a wake-up on another CPU but
their work adds up; on two CPUs the side work overlaps but every datagram wakes the
other CPU, which on some VMs costs a hypervisor round trip of tens to hundreds of µs.
Which wins differs between hosts of the same kind (docs/bench.md), so it is measured:

:func:`calibrate` runs a short ping-pong between this process and a child Python
process (UDP on loopback, each side busy for ``side_work_us`` after sending, both
with the adaptive busy-poll of :mod:`ipi_mav.mavlink.spin`, as the programs), both
left to the scheduler (``"free"``), pinned to one CPU (``"shared"``) and to two
(``"split"``), alternating, and returns the mean cycle of each and the choice: the
faster pinned placement if it beats ``free`` by 15 % (:data:`PIN_GAIN`), else ``free``
(pinning takes away the scheduler's way out when another job takes a pinned CPU: on
a loaded host a pinned pair ran at a fraction of the free pair's speed).

:func:`host_placement` measures once per host and caches the result as JSON in
``$XDG_CACHE_HOME/ipi-mav/placement.json`` (default ``~/.cache/ipi-mav/``), keyed by
the CPU model, the CPU count and the kernel release; a cache for another host is
measured again. ``IPI_MAV_PLACEMENT=free|shared|split`` forces a placement,
``IPI_MAV_PLACEMENT=calibrate`` measures again (and rewrites the cache). Delete the
file to measure again after the host changed in a way the key does not see.
"""

from __future__ import annotations

import contextlib
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from ipi_mav.affinity import idlest_cpu
from ipi_mav.errors import ConfigError

__all__ = ["PIN_GAIN", "PLACEMENTS", "cache_path", "calibrate", "children_placement", "host_key",
           "host_placement"]

#: The placements: left to the scheduler, both programs on one CPU, or one CPU each.
PLACEMENTS = ("free", "shared", "split")
#: A pinned placement must beat ``free`` by this factor to be chosen: pinning takes
#: away the scheduler's way out when another job takes a pinned CPU.
PIN_GAIN = 0.85

_ECHO = """
import sys, time
from ipi_mav.mavlink.spin import AdaptiveSpin
from ipi_mav.mavlink.transport import UdpTransport
work = float(sys.argv[1]) * 1e-6
t = UdpTransport(adaptive_spin=AdaptiveSpin())
print(t.port, flush=True)
clock = time.perf_counter
while True:
    got = t.recv(2.0)
    if got is None or got[0] == b"stop":
        break
    t.send(got[0], got[1])
    end = clock() + work
    while clock() < end:
        pass
"""


def cache_path() -> Path:
    """Where :func:`host_placement` keeps its measurement."""
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "ipi-mav" / "placement.json"


def _cpu_model() -> str:
    with contextlib.suppress(OSError), open("/proc/cpuinfo", encoding="utf-8",
                                             errors="replace") as fh:
        for line in fh:
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    return platform.processor() or platform.machine()


def host_key() -> dict[str, Any]:
    """What identifies a host for the cache: CPU model, CPU count, kernel release."""
    return {"cpu_model": _cpu_model(), "nproc": os.cpu_count(), "kernel": platform.release(),
            "calibration": 3}


def _two_cpus() -> tuple[int, int] | None:
    if not hasattr(os, "sched_getaffinity"):
        return None
    allowed = sorted(os.sched_getaffinity(0))
    if len(allowed) < 2:
        return None
    first = idlest_cpu(sample_s=0.02)
    a = first if first is not None else allowed[-1]
    return a, next(c for c in reversed(allowed) if c != a)


def _pingpong(child_port: int, n: int, side_work_s: float) -> float:
    """Mean cycle [s] of ``n`` exchanges with the echo child (the mean, not the median:
    a pinned pair's stalls when another job takes its CPU are what slows a flight)."""
    from ipi_mav.mavlink.spin import AdaptiveSpin
    from ipi_mav.mavlink.transport import UdpTransport

    clock = time.perf_counter
    cycles: list[float] = []
    with UdpTransport(peer=("127.0.0.1", child_port), adaptive_spin=AdaptiveSpin()) as t:
        payload = b"x" * 60  # a HIL_SENSOR-sized datagram
        for _ in range(n):
            t0 = clock()
            t.send(payload)
            end = t0 + side_work_s
            while clock() < end:
                pass
            if t.recv(1.0) is None:
                break
            cycles.append(clock() - t0)
    return sum(cycles) / len(cycles) if len(cycles) == n else float("inf")


def calibrate(*, exchanges: int = 400, rounds: int = 2,
              side_work_us: float = 40.0) -> dict[str, Any]:
    """Measure both placements (see the module docstring); return the figures and the choice.

    Returns ``{"placement", "cycle_us": {"shared", "split"}, "cpus", "exchanges",
    "side_work_us", "measured_at"}``; with fewer than two usable CPUs (or no affinity
    API) ``"shared"`` without measuring.
    """
    cpus = _two_cpus()
    now = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
    if cpus is None:
        return {"placement": "shared", "cycle_us": {}, "cpus": None, "measured_at": now,
                "reason": "fewer than two usable CPUs"}
    a, b = cpus
    mine = os.sched_getaffinity(0)
    child = subprocess.Popen([sys.executable, "-c", _ECHO, str(side_work_us)],
                             stdout=subprocess.PIPE, stdin=subprocess.DEVNULL,
                             env={**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)})
    found: dict[str, list[float]] = {p: [] for p in PLACEMENTS}
    try:
        assert child.stdout is not None
        port = int(child.stdout.readline() or b"0")
        if port <= 0:
            raise ConfigError("placement calibration: the echo process did not start")
        for _ in range(rounds):
            for place in PLACEMENTS:
                os.sched_setaffinity(0, mine if place == "free" else {a})
                with contextlib.suppress(OSError):
                    os.sched_setaffinity(child.pid, {"free": mine, "shared": {a},
                                                     "split": {b}}[place])
                found[place].append(_pingpong(port, exchanges, side_work_us * 1e-6) * 1e6)
    finally:
        os.sched_setaffinity(0, mine)
        with contextlib.suppress(OSError):
            import socket

            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                s.sendto(b"stop", ("127.0.0.1", port))
        try:
            child.wait(timeout=3.0)
        except subprocess.TimeoutExpired:
            child.kill()
            child.wait(timeout=3.0)
    cycle = {p: sum(v) / len(v) for p, v in found.items()}
    pinned = min(("shared", "split"), key=lambda p: cycle[p])
    best = pinned if cycle[pinned] < PIN_GAIN * cycle["free"] else "free"
    return {"placement": best, "cycle_us": cycle, "cpus": [a, b], "exchanges": exchanges,
            "side_work_us": side_work_us, "measured_at": now}


def host_placement(*, path: Path | None = None) -> dict[str, Any]:
    """This host's placement: forced by ``IPI_MAV_PLACEMENT``, read from the cache, or
    measured (:func:`calibrate`) and cached. Adds ``"source"``: forced, cache or measured."""
    forced = os.environ.get("IPI_MAV_PLACEMENT", "").strip()
    if forced in PLACEMENTS:
        return {"placement": forced, "source": "forced (IPI_MAV_PLACEMENT)"}
    if forced not in ("", "calibrate"):
        raise ConfigError(f"IPI_MAV_PLACEMENT={forced!r} is invalid: use free, shared, split "
                          "calibrate (or leave it unset)")
    path = path if path is not None else cache_path()
    key = host_key()
    if forced != "calibrate":
        with contextlib.suppress(OSError, ValueError):
            cached = json.loads(path.read_text(encoding="utf-8"))
            if (isinstance(cached, dict) and cached.get("host") == key
                    and cached.get("placement") in PLACEMENTS):
                return {**cached, "source": f"cache {path}"}
    result = {**calibrate(), "host": key}
    with contextlib.suppress(OSError):
        from ipi_mav.fileio import atomic_write_json

        path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_json(path, result)
    return {**result, "source": "measured"}


def children_placement(cpu: int | str, *, lockstep: bool) -> dict[str, Any]:
    """Where a run's children go for ``RunSpec.cpu`` = ``cpu``:
    ``{"placement", "sim_cpu", "autopilot_cpu", ...}`` (CPUs None: not pinned).

    An integer pins both there; ``"auto"`` in lockstep takes :func:`host_placement`
    (``free``: not pinned; ``shared``: both on the idlest CPU; ``split``: the sim there,
    the autopilot on another); anything else, or a real-time run: not pinned.
    """
    if isinstance(cpu, int) and hasattr(os, "sched_setaffinity"):
        return {"placement": "shared", "sim_cpu": cpu, "autopilot_cpu": cpu}
    if cpu != "auto" or not lockstep or not hasattr(os, "sched_setaffinity"):
        return {"placement": "none", "sim_cpu": None, "autopilot_cpu": None}
    chosen = host_placement()
    first = None if chosen["placement"] == "free" else idlest_cpu()
    other = first
    if chosen["placement"] == "split" and first is not None:
        other = next((c for c in sorted(os.sched_getaffinity(0)) if c != first), first)
    return {**chosen, "sim_cpu": first, "autopilot_cpu": other}
