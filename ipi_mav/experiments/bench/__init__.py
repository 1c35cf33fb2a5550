"""``ipi-mav bench``: how fast the loops run on this machine, in one run (issue 8).

Everything is measured in one process run, so that ratios compare figures taken
under the same machine load (this machine is shared: quote medians and ratios
from one run, never a lone absolute time). Each figure is a **median over
repeated trials** with its spread (p10/p90 over the trials; latency
distributions give per-sample p50/p99 too).

What is measured
----------------
``raw_rtt_us``
    The floor: UDP ping-pong between this process and an echo child process on
    loopback, exchanged exactly as the lockstep loop does (one
    :class:`~ipi_mav.mavlink.transport.UdpTransport` each side; ``send`` then a waiting
    ``recv(timeout)`` that sleeps in ``select(2)``, no busy-poll, the default of
    both ``ipi-mav sim`` and ``ipi-mav autopilot``; real HIL_SENSOR /
    HIL_ACTUATOR_CONTROLS frames as payloads).
``lockstep_rtf``, ``lockstep_cycle_us``, ``lockstep_cycle_over_raw``
    ``ipi-mav sim`` + ``ipi-mav autopilot`` as two processes over real UDP
    (:class:`ipi_mav.experiments.runner.SitlProcesses`, i.e. exactly what ``ipi-mav run``
    starts: NPS AUV II, lockstep, 100 Hz exchange, truth at 25 Hz, tlog, CSV and
    truth CSV written). RTF = sim seconds per wall second between the first and
    last sensor message the autopilot received; cycle = wall time per exchange
    (1 / (100 Hz × RTF)); the ratio divides each trial's cycle by the raw round
    trip of the raw trial run just before it (trials are interleaved).
``inprocess_rtf`` (codec bytes), ``inprocess_direct_rtf`` (message objects)
    The same cores (:class:`sim.core.SimCore` + :class:`sim.sitl_core.SitlCore`
    and :class:`ipi_mav.autopilot.core.AutopilotCore`) wired in one process without
    sockets: ``inprocess_rtf`` passes every message through MAVLink bytes
    (:class:`~ipi_mav.mavlink.codec.MavCodec` encode and feed, as over UDP);
    ``inprocess_direct_rtf`` hands the message objects over directly.
``model_step_us``, ``model_step_reference_us``
    One RK4 step of 10 ms: :meth:`sim.vehicles.npsauv.dynamics_fast.FastNpsAuv.rk4_step` (the
    model the sim runs) and :func:`sim.integrate.rk4_step` on the numpy
    reference :func:`sim.vehicles.npsauv.dynamics.rhs`.
``codec_us``
    :class:`~ipi_mav.mavlink.codec.MavCodec` ``encode`` and ``feed`` per message, for
    HIL_SENSOR and HIL_ACTUATOR_CONTROLS.
``autopilot_latency_us``
    The autopilot process's own measurement in the lockstep trials (sensor
    datagram received to actuator datagram sent, p50/p99);
    ``autopilot_latency_inprocess_us`` is the same path (feed, core, encode)
    timed in-process.
``realtime_period_error_us``, ``realtime_lateness_us``
    ``ipi-mav sim --realtime`` at 100 Hz, this process as its autopilot
    (an :class:`~ipi_mav.autopilot.core.AutopilotCore` answering every sensor
    message), sleeping until 2 ms before each expected HIL_SENSOR and then
    busy-polling so that its own wake-up latency stays out: period error =
    |arrival interval − sim-time interval|; lateness = arrival − the sim-time
    schedule anchored at the earliest arrival. Both include one loopback hop.
``link_delay_error_us``
    ``ipi-mav link`` at D = 1, 10, 100 ms: helper E's measurement
    (:mod:`ipi_mav.link.accuracy`, ``measure_relay``: error = arrival − send − D,
    two loopback hops included).
``sweep_per_min``
    :func:`ipi_mav.experiments.sweep.run_sweep` of short lockstep IPDT points (one
    ``ipi-mav run`` each: two processes, tlog and CSV, no PNG, as a sweep runs them; 300 s
    of sim time each, under a quarter of a sweep's default IPDT point) with 1 and with 2
    workers: experiments per wall minute.
``rss_mb``
    Peak resident memory (``VmHWM`` of ``/proc/PID/status``, sampled while each
    child runs and just before it ends; ``ru_maxrss`` for this process and for
    every waited-for descendant together).

Modules
-------
:mod:`~ipi_mav.experiments.bench.run` (:func:`run_bench`: the parts in order),
:mod:`~ipi_mav.experiments.bench.config`, :mod:`~ipi_mav.experiments.bench.raw` (the
echo child, ``python -m ipi_mav.experiments.bench --echo-child READY``),
:mod:`~ipi_mav.experiments.bench.lockstep`, :mod:`~ipi_mav.experiments.bench.inprocess`,
:mod:`~ipi_mav.experiments.bench.micro`, :mod:`~ipi_mav.experiments.bench.realtime`,
:mod:`~ipi_mav.experiments.bench.relay` (link emulator, sweep throughput),
:mod:`~ipi_mav.experiments.bench.report` (targets, table, Markdown, JSON),
:mod:`~ipi_mav.experiments.bench.common` (statistics, process probes).
"""

from ipi_mav.experiments.bench.config import REQUIRED_KEYS, BenchConfig
from ipi_mav.experiments.bench.report import format_markdown, format_table, to_json
from ipi_mav.experiments.bench.run import run_bench

__all__ = [
    "REQUIRED_KEYS",
    "BenchConfig",
    "format_markdown",
    "format_table",
    "run_bench",
    "to_json",
]
