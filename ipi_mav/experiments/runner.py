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
into place only when the run succeeded, so a failed run leaves no half-written
files (``summary.json`` is renamed last). :class:`SitlProcesses` is the
lower-level handle (also behind :mod:`ipi_mav.api` and ``ipi-mav up``): two
child processes with their ports, logs and a clean ``stop()``.

**Link emulator in the loop** (``RunSpec.link``, a :class:`LinkSpec`): a third
process, ``ipi-mav link``, between the autopilot and the simulator. Start-up
order, every port chosen by the kernel (port 0 + ready files): the simulator,
then the link forwarding to the port the simulator reported, then the
autopilot pointed at the port the link reported. The link's statistics
(datagrams in / out / dropped / reordered per direction) go into
``summary.json`` under ``link``.

**Start-up**: the autopilot (and the link) are *pre-started* together with the
simulator: their interpreters import their modules at once and get their command
lines, with the port of their peer, as soon as that peer is ready (a 20 s lockstep
ipdt run: 0.93 s of wall time against 1.24 s started one after the other, medians
of 6 interleaved; most of a short sweep point is start-up).

**CPU pinning** (``RunSpec.cpu``, Linux only): ``"none"`` (default) leaves the
children to the scheduler; an integer pins them to that CPU; ``"auto"`` pins a
lockstep run's children to the idlest CPU this process may use (a real-time run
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

import contextlib
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ipi_mav.autopilot.core import DepthLoopConfig
from ipi_mav.autopilot.schedule import DepthSchedule
from ipi_mav.errors import ConfigError, LinkTimeout, SimulationError

__all__ = ["LinkSpec", "RunResult", "RunSpec", "SitlProcesses", "idlest_cpu", "link_argv",
           "run_sitl"]

_VEHICLES = ("npsauv", "ipdt")
#: How often the runner looks at a child's ready file / exit [s]: a short sweep point
#: waits for three of them, so 20 ms polls cost ~2 % of its wall time; 5 ms costs nothing.
_POLL_S = 0.005


@dataclass(frozen=True)
class LinkSpec:
    """The link emulator (``ipi-mav link``, :mod:`ipi_mav.link.core`) on the simulator link.

    The same impairments in both directions (``up``: autopilot -> sim, actuator
    commands; ``down``: sim -> autopilot, sensor messages). Times are **sim time**,
    per direction: in real time the link holds to the wall clock, so they are
    divided by the speed-up (``delay_s = 0.02`` at ``speedup = 10`` is 2 ms of wall
    time each way); in lockstep the whole loop delay becomes
    ``k = round(2 delay_s / h)`` exchange periods ``h`` (docs/link.md, "Lockstep").

    Parameters
    ----------
    delay_s
        One-way delay, each direction [s of sim time], 0..600.
    jitter_s
        Standard deviation of the delay, each direction [s of sim time], 0..60.
    loss
        Bernoulli loss probability, each direction, [0, 1).
    reorder
        Probability that a datagram is held back by ``reorder_delay_s`` and
        overtaken, each direction, [0, 1) (real time only: lockstep has one
        answer per step and nothing to reorder).
    reorder_delay_s
        Extra hold of a reordered datagram [s of sim time]; None: 1.5 exchange
        periods (the datagram moves one or two places).
    seed
        The link's random seed; None: the run's seed.
    """

    delay_s: float = 0.0
    jitter_s: float = 0.0
    loss: float = 0.0
    reorder: float = 0.0
    reorder_delay_s: float | None = None
    seed: int | None = None

    def __post_init__(self) -> None:
        for name, hi in (("delay_s", 600.0), ("jitter_s", 60.0)):
            v = getattr(self, name)
            if not (math.isfinite(v) and 0.0 <= v <= hi):
                raise ConfigError(f"link {name}={v!r} is invalid: valid range [0, {hi:g}] s")
        for name in ("loss", "reorder"):
            v = getattr(self, name)
            if not (math.isfinite(v) and 0.0 <= v < 1.0):
                raise ConfigError(f"link {name}={v!r} is invalid: valid range [0, 1)")
        r = self.reorder_delay_s
        if r is not None and not (math.isfinite(r) and 0.0 < r <= 60.0):
            raise ConfigError(f"link reorder_delay_s={r!r} is invalid: valid range (0, 60] s")
        if self.seed is not None and not 0 <= self.seed < 2**32:
            raise ConfigError(f"link seed={self.seed!r} is invalid: valid range [0, 2**32)")

    def check_lockstep(self) -> None:
        """Raise ConfigError if this link cannot run in lockstep (reordering)."""
        if self.reorder > 0.0:
            raise ConfigError(f"link reorder={self.reorder!r} needs a real-time run: in lockstep "
                              "the sim gets exactly one answer per step, nothing to reorder "
                              "(add --realtime, or drop the reordering)")

    def hold_wall_s(self, spec: RunSpec) -> float:
        """Longest wall time the link holds a round trip (real time), without jitter [s]."""
        return (2.0 * self.delay_s + self._reorder_delay_s(spec)) / spec.speedup

    def _reorder_delay_s(self, spec: RunSpec) -> float:
        if self.reorder <= 0.0:
            return 0.0
        return (self.reorder_delay_s if self.reorder_delay_s is not None
                else 1.5 / spec.sim_rate_hz)


