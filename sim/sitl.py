"""The ``ipi-mav sim`` process shell: one UDP socket, one clock, one :class:`SimProgram`.

The shell binds the sim link (``udpin``: default ``127.0.0.1:4560``), announces
readiness (a line on stdout and, with ``ready_file``, a small JSON file written
atomically so that runners can bind port 0 and read the port back), then moves
datagrams between the socket and the program (:class:`sim.program.SimProgram`, which
owns everything a datagram causes: the peer latch, the core, answers ahead,
speculation, truth rows) until the run's duration, a stop request (SIGINT/SIGTERM in
the CLI) or an error, and returns a :class:`~sim.summary.SimSummary`. It keeps only
the socket, the clock, the real-time pacing (sleep to the spin window before a step,
then busy-poll: :class:`~sim.pacing.SpinWindow`), the truth CSV file and the summary.

Its only clock is :func:`time.perf_counter` (wall, monotonic), passed to the program
as ``now_s``: in lockstep it decides timeouts and measures the round trip, never
the simulated state, so a lockstep run is bit-identical for a seed whatever the
wall-clock speed of either process (and across SIGSTOP/SIGCONT of either one).
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import time
from collections.abc import Callable
from pathlib import Path

from ipi_mav.affinity import allowed_cpus
from ipi_mav.errors import LinkTimeout
from ipi_mav.fileio import atomic_write_text
from ipi_mav.mavlink.endpoint import LOOPBACK
from ipi_mav.mavlink.spin import AdaptiveSpin
from ipi_mav.mavlink.transport import Address, Transport, UdpTransport
from ipi_mav.program import Output
from sim.pacing import RealtimePacer, SpinWindow, StepLead, set_timer_slack
from sim.process_config import SimProcessConfig
from sim.program import SimProgram
from sim.sitl_speculation import SpeculationChooser
from sim.summary import SimSummary
from sim.truth_csv import TRUTH_CSV_COLUMNS, TruthCsvWriter

__all__ = [
    "TRUTH_CSV_COLUMNS",
    "SimProcess",
    "SimProcessConfig",
    "SimSummary",
    "SpeculationChooser",
    "SpinWindow",
    "TruthCsvWriter",
    "write_ready_file",
]

_IDLE_WAIT_S = 0.1  # longest single wait: how quickly a stop request is noticed
# a step computed ahead is given its due time plus this [s], so that the core's
# floor((now - t0) / period) counts it whatever the rounding of t0 + k * period
_DUE_EPS_S = 1e-6


def write_ready_file(path: Path, *, host: str, port: int) -> None:
    """Atomically write ``{"host", "port", "pid", "endpoint"}`` (JSON) to ``path``.

    ``endpoint`` is what the autopilot passes to reach the sim (``udpout:HOST:PORT``).
    """
    payload = {"host": host, "port": port, "pid": os.getpid(),
               "endpoint": f"udpout:{host}:{port}"}
    atomic_write_text(path, json.dumps(payload) + "\n")


class SimProcess:
    """The sim process: bind, announce, wait for the autopilot, exchange, summarise.

    Parameters
    ----------
    config
        Process configuration.
    transport
        Use this transport instead of binding UDP (tests: a ``MemoryTransport``).
    clock
        The process's one clock, wall seconds (default :func:`time.perf_counter`).

    Raises
    ------
    LinkError
        If the port cannot be bound (in use: choose another with --port).
    """

    def __init__(self, config: SimProcessConfig, *, transport: Transport | None = None,
                 clock: Callable[[], float] = time.perf_counter) -> None:
        self.config = config
        self._clock = clock
        if transport is None:
            # lockstep: the autopilot's answer is usually queued by the time the sim is
            # done with its side work (speculation), so read before sleeping
            lockstep = config.sitl.mode == "lockstep"
            adaptive = (AdaptiveSpin(config.lockstep_spin_max_s)
                        if lockstep and config.spin_s == 0.0 and config.lockstep_spin_max_s > 0.0
                        else None)
            udp = UdpTransport(host=config.host, port=config.port, spin_s=config.spin_s,
                               read_first=lockstep, adaptive_spin=adaptive)
            self.local_address: Address = udp.local_address
            self._transport: Transport = udp
        else:
            self._transport = transport
            self.local_address = getattr(transport, "local_address", (config.host, config.port))
        #: everything a datagram causes
        self.program = SimProgram(config)
        #: the real-time busy-poll window (adapts during :meth:`run`)
        self.spin_window = SpinWindow(config.realtime_spin_s)
        #: the real-time step lead (adapts during :meth:`run`)
        self.step_lead = StepLead(config.realtime_step_lead_s)
        #: real time: the timer slack set for the sleeps [ns] (None: not set)
        self.timer_slack_ns: int | None = None
        if config.ready_file is not None:
            write_ready_file(config.ready_file, host=self.endpoint.split(":")[1],
                             port=self.local_address[1])

    @property
    def endpoint(self) -> str:
        """What the autopilot uses to reach this sim: ``udpout:HOST:PORT``.

        A wildcard bind (``0.0.0.0``) is advertised as loopback.
        """
        host = self.local_address[0]
        return f"udpout:{LOOPBACK if host == '0.0.0.0' else host}:{self.local_address[1]}"

    def close(self) -> None:
        """Close the socket."""
        self._transport.close()

    def run(self, *, should_stop: Callable[[], bool] = lambda: False) -> SimSummary:
        """Run until the duration, ``should_stop()`` or an error; return the summary.

        ``should_stop`` is checked at least every 0.1 s of wall time.
        """
        cfg, prog, clock = self.config, self.program, self._clock
        truth_csv = TruthCsvWriter(cfg.truth_csv) if cfg.truth_csv is not None else None
        recv, send, deadline_s = self._transport.recv, self._transport.send, prog.deadline_s
        on_datagram, on_idle, after_send = prog.on_datagram, prog.on_idle, prog.after_send
        pacer = None
        if cfg.sitl.mode == "realtime":
            pacer = RealtimePacer(self.spin_window, recv, clock)
            self.timer_slack_ns = set_timer_slack(1000)  # sleeps end when asked
        t_first: float | None = None
        cpu0 = math.nan
        ok = False
        try:
            stop = prog.core.stop_reason  # None while the run goes on
            while stop is None:
                if should_stop():
                    prog.stop("stopped on request")
                    break
                now = clock()
                due = deadline_s(now)
                if pacer is None:
                    got = recv(min(due - now, _IDLE_WAIT_S))
                    now = clock()
                    out = on_idle(now) if got is None else on_datagram(got[0], got[1], now)
                else:
                    out = self._realtime_turn(pacer, now, due)
                stop = out.stop  # the run ended (after the sends of its last output)
                if out.datagrams:
                    peer = prog.latch.peer
                    t_send = clock()  # before sending: the answer may come before sendto returns
                    for data, addr in out.datagrams:
                        send(data, peer if addr is None else addr)
                    out = after_send(t_send)
                    if truth_csv is not None:
                        for row in out.records:
                            truth_csv.write_row(row)
                if t_first is None and prog.connected_s is not None:
                    t_first, cpu0 = prog.connected_s, time.process_time()
            if prog.connect_timed_out:
                raise LinkTimeout(
                    f"no autopilot spoke to {self.endpoint[7:]} within "
                    f"{cfg.connect_timeout_s:g} s; start it with the sim endpoint "
                    f"{self.endpoint}")
            ok = True
        finally:
            if truth_csv is not None:
                truth_csv.close(keep=ok)
        return self._summary(math.nan if t_first is None else clock() - t_first,
                             math.nan if t_first is None else time.process_time() - cpu0,
                             realtime=pacer is not None)

    def _realtime_turn(self, pacer: RealtimePacer, now: float, due: float) -> Output:
        """One turn of the real-time loop: wait (sleep, then spin) until a datagram or the
        step lead before ``due``; a step then is computed at once for its due time and
        its frames held until ``due`` (:class:`sim.pacing.StepLead`)."""
        prog, clock, lead = self.program, self._clock, self.step_lead
        steps = prog.steps
        early = due - lead.lead_s
        got, now = pacer.wait(now, early, _IDLE_WAIT_S)
        if got is not None:
            out = prog.on_datagram(got[0], got[1], now)
        elif now < early:
            out = prog.on_idle(now)
        else:  # within the lead: compute the step now, send it when due
            out = prog.on_idle(now if now > due else due + _DUE_EPS_S)
            done = clock()
            if prog.steps != steps:
                lead.observe(done - now)
            while done < due:  # hold the frames to the due time (< 2 ms)
                done = clock()
            now = done
        if prog.steps != steps:
            pacer.stepped(now, due)
        return out

    def _summary(self, wall_s: float, cpu_s: float, *, realtime: bool) -> SimSummary:
        """The program's summary plus the shell's spin windows and placement."""
        summary = self.program.summary(
            wall_time_s=0.0 if wall_s != wall_s else wall_s, cpu_s=cpu_s,
            spin_window_us=self.spin_window.window_s * 1e6 if realtime else math.nan,
            spin_preemptions=self.spin_window.preemptions)
        spin = getattr(self._transport, "adaptive_spin", None)
        return dataclasses.replace(summary, receive_spin=None if spin is None else spin.report(),
                                   cpus=allowed_cpus(),
                                   step_lead_us=(self.step_lead.lead_s * 1e6 if realtime
                                                 else math.nan))
