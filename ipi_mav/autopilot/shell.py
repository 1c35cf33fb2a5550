"""The autopilot process shell: one socket, one clock, the files, around the program.

:class:`AutopilotProcess` runs an :class:`ipi_mav.autopilot.program.AutopilotProgram`
(everything a datagram causes: answers, hellos, timeouts, failsafes, side ports,
``.tlog`` frames, CSV records, statistics) on the simulator link: ``udpout`` to the
simulator's port (the simulator binds; **the autopilot speaks first**). It keeps only
what a process needs:

* the transport (:class:`ipi_mav.mavlink.transport.UdpTransport`; it waits
  ``idle_poll_s`` in ``recvfrom``: one system call per datagram, the kernel's receive
  timeout set once); its destination is the program's ``sim_address``, the one source
  it hears;
* the one clock, ``time.monotonic``, given to the program as ``now_s``, and the CPU
  time from the first sensor message to the end;
* signals (SIGINT/SIGTERM end the run after the current datagram);
* the files: the streaming CSV (:class:`ipi_mav.autopilot.runlog.CsvLogWriter`, one row
  per control update), the ``.tlog`` (:class:`ipi_mav.mavlink.tlog.TlogWriter`), both
  flushed at least every ``flush_interval_s`` of wall time, the ready file and the
  stats JSON written on exit.

Each datagram's answer is sent *before* :meth:`AutopilotProgram.after_send` logs it
and packs the next answer ahead: the lockstep critical path is no longer than the
program's decode, control and encode.
"""

from __future__ import annotations

import math
import os
import signal
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from types import FrameType

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from ipi_mav.affinity import allowed_cpus
from ipi_mav.autopilot.core import AutopilotCore
from ipi_mav.autopilot.program import (
    AutopilotProgram,
    AutopilotProgramConfig,
    AutopilotRunStats,
    SidePort,
)
from ipi_mav.autopilot.runlog import CsvLogWriter
from ipi_mav.errors import ConfigError
from ipi_mav.fileio import atomic_write_json
from ipi_mav.mavlink.endpoint import Endpoint
from ipi_mav.mavlink.spin import DEFAULT_SPIN_MAX_S, AdaptiveSpin
from ipi_mav.mavlink.tlog import TlogWriter
from ipi_mav.mavlink.transport import Transport, UdpTransport
from ipi_mav.program import Output

_WARNING = mavlink2.MAV_SEVERITY_WARNING

__all__ = ["AutopilotProcConfig", "AutopilotProcess", "AutopilotRunStats", "SidePort"]