@dataclass(frozen=True)
class RunSpec:
    """One SITL experiment.

    Parameters
    ----------
    schedule
        Depth targets in sim time; None: hold the depth found at the start
        (``ipi-mav up``, :mod:`ipi_mav.api`).
    duration_s
        Sim time to fly [s], > 0; None: until stopped (``ipi-mav up``).
    vehicle
        ``"npsauv"`` (NPS AUV II) or ``"ipdt"``.
    lockstep
        Lockstep (default; deterministic) or real time paced by the wall clock × ``speedup``.
    speedup
        Real-time speed-up factor (real time only), > 0.
    seed
        Seed of the simulator's noise.
    depth_loop
        The autopilot's depth-loop settings.
    surge_speed_m_s
        Surge speed the simulator holds (and the autopilot's propeller target) [m/s].
    initial_depth_m
        Depth the simulator starts at (trim) [m]; None: the simulator's default.
    sim_rate_hz
        The simulator's exchange (HIL_SENSOR) rate [Hz of sim time]; default 100.
    sim_args, autopilot_args
        Extra command-line arguments for ``ipi-mav sim`` / ``ipi-mav autopilot``.
    wall_timeout_s
        Bound on the whole run's wall time [s] (None: derived from the duration).
    link
        The link emulator between autopilot and simulator (None: direct).
    cpu
        ``"none"`` (default: the scheduler's choice), ``"auto"`` (a lockstep run on the
        idlest CPU, a real-time run unpinned), or the CPU number to pin the children to
        (Linux; elsewhere ignored). See the module docstring for when it pays.
    model_backend
        The simulator's NPS AUV II step (``ipi-mav sim --model-backend``): ``"python"``,
        ``"numba"`` (``pip install 'ipi-mav[fast]'``) or ``"auto"``; None (default): the
        simulator's own default (python, unless ``IPI_MAV_MODEL`` is set). Every backend
        flies the same bytes; in lockstep numba makes the run about 1.4x faster and
        costs about 1 s of start-up and 110 MB in the sim process.
    """

    schedule: DepthSchedule | None
    duration_s: float | None
    vehicle: str = "npsauv"
    lockstep: bool = True
    speedup: float = 1.0
    seed: int = 0
    depth_loop: DepthLoopConfig = field(default_factory=DepthLoopConfig)
    surge_speed_m_s: float = 0.8
    initial_depth_m: float | None = None
    sim_rate_hz: float = 100.0
    sim_args: tuple[str, ...] = ()
    autopilot_args: tuple[str, ...] = ()
    wall_timeout_s: float | None = None
    link: LinkSpec | None = None
    cpu: int | str = "none"
    model_backend: str | None = None

    def __post_init__(self) -> None:
        if self.duration_s is not None and not (
                math.isfinite(self.duration_s) and 0.0 < self.duration_s <= 1e6):
            raise ConfigError(
                f"duration_s={self.duration_s!r} is invalid: valid range (0, 1e6] s of sim time")
        if self.vehicle not in _VEHICLES:
            raise ConfigError(f"vehicle={self.vehicle!r} is invalid: use one of {_VEHICLES}")
        if not (math.isfinite(self.speedup) and 0.0 < self.speedup <= 1000.0):
            raise ConfigError(f"speedup={self.speedup!r} is invalid: valid range (0, 1000]")
        if not (math.isfinite(self.surge_speed_m_s) and 0.0 <= self.surge_speed_m_s <= 3.0):
            raise ConfigError(
                f"surge_speed_m_s={self.surge_speed_m_s!r} is invalid: valid range [0, 3] m/s")
        if self.initial_depth_m is not None and not (
                math.isfinite(self.initial_depth_m) and 0.0 <= self.initial_depth_m <= 1000.0):
            raise ConfigError(
                f"initial_depth_m={self.initial_depth_m!r} is invalid: valid range [0, 1000] m")
        if not (math.isfinite(self.sim_rate_hz) and 1.0 <= self.sim_rate_hz <= 1000.0):
            raise ConfigError(
                f"sim_rate_hz={self.sim_rate_hz!r} is invalid: valid range [1, 1000] Hz")
        if self.wall_timeout_s is not None and not self.wall_timeout_s > 0.0:
            raise ConfigError(f"wall_timeout_s={self.wall_timeout_s!r} is invalid: must be > 0")
        if isinstance(self.cpu, bool) or not (
                self.cpu in ("auto", "none") or (isinstance(self.cpu, int) and self.cpu >= 0)):
            raise ConfigError(f"cpu={self.cpu!r} is invalid: use 'auto', 'none' or a CPU "
                              "number >= 0")
        if self.model_backend not in (None, "python", "numba", "auto"):
            raise ConfigError(f"model_backend={self.model_backend!r} is invalid: use 'python', "
                              "'numba', 'auto' or None (the simulator's default)")
        if self.link is not None and self.lockstep:
            self.link.check_lockstep()

    def wall_budget_s(self) -> float:
        """The wall-clock bound used when ``wall_timeout_s`` is None."""
        if self.wall_timeout_s is not None:
            return self.wall_timeout_s
        if self.duration_s is None:
            return math.inf
        if self.lockstep:
            # lockstep runs well above 2x real time (through the link emulator, above 1x)
            return 60.0 + self.duration_s / (2.0 if self.link is None else 1.0)
        return 60.0 + 1.5 * self.duration_s / self.speedup

    def pin_cpu(self) -> int | None:
        """The CPU the children are pinned to (None: not pinned); see the module docstring."""
        if self.cpu == "none" or not hasattr(os, "sched_setaffinity"):
            return None
        if isinstance(self.cpu, int):
            return self.cpu
        return idlest_cpu() if self.lockstep else None


