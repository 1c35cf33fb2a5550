"""Lockstep SITL in one process: the sim, link and autopilot programs, MAVLink bytes, no sockets.

A lockstep run's outputs depend on the sequence of datagrams each program sees and
on nothing else (the wall clock only paces it; ``tests/test_e2e.py`` shows a run is
byte-identical with a CPU hog beside it or either process paused). So the same flight
can be flown without the processes: :func:`run_inprocess` builds, from the setups
:mod:`ipi_mav.experiments.runner` writes for them (:func:`ipi_mav.experiments.specs.flight_configs`,
with the programs' own builders :func:`sim.setup.process_config`,
:func:`ipi_mav.autopilot.setup.build_core` and :func:`ipi_mav.autopilot.setup.build_side_ports`),
the very program objects the three processes run (:class:`sim.program.SimProgram`,
:class:`ipi_mav.autopilot.program.AutopilotProgram`, and
:class:`ipi_mav.link.program.LinkProgram` when the spec has a link), and the in-process
router (:class:`ipi_mav.router.Router`) hands their datagrams over in the order the
processes would read them (the link first, then the sim, then the autopilot) and their
tlog frames and records to the files the shells write. Answers packed ahead,
predicted answers and speculation run as in the processes: the same code, only the
transport differs. ``run.csv``, ``run.tlog``, ``truth.csv`` and the metrics in
``summary.json`` are byte for byte those of :func:`ipi_mav.experiments.runner.run_sitl`
(tested), the wall-time figures are the in-process loop's own.

What it is for: sweeps (:mod:`ipi_mav.experiments.sweep` runs its lockstep points this way by
default, ``--executor processes`` for the programs), where one experiment then keeps
one CPU busy instead of about one and a half, so two workers on two cores run twice as
many. It is not a substitute for the programs when the point of the run is the
transport (real time, a ground station, your own autopilot): use :func:`run_sitl`.

Time: one clock (``time.perf_counter``) measures the wall time; the programs get
``now_s=0.0`` throughout where the shells would pass their wall clock (the router's
default), so no wall-clock timeout, hello repeat or lockstep re-send can fire: every
answer is there at once, and the side ports (failsafe monitor, headless ground-station
core) are serviced after each sensor message, on sim time.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
import time
from pathlib import Path
from typing import Any

from ipi_mav.errors import ConfigError, SimulationError
from ipi_mav.experiments.publish import RunResult, emulator_summary, publish_run, spec_summary
from ipi_mav.experiments.specs import RunSpec, flight_configs
from ipi_mav.fileio import atomic_write_text
from ipi_mav.link.program import LinkProgram
from ipi_mav.program import Address
from ipi_mav.router import Router

__all__ = ["run_inprocess"]

#: Bound on the datagrams one run may hand over (a guard against a loop that never ends).
_MAX_DATAGRAMS_PER_SIM_S = 100_000


def run_inprocess(spec: RunSpec, out_dir: str | os.PathLike[str], *, plot: bool = True,
                  title: str | None = None) -> RunResult:
    """Fly the lockstep ``spec`` in this process; write the outputs of
    :func:`ipi_mav.experiments.runner.run_sitl` to ``out_dir``.

    Returns
    -------
    RunResult
        Paths and the summary (``summary.json``; ``executor`` is ``"in-process"``).

    Raises
    ------
    ConfigError
        ``spec`` is a real-time run, has no schedule or duration, or extra command-line
        arguments for the programs (``sim_args``, ``autopilot_args``: only the programs
        read a command line).
    SimulationError
        The loop stalled or overran its bound. Nothing is left in ``out_dir`` then.
    """
    if not spec.lockstep:
        raise ConfigError("run_inprocess flies lockstep runs only; a real-time run needs the "
                          "programs (ipi_mav.experiments.runner.run_sitl)")
    if spec.schedule is None or spec.duration_s is None:
        raise ConfigError("run_inprocess needs a depth schedule and a duration")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    _refuse_command_lines(spec)
    work = Path(tempfile.mkdtemp(prefix=".ipi-mav-run-", dir=out))
    try:
        t0 = time.perf_counter()
        flight = _Flight(spec, work)
        try:
            t_fly = time.perf_counter()
            cpu0 = time.process_time()
            flight.fly()
            fly_s = time.perf_counter() - t_fly
            cpu_s = time.process_time() - cpu0
        finally:
            flight.close()
        wall_s = time.perf_counter() - t0
        sim_s = flight.ap_sim_time_s
        extra: dict[str, Any] = {
            **spec_summary(spec), "run_wall_time_s": wall_s, "cpu": None,
            "executor": "in-process",
            "realtime_factor": sim_s / fly_s if fly_s > 0.0 else None,
            "realtime_factor_source": (
                "sim s / wall s of the in-process loop (sim, link and autopilot programs "
                "through the router, MAVLink bytes, no sockets; set-up excluded)"),
            "flight_wall_time_s": fly_s,
            "cpu_s": cpu_s,
            **{f"sim_{k}": v for k, v in flight.sim_stats().items()}, **flight.autotune(),
        }
        if flight.link is not None:
            stats = flight.link.core.stats().to_dict()
            atomic_write_text(work / "link.json",
                              json.dumps(stats, indent=2, sort_keys=True) + "\n")
            extra["link"] = emulator_summary(spec, stats)
        return publish_run(spec, work, out, extra=extra, plot=plot, title=title)
    finally:
        shutil.rmtree(work, ignore_errors=True)


def _refuse_command_lines(spec: RunSpec) -> None:
    """Extra program arguments (``sim_args``, ``autopilot_args``) need the programs."""
    extra_args = (*spec.sim_args, *spec.autopilot_args)
    if extra_args:
        raise ConfigError("run_inprocess builds the programs from the RunSpec and reads no "
                          f"command line: unrecognized arguments: {' '.join(extra_args)} "
                          "(put the setting in the RunSpec, or fly it with run_sitl)")


#: The programs' addresses in memory (the router's; no socket is ever opened).
_SIM_AT: Address = ("sim", 0)
_AP_AT: Address = ("autopilot", 0)
_LINK_LISTEN_AT: Address = ("link", 0)  # where the autopilot sends (the link's listen side)
_LINK_FORWARD_AT: Address = ("link", 1)  # the link's forward socket, as the sim sees it


class _Flight:
    """The three programs of one lockstep run, wired by the in-process router."""

    def __init__(self, spec: RunSpec, work: Path) -> None:
        from ipi_mav.autopilot.program import AutopilotProgram
        from ipi_mav.autopilot.runlog import CsvLogWriter
        from ipi_mav.autopilot.setup import build_core, build_side_ports
        from ipi_mav.mavlink.tlog import TlogWriter
        from sim.program import SimProgram
        from sim.setup import process_config
        from sim.truth_csv import TruthCsvWriter  # the sim process's own writer: the same bytes

        assert spec.duration_s is not None
        self.spec = spec
        # the programs' setups (the ports only fill the endpoints: no socket is ever opened)
        setups = flight_configs(spec, work=work, duration_s=spec.duration_s)
        # --- the sim process's program
        self.sim = SimProgram(process_config(setups.sim))
        self.truth_csv = TruthCsvWriter(work / "truth.csv")
        # --- the autopilot process's program
        core = build_core(setups.autopilot)
        self.ap = AutopilotProgram(core, setups.autopilot.process.program_config(),
                                   side_ports=build_side_ports(setups.autopilot, core),
                                   # what the autopilot hears the simulator from
                                   sim_address=(_SIM_AT if setups.link is None
                                                else _LINK_LISTEN_AT))
        self.csv = CsvLogWriter(work / "run.csv")
        self.tlog = TlogWriter(work / "run.tlog")
        # --- the link emulator process's program, if any
        self.link: LinkProgram | None = None
        if setups.link is not None:
            proc = setups.link.process
            self.link = LinkProgram(proc.link, forward=_SIM_AT, initial=proc.lockstep_initial)
        self.router = self._wire()

    def _wire(self) -> Router:
        """The router, in the order the processes would read: the link (its outputs are
        due at once), the sim, the autopilot."""
        router = Router()  # now_s = 0.0: no wall-clock timeout can fire in memory
        sim_peer, ap_peer = _AP_AT, _SIM_AT
        if self.link is not None:
            router.add(self.link, _LINK_LISTEN_AT, sends_from={_SIM_AT: _LINK_FORWARD_AT})
            sim_peer, ap_peer = _LINK_FORWARD_AT, _LINK_LISTEN_AT
        router.add(self.sim, _SIM_AT, peer=sim_peer, records=self.truth_csv.write_row)
        router.add(self.ap, _AP_AT, peer=ap_peer, tlog=self.tlog, records=self.csv)
        return router

    @property
    def ap_sim_time_s(self) -> float:
        """The sim time of the last sensor message the autopilot answered [s] (0 before)."""
        t = self.ap.stats.last_sim_time_s
        return t if t == t else 0.0

    def fly(self) -> None:
        """Let the router hand datagrams over until no program has one to read.

        The autopilot speaks first (its first ``on_idle``); a finished sim reads nothing
        more (its process has exited), nor does an autopilot past its duration; a sim that
        waits for an answer the stopped autopilot cannot give ends the run as
        :func:`ipi_mav.experiments.runner.run_sitl` ends it (by stopping it).
        """
        assert self.spec.duration_s is not None
        budget = int((self.spec.duration_s + 2.0) * _MAX_DATAGRAMS_PER_SIM_S)
        result = self.router.run(budget=budget, idle=True)
        if result.reason == "budget":
            raise SimulationError(f"in-process loop handed over {budget} datagrams without "
                                  "ending; the run is not converging")
        if self.router.stopped(self.ap) is None:
            raise SimulationError(
                "in-process loop stalled at sim time "
                f"{self.ap_sim_time_s:g} s, short of the autopilot's {self.spec.duration_s:g} s "
                f"(sim: {self.sim.core.stop_reason or 'waiting for an answer'})")

    def autotune(self) -> dict[str, Any]:
        """``{"autotune": outcome}`` if the flight auto-tuned (issue 18), else ``{}``."""
        report = self.ap.core.state.autotune.report()
        return {} if report is None else {"autotune": report}

    def sim_stats(self) -> dict[str, Any]:
        sim = self.sim
        st = sim.core.stats
        return {"steps": st.steps, "timeouts": st.timeouts, "resends": st.resends,
                "stale_actuators": st.stale_actuators, "overruns": st.overruns,
                "rejected_values": st.rejected_values,
                "stop_reason": sim.core.stop_reason or "autopilot finished",
                "model_backend": sim.plant.model_backend or ""}

    def close(self) -> None:
        self.truth_csv.close(keep=True)
        self.csv.close()
        self.tlog.close()
        self.ap.close()
