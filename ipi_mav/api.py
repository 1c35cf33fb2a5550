"""Python API for your own loopback tests: a simulator + autopilot pair on free ports.

::

    from pymavlink import mavutil
    from ipi_mav.api import sitl

    with sitl(speedup=5.0) as s:               # two OS processes, 127.0.0.1, free ports
        log = s.wait_for_sim_time(30.0)        # the autopilot's run log so far (RunLog)
        print(log.depth_m[-1])
        if s.gcs_url:                          # the ground-station side, when available
            master = mavutil.mavlink_connection(s.gcs_url)

:class:`Sitl` starts ``ipi-mav sim`` and ``ipi-mav autopilot`` as separate
processes (through :class:`ipi_mav.experiments.runner.SitlProcesses`), real time by default
(``speedup`` sim seconds per wall second) or lockstep, the vehicle starting in
ALT_HOLD, armed, holding its initial depth unless a ``depth_steps`` schedule is
given. Stopping (``stop()`` or leaving the ``with``) ends both by PID.

Reading what happens
--------------------
* :meth:`Sitl.runlog` reads the autopilot's streaming CSV (flushed at least once
  per wall second): every control update so far, as a
  :class:`~ipi_mav.autopilot.runlog.RunLog`;
* :meth:`Sitl.wait_for_sim_time` waits (bounded) until the log reaches a sim time;
* :attr:`Sitl.tlog_path` is the sim link's ``.tlog`` (sim-time stamps).

Ground station
--------------
:attr:`Sitl.gcs_url` is the connection string for
``mavutil.mavlink_connection(...)``: the autopilot sends to a free UDP port on
127.0.0.1 (``--gcs udpout:127.0.0.1:P``) and the client listens there
(``udpin:127.0.0.1:P``). It is ``None`` when this build has no ground-station
side (``ipi_mav.gcs.port.build_gcs_ports``) or when ``gcs=False``.
"""

from __future__ import annotations

import importlib
import math
import shutil
import tempfile
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from types import TracebackType
from typing import TYPE_CHECKING, Any

from ipi_mav.autopilot.core import DepthLoopConfig
from ipi_mav.autopilot.runlog import RunLog
from ipi_mav.autopilot.schedule import parse_depth_steps
from ipi_mav.errors import ConfigError, LinkTimeout, SimulationError

if TYPE_CHECKING:
    from ipi_mav.experiments.runner import LinkSpec

__all__ = ["Sitl", "gcs_available", "sitl"]


def gcs_available() -> bool:
    """True if this build has the ground-station side (``ipi_mav.gcs.port.build_gcs_ports``)."""
    try:
        mod = importlib.import_module("ipi_mav.gcs.port")
    except ImportError:
        return False
    return callable(getattr(mod, "build_gcs_ports", None))