@dataclass(frozen=True)
class RunResult:
    """What :func:`run_sitl` produced."""

    out_dir: Path
    tlog_path: Path
    csv_path: Path
    png_path: Path | None
    summary_path: Path
    summary: dict[str, Any]
    truth_path: Path | None = None


# ----------------------------------------------------------------- child processes


def _cli() -> list[str]:
    return [sys.executable, "-m", "ipi_mav"]


def sim_argv(spec: RunSpec, *, ready_path: Path, summary_path: Path,
             truth_path: Path | None = None, port: int = 0,
             duration_s: float | None = None) -> list[str]:
    """Command line of the simulator process (``ipi-mav sim``) for ``spec``.

    With a duration the simulator runs one exchange period longer than the
    autopilot, so that it applies the autopilot's last answer and both end by
    themselves (through a link: half a second longer, so that a lost last sensor
    message cannot leave the autopilot waiting for its end).
    """
    argv = [*_cli(), "sim", "--port", str(port), "--ready-file", str(ready_path),
            "--summary-json", str(summary_path), "--vehicle", spec.vehicle,
            "--seed", str(spec.seed), "--speed", repr(spec.surge_speed_m_s),
            "--rate-hz", repr(spec.sim_rate_hz),
            # ground truth at 25 Hz, or at every exchange when the exchange is slower
            "--truth-rate-hz", repr(min(25.0, spec.sim_rate_hz))]
    if truth_path is not None:
        argv += ["--truth-csv", str(truth_path)]
    if spec.vehicle == "ipdt":
        argv += ["--kp", repr(spec.depth_loop.kp_m_s_per_rad),
                 "--dead-time", repr(spec.depth_loop.dead_time_s)]
    if spec.initial_depth_m is not None:
        argv += ["--initial-depth", repr(spec.initial_depth_m)]
    if spec.model_backend is not None and spec.vehicle == "npsauv":
        argv += ["--model-backend", spec.model_backend]
    argv += ["--realtime", "--speedup", repr(spec.speedup)] if not spec.lockstep else [
        "--lockstep"]
    if duration_s is not None:
        extra_s = 1.0 / spec.sim_rate_hz
        if spec.link is not None:
            # a lossy link may drop the last sensor messages: the autopilot ends at the first
            # one stamped >= its duration, so the sim goes on for half a second more (in
            # lockstep it then waits for the finished autopilot, and run_sitl stops it)
            extra_s = max(extra_s, 0.5)
        argv += ["--duration-s", repr(duration_s + extra_s)]
    if spec.link is not None and not spec.lockstep:
        # the link's round trip is wall time the sim must not take for a silent autopilot
        # (its real-time silence report / actuator watchdog): twice the hold + 1 s
        argv += ["--lockstep-timeout-s",
                 repr(max(1.0, 2.0 * spec.link.hold_wall_s(spec) + 1.0))]
    argv += list(spec.sim_args)
    return argv


