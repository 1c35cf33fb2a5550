"""What a SITL experiment is (:class:`RunSpec`, :class:`LinkSpec`) and the one way it becomes
the three programs' setups (:func:`flight_configs`).

A :class:`RunSpec` says what to fly in the run's own terms (vehicle, schedule, depth loop,
timing, link impairments in sim time). :func:`sim_setup`, :func:`autopilot_setup` and
:func:`link_setup` turn it into the typed setups the processes build their objects from
(:class:`sim.setup.SimSetup`, :class:`ipi_mav.autopilot.setup.AutopilotSetup`,
:class:`ipi_mav.link.setup.LinkSetup`); :func:`flight_configs` gives all three at once.
The runner writes each to a JSON file for its process (``ipi-mav sim --config``, ...,
:mod:`ipi_mav.configfile`), the in-process flight builds the same objects from them with
the same builders, so both fly the same configuration, field for field.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ipi_mav.autopilot.core import DepthLoopConfig
from ipi_mav.autopilot.depth_limit import check_schedule_depth
from ipi_mav.autopilot.schedule import DepthSchedule, SpeedSchedule, sim_surge
from ipi_mav.errors import ConfigError
from ipi_mav.vehicles import vehicle_names

if TYPE_CHECKING:
    from ipi_mav.autopilot.setup import AutopilotSetup
    from ipi_mav.link.setup import LinkSetup
    from sim.setup import SimSetup

__all__ = ["FlightConfigs", "LinkSpec", "RunSpec", "autopilot_setup", "flight_configs",
           "link_argv", "link_setup", "program_command", "sim_setup"]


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
        return (2.0 * self.delay_s + self.applied_reorder_delay_s(spec)) / spec.speedup

    def applied_reorder_delay_s(self, spec: RunSpec) -> float:
        """The hold of a reordered datagram in ``spec`` [s of sim time] (0 without reordering)."""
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
    seed, depth_loop
        Seed of the simulator's noise; the autopilot's depth-loop settings.
    surge_speed_m_s, speed_schedule
        Surge speed the simulator holds (and the autopilot's propeller target) [m/s]; or
        surge targets in sim time (``run --speed-steps``), the simulator's surge then free.
    initial_depth_m
        Depth the simulator starts at (trim) [m]; None: the simulator's default.
    sim_rate_hz
        The simulator's exchange (HIL_SENSOR) rate [Hz of sim time]; default 100.
    sim_args, autopilot_args
        Extra command-line arguments for ``ipi-mav sim`` / ``ipi-mav autopilot``.
    wall_timeout_s
        Bound on the run's wall time [s] (None: derived from the duration).
    link
        The link emulator between autopilot and simulator (None: direct).
    cpu
        ``"none"`` (default: the scheduler's choice), ``"auto"`` (lockstep: as measured on
        this host, :func:`ipi_mav.placement.children_placement`; real time: unpinned), or
        the CPU number to pin the children to (Linux; elsewhere ignored).
    model_backend
        The simulator's NPS AUV II step (``ipi-mav sim --model-backend``): ``"python"``,
        ``"numba"`` (``pip install 'ipi-mav[fast]'``) or ``"auto"``; None (default): the
        simulator's own default (:func:`sim.vehicles.npsauv.model_backend.default_process_backend`:
        numba for a lockstep flight of at least 60 s, else python; ``IPI_MAV_MODEL`` decides
        when set); every backend flies the same bytes (docs/npsauv.md "Model backends").
    heading_loop
        The autopilot's PD heading hold on the rudder (default True); False: the rudder
        held at zero (``HeadingLoopConfig.enabled``): a link delay then reaches the depth
        loop only (``ipi-mav sweep --set heading_loop=off``, docs/experiments.md).
    autotune_at_s
        Issue 18: start an auto-tune at this sim time [s] (``AutopilotSetup``'s); None: none.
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
    heading_loop: bool = True
    speed_schedule: SpeedSchedule | None = None
    autotune_at_s: float | None = None

    def __post_init__(self) -> None:
        if self.duration_s is not None and not (
                math.isfinite(self.duration_s) and 0.0 < self.duration_s <= 1e6):
            raise ConfigError(
                f"duration_s={self.duration_s!r} is invalid: valid range (0, 1e6] s of sim time")
        vehicles = vehicle_names()  # read now: a vehicle may be registered after import
        if self.vehicle not in vehicles:
            raise ConfigError(f"vehicle={self.vehicle!r} is invalid: use one of {vehicles}")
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
        if not isinstance(self.heading_loop, bool):
            raise ConfigError(f"heading_loop={self.heading_loop!r} is invalid: use True or False")
        if self.link is not None and self.lockstep:
            self.link.check_lockstep()
        if self.schedule is not None:
            args = list(self.autopilot_args)
            path = args[args.index("--params") + 1] if "--params" in args[:-1] else None
            check_schedule_depth((step.depth_m for step in self.schedule.steps), path)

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
        """The CPU the sim (and the link) are pinned to (None: not pinned)."""
        return self.placement()["sim_cpu"]  # type: ignore[no-any-return]

    def placement(self) -> dict[str, Any]:
        """Where the children run (:func:`ipi_mav.placement.children_placement`)."""
        from ipi_mav.placement import children_placement

        return children_placement(self.cpu, lockstep=self.lockstep)


# ----------------------------------------------------------------- the programs' setups


def sim_setup(spec: RunSpec, *, work: Path, duration_s: float | None) -> SimSetup:
    """The simulator's setup for ``spec``: ready file, summary and ground truth in ``work``.

    With a duration the simulator runs one exchange period longer than the autopilot, so
    that it applies the autopilot's last answer and both end by themselves (through a
    link: half a second longer, so that a lost last sensor message cannot leave the
    autopilot waiting for its end).
    """
    from ipi_mav.mavlink.endpoint import LOOPBACK
    from sim.core import SimConfig
    from sim.setup import SimSetup
    from sim.sitl import SimProcessConfig
    from sim.sitl_core import SitlConfig
    from sim.vehicles.npsauv.model_backend import default_process_backend

    d = spec.depth_loop
    ipdt = spec.vehicle == "ipdt"
    if spec.vehicle != "npsauv":
        backend = "python"  # (only the NPS AUV II has a model step to choose)
    elif spec.model_backend is not None:
        backend = spec.model_backend
    else:
        backend = default_process_backend(lockstep=spec.lockstep, duration_s=duration_s)
    surge, u0 = sim_surge(spec.speed_schedule, spec.surge_speed_m_s, free_ok=not ipdt)
    sim = SimConfig(vehicle=spec.vehicle,
                    initial_depth_m=(20.0 if spec.initial_depth_m is None
                                     else spec.initial_depth_m), u_m_s=u0, surge=surge,
                    ipdt_kp=d.kp_m_s_per_rad if ipdt else 0.0506,
                    ipdt_dead_time_s=d.dead_time_s if ipdt else 6.0,
                    seed=spec.seed, model_backend=backend)  # type: ignore[arg-type]
    end_s = None
    if duration_s is not None:
        extra_s = 1.0 / spec.sim_rate_hz
        if spec.link is not None:
            # a lossy link may drop the last sensor messages: the autopilot ends at the first
            # one stamped >= its duration, so the sim goes on for half a second more (in
            # lockstep it then waits for the finished autopilot, and run_sitl stops it)
            extra_s = max(extra_s, 0.5)
        end_s = duration_s + extra_s
    timeout_s = 1.0
    if spec.link is not None and not spec.lockstep:
        # the link's round trip is wall time the sim must not take for a silent autopilot
        # (its real-time silence report / actuator watchdog): twice the hold + 1 s
        timeout_s = max(1.0, 2.0 * spec.link.hold_wall_s(spec) + 1.0)
    sitl = SitlConfig(mode="lockstep" if spec.lockstep else "realtime", rate_hz=spec.sim_rate_hz,
                      # ground truth at 25 Hz, or at every exchange when the exchange is slower
                      truth_rate_hz=min(25.0, spec.sim_rate_hz),
                      speedup=1.0 if spec.lockstep else spec.speedup,
                      lockstep_timeout_s=timeout_s, duration_s=end_s)
    process = SimProcessConfig(host=LOOPBACK, port=0, sim=sim, sitl=sitl,
                               ready_file=work / "sim.ready", truth_csv=work / "truth.csv")
    return SimSetup(process=process, summary_json=work / "sim.json")


def autopilot_setup(spec: RunSpec, *, sim_port: int, work: Path,
                    duration_s: float | None) -> AutopilotSetup:
    """The autopilot's setup for ``spec``: it sends to ``127.0.0.1:sim_port`` (the simulator
    or the link emulator) and writes ``run.csv``, ``run.tlog``, ``autopilot.json`` and its
    ready file into ``work``."""
    from ipi_mav.autopilot.config import HeadingLoopConfig
    from ipi_mav.autopilot.core import AutopilotConfig, SurgeLoopConfig
    from ipi_mav.autopilot.setup import AutopilotSetup
    from ipi_mav.autopilot.shell import AutopilotProcConfig
    from ipi_mav.mavlink.endpoint import LOOPBACK, Endpoint

    config = AutopilotConfig(depth=spec.depth_loop,
                             heading=HeadingLoopConfig(enabled=spec.heading_loop),
                             surge=SurgeLoopConfig(speed_m_s=spec.surge_speed_m_s),
                             lockstep=spec.lockstep, vehicle=spec.vehicle)
    process = AutopilotProcConfig(
        sim=Endpoint("udpout", LOOPBACK, sim_port), duration_s=duration_s,
        csv_path=work / "run.csv", tlog_path=work / "run.tlog",
        stats_path=work / "autopilot.json", ready_path=work / "autopilot.ready")
    return AutopilotSetup(config=config, schedule=spec.schedule, process=process,
                          speed_schedule=spec.speed_schedule,
                          autotune_at_s=spec.autotune_at_s)


def link_setup(spec: RunSpec, *, forward_port: int, work: Path) -> LinkSetup:
    """The link emulator's setup for ``spec.link``.

    It listens on a free port (``udpin:127.0.0.1:0``, reported in ``work/link.ready``) and
    forwards to ``127.0.0.1:forward_port``; statistics to ``work/link.json``. Real time:
    the sim-time delays of :class:`LinkSpec` divided by the speed-up; lockstep: the
    lockstep mode with the step ``1/sim_rate_hz``.
    """
    from ipi_mav.link.core import DirectionConfig, LinkConfig
    from ipi_mav.link.setup import LinkSetup
    from ipi_mav.link.shell import LinkProcessConfig
    from ipi_mav.mavlink.endpoint import LOOPBACK, Endpoint

    link = spec.link
    if link is None:
        raise ConfigError("link_setup needs a RunSpec with a link")
    scale = 1.0 if spec.lockstep else 1.0 / spec.speedup  # sim s -> wall s
    direction = DirectionConfig(
        delay_s=link.delay_s * scale, jitter_s=link.jitter_s * scale, loss=link.loss,
        reorder=link.reorder, reorder_delay_s=link.applied_reorder_delay_s(spec) * scale)
    config = LinkConfig(up=direction, down=direction,
                        seed=spec.seed if link.seed is None else link.seed,
                        mode="lockstep" if spec.lockstep else "realtime",
                        step_s=1.0 / spec.sim_rate_hz if spec.lockstep else None)
    process = LinkProcessConfig(
        listen=Endpoint("udpin", LOOPBACK, 0), forward=Endpoint("udpout", LOOPBACK, forward_port),
        link=config, stats_json=work / "link.json", ready_file=work / "link.ready")
    return LinkSetup(process=process, quiet=True)


@dataclass(frozen=True)
class FlightConfigs:
    """The three programs' setups for one run (``link`` None: a direct link)."""

    sim: SimSetup
    autopilot: AutopilotSetup
    link: LinkSetup | None