class Sitl:
    """A simulator + autopilot pair on loopback (see the module docstring).

    Parameters
    ----------
    vehicle
        ``"npsauv"`` (default) or ``"ipdt"``.
    realtime
        Real time paced by the wall clock × ``speedup`` (default), or lockstep.
    speedup
        Real-time speed-up, > 0.
    seed
        Simulator noise seed.
    depth_steps
        Optional schedule ``"T:D,..."`` (sim time); default: hold the initial depth.
    initial_depth_m
        Depth the vehicle starts at [m] (default: the simulator's, 20 m).
    depth_loop
        Depth-loop settings (default: the paper's tuning for the NPS AUV II).
    gcs
        Ground-station endpoints for the autopilot (``udpout:``/``udpin:`` strings),
        ``True`` for one free loopback port (default, when available), ``False`` for none.
    work_dir
        Where logs go (default: a temporary directory, removed by :meth:`stop`).
    ready_timeout_s
        Bound on the start-up of each process [wall s].
    sim_args, autopilot_args
        Extra command-line arguments for the two processes.
    link
        The link emulator between the autopilot and the simulator
        (:class:`ipi_mav.experiments.runner.LinkSpec`: delay, jitter, loss, reordering in sim
        time; a third process), or None (default) for a direct link.
    """

    def __init__(self, *, vehicle: str = "npsauv", realtime: bool = True, speedup: float = 1.0,
                 seed: int = 0, depth_steps: str | None = None,
                 initial_depth_m: float | None = None,
                 depth_loop: DepthLoopConfig | None = None,
                 gcs: bool | Sequence[str] = True, work_dir: str | Path | None = None,
                 ready_timeout_s: float = 30.0, sim_args: Sequence[str] = (),
                 autopilot_args: Sequence[str] = (), link: LinkSpec | None = None) -> None:
        from ipi_mav.experiments.runner import RunSpec

        schedule = parse_depth_steps(depth_steps) if depth_steps else None
        self._own_dir = work_dir is None
        self.work_dir = Path(work_dir) if work_dir is not None else Path(
            tempfile.mkdtemp(prefix="ipi-mav-sitl-"))
        self.gcs_endpoints: list[str] = []
        self.gcs_url: str | None = None
        if gcs is True:
            if gcs_available():
                from ipi_mav.mavlink.transport import free_udp_port

                port = free_udp_port()
                self.gcs_endpoints = [f"udpout:127.0.0.1:{port}"]
                self.gcs_url = f"udpin:127.0.0.1:{port}"
        elif gcs is not False:
            from ipi_mav.mavlink.endpoint import parse_endpoint

            eps = [parse_endpoint(e) for e in gcs]
            self.gcs_endpoints = [str(e) for e in eps]
            self.gcs_url = eps[0].peer_string() if eps else None
        ap_args = list(autopilot_args)
        for ep in self.gcs_endpoints:
            ap_args += ["--gcs", ep]
        self.spec = RunSpec(schedule=schedule, duration_s=None, vehicle=vehicle,
                            lockstep=not realtime, speedup=speedup, seed=seed,
                            depth_loop=depth_loop or DepthLoopConfig(),
                            initial_depth_m=initial_depth_m, sim_args=tuple(sim_args),
                            autopilot_args=tuple(ap_args), link=link)
        self._ready_timeout_s = ready_timeout_s
        self._procs: Any = None

    # -- lifetime ----------------------------------------------------------------
    def start(self) -> Sitl:
        """Start both processes and wait until they are ready (bounded)."""
        from ipi_mav.experiments.runner import SitlProcesses

        if self._procs is not None:
            raise ConfigError("this Sitl is already started")
        self.work_dir.mkdir(parents=True, exist_ok=True)
        procs = SitlProcesses(self.spec, self.work_dir, duration_s=None,
                              ready_timeout_s=self._ready_timeout_s)
        try:
            procs.start()
        except BaseException:
            if self._own_dir:
                shutil.rmtree(self.work_dir, ignore_errors=True)
            raise
        self._procs = procs
        return self

    def stop(self) -> None:
        """Stop both processes by PID (idempotent); remove the temporary work directory."""
        if self._procs is not None:
            self._procs.stop()
        if self._own_dir:
            shutil.rmtree(self.work_dir, ignore_errors=True)

    def __enter__(self) -> Sitl:
        return self.start()

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.stop()

    # -- what is running -----------------------------------------------------------
    @property
    def sim_port(self) -> int:
        """The simulator's UDP port on 127.0.0.1."""
        return int(self._running().sim_port)

    @property
    def sim_url(self) -> str:
        """How to reach the simulator (``udpout:127.0.0.1:PORT``), e.g. for another autopilot."""
        return f"udpout:127.0.0.1:{self.sim_port}"

    @property
    def pids(self) -> dict[str, int]:
        """PIDs of the ``sim`` and ``autopilot`` processes."""
        pids: dict[str, int] = self._running().pids()
        return pids

    @property
    def csv_path(self) -> Path:
        """The autopilot's streaming run CSV."""
        return self.work_dir / "run.csv"

    @property
    def tlog_path(self) -> Path:
        """The sim link's ``.tlog``."""
        return self.work_dir / "run.tlog"

    def alive(self) -> bool:
        """True while both processes run."""
        procs = self._running()
        return all(c is not None and c.poll() is None for c in (procs.sim, procs.autopilot))

    def _running(self) -> Any:
        if self._procs is None:
            raise ConfigError("this Sitl is not started: use `with sitl(...) as s:` or start()")
        return self._procs

    # -- reading -------------------------------------------------------------------
    def runlog(self) -> RunLog:
        """Every control update logged so far (the CSV is flushed at least once a second)."""
        try:
            if self.csv_path.stat().st_size == 0:
                return RunLog.empty()  # created, header not yet on disk
            return RunLog.from_csv(self.csv_path)
        except FileNotFoundError:
            return RunLog.empty()

    def wait_for_sim_time(self, time_s: float, *, timeout_s: float = 60.0) -> RunLog:
        """Wait until the run log reaches sim time ``time_s`` [s]; return it.

        Raises
        ------
        LinkTimeout
            Not reached within ``timeout_s`` wall seconds.
        SimulationError
            A process exited meanwhile.
        """
        if not math.isfinite(time_s):
            raise ConfigError(f"time_s={time_s!r} is invalid: must be finite")
        deadline = time.monotonic() + timeout_s
        while True:
            log = self.runlog()
            if len(log) and float(log.time_s[-1]) >= time_s:
                return log
            if not self.alive():
                procs = self._running()
                dead = [c for c in (procs.sim, procs.autopilot) if c.poll() is not None]
                raise SimulationError("; ".join(c.failure() for c in dead))
            if time.monotonic() > deadline:
                reached = float(log.time_s[-1]) if len(log) else 0.0
                raise LinkTimeout(f"sim time {time_s:g} s not reached within {timeout_s:g} s "
                                  f"of wall time (at {reached:g} s)")
            time.sleep(0.05)


@contextmanager
def sitl(**kwargs: Any) -> Iterator[Sitl]:
    """Start a :class:`Sitl` (keyword arguments as its constructor), yield it, stop it."""
    s = Sitl(**kwargs)
    s.start()
    try:
        yield s
    finally:
        s.stop()