def autopilot_argv(spec: RunSpec, *, sim_port: int, work: Path,
                   duration_s: float | None) -> list[str]:
    """Command line of the autopilot process for ``spec``."""
    d = spec.depth_loop
    argv = [*_cli(), "autopilot", "--sim", f"udpout:127.0.0.1:{sim_port}"]
    if spec.schedule is not None:
        argv += ["--depth-steps", spec.schedule.to_text()]
    argv += ["--rate-hz", repr(d.rate_hz), "--kp", repr(d.kp_m_s_per_rad),
            "--dead-time", repr(d.dead_time_s), "--zeta", repr(d.zeta),
            "--stern-limit-deg", repr(math.degrees(d.stern_limit_rad)),
            "--speed", repr(spec.surge_speed_m_s),
            "--csv", str(work / "run.csv"), "--tlog", str(work / "run.tlog"),
            "--stats-json", str(work / "autopilot.json"),
            "--ready-file", str(work / "autopilot.ready")]
    argv += ["--k", repr(d.k)] if d.k is not None else ["--wn", repr(d.wn_rad_s)]
    if duration_s is not None:
        argv += ["--duration-s", repr(duration_s)]
    if not spec.lockstep:
        argv += ["--realtime"]
    argv += list(spec.autopilot_args)
    return argv


def link_argv(spec: RunSpec, *, forward_port: int, ready_path: Path,
              stats_path: Path) -> list[str]:
    """Command line of the link emulator (``ipi-mav link``) for ``spec.link``.

    It listens on a free port (``udpin:127.0.0.1:0``, reported in ``ready_path``)
    and forwards to the simulator on ``forward_port``. Real time: the sim-time
    delays of :class:`LinkSpec` divided by the speed-up; lockstep: ``--mode
    lockstep --step-s 1/sim_rate_hz``.
    """
    link = spec.link
    if link is None:
        raise ConfigError("link_argv needs a RunSpec with a link")
    scale = 1.0 if spec.lockstep else 1.0 / spec.speedup  # sim s -> wall s
    seed = spec.seed if link.seed is None else link.seed
    argv = [*_cli(), "link", "--listen", "udpin:127.0.0.1:0",
            "--forward", f"udpout:127.0.0.1:{forward_port}",
            "--mode", "lockstep" if spec.lockstep else "realtime", "--seed", str(seed),
            "--delay-ms", repr(link.delay_s * scale * 1e3),
            "--ready-file", str(ready_path), "--stats-json", str(stats_path), "--quiet"]
    if spec.lockstep:
        argv += ["--step-s", repr(1.0 / spec.sim_rate_hz)]
    if link.jitter_s > 0.0:
        argv += ["--jitter-ms", repr(link.jitter_s * scale * 1e3)]
    if link.loss > 0.0:
        argv += ["--loss", repr(link.loss)]
    if link.reorder > 0.0:
        argv += ["--reorder", repr(link.reorder),
                 "--reorder-delay-ms", repr(link._reorder_delay_s(spec) * scale * 1e3)]
    return argv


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


def _pin(pid: int, cpu: int | None) -> None:
    if cpu is None:
        return
    with contextlib.suppress(OSError, AttributeError):  # the child may be gone; not Linux
        os.sched_setaffinity(pid, {cpu})


