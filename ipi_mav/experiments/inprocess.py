"""Lockstep SITL in one process: the sim, link and autopilot cores, MAVLink bytes, no sockets.

A lockstep run's outputs depend on the sequence of datagrams each program sees and
on nothing else (the wall clock only paces it; ``tests/test_e2e.py`` shows a run is
byte-identical with a CPU hog beside it or either process paused). So the same flight
can be flown without the processes: :func:`run_inprocess` builds the very cores the
three programs build from the setups :mod:`ipi_mav.experiments.runner` writes for them
(:func:`ipi_mav.experiments.specs.flight_configs`, built with the programs' own builders
:func:`sim.setup.build_cores`, :func:`ipi_mav.autopilot.setup.build_core` and
:func:`ipi_mav.link.setup.build_link_core`), encodes every message to MAVLink 2
bytes with each program's own codec, hands the datagrams over in the order the
programs would read them (the lockstep link core, :class:`ipi_mav.link.core.LockstepLinkCore`,
between them when the spec has a link) and logs them as the shells do. ``run.csv``,
``run.tlog``, ``truth.csv`` and the metrics in ``summary.json`` are byte for byte
those of :func:`ipi_mav.experiments.runner.run_sitl` (tested), the wall-time figures are the
in-process loop's own.

What it is for: sweeps (:mod:`ipi_mav.experiments.sweep` runs its lockstep points this way by
default, ``--executor processes`` for the programs), where one experiment then keeps
one CPU busy instead of about one and a half, so two workers on two cores run twice as
many. It is not a substitute for the programs when the point of the run is the
transport (real time, a ground station, your own autopilot): use :func:`run_sitl`.

Time: one clock (``time.perf_counter``) measures the wall time and is the wall clock
the side ports (failsafe monitor, headless ground-station core) are serviced with; the
cores get sim time from the messages, and ``now_s=0.0`` where the sim shell would pass
its wall clock (no lockstep timeout can fire: every answer is there at once).
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
import time
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import Any

from ipi_mav.errors import ConfigError, SimulationError
from ipi_mav.experiments.publish import RunResult, emulator_summary, publish_run, spec_summary
from ipi_mav.experiments.specs import RunSpec, flight_configs
from ipi_mav.fileio import atomic_write_text

__all__ = ["run_inprocess"]

_ID_SENSOR = 107  # HIL_SENSOR
_ID_TRUTH = 115  # HIL_STATE_QUATERNION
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
                "sim seconds / wall seconds of the in-process loop (sim, link and autopilot "
                "cores in one process, MAVLink bytes, no sockets; set-up excluded)"),
            "flight_wall_time_s": fly_s,
            "cpu_s": cpu_s,
            **{f"sim_{k}": v for k, v in flight.sim_stats().items()},
        }
        if flight.link is not None:
            stats = flight.link.stats().to_dict()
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


class _Flight:
    """The three cores and the two shells' bookkeeping for one lockstep run."""

    def __init__(self, spec: RunSpec, work: Path) -> None:
        from ipi_mav.autopilot.failsafe import FailsafeMonitor
        from ipi_mav.autopilot.runlog import CsvLogWriter
        from ipi_mav.autopilot.setup import build_core, build_side_ports
        from ipi_mav.autopilot.shell import SidePort
        from ipi_mav.link.setup import build_link_core
        from ipi_mav.mavlink import hil
        from ipi_mav.mavlink.codec import MavCodec
        from ipi_mav.mavlink.tlog import TlogPacker, TlogWriter
        from sim.setup import build_cores
        from sim.sitl import TruthCsvWriter  # the sim process's own writer: the same bytes

        assert spec.duration_s is not None
        self.spec = spec
        # the programs' setups (the ports only fill the endpoints: no socket is ever opened)
        setups = flight_configs(spec, work=work, duration_s=spec.duration_s)
        # --- the sim process
        self.plant, self.sitl = build_cores(setups.sim)
        self.sim_codec = MavCodec(system_id=hil.SIM_SYSTEM_ID, component_id=hil.SIM_COMPONENT_ID)
        self.truth_csv = TruthCsvWriter(work / "truth.csv")
        # --- the autopilot process
        core = build_core(setups.autopilot)
        self.core = core
        cfg = core.config
        self.ap_codec = MavCodec(system_id=cfg.system_id, component_id=cfg.component_id)
        self.hello_codec = MavCodec(system_id=cfg.system_id, component_id=cfg.component_id)
        failsafe = FailsafeMonitor(core.state, sensor_count=lambda: core.stats.sensor_messages,
                                   gate=core.gate, on_sim_link=core.set_sim_link_lost)
        self.side_ports: list[SidePort] = [failsafe, *build_side_ports(setups.autopilot, core)]
        self.csv = CsvLogWriter(work / "run.csv")
        self.tlog = TlogWriter(work / "run.tlog")
        self.packer = TlogPacker()
        self.duration_us = round(spec.duration_s * 1e6)
        self.ap_done = False
        self.ap_started = False
        self.ap_sim_time_s = 0.0
        self._last_sensor_us: int | None = None
        self._last_answer: list[bytes] = []
        # --- the link emulator process, if any
        self.link: Any = None
        if setups.link is not None:
            self.link = build_link_core(setups.link)
        self.to_sim: deque[bytes] = deque()
        self.to_ap: deque[bytes] = deque()
        self._clock: Callable[[], float] = time.perf_counter  # the module's one clock

    # ------------------------------------------------------------------ transport
    def _from_ap(self, data: bytes) -> None:
        if self.link is None:
            self.to_sim.append(data)
        else:
            from ipi_mav.link.core import Direction

            self.link.push(Direction.UP, data, 0.0)  # listen side -> forward side (the sim)
            self._route()

    def _from_sim(self, data: bytes) -> None:
        if self.link is None:
            self.to_ap.append(data)
        else:
            from ipi_mav.link.core import Direction

            self.link.push(Direction.DOWN, data, 0.0)
            self._route()

    def _route(self) -> None:
        from ipi_mav.link.core import Direction

        for direction, data in self.link.pop_due(0.0):
            (self.to_sim if direction is Direction.UP else self.to_ap).append(data)

    # ------------------------------------------------------------------ the two programs
    def _sim_receive(self, data: bytes) -> None:
        """What ``sim.sitl.SimProcess.run`` does with one datagram in lockstep."""
        sitl, encode = self.sitl, self.sim_codec.encode
        out: list[Any] = []
        for msg in self.sim_codec.feed(data):
            out += sitl.handle(msg, now_s=0.0)
        truths = 0
        for msg in out:
            self._from_sim(encode(msg))
            if msg.get_msgId() == _ID_TRUTH:
                truths += 1
        if truths:
            row = self.plant.truth()
            stern_cmd = sitl.applied_command.stern_rad
            for _ in range(truths):
                self.truth_csv.write(row, stern_cmd)

    def _ap_receive(self, data: bytes) -> None:
        """What ``ipi_mav.autopilot.shell.AutopilotProcess`` does with one datagram."""
        core, encode, tlog = self.core, self.ap_codec.encode, self.tlog
        sensor_seen = False
        for msg in self.ap_codec.feed(data):
            t_msg = int(getattr(msg, "time_usec", core.sim_time_us or 0))
            is_sensor = msg.get_msgId() == _ID_SENSOR and getattr(msg, "id", 0) == 0
            if is_sensor and t_msg == self._last_sensor_us:
                for frame in self._last_answer:  # a re-sent sensor: the same answer again
                    self._from_ap(frame)
                continue
            if is_sensor and not self.ap_started:
                self.ap_started = True
                tlog.write(t_msg, encode(core.heartbeat()))
            answer = [encode(r) for r in core.handle(msg)]
            for frame in answer:
                self._from_ap(frame)
            t_log = max(0, t_msg)
            tlog.write(t_log, self.packer.pack(msg))
            for frame in answer:
                tlog.write(t_log, frame)
            if is_sensor:
                sensor_seen = True
                self._last_answer = answer
                self._last_sensor_us = t_msg
                self.ap_sim_time_s = t_msg / 1e6
                if t_msg >= self.duration_us:
                    self.ap_done = True
        for rec in core.drain_records():
            self.csv.write(rec)
        if sensor_seen:  # as the shell: after each sensor datagram (the rest change nothing)
            sim_s, wall_s = core.sim_time_s, self._clock()
            for port in self.side_ports:
                port.service(sim_time_s=sim_s, wall_s=wall_s)

    # ------------------------------------------------------------------ the loop
    def fly(self) -> None:
        """Hand datagrams over until neither program has one to read.

        A finished sim reads nothing more (its process has exited), nor does an autopilot
        past its duration; a sim that waits for an answer the stopped autopilot cannot
        give ends the run as :func:`ipi_mav.experiments.runner.run_sitl` ends it (by stopping it).
        """
        assert self.spec.duration_s is not None
        for msg in self.core.hello():
            self._from_ap(self.hello_codec.encode(msg))
        budget = int((self.spec.duration_s + 2.0) * _MAX_DATAGRAMS_PER_SIM_S)
        to_sim, to_ap = self.to_sim, self.to_ap
        sim_done = False
        for _ in range(budget):
            if to_sim:
                data = to_sim.popleft()
                if not sim_done:
                    self._sim_receive(data)
                    sim_done = self.sitl.finished
            elif to_ap:
                data = to_ap.popleft()
                if not self.ap_done:
                    self._ap_receive(data)
            else:
                break
        else:
            raise SimulationError(f"in-process loop handed over {budget} datagrams without "
                                  "ending; the run is not converging")
        if not self.ap_done:
            raise SimulationError(
                "in-process loop stalled at sim time "
                f"{self.ap_sim_time_s:g} s, short of the autopilot's {self.spec.duration_s:g} s "
                f"(sim: {self.sitl.stop_reason or 'waiting for an answer'})")

    def sim_stats(self) -> dict[str, Any]:
        st = self.sitl.stats
        return {"steps": st.steps, "timeouts": st.timeouts, "resends": st.resends,
                "stale_actuators": st.stale_actuators, "overruns": st.overruns,
                "rejected_values": st.rejected_values,
                "stop_reason": self.sitl.stop_reason or "autopilot finished",
                "model_backend": self.plant.model_backend or ""}

    def close(self) -> None:
        self.truth_csv.close(keep=True)
        self.csv.close()
        self.tlog.close()