@dataclass(frozen=True)
class AutopilotProcConfig:
    """Settings of the process shell.

    Parameters
    ----------
    sim
        Simulator endpoint (``udpout:127.0.0.1:PORT``: the simulator binds, we send to it).
    duration_s, hello_interval_s, start_timeout_s, sim_timeout_s, idle_poll_s
        The program's settings (:class:`AutopilotProgramConfig`; wall times of the
        shell's monotonic clock).
    flush_interval_s
        Flush the CSV and tlog at least this often [wall s] (<= 1).
    spin_s
        Busy-poll the simulator socket this long before sleeping, s (0..0.01; default
        0). Shortens each lockstep wake-up by ~10 µs when a CPU is free for it, and
        keeps that CPU busy all the time the simulator computes: never on a shared or
        a 2-worker machine.
    spin_max_s
        With ``spin_s`` 0: bound of the **adaptive** busy-poll before sleeping for the
        next sensor message (:class:`ipi_mav.mavlink.spin.AdaptiveSpin`: learned from the
        measured waits, dropped while it does not pay: real time, an idle link, both
        programs on one CPU), s in [0, 0.01]; 0 = never spin. Default 0.4 ms.
    csv_path, tlog_path, stats_path, ready_path
        Output files (None: not written). ``ready_path`` gets a JSON line with the
        PID and local port once the opening heartbeat has been sent.
    """

    sim: Endpoint
    duration_s: float | None = None
    hello_interval_s: float = 0.2
    start_timeout_s: float = 30.0
    sim_timeout_s: float | None = 30.0
    idle_poll_s: float = 0.05
    flush_interval_s: float = 1.0
    spin_s: float = 0.0
    spin_max_s: float = DEFAULT_SPIN_MAX_S
    csv_path: Path | None = None
    tlog_path: Path | None = None
    stats_path: Path | None = None
    ready_path: Path | None = None

    def __post_init__(self) -> None:
        if self.sim.kind != "udpout":
            raise ConfigError(
                f"--sim {self.sim} is invalid: the simulator binds its port and the autopilot "
                "sends to it; give udpout:HOST:PORT"
            )
        self.program_config()  # (validates the program's settings)
        if not (math.isfinite(self.flush_interval_s) and 0.0 < self.flush_interval_s <= 1.0):
            raise ConfigError(
                f"flush_interval_s={self.flush_interval_s!r} is invalid: valid range (0, 1] s")
        if not (math.isfinite(self.spin_s) and 0.0 <= self.spin_s <= 0.01):
            raise ConfigError(f"spin_s={self.spin_s!r} is out of range: use 0..0.01 s")
        if not (math.isfinite(self.spin_max_s) and 0.0 <= self.spin_max_s <= 0.01):
            raise ConfigError(
                f"spin_max_s={self.spin_max_s!r} is out of range: use 0..0.01 s (0: never spin)")

    def program_config(self) -> AutopilotProgramConfig:
        """The program's settings."""
        return AutopilotProgramConfig(
            duration_s=self.duration_s, hello_interval_s=self.hello_interval_s,
            start_timeout_s=self.start_timeout_s, sim_timeout_s=self.sim_timeout_s,
            idle_poll_s=self.idle_poll_s, tlog=self.tlog_path is not None,
            sim_label=str(self.sim))