def _read_ready(path: Path) -> dict[str, Any] | None:
    try:
        text = path.read_text(encoding="utf-8").strip()
    except FileNotFoundError:
        return None
    if not text:
        return None
    try:
        data = json.loads(text)
    except json.JSONDecodeError:
        return {"port": int(text.split()[0])} if text.split()[0].isdigit() else None
    if isinstance(data, int):
        return {"port": data}
    return data if isinstance(data, dict) else None


def _port_of(ready: dict[str, Any], key: str, who: str) -> int:
    port = ready.get(key)
    if not isinstance(port, int) or not 0 < port < 65536:
        raise SimulationError(f"the {who}'s ready file has no valid {key}: {ready!r}")
    return port


def _tail(path: Path, n: int = 8) -> str:
    try:
        lines = path.read_text(encoding="utf-8", errors="replace").strip().splitlines()
    except FileNotFoundError:
        return ""
    return " | ".join(lines[-n:])


#: Bound on how long a pre-started child waits for its command line [s].
_PRESTART_TIMEOUT_S = 300.0

#: A pre-started child (see :class:`_Child`): imports the modules named on its command
#: line while the runner waits for the peer whose port it needs, then reads its ``ipi-mav``
#: arguments (one JSON line) on stdin and runs them. No line (the runner is gone: EOF) or
#: none within the bound: exit 3.
_PRESTART = f"""\
import importlib, json, select, sys
for name in sys.argv[1:]:
    try:
        importlib.import_module(name)
    except Exception:
        pass
ready, _, _ = select.select([sys.stdin], [], [], {_PRESTART_TIMEOUT_S!r})
line = sys.stdin.readline() if ready else ""
if not line:
    sys.exit(3)
argv = json.loads(line)
sys.argv = ["ipi-mav", *argv]
from ipi_mav.cli import main
sys.exit(main(argv))
"""

#: What each kind of pre-started child imports before it knows its command line.
_PRESTART_MODULES: dict[str, tuple[str, ...]] = {
    "autopilot": ("ipi_mav.cli", "ipi_mav.autopilot.core", "ipi_mav.autopilot.shell",
                  "ipi_mav.gcs.port"),
    "link": ("ipi_mav.cli", "ipi_mav.link.shell"),
}


class _Child:
    """One child process with its stdout/stderr files, stopped by PID.

    With ``argv=None`` the child is *pre-started*: a Python interpreter that imports
    the heavy modules of ``ipi-mav NAME`` at once and waits for :meth:`launch` to
    give it its command line. The runner pre-starts the autopilot (and the link)
    together with the simulator, so their start-up overlaps with the simulator's
    instead of following it; the process, its PID and its outputs are the same.
    """

    def __init__(self, name: str, argv: Sequence[str] | None, work: Path, *,
                 cpu: int | None = None) -> None:
        self.name = name
        self.argv = list(argv) if argv is not None else []
        self.stdout_path = work / f"{name}.out"
        self.stderr_path = work / f"{name}.err"
        with open(self.stdout_path, "wb") as out, open(self.stderr_path, "wb") as err:
            if argv is None:
                cmd = [sys.executable, "-c", _PRESTART, *_PRESTART_MODULES.get(name, ())]
                self.proc = subprocess.Popen(cmd, stdout=out, stderr=err,
                                             stdin=subprocess.PIPE)
            else:
                self.proc = subprocess.Popen(self.argv, stdout=out, stderr=err,
                                             stdin=subprocess.DEVNULL)
        _pin(self.proc.pid, cpu)  # during its imports, long before its first exchange

    def launch(self, argv: Sequence[str]) -> None:
        """Give a pre-started child its command line (``[python, -m, ipi_mav, ...]``)."""
        cli = _cli()
        if list(argv[:len(cli)]) != cli or self.proc.stdin is None:
            raise SimulationError(f"{self.name}: cannot launch {list(argv)!r}")
        self.argv = list(argv)
        try:
            self.proc.stdin.write((json.dumps(list(argv[len(cli):])) + "\n").encode())
            self.proc.stdin.close()
        except (BrokenPipeError, OSError):  # it died during its imports: poll() tells
            pass

    @property
    def pid(self) -> int:
        return int(self.proc.pid)

    def poll(self) -> int | None:
        return self.proc.poll()

    def failure(self) -> str:
        return (f"{self.name} (pid {self.pid}) exited with code {self.proc.returncode}: "
                f"{_tail(self.stderr_path) or 'no error output'}")

    def stop(self, *, grace_s: float = 5.0, sig: int = signal.SIGTERM) -> int | None:
        """Signal our child by its PID, wait up to ``grace_s``, then SIGKILL it."""
        if self.proc.stdin is not None and not self.proc.stdin.closed:
            with contextlib.suppress(OSError):
                self.proc.stdin.close()  # a pre-started child never launched: EOF ends it
        if self.proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.kill(self.proc.pid, sig)
            try:
                self.proc.wait(timeout=grace_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=grace_s)
        return self.proc.returncode