def flight_configs(spec: RunSpec, *, work: Path, sim_port: int = 1, link_port: int = 1,
                   duration_s: float | None = None) -> FlightConfigs:
    """Every setup of ``spec``: the simulator, the autopilot (sending to ``link_port``
    through a link, else to ``sim_port``) and the link emulator (forwarding to
    ``sim_port``). ``duration_s`` defaults to the spec's. The ports only fill the
    endpoints: an in-process flight opens no socket."""
    if duration_s is None:
        duration_s = spec.duration_s
    link = (None if spec.link is None
            else link_setup(spec, forward_port=sim_port, work=work))
    return FlightConfigs(
        sim=sim_setup(spec, work=work, duration_s=duration_s),
        autopilot=autopilot_setup(spec, sim_port=sim_port if link is None else link_port,
                                  work=work, duration_s=duration_s),
        link=link)


def program_command() -> list[str]:
    """How to start ``ipi-mav`` with this interpreter: ``[python, -m, ipi_mav]``."""
    return [sys.executable, "-m", "ipi_mav"]


def link_argv(spec: RunSpec, *, forward_port: int, ready_path: Path,
              stats_path: Path) -> list[str]:
    """The ``ipi-mav link`` command line of :func:`link_setup`'s link, for a human to start
    the same emulator by hand (the runner passes ``--config``; delays in ms here)."""
    link = spec.link
    if link is None:
        raise ConfigError("link_argv needs a RunSpec with a link")
    scale = 1.0 if spec.lockstep else 1.0 / spec.speedup  # sim s -> wall s
    seed = spec.seed if link.seed is None else link.seed
    argv = [*program_command(), "link", "--listen", "udpin:127.0.0.1:0",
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
                 "--reorder-delay-ms", repr(link.applied_reorder_delay_s(spec) * scale * 1e3)]
    return argv