class AutopilotProcess:
    """The autopilot's process shell (see the module docstring).

    Parameters
    ----------
    core
        The control side.
    config
        Shell settings.
    transport
        The simulator transport; default ``UdpTransport.open(config.sim, wait_in_recv=True)``.
    side_ports
        Further endpoints for the program to service (the ground-station side).
    """

    def __init__(self, core: AutopilotCore, config: AutopilotProcConfig, *,
                 transport: Transport | None = None,
                 side_ports: Sequence[SidePort] = ()) -> None:
        self.core = core
        self.config = config
        if transport is None:
            adaptive = (AdaptiveSpin(config.spin_max_s)
                        if config.spin_s == 0.0 and config.spin_max_s > 0.0 else None)
            transport = UdpTransport.open(config.sim, spin_s=config.spin_s, wait_in_recv=True,
                                          adaptive_spin=adaptive)
        self.transport: Transport = transport
        # only the simulator (the udpout destination) is heard on this socket
        self.program = AutopilotProgram(core, config.program_config(), side_ports=side_ports,
                                        sim_address=self.transport.peer)
        self.stats: AutopilotRunStats = self.program.stats
        self._stop: str | None = None
        self._cpu0_s = math.nan  # CPU time at the first sensor message

    def request_stop(self, reason: str = "stopped") -> None:
        """Ask the loop to end after the current datagram (safe from a signal handler)."""
        self._stop = reason

    def logging_stopped(self, text: str) -> None:
        """A log file stopped (full disk, I/O error): a warning on stderr and a STATUSTEXT
        (WARNING) to the ground stations; the flight goes on."""
        print(f"ipi-mav autopilot: warning: {text}", file=sys.stderr, flush=True)
        self.program.core.state.commander.post_status(
            _WARNING, f"Logging stopped: {text.split(': ', 1)[-1]}"[:200])

    def _on_signal(self, signum: int, _frame: FrameType | None) -> None:
        self.request_stop(signal.Signals(signum).name)

    def run(self, *, install_signal_handlers: bool = True) -> AutopilotRunStats:
        """Fly until the duration is reached, a stop is requested, or the link times out.

        Raises
        ------
        LinkTimeout
            No sensor message within ``start_timeout_s`` of the start, or a gap
            longer than ``sim_timeout_s``. Outputs are closed (readable) first.
        """
        cfg = self.config
        if install_signal_handlers:
            signal.signal(signal.SIGTERM, self._on_signal)
            signal.signal(signal.SIGINT, self._on_signal)
        csv = CsvLogWriter(cfg.csv_path) if cfg.csv_path is not None else None
        tlog = TlogWriter(cfg.tlog_path) if cfg.tlog_path is not None else None
        for writer in (csv, tlog):
            if writer is not None:  # a full disk stops the log, never the flight
                writer.on_error = self.logging_stopped
        try:
            self._loop(csv, tlog)
        finally:
            if self._cpu0_s == self._cpu0_s:  # not NaN: the flight started
                self.stats.cpu_s = time.process_time() - self._cpu0_s
            self.program.final_stats()
            for writer in (csv, tlog):
                if writer is not None:
                    writer.close()
            self.program.close()
            self.transport.close()
            if cfg.stats_path is not None:
                report = self.program.stats_report()
                spin = getattr(self.transport, "adaptive_spin", None)
                report["receive_spin"] = None if spin is None else spin.report()
                report["cpus"] = allowed_cpus()
                # (flat lists on one line: thousands of timings, json's C encoder)
                atomic_write_json(cfg.stats_path, report, inline_lists=True)
        return self.stats

    def _loop(self, csv: CsvLogWriter | None, tlog: TlogWriter | None) -> None:
        cfg, prog, transport = self.config, self.program, self.transport
        clock = time.monotonic
        send = transport.send
        self._emit(prog.on_idle(clock()), csv, tlog)  # the opening hello: we speak first
        if cfg.ready_path is not None:
            local = getattr(transport, "local_address", None)
            atomic_write_json(cfg.ready_path, {"pid": os.getpid(), "sim": str(cfg.sim),
                                               "local_port": local[1] if local else None},
                              indent=None)
        recv, on_datagram, after_send = transport.recv, prog.on_datagram, prog.after_send
        idle_poll_s, flush_interval_s = cfg.idle_poll_s, cfg.flush_interval_s
        last_flush = clock()
        started = False
        while self._stop is None:
            got = recv(idle_poll_s)
            now = clock()
            if got is None:
                self._emit(prog.on_idle(now), csv, tlog)
            else:
                for data, addr in on_datagram(got[0], got[1], now).datagrams:
                    send(data, addr)  # the answer first: the critical path
                out = after_send(clock())
                if tlog is not None:
                    for t_us, frames in out.tlog:
                        tlog.write_frames(t_us, frames)
                if csv is not None and out.records:
                    for rec in out.records:
                        csv.write(rec)
                if out.stop is not None:
                    self._stop = out.stop
                if not started and prog.started:
                    started = True
                    self._cpu0_s = time.process_time()
            if now - last_flush >= flush_interval_s:
                for writer in (csv, tlog):
                    if writer is not None:
                        writer.flush()
                last_flush = now
        if not self.stats.stop_reason:
            self.stats.stop_reason = self._stop

    def _emit(self, out: Output, csv: CsvLogWriter | None, tlog: TlogWriter | None) -> None:
        """Do what an output of the program says (inline in the loop after
        :meth:`AutopilotProgram.after_send`: one call less per datagram)."""
        for data, addr in out.datagrams:
            self.transport.send(data, addr)
        if tlog is not None:
            for t_us, frames in out.tlog:
                tlog.write_frames(t_us, frames)
        if csv is not None:
            for rec in out.records:
                csv.write(rec)
        if out.stop is not None:
            self._stop = out.stop