class SitlProcesses:
    """A running simulator + autopilot pair on loopback (use :meth:`start`, then :meth:`stop`).

    Attributes
    ----------
    sim_port : int
        The simulator's UDP port on 127.0.0.1.
    work_dir : Path
        Where the children's logs and outputs go.
    """

    def __init__(self, spec: RunSpec, work_dir: Path, *, duration_s: float | None,
                 ready_timeout_s: float = 30.0) -> None:
        self.spec = spec
        self.work_dir = work_dir
        self.duration_s = duration_s
        self.ready_timeout_s = ready_timeout_s
        self.sim: _Child | None = None
        self.autopilot: _Child | None = None
        self.link: _Child | None = None
        self.sim_port = 0
        self.link_port = 0
        self.cpu: int | None = None
        self.sim_ready: dict[str, Any] = {}
        self.autopilot_ready: dict[str, Any] = {}
        self.link_ready: dict[str, Any] = {}

    @property
    def link_stats_path(self) -> Path:
        """Where the link emulator writes its statistics when it stops (``link.json``)."""
        return self.work_dir / "link.json"

    def start(self) -> SitlProcesses:
        """Start the simulator, wait for its port, (the link emulator, wait for its port,)
        start the autopilot, wait for it.

        Raises
        ------
        LinkTimeout
            A process did not become ready within ``ready_timeout_s``.
        SimulationError
            A process exited during start-up (its error output is in the message).
        """
        work = self.work_dir
        work.mkdir(parents=True, exist_ok=True)
        self.cpu = self.spec.pin_cpu()
        try:
            sim_ready = work / "sim.ready"
            self.sim = _Child("sim", sim_argv(
                self.spec, ready_path=sim_ready, summary_path=work / "sim.json",
                truth_path=work / "truth.csv", duration_s=self.duration_s), work,
                cpu=self.cpu)
            # the others start importing now; they get their command lines (the port of
            # their peer) as soon as that peer is ready
            self.autopilot = _Child("autopilot", None, work, cpu=self.cpu)
            if self.spec.link is not None:
                self.link = _Child("link", None, work, cpu=self.cpu)
            self.sim_ready = self._wait_ready(self.sim, sim_ready)
            self.sim_port = _port_of(self.sim_ready, "port", "simulator")
            target = self.sim_port
            if self.link is not None:
                link_ready = work / "link.ready"
                self.link.launch(link_argv(
                    self.spec, forward_port=self.sim_port, ready_path=link_ready,
                    stats_path=self.link_stats_path))
                self.link_ready = self._wait_ready(self.link, link_ready)
                self.link_port = target = _port_of(self.link_ready, "listen_port",
                                                   "link emulator")
            self.autopilot.launch(autopilot_argv(
                self.spec, sim_port=target, work=work, duration_s=self.duration_s))
            self.autopilot_ready = self._wait_ready(self.autopilot, work / "autopilot.ready")
        except BaseException:
            self.stop()
            raise
        return self

    def _wait_ready(self, child: _Child, path: Path) -> dict[str, Any]:
        deadline = time.monotonic() + self.ready_timeout_s
        while time.monotonic() < deadline:
            info = _read_ready(path)
            if info is not None:
                return info
            if child.poll() is not None:
                raise SimulationError(f"start-up failed: {child.failure()}")
            time.sleep(_POLL_S)
        raise LinkTimeout(f"{child.name} (pid {child.pid}) was not ready within "
                          f"{self.ready_timeout_s:g} s; its stderr: {_tail(child.stderr_path)}")

    def wait_autopilot(self, timeout_s: float) -> int:
        """Wait for the autopilot to finish its duration; fail early if the simulator dies.

        Raises
        ------
        LinkTimeout
            Not finished within ``timeout_s`` wall seconds.
        SimulationError
            Either process failed.
        """
        assert self.autopilot is not None and self.sim is not None
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            code = self.autopilot.poll()
            if code is not None:
                if code != 0:
                    raise SimulationError(f"the run failed: {self.autopilot.failure()}")
                return code
            if self.sim.poll() is not None and self.sim.proc.returncode != 0:
                raise SimulationError(f"the run failed: {self.sim.failure()}")
            time.sleep(_POLL_S)
        raise LinkTimeout(f"the run did not finish within {timeout_s:g} s of wall time "
                          f"(sim time asked: {self.duration_s} s); raise the timeout or "
                          "shorten --duration-s")

    def wait_sim(self, timeout_s: float) -> int | None:
        """Give the simulator up to ``timeout_s`` to end by itself (after its duration).

        Returns its exit code, or None if it is still running (then :meth:`stop` ends it).
        """
        assert self.sim is not None
        try:
            return self.sim.proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            return None

    def pids(self) -> dict[str, int]:
        """PIDs of the children that were started."""
        out = {}
        for child in (self.sim, self.link, self.autopilot):
            if child is not None:
                out[child.name] = child.pid
        return out

    def stop(self, *, grace_s: float = 5.0) -> None:
        """Stop the children by PID: the autopilot first (it flushes its logs), then the sim,
        then the link emulator (it writes its statistics on SIGTERM)."""
        for child in (self.autopilot, self.sim, self.link):
            if child is not None:
                child.stop(grace_s=grace_s)

    def link_stats(self) -> dict[str, Any] | None:
        """The link emulator's statistics (after :meth:`stop`); None without a link."""
        if self.spec.link is None:
            return None
        return _load_json(self.link_stats_path) or None

    def __enter__(self) -> SitlProcesses:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()


# ----------------------------------------------------------------- the run


def _load_json(path: Path) -> dict[str, Any]:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (FileNotFoundError, json.JSONDecodeError):
        return {}
    return data if isinstance(data, dict) else {}


def _link_summary(sim_stats: dict[str, Any], ap_stats: dict[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {
        "link_latency_us": {
            "median": sim_stats.get("rtt_median_us"),
            "p90": sim_stats.get("rtt_p90_us"),
            "p99": sim_stats.get("rtt_p99_us"),
        },
        "link_latency_source": (
            "measured by the simulator: wall time from sending each HIL_SENSOR to receiving "
            "the HIL_ACTUATOR_CONTROLS that echoes its time_usec (the per-cycle round trip)"),
        "actuator_age_median_us": sim_stats.get("age_median_us"),
        "autopilot_processing_us": ap_stats.get("processing_us"),
        "sensor_interval_us": ap_stats.get("sensor_interval_us"),
        "realtime_factor": ap_stats.get("realtime_factor"),
        "realtime_factor_source": (
            "sim seconds / wall seconds between the first and the last HIL_SENSOR the "
            "autopilot received (process start-up excluded)"),
        "sim_realtime_factor": sim_stats.get("real_time_factor"),
        "flight_wall_time_s": ap_stats.get("wall_time_s"),
    }
    for key in ("steps", "timeouts", "resends", "stale_actuators", "overruns",
                "rejected_values", "stop_reason", "model_backend"):
        if key in sim_stats:
            out[f"sim_{key}"] = sim_stats[key]
    return out


def _emulator_summary(spec: RunSpec, stats: dict[str, Any]) -> dict[str, Any]:
    """The link emulator's part of ``summary.json``: its settings and what it did."""
    assert spec.link is not None
    link = spec.link
    out: dict[str, Any] = {
        "mode": "lockstep" if spec.lockstep else "realtime",
        "delay_s": link.delay_s, "jitter_s": link.jitter_s, "loss": link.loss,
        "reorder": link.reorder,
        "reorder_delay_s": link._reorder_delay_s(spec) if link.reorder > 0.0 else None,
        "seed": spec.seed if link.seed is None else link.seed,
        "times": "sim seconds per direction" + (
            "" if spec.lockstep else f"; held as wall seconds / {spec.speedup:g}"),
    }
    for name in ("up", "down"):
        d = stats.get(name)
        if isinstance(d, dict):
            out[name] = d
    out["lockstep"] = stats.get("lockstep")
    out["shell"] = stats.get("shell")
    return out


def _read_truth(path: Path) -> dict[str, Any] | None:
    """The simulator's ground-truth CSV as arrays by column name (None if absent/empty)."""
    import numpy as np

    try:
        with open(path, encoding="utf-8") as fh:
            header = fh.readline().strip().split(",")
            data = np.loadtxt(fh, delimiter=",", ndmin=2)
    except (FileNotFoundError, ValueError):
        return None
    if data.size == 0 or data.shape[1] != len(header):
        return None
    return {name: data[:, i] for i, name in enumerate(header)}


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
        A process did not start, failed, or the run overran its wall budget.
        Nothing is left in ``out_dir`` in that case.
    """
    if spec.schedule is None or spec.duration_s is None:
        raise ConfigError("run_sitl needs a depth schedule and a duration "
                          "(use SitlProcesses for an open-ended session)")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(prefix=".ipi-mav-run-", dir=out))
    try:
        procs = SitlProcesses(spec, work, duration_s=spec.duration_s)
        t0 = time.monotonic()
        with procs:
            procs.wait_autopilot(spec.wall_budget_s())
            # The simulator ends one exchange after the autopilot's last answer; let it
            # finish its ground-truth file itself rather than be stopped mid-write. Through
            # a link in lockstep it waits for an answer that cannot come (it runs longer than
            # the autopilot, see sim_argv): stop it (it writes its files on SIGTERM).
            procs.wait_sim(0.2 if spec.link is not None and spec.lockstep else 10.0)
        wall_s = time.monotonic() - t0
        link_stats = procs.link_stats()
        if spec.link is not None and link_stats is None:
            raise SimulationError("the link emulator wrote no statistics: "
                                  f"{_tail(work / 'link.err') or 'no error output'}")
        sim_stats = _load_json(work / "sim.json")
        ap_stats = _load_json(work / "autopilot.json")
        extra = {**spec_summary(spec), "run_wall_time_s": wall_s, "cpu": procs.cpu,
                 **_link_summary(sim_stats, ap_stats)}
        if spec.link is not None and link_stats is not None:
            extra["link"] = _emulator_summary(spec, link_stats)
        return publish_run(spec, work, out, extra=extra, plot=plot, title=title)
    finally:
        shutil.rmtree(work, ignore_errors=True)


def spec_summary(spec: RunSpec) -> dict[str, Any]:
    """What ``summary.json`` says about the run's settings (vehicle, timing, controller)."""
    d = spec.depth_loop
    t = d.tuning()
    return {
        "vehicle": spec.vehicle,
        "timing": "lockstep" if spec.lockstep else f"realtime x{spec.speedup:g}",
        "seed": spec.seed,
        "surge_speed_m_s": spec.surge_speed_m_s,
        "controller": {"kp_m_s_per_rad": d.kp_m_s_per_rad, "dead_time_s": d.dead_time_s,
                       "zeta": d.zeta, "wn_rad_s": t.wn_rad_s, "k": d.k, "kc": t.kc,
                       "ti_s": t.ti_s, "rate_hz": d.rate_hz,
                       "stern_limit_deg": math.degrees(d.stern_limit_rad)},
    }


def publish_run(spec: RunSpec, work: Path, out: Path, *, extra: dict[str, Any], plot: bool,
                title: str | None) -> RunResult:
    """Summarise the flight in ``work`` (run.csv, run.tlog, truth.csv, link.json) and move
    the files into ``out``, ``summary.json`` last (its presence means the run is complete)."""
    from ipi_mav.autopilot.runlog import RunLog
    from ipi_mav.experiments.outputs import run_summary, write_run_plot, write_summary_json

    assert spec.schedule is not None
    log = RunLog.from_csv(work / "run.csv")
    summary = run_summary(log, spec.schedule, extra=extra)
    if plot:
        write_run_plot(log, work / "run.png", title=title, truth=_read_truth(work / "truth.csv"))
    write_summary_json(work / "summary.json", summary)
    names = ["run.tlog", "run.csv"]
    if (work / "truth.csv").exists():
        names.append("truth.csv")
    if (work / "link.json").exists():
        names.append("link.json")
    names += (["run.png"] if plot else []) + ["summary.json"]
    for name in names:
        os.replace(work / name, out / name)
    return RunResult(out_dir=out, tlog_path=out / "run.tlog", csv_path=out / "run.csv",
                     png_path=out / "run.png" if plot else None,
                     summary_path=out / "summary.json", summary=summary,
                     truth_path=out / "truth.csv" if "truth.csv" in names else None)
