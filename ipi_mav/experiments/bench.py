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
"""

from __future__ import annotations

import contextlib
import itertools
import json
import math
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ipi_mav.errors import ConfigError, LinkTimeout, SimulationError

if TYPE_CHECKING:
    from sim.vehicles.npsauv.model_backend import ModelBackend

__all__ = [
    "REQUIRED_KEYS",
    "BenchConfig",
    "format_markdown",
    "format_table",
    "run_bench",
    "to_json",
]

#: Keys ``ipi-mav bench --json`` always reports (each with a ``median``).
REQUIRED_KEYS: tuple[str, ...] = (
    "raw_rtt_us", "lockstep_cycle_us", "lockstep_rtf", "lockstep_cycle_over_raw",
    "inprocess_rtf", "inprocess_direct_rtf", "inprocess_cpu_rtf", "inprocess_direct_cpu_rtf",
    "model_step_us", "model_step_reference_us",
)

_RATE_HZ = 100.0
_PERIOD_S = 1.0 / _RATE_HZ


@dataclass(frozen=True)
class BenchConfig:
    """How much to measure.

    Parameters
    ----------
    quick
        The short variant (for the test): fewer trials, shorter runs (< 40 s).
    trials
        Repeated trials of the raw/lockstep/in-process/micro figures (>= 2).
    lockstep_sim_s
        Sim time flown per lockstep trial [s] (> 0).
    raw_round_trips
        Round trips per raw trial (>= 100).
    realtime_s
        Wall (= sim) time of the real-time pacing run [s] (> 0).
    link_count
        Datagrams per link-emulator delay (>= 10).
    sweep_points
        Experiments per sweep measurement (>= 2, even numbers suit 2 workers).
    sweep_sim_s
        Sim time of each sweep experiment [s] (> 0).
    inprocess_sim_s
        Sim time flown per in-process trial [s] (> 0).
    """

    quick: bool = False
    trials: int = 5
    lockstep_sim_s: float = 40.0
    raw_round_trips: int = 2000
    realtime_s: float = 5.0
    link_count: int = 250
    sweep_points: int = 4
    sweep_sim_s: float = 200.0
    inprocess_sim_s: float = 20.0

    def __post_init__(self) -> None:
        if not 2 <= self.trials <= 50:
            raise ConfigError(f"trials={self.trials} is out of range: use 2..50")
        for name in ("lockstep_sim_s", "realtime_s", "sweep_sim_s", "inprocess_sim_s"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and 0.0 < v <= 3600.0):
                raise ConfigError(f"{name}={v!r} is out of range: use (0, 3600] s")
        if not 100 <= self.raw_round_trips <= 10**6:
            raise ConfigError(f"raw_round_trips={self.raw_round_trips} is out of range: "
                              "use 100..1000000")
        if not 10 <= self.link_count <= 10**5:
            raise ConfigError(f"link_count={self.link_count} is out of range: use 10..100000")
        if not 2 <= self.sweep_points <= 100:
            raise ConfigError(f"sweep_points={self.sweep_points} is out of range: use 2..100")

    @classmethod
    def quick_config(cls) -> BenchConfig:
        """The ``--quick`` settings (about half a minute on this machine)."""
        return cls(quick=True, trials=2, lockstep_sim_s=5.0, raw_round_trips=500,
                   realtime_s=1.0, link_count=30, sweep_points=2, sweep_sim_s=5.0,
                   inprocess_sim_s=3.0)


# ----------------------------------------------------------------------------- statistics


def _pct(values: Sequence[float], q: float) -> float:
    """Percentile ``q`` in [0, 100] by linear interpolation (NaN when empty)."""
    xs = sorted(float(v) for v in values if math.isfinite(v))
    if not xs:
        return math.nan
    pos = (len(xs) - 1) * q / 100.0
    lo = math.floor(pos)
    hi = min(lo + 1, len(xs) - 1)
    return xs[lo] + (xs[hi] - xs[lo]) * (pos - lo)


def _spread(values: Sequence[float]) -> dict[str, Any]:
    """Median and p10/p90 of per-trial values, plus the values themselves."""
    return {"median": _pct(values, 50.0), "p10": _pct(values, 10.0),
            "p90": _pct(values, 90.0), "trials": [float(v) for v in values]}


def _dist(samples: Sequence[float]) -> dict[str, Any]:
    """p50/p99/max of a sample distribution (e.g. latencies)."""
    return {"p50": _pct(samples, 50.0), "p99": _pct(samples, 99.0),
            "max": max(samples) if samples else math.nan, "n": len(samples)}


# ----------------------------------------------------------------------------- helpers


def _vm_hwm_mb(pid: int) -> float | None:
    """Peak resident set (VmHWM) of ``pid`` in MB, or None if unreadable."""
    try:
        with open(f"/proc/{pid}/status", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024.0
    except (OSError, ValueError, IndexError):
        return None
    return None


def _cpu_s(pid: int) -> float:
    """User + system CPU time of ``pid`` so far [s] (``/proc/PID/stat``; 0 if gone)."""
    try:
        with open(f"/proc/{pid}/stat", encoding="ascii") as fh:
            fields = fh.read().rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        return 0.0
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _children_cpu_s() -> float:
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ru.ru_utime + ru.ru_stime


class _RssTracker:
    """Largest VmHWM seen per role (sim, autopilot, ...), in MB."""

    def __init__(self) -> None:
        self.peak: dict[str, float] = {}

    def sample(self, role: str, pid: int) -> None:
        mb = _vm_hwm_mb(pid)
        if mb is not None and mb > self.peak.get(role, 0.0):
            self.peak[role] = mb


def _frames() -> tuple[bytes, bytes]:
    """A real HIL_SENSOR frame (sim -> autopilot) and HIL_ACTUATOR_CONTROLS (back)."""
    from ipi_mav.mavlink import hil
    from ipi_mav.mavlink.codec import MavCodec
    from sim.core import SimConfig, SimCore

    # the Python model: the frame does not depend on it, and the echo child must not load
    # numba (~110 MB) just to build one frame
    plant = SimCore(SimConfig(model_backend="python"))
    sim_codec = MavCodec(system_id=hil.SIM_SYSTEM_ID, component_id=hil.SIM_COMPONENT_ID)
    ap_codec = MavCodec(system_id=1, component_id=1)
    sensor = sim_codec.encode(hil.sensor_to_msg(plant.sensors(), time_usec=plant.time_usec))
    act = ap_codec.encode(ap_codec.mav.hil_actuator_controls_encode(
        plant.time_usec, [0.1, -0.2, 0.0, 0.0, 0.5] + [0.0] * 11, 0, 1))
    return sensor, act


_STOP = b"ipi-mav-bench-stop"


def _echo_main(ready_path: str) -> int:
    """The raw-floor echo child: answer each datagram with an actuator frame.

    Waits as the autopilot shell does (``recv(0.05)``: ``select`` then
    ``recvfrom``) and answers with ``send``. Ends on the stop datagram, after
    60 s without any datagram, or after 600 s in all.
    """
    from ipi_mav.fileio import atomic_write_text
    from ipi_mav.mavlink.transport import UdpTransport

    _, reply = _frames()
    tr = UdpTransport(port=0)
    atomic_write_text(Path(ready_path), json.dumps({"port": tr.port, "pid": os.getpid()}) + "\n")
    clock = time.monotonic
    start = last = clock()
    recv, send = tr.recv, tr.send
    try:
        while True:
            got = recv(0.05)
            now = clock()
            if got is None:
                if now - last > 60.0 or now - start > 600.0:
                    return 1
                continue
            last = now
            if got[0] == _STOP:
                return 0
            send(reply, got[1])
            if now - start > 600.0:
                return 1
    finally:
        tr.close()


def _wait_file(path: Path, proc: subprocess.Popen[bytes], timeout_s: float) -> dict[str, Any]:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        with contextlib.suppress(FileNotFoundError, json.JSONDecodeError):
            data = json.loads(path.read_text(encoding="utf-8"))
            if isinstance(data, dict):
                return data
        if proc.poll() is not None:
            raise SimulationError(f"bench child {proc.args!r} exited early "
                                  f"(code {proc.returncode})")
        time.sleep(0.02)
    raise LinkTimeout(f"bench child {proc.args!r} was not ready within {timeout_s:g} s")


def _stop_child(proc: subprocess.Popen[bytes], grace_s: float = 5.0) -> None:
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=grace_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=grace_s)


class _Echo:
    """The echo child process and this side's transport."""

    def __init__(self, work: Path, rss: _RssTracker) -> None:
        from ipi_mav.mavlink.transport import UdpTransport

        ready = work / "echo.ready"
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "ipi_mav.experiments.bench", "--echo-child", str(ready)],
            stdin=subprocess.DEVNULL)
        self.rss = rss
        try:
            info = _wait_file(ready, self.proc, 30.0)
            self.tr = UdpTransport(port=0, peer=("127.0.0.1", int(info["port"])))
        except BaseException:
            _stop_child(self.proc)
            raise
        self.sensor, _ = _frames()

    def trial(self, n: int) -> list[float]:
        """``n`` round trips after 100 of warm-up; returns each RTT [s]."""
        tr, clock, data = self.tr, time.perf_counter, self.sensor
        send, recv = tr.send, tr.recv
        out: list[float] = []
        for i in range(n + 100):
            t0 = clock()
            send(data)
            got = recv(1.0)
            t1 = clock()
            if got is None:
                raise LinkTimeout("the raw-floor echo child did not answer within 1 s")
            if i >= 100:
                out.append(t1 - t0)
        self.rss.sample("echo", self.proc.pid)
        return out

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self.tr.send(_STOP)
        try:
            self.proc.wait(timeout=5.0)
        except subprocess.TimeoutExpired:
            _stop_child(self.proc)
        self.tr.close()


# ----------------------------------------------------------------------------- lockstep


def _lockstep_trial(work: Path, sim_s: float, seed: int, rss: _RssTracker, *,
                    pin_cpu: int | None = None,
                    model_backend: ModelBackend | None = None) -> dict[str, Any]:
    """One ``ipi-mav run``-style lockstep flight; ``pin_cpu``: both processes on that CPU;
    ``model_backend``: the sim's model step (None: the sim's default; its RSS is then
    tracked as ``sim``, otherwise as ``sim_<backend>``)."""
    from ipi_mav.autopilot.schedule import parse_depth_steps
    from ipi_mav.experiments.runner import RunSpec, SitlProcesses

    spec = RunSpec(schedule=parse_depth_steps("0:20,5:30"), duration_s=sim_s,
                   vehicle="npsauv", lockstep=True, seed=seed, sim_rate_hz=_RATE_HZ,
                   model_backend=model_backend)
    sim_role = "sim" if model_backend is None else f"sim_{model_backend}"
    procs = SitlProcesses(spec, work, duration_s=sim_s)
    cpu_before = _children_cpu_s()
    procs.start()
    try:
        assert procs.sim is not None and procs.autopilot is not None
        sim_pid, ap_pid = procs.sim.pid, procs.autopilot.pid
        if pin_cpu is not None:
            for pid in (sim_pid, ap_pid):
                with contextlib.suppress(OSError):  # exited already: nothing to pin
                    os.sched_setaffinity(pid, {pin_cpu})
        cpu_startup = _cpu_s(sim_pid) + _cpu_s(ap_pid)  # imports etc., before the flight
        deadline = time.monotonic() + 60.0 + sim_s
        while procs.autopilot.poll() is None:
            rss.sample(sim_role, sim_pid)
            rss.sample("autopilot", ap_pid)
            if time.monotonic() > deadline:
                raise LinkTimeout(f"lockstep trial did not finish {sim_s:g} s of sim time "
                                  "within its wall budget")
            if procs.sim.poll() not in (None, 0):
                raise SimulationError(f"lockstep trial failed: {procs.sim.failure()}")
            time.sleep(0.05)
        if procs.autopilot.proc.returncode != 0:
            raise SimulationError(f"lockstep trial failed: {procs.autopilot.failure()}")
        with contextlib.suppress(subprocess.TimeoutExpired):
            procs.sim.proc.wait(timeout=10.0)
    finally:
        procs.stop()
    cpu_flight = _children_cpu_s() - cpu_before - cpu_startup
    ap = json.loads((work / "autopilot.json").read_text(encoding="utf-8"))
    sim = json.loads((work / "sim.json").read_text(encoding="utf-8"))
    rtf = float(ap["realtime_factor"])
    steps = int(sim.get("steps", 0))
    proc_us = ap.get("processing_us") or {}
    return {
        "rtf": rtf,
        "cycle_us": 1e6 / (_RATE_HZ * rtf),
        "interval_median_us": float(ap["sensor_interval_us"]["median"]),
        "sim_rtt_median_us": float(sim["rtt_median_us"]),
        "ap_processing_p50_us": float(proc_us.get("median", math.nan)),
        "ap_processing_p99_us": float(proc_us.get("p99", math.nan)),
        "timeouts": float(sim.get("timeouts", 0)),
        # CPU of both processes per cycle (start-up excluded; ends of the run included)
        "cpu_per_cycle_us": cpu_flight / steps * 1e6 if steps > 0 else math.nan,
        # the same from each shell's own process_time from its first exchange to its end
        "cpu_in_flight_per_cycle_us": (
            (float(sim.get("cpu_s") or math.nan) + float(ap.get("cpu_s") or math.nan))
            / steps * 1e6 if steps > 0 else math.nan),
        "sim_cpu_per_cycle_us": (float(sim.get("cpu_s") or math.nan) / steps * 1e6
                                 if steps > 0 else math.nan),
        "ap_cpu_per_cycle_us": (float(ap.get("cpu_s") or math.nan) / steps * 1e6
                                if steps > 0 else math.nan),
        "model_backend": sim.get("model_backend", ""),
    }


# ----------------------------------------------------------------------------- in-process


def _inprocess_trial(sim_s: float, *, codec: bool, seed: int,
                     model_backend: ModelBackend = "auto") -> tuple[float, list[float], float]:
    """Fly ``sim_s`` in one process with the vehicle model ``model_backend``.

    Returns (RTF in sim s per wall s, autopilot latencies [s] (codec path only),
    sim s per CPU second of this process: what a free core would give).
    """
    from ipi_mav.autopilot.core import AutopilotConfig, AutopilotCore
    from ipi_mav.autopilot.schedule import parse_depth_steps
    from ipi_mav.mavlink import hil
    from ipi_mav.mavlink.codec import MavCodec
    from sim.core import SimConfig, SimCore
    from sim.sitl_core import SitlConfig, SitlCore

    plant = SimCore(SimConfig(seed=seed, model_backend=model_backend))
    sitl = SitlCore(plant, SitlConfig(duration_s=sim_s, rate_hz=_RATE_HZ))
    ap = AutopilotCore(AutopilotConfig(), schedule=parse_depth_steps("0:20,5:30"))
    sim_codec = MavCodec(system_id=hil.SIM_SYSTEM_ID, component_id=hil.SIM_COMPONENT_ID)
    ap_codec = MavCodec(system_id=1, component_id=1)
    clock = time.perf_counter
    lat: list[float] = []
    cpu0 = time.process_time()
    t0 = clock()
    if codec:
        s_enc, s_feed, a_enc, a_feed = (sim_codec.encode, sim_codec.feed, ap_codec.encode,
                                        ap_codec.feed)
        to_sim = [a_enc(m) for m in ap.hello()]
        while not sitl.finished:
            to_ap: list[bytes] = []
            for data in to_sim:
                for msg in s_feed(data):
                    to_ap += [s_enc(m) for m in sitl.handle(msg, now_s=0.0)]
            to_sim = []
            for data in to_ap:
                ta = clock()
                for msg in a_feed(data):
                    to_sim += [a_enc(m) for m in ap.handle(msg)]
                lat.append(clock() - ta)
                ap.drain_records()
            if not to_sim and not sitl.finished:
                raise SimulationError("in-process loop stalled (no message to the sim)")
    else:
        pending: list[Any] = list(ap.hello())
        while not sitl.finished:
            replies: list[Any] = []
            for msg in pending:
                for m in sitl.handle(msg, now_s=0.0):
                    replies += ap.handle(m)
            ap.drain_records()
            pending = replies
            if not pending and not sitl.finished:
                raise SimulationError("in-process loop stalled (no message to the sim)")
    wall = clock() - t0
    cpu = time.process_time() - cpu0
    sim_done_s = plant.time_usec / 1e6
    return sim_done_s / wall, lat, sim_done_s / cpu if cpu > 0.0 else math.nan


# ----------------------------------------------------------------------------- micro


def _per_call_us(fn: Callable[[], object], n: int) -> float:
    clock = time.perf_counter
    t0 = clock()
    for _ in range(n):
        fn()
    return (clock() - t0) / n * 1e6


def _micro(trials: int, quick: bool) -> dict[str, Any]:
    """Model step and codec costs, per-trial medians."""
    import numpy as np

    from ipi_mav.mavlink import hil
    from ipi_mav.mavlink.codec import MavCodec
    from sim.actuators import ActuatorCommand
    from sim.core import SimCore
    from sim.environment import Environment
    from sim.integrate import rk4_step
    from sim.vehicles.npsauv.dynamics import rhs
    from sim.vehicles.npsauv.dynamics_fast import FastNpsAuv
    from sim.vehicles.npsauv.model_backend import make_model, numba_available

    # A state in a manoeuvre (5 s into a dive with 8.6 deg of stern plane), not the level
    # trim: there the cross-flow strips are all skipped and a step is ~30 % cheaper.
    plant = SimCore()
    params = plant.params
    assert params is not None
    plant.set_command(ActuatorCommand(stern_rad=0.15, prop_rpm=plant.command.prop_rpm))
    for _ in range(500):
        plant.advance(0.01)
    x = [float(v) for v in plant.state_vector()]
    cmd = plant.command
    u = [cmd.rudder_rad, cmd.stern_rad, cmd.bow_port_rad, cmd.bow_stbd_rad, cmd.prop_rpm]
    fast = FastNpsAuv(params)
    jit = make_model(params, "numba") if numba_available() else None
    env = Environment()
    xa = np.asarray(x, dtype=np.float64)
    ua = np.asarray(u, dtype=np.float64)
    n_fast, n_ref, n_codec = (500, 50, 1000) if quick else (2000, 200, 3000)

    sim_codec = MavCodec(system_id=hil.SIM_SYSTEM_ID, component_id=hil.SIM_COMPONENT_ID)
    ap_codec = MavCodec(system_id=1, component_id=1)
    sensor_msg = hil.sensor_to_msg(plant.sensors(), time_usec=plant.time_usec)
    act_msg = ap_codec.mav.hil_actuator_controls_encode(
        0, [0.1, -0.2, 0.0, 0.0, 0.5] + [0.0] * 11, 0, 1)
    sensor_bytes = sim_codec.encode(sensor_msg)
    act_bytes = ap_codec.encode(act_msg)
    rx_ap = MavCodec(system_id=1, component_id=1)
    rx_sim = MavCodec(system_id=hil.SIM_SYSTEM_ID, component_id=hil.SIM_COMPONENT_ID)

    cases: dict[str, tuple[Callable[[], object], int]] = {
        "model_fast": (lambda: fast.rk4_step(0.0, x, u, 0.01), n_fast),
        "model_reference": (lambda: rk4_step(rhs, 0.0, xa, ua, 0.01, params, env), n_ref),
        **({"model_numba": (lambda: jit.rk4_step(0.0, x, u, 0.01), n_fast)}
           if jit is not None else {}),
        "encode_hil_sensor": (lambda: sim_codec.encode(sensor_msg), n_codec),
        "decode_hil_sensor": (lambda: rx_ap.feed(sensor_bytes), n_codec),
        "encode_hil_actuator_controls": (lambda: ap_codec.encode(act_msg), n_codec),
        "decode_hil_actuator_controls": (lambda: rx_sim.feed(act_bytes), n_codec),
    }
    per_trial: dict[str, list[float]] = {k: [] for k in cases}
    for fn, _n in cases.values():
        fn()  # warm caches (kernels, struct formats)
    for _ in range(trials):
        for name, (fn, n) in cases.items():
            per_trial[name].append(_per_call_us(fn, n))
    if len(rx_ap.feed(sensor_bytes)) != 1 or len(rx_sim.feed(act_bytes)) != 1:
        raise SimulationError("codec benchmark: a frame did not decode")
    return {k: _spread(v) for k, v in per_trial.items()}


# ----------------------------------------------------------------------------- real time


def _realtime(work: Path, duration_s: float, rss: _RssTracker,
              sim_args: Sequence[str] = ()) -> dict[str, Any]:
    """``ipi-mav sim --realtime`` at 100 Hz, answered by an in-process AutopilotCore."""
    from ipi_mav.autopilot.core import AutopilotConfig, AutopilotCore
    from ipi_mav.mavlink.codec import MavCodec
    from ipi_mav.mavlink.transport import UdpTransport

    tag = "-".join(a.strip("-") for a in sim_args) or "default"
    ready = work / f"rt-sim-{tag}.ready"
    ready.unlink(missing_ok=True)
    argv = [sys.executable, "-m", "ipi_mav", "sim", "--port", "0", "--ready-file", str(ready),
            "--realtime", "--speedup", "1", "--rate-hz", repr(_RATE_HZ),
            "--duration-s", repr(duration_s), "--connect-timeout-s", "30", *sim_args]
    with open(work / f"rt-sim-{tag}.err", "wb") as err:
        proc = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                stderr=err)
    arrivals: list[tuple[int, float]] = []
    try:
        info = _wait_file(ready, proc, 30.0)
        core = AutopilotCore(AutopilotConfig(lockstep=False))
        codec = MavCodec(system_id=1, component_id=1)
        clock = time.perf_counter
        with UdpTransport(port=0, peer=("127.0.0.1", int(info["port"]))) as tr:
            for m in core.hello():
                tr.send(codec.encode(m))
            start = last_hello = clock()
            end = start + duration_s + 30.0
            t0_wall: float | None = None
            t0_us = 0
            next_us = 0
            window = 0.002
            while proc.poll() is None and clock() < end:
                now = clock()
                if t0_wall is None:
                    got = tr.recv(0.05)
                    if got is None and now - last_hello > 0.2:
                        for m in core.hello():
                            tr.send(codec.encode(m))
                        last_hello = now
                else:
                    # anchored on the earliest arrival so far (sim time -> wall), so that
                    # one late wake-up cannot shift the busy-poll windows after it
                    expect = t0_wall + (next_us - t0_us) / 1e6
                    got = tr.recv(expect - now - window) if expect - now > window else tr.recv(0.0)
                if got is None:
                    continue
                t_arr = clock()
                for msg in codec.feed(got[0]):
                    if msg.get_type() == "HIL_SENSOR":
                        t_us = int(msg.time_usec)
                        if t0_wall is None or t_arr - t_us / 1e6 < t0_wall - t0_us / 1e6:
                            t0_wall, t0_us = t_arr, t_us
                        arrivals.append((t_us, t_arr))
                        next_us = t_us + round(_PERIOD_S * 1e6)
                    for reply in core.handle(msg):
                        tr.send(codec.encode(reply))
                core.drain_records()
                if len(arrivals) % 50 == 1:
                    rss.sample("realtime_sim", proc.pid)
        rss.sample("realtime_sim", proc.pid)
    finally:
        _stop_child(proc)
    if len(arrivals) < 20:
        raise SimulationError(f"real-time run: only {len(arrivals)} sensor messages arrived")
    arrivals = arrivals[5:]  # the sim's start-up phase
    period_err = [abs((b[1] - a[1]) - (b[0] - a[0]) / 1e6) * 1e6
                  for a, b in itertools.pairwise(arrivals)]
    offsets = [t_arr - t_us / 1e6 for t_us, t_arr in arrivals]
    base = min(offsets)
    lateness = [(o - base) * 1e6 for o in offsets]
    return {"period_error_us": _dist(period_err), "lateness_us": _dist(lateness)}


# ----------------------------------------------------------------------------- link, sweep


def _link(work: Path, count: int) -> dict[str, Any]:
    from ipi_mav.link import accuracy as acc

    out: dict[str, Any] = {}
    for d_ms in (1.0, 10.0, 100.0):
        row = acc.measure_relay(d_ms * 1e-3, count=count, interval_s=0.004, spin_us=1000.0,
                                workdir=work)
        out[f"{d_ms:g}ms"] = {"p50": float(row["p50_us"]), "p99": float(row["p99_us"]),
                              "max": float(row["max_us"]), "n": int(row["n"]),
                              "lost": int(row["lost"]),
                              # arrival = the kernel's receive timestamp at the measuring end
                              "receiver": str(row.get("receiver", "")),
                              "hold_p99_us": row.get("hold_p99_us")}
    return out


def _sweep(work: Path, points: int, sim_s: float, *, programs: bool = False) -> dict[str, Any]:
    """Experiments per minute with 1 and 2 workers: the default executor (lockstep points
    in-process), or with ``programs`` every point as sim + autopilot processes."""
    from ipi_mav.experiments.sweep import SweepPoint, run_point_sitl, run_sweep

    out: dict[str, Any] = {"executor": "programs" if programs else "default (in-process)"}
    tag = "-programs" if programs else ""
    for workers in (1, 2):
        grid = [SweepPoint(vehicle="ipdt", duration_s=sim_s, step_time_s=min(5.0, sim_s / 4),
                           seed=100 * workers + i) for i in range(points)]
        t0 = time.perf_counter()
        result = run_sweep(grid, work / f"sweep{tag}-w{workers}", workers=workers,
                           executor=run_point_sitl if programs else None)
        wall = time.perf_counter() - t0
        failed = result.failed()
        if failed:
            raise SimulationError(f"sweep benchmark: {len(failed)} point(s) failed: "
                                  f"{failed[0].get('error')}")
        out[f"workers_{workers}"] = points / wall * 60.0
    out["speedup_2_over_1"] = out["workers_2"] / out["workers_1"]
    out["points"] = points
    out["sim_s_per_point"] = sim_s
    return out


# ----------------------------------------------------------------------------- machine


def _machine() -> dict[str, Any]:
    cpu = "unknown"
    with contextlib.suppress(OSError), open("/proc/cpuinfo", encoding="utf-8",
                                            errors="replace") as fh:
        for line in fh:
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    try:
        from importlib.metadata import version
        pymav = version("pymavlink")
    except Exception:  # metadata missing: not fatal for a benchmark
        pymav = "unknown"
    return {"nproc": os.cpu_count(), "usable_cpus": len(os.sched_getaffinity(0)),
            "cpu_model": cpu, "python": platform.python_version(),
            "implementation": platform.python_implementation(), "pymavlink": pymav,
            "date_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}


# ----------------------------------------------------------------------------- the run


def run_bench(config: BenchConfig | None = None, *,
              progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Measure everything (see the module docstring); return a JSON-ready dict.

    Parameters
    ----------
    config
        What to measure; default :class:`BenchConfig()` (the full run, < 2 min).
    progress
        Called with a short note as each part starts (e.g. ``print`` to stderr).

    Raises
    ------
    LinkTimeout, SimulationError
        A child process did not start, answer or finish.
    """
    cfg = config if config is not None else BenchConfig()
    t_start = time.perf_counter()
    parts: dict[str, float] = {}
    last: list[Any] = [t_start, ""]

    def note(text: str) -> None:
        now = time.perf_counter()
        if last[1]:
            parts[str(last[1])] = now - float(last[0])
        last[0], last[1] = now, text
        if progress is not None and text:
            progress(text)

    res: dict[str, Any] = {"config": {k: getattr(cfg, k) for k in cfg.__dataclass_fields__},
                           "machine": _machine(), "load_avg_start": list(os.getloadavg())}
    rss = _RssTracker()
    with tempfile.TemporaryDirectory(prefix="ipi-mav-bench-") as tmp:
        work = Path(tmp)
        # raw floor and lockstep, interleaved trial by trial
        note("raw floor + lockstep loop")
        echo = _Echo(work, rss)
        raw_medians: list[float] = []
        raw_all: list[float] = []
        ls: list[dict[str, Any]] = []
        pinned: list[dict[str, Any]] = []
        jit: list[dict[str, Any]] = []
        from sim.vehicles.npsauv.model_backend import numba_available

        with_numba = numba_available()
        cpus = sorted(os.sched_getaffinity(0))
        pin_cpu = cpus[-1] if len(cpus) > 1 else None
        try:
            echo.trial(200)  # warm-up
            for i in range(cfg.trials):
                rtts = echo.trial(cfg.raw_round_trips)
                raw_all += rtts
                raw_medians.append(_pct(rtts, 50.0) * 1e6)
                ls.append(_lockstep_trial(work / f"lockstep-{i}", cfg.lockstep_sim_s, i, rss))
                if pin_cpu is not None:
                    pinned.append(_lockstep_trial(work / f"lockstep-pinned-{i}",
                                                  cfg.lockstep_sim_s, i, rss, pin_cpu=pin_cpu))
                if with_numba:
                    jit.append(_lockstep_trial(work / f"lockstep-numba-{i}", cfg.lockstep_sim_s,
                                               i, rss, model_backend="numba"))
            rtts = echo.trial(cfg.raw_round_trips)  # after the last lockstep trial, too
            raw_all += rtts
            raw_after = _pct(rtts, 50.0) * 1e6
        finally:
            echo.close()
        res["raw_rtt_us"] = _spread(raw_medians)
        res["raw_rtt_us"]["after_last_lockstep"] = raw_after
        res["raw_rtt_us"]["samples"] = {k: v * 1e6 if k != "n" else v
                                        for k, v in _dist(raw_all).items()}
        res["lockstep_rtf"] = _spread([t["rtf"] for t in ls])
        res["lockstep_cycle_us"] = _spread([t["cycle_us"] for t in ls])
        res["lockstep_cycle_median_interval_us"] = _spread([t["interval_median_us"] for t in ls])
        res["lockstep_cycle_over_raw"] = _spread(
            [t["cycle_us"] / r for t, r in zip(ls, raw_medians, strict=True)])
        if pinned:
            res["lockstep_pinned_rtf"] = _spread([t["rtf"] for t in pinned])
            res["lockstep_pinned_rtf"]["cpu"] = pin_cpu
            res["lockstep_pinned_rtf"]["note"] = (
                "as lockstep_rtf with sim and autopilot pinned to one CPU "
                "(os.sched_setaffinity after start-up): warm caches, no migrations")
            res["lockstep_pinned_cycle_over_raw"] = _spread(
                [1e4 / t["rtf"] / r for t, r in zip(pinned, raw_medians, strict=True)])
            res["lockstep_pinned_cpu_per_cycle_us"] = _spread(
                [t["cpu_per_cycle_us"] for t in pinned])
            res["autopilot_latency_pinned_us"] = {
                "p50": _pct([t["ap_processing_p50_us"] for t in pinned], 50.0),
                "p99": _pct([t["ap_processing_p99_us"] for t in pinned], 50.0)}
        if jit:
            res["lockstep_numba_rtf"] = _spread([t["rtf"] for t in jit])
            res["lockstep_numba_rtf"]["note"] = (
                "as lockstep_rtf with the sim process on the numba model step "
                "(ipi-mav run --model-backend numba); same bytes, more memory")
            res["lockstep_numba_cycle_over_raw"] = _spread(
                [t["cycle_us"] / r for t, r in zip(jit, raw_medians, strict=True)])
            res["lockstep_numba_sim_cpu_per_cycle_us"] = _spread(
                [t["sim_cpu_per_cycle_us"] for t in jit])
            res["lockstep_numba_ap_cpu_per_cycle_us"] = _spread(
                [t["ap_cpu_per_cycle_us"] for t in jit])
        res["lockstep_sim_cpu_per_cycle_us"] = _spread([t["sim_cpu_per_cycle_us"] for t in ls])
        res["lockstep_ap_cpu_per_cycle_us"] = _spread([t["ap_cpu_per_cycle_us"] for t in ls])
        res["lockstep_cpu_in_flight_per_cycle_us"] = _spread(
            [t["cpu_in_flight_per_cycle_us"] for t in ls])
        res["lockstep_model_backend"] = ls[0]["model_backend"] if ls else ""
        res["lockstep_cpu_per_cycle_us"] = _spread([t["cpu_per_cycle_us"] for t in ls])
        res["lockstep_cpu_per_cycle_us"]["note"] = (
            "user+system CPU of sim and autopilot per exchange, start-up excluded (10 ms "
            "tick resolution on the start-up part); free-core cycle estimate: this plus the "
            "wake-up part of the raw round trip")
        res["lockstep_sim_rtt_us"] = _spread([t["sim_rtt_median_us"] for t in ls])
        res["lockstep_timeouts"] = sum(int(t["timeouts"]) for t in ls)
        res["autopilot_latency_us"] = {
            "p50": _pct([t["ap_processing_p50_us"] for t in ls], 50.0),
            "p99": _pct([t["ap_processing_p99_us"] for t in ls], 50.0),
            "source": "autopilot process, lockstep trials (median over trials)"}

        note("in-process loop")
        in_sim_s = cfg.inprocess_sim_s
        rtf_codec: list[float] = []
        rtf_direct: list[float] = []
        cpu_codec: list[float] = []
        cpu_direct: list[float] = []
        lat_all: list[float] = []
        from sim.vehicles.npsauv.model_backend import numba_available, resolve_model_backend

        backend = resolve_model_backend("auto")
        other: ModelBackend | None = (
            "python" if backend == "numba" else ("numba" if numba_available() else None))
        rtf_other: list[float] = []
        rtf_other_direct: list[float] = []
        for i in range(cfg.trials):
            r, lat, c = _inprocess_trial(in_sim_s, codec=True, seed=i, model_backend=backend)
            rtf_codec.append(r)
            cpu_codec.append(c)
            lat_all += lat
            r, _, c = _inprocess_trial(in_sim_s, codec=False, seed=i, model_backend=backend)
            rtf_direct.append(r)
            cpu_direct.append(c)
            if other is not None:
                rtf_other.append(_inprocess_trial(in_sim_s, codec=True, seed=i,
                                                  model_backend=other)[0])
                rtf_other_direct.append(_inprocess_trial(in_sim_s, codec=False, seed=i,
                                                         model_backend=other)[0])
        res["inprocess_model_backend"] = backend
        if other is not None:
            res[f"inprocess_{other}_rtf"] = _spread(rtf_other)
            res[f"inprocess_{other}_direct_rtf"] = _spread(rtf_other_direct)
        res["inprocess_cpu_rtf"] = _spread(cpu_codec)
        res["inprocess_cpu_rtf"]["path"] = ("as inprocess_rtf, per CPU second of the process "
                                            "(time.process_time): the figure a free core gives")
        res["inprocess_direct_cpu_rtf"] = _spread(cpu_direct)
        res["inprocess_rtf"] = _spread(rtf_codec)
        res["inprocess_rtf"]["path"] = "MAVLink bytes (MavCodec encode + feed), no sockets"
        res["inprocess_direct_rtf"] = _spread(rtf_direct)
        res["inprocess_direct_rtf"]["path"] = "message objects handed over, no codec"
        lat_us = [v * 1e6 for v in lat_all]
        res["autopilot_latency_inprocess_us"] = _dist(lat_us)

        note("model step and codec")
        micro = _micro(cfg.trials, cfg.quick)
        res["model_step_us"] = micro.pop("model_fast")
        res["model_step_reference_us"] = micro.pop("model_reference")
        if "model_numba" in micro:
            res["model_step_numba_us"] = micro.pop("model_numba")
        res["codec_us"] = micro

        note("real-time pacing at 100 Hz")
        rt = _realtime(work, cfg.realtime_s, rss)
        res["realtime_period_error_us"] = rt["period_error_us"]
        res["realtime_lateness_us"] = rt["lateness_us"]
        # the same with the sim's sleep-then-spin window at its maximum (5 ms of each
        # 10 ms period busy): covers wake-ups from idle longer than the default adaptive
        # window (at most 3 ms) allows
        rt5 = _realtime(work, cfg.realtime_s, rss, ("--realtime-spin-us", "5000"))
        res["realtime_period_error_spin5ms_us"] = rt5["period_error_us"]
        res["realtime_lateness_spin5ms_us"] = rt5["lateness_us"]

        note("link emulator delay error")
        res["link_delay_error_us"] = _link(work, cfg.link_count)

        note("sweep throughput")
        res["sweep_per_min"] = _sweep(work, cfg.sweep_points, cfg.sweep_sim_s)
        # the same points as programs (2 of them: the bench's two-minute budget)
        res["sweep_programs_per_min"] = _sweep(work, 2, cfg.sweep_sim_s, programs=True)

    note("")
    res["part_wall_s"] = parts
    rss.peak["bench"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    rss.peak["children_max"] = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024.0
    res["rss_mb"] = rss.peak
    res["load_avg_end"] = list(os.getloadavg())
    res["wall_time_s"] = time.perf_counter() - t_start
    res["targets"] = _targets(res)
    return res


def _targets(res: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """Issue 8's targets against the figures of this run."""
    link99 = max(v["p99"] for v in res["link_delay_error_us"].values())
    rows = {
        "lockstep_rtf >= 100": (res["lockstep_rtf"]["median"], 100.0, True),
        "lockstep cycle <= 3.5 raw RTT": (res["lockstep_cycle_over_raw"]["median"], 3.5, False),
        **({"lockstep_rtf >= 100, both processes pinned to one CPU": (
            res["lockstep_pinned_rtf"]["median"], 100.0, True)}
           if "lockstep_pinned_rtf" in res else {}),
        **({"lockstep_rtf >= 100, sim on the numba model": (
            res["lockstep_numba_rtf"]["median"], 100.0, True),
            "lockstep cycle <= 3.5 raw RTT, sim on the numba model": (
            res["lockstep_numba_cycle_over_raw"]["median"], 3.5, False)}
           if "lockstep_numba_rtf" in res else {}),
        "inprocess_rtf >= 1000": (res["inprocess_rtf"]["median"], 1000.0, True),
        "realtime period error p99 < 500 us": (res["realtime_period_error_us"]["p99"], 500.0,
                                               False),
        "link delay error p99 < 500 us (worst of 1/10/100 ms)": (link99, 500.0, False),
        "2 workers >= 1.8x sweep throughput": (res["sweep_per_min"]["speedup_2_over_1"], 1.8,
                                               True),
        **({"2 workers >= 1.8x, every point as programs": (
            res["sweep_programs_per_min"]["speedup_2_over_1"], 1.8, True)}
           if "sweep_programs_per_min" in res else {}),
        # the programs' processes in their default configuration (sim, autopilot, the
        # real-time sim, the raw-floor echo); the bench process itself (in-process loops,
        # with numba when installed) and the sim on the numba step are reported beside them
        "max RSS per process < 150 MB (sim, autopilot, echo)": (
            max(v for k, v in res["rss_mb"].items()
                if k not in ("children_max", "bench", "sim_numba")), 150.0, False),
        **({"RSS < 150 MB, sim on the numba model": (res["rss_mb"]["sim_numba"], 150.0, False)}
           if "sim_numba" in res["rss_mb"] else {}),
    }
    out: dict[str, dict[str, Any]] = {}
    for name, (value, bound, at_least) in rows.items():
        met = bool(value >= bound) if at_least else bool(value < bound or value <= bound)
        out[name] = {"value": value, "target": bound, "met": met,
                     "ratio_to_target": value / bound}
    return out


# ----------------------------------------------------------------------------- output


def format_table(res: dict[str, Any]) -> str:
    """The human-readable table of a :func:`run_bench` result."""
    m = res["machine"]
    lines = [
        f"ipi-mav bench  {m['date_utc']}  {m['nproc']} cpus ({m['cpu_model']}), "
        f"Python {m['python']}, pymavlink {m['pymavlink']}",
        f"load average at start {res['load_avg_start'][0]:.2f}, at end "
        f"{res['load_avg_end'][0]:.2f}; wall {res['wall_time_s']:.1f} s"
        + ("  (quick)" if res["config"]["quick"] else ""),
        "",
        f"{'figure':<52} {'median':>10} {'p10':>10} {'p90':>10}",
    ]

    def row(label: str, d: dict[str, Any], fmt: str = "10.1f") -> None:
        lines.append(f"{label:<52} {d['median']:{fmt}} {d['p10']:{fmt}} {d['p90']:{fmt}}")

    row("raw UDP round trip, 2 processes [us]", res["raw_rtt_us"])
    row("lockstep over UDP, 100 Hz: sim s per wall s", res["lockstep_rtf"])
    row("lockstep cycle, mean [us]", res["lockstep_cycle_us"])
    row("lockstep cycle, median interval at the autopilot [us]",
        res["lockstep_cycle_median_interval_us"])
    row("lockstep cycle / raw round trip", res["lockstep_cycle_over_raw"], "10.2f")
    row("lockstep sensor->actuator round trip (sim) [us]", res["lockstep_sim_rtt_us"])
    row("lockstep CPU per cycle, both processes [us]", res["lockstep_cpu_per_cycle_us"])
    row("lockstep CPU per cycle in flight (shells' own) [us]",
        res["lockstep_cpu_in_flight_per_cycle_us"])
    row("lockstep CPU per cycle in flight: sim [us]", res["lockstep_sim_cpu_per_cycle_us"])
    row("lockstep CPU per cycle in flight: autopilot [us]", res["lockstep_ap_cpu_per_cycle_us"])
    if "lockstep_numba_rtf" in res:
        row("lockstep, sim on numba: sim s per wall s", res["lockstep_numba_rtf"])
        row("lockstep, sim on numba: cycle / raw round trip",
            res["lockstep_numba_cycle_over_raw"], "10.2f")
        row("lockstep, sim on numba: sim CPU per cycle [us]",
            res["lockstep_numba_sim_cpu_per_cycle_us"])
        row("lockstep, sim on numba: autopilot CPU per cycle [us]",
            res["lockstep_numba_ap_cpu_per_cycle_us"])
    if "lockstep_pinned_rtf" in res:
        row("lockstep, both pinned to one CPU: sim s per wall s", res["lockstep_pinned_rtf"])
        row("lockstep pinned: cycle / raw round trip", res["lockstep_pinned_cycle_over_raw"],
            "10.2f")
        row("lockstep pinned: CPU per cycle [us]", res["lockstep_pinned_cpu_per_cycle_us"])
    row("in-process, codec bytes: sim s per wall s", res["inprocess_rtf"], "10.0f")
    row("in-process, message objects: sim s per wall s", res["inprocess_direct_rtf"], "10.0f")
    row("in-process, codec bytes: sim s per CPU s", res["inprocess_cpu_rtf"], "10.0f")
    row("in-process, message objects: sim s per CPU s", res["inprocess_direct_cpu_rtf"],
        "10.0f")
    for key, label in (("inprocess_python_rtf", "in-process, Python model, bytes"),
                       ("inprocess_python_direct_rtf", "in-process, Python model, objects"),
                       ("inprocess_numba_rtf", "in-process, numba model, bytes"),
                       ("inprocess_numba_direct_rtf", "in-process, numba model, objects")):
        if key in res:
            row(f"{label}: sim s per wall s", res[key], "10.0f")
    row("model RK4 step, fast scalar Python [us]", res["model_step_us"])
    if "model_step_numba_us" in res:
        row("model RK4 step, numba [us]", res["model_step_numba_us"])
    row("model RK4 step, numpy reference [us]", res["model_step_reference_us"])
    for name, d in res["codec_us"].items():
        row(f"codec {name.replace('_', ' ')} [us]", d)
    lines += ["", f"{'distribution':<52} {'p50':>10} {'p99':>10} {'max':>10}"]

    def drow(label: str, d: dict[str, Any]) -> None:
        lines.append(f"{label:<52} {d['p50']:10.1f} {d['p99']:10.1f} "
                     f"{d.get('max', math.nan):10.1f}")

    drow("raw round trip, all samples [us]", res["raw_rtt_us"]["samples"])
    ap = res["autopilot_latency_us"]
    lines.append(f"{'autopilot latency, process (sensor in->act out) [us]':<52} "
                 f"{ap['p50']:10.1f} {ap['p99']:10.1f} {'-':>10}")
    drow("autopilot latency, in-process [us]", res["autopilot_latency_inprocess_us"])
    drow("real time 100 Hz: period error [us]", res["realtime_period_error_us"])
    drow("real time 100 Hz: lateness vs schedule [us]", res["realtime_lateness_us"])
    drow("real time, sim spin window 5 ms: period error [us]",
         res["realtime_period_error_spin5ms_us"])
    for d_name, d in res["link_delay_error_us"].items():
        drow(f"link emulator delay error, D = {d_name} [us]", d)
    sw = res["sweep_per_min"]
    lines += ["",
              f"sweep: {sw['workers_1']:.1f} experiments/min with 1 worker, "
              f"{sw['workers_2']:.1f} with 2 ({sw['speedup_2_over_1']:.2f}x); "
              f"{sw['points']} points of {sw['sim_s_per_point']:g} s sim, lockstep points "
              "in-process (the default executor)",
              *([f"sweep as programs: {sp_['workers_1']:.1f} experiments/min with 1 worker, "
                 f"{sp_['workers_2']:.1f} with 2 ({sp_['speedup_2_over_1']:.2f}x); "
                 f"{sp_['points']} points"] if (sp_ := res.get("sweep_programs_per_min"))
                else []),
              "peak RSS [MB]: " + ", ".join(f"{k} {v:.0f}" for k, v in res["rss_mb"].items()),
              "", "targets:"]
    for name, t in res["targets"].items():
        lines.append(f"  [{'met' if t['met'] else 'MISSED'}] {name}: {t['value']:.3g} "
                     f"({t['ratio_to_target']:.2f} x target)")
    return "\n".join(lines)


def format_markdown(res: dict[str, Any]) -> str:
    """The figures as a Markdown table (for the README), with the machine and the load."""
    m = res["machine"]
    la0, la1 = res["load_avg_start"], res["load_avg_end"]

    def sp(d: dict[str, Any], f: str = ".1f") -> str:
        return f"{d['median']:{f}} ({d['p10']:{f}}–{d['p90']:{f}})"

    def ds(d: dict[str, Any]) -> str:
        return f"{d['p50']:.1f} / {d['p99']:.1f}"

    sw = res["sweep_per_min"]
    rows = [
        ("raw UDP round trip, 2 Python processes (select + recvfrom) [µs]",
         sp(res["raw_rtt_us"])),
        ("lockstep over UDP, NPS AUV II, 100 Hz: sim s per wall s", sp(res["lockstep_rtf"])),
        ("lockstep cycle, mean = 1 / (100 Hz × RTF) [µs]", sp(res["lockstep_cycle_us"])),
        ("lockstep cycle, median sensor interval at the autopilot [µs]",
         sp(res["lockstep_cycle_median_interval_us"])),
        ("lockstep cycle / raw round trip (same run)", sp(res["lockstep_cycle_over_raw"], ".2f")),
        ("lockstep CPU per cycle, sim + autopilot [µs]", sp(res["lockstep_cpu_per_cycle_us"])),
        ("lockstep CPU per cycle in flight, each shell's own count [µs]",
         sp(res["lockstep_cpu_in_flight_per_cycle_us"])),
        ("lockstep CPU per cycle in flight: sim / autopilot [µs]",
         f"{res['lockstep_sim_cpu_per_cycle_us']['median']:.0f} / "
         f"{res['lockstep_ap_cpu_per_cycle_us']['median']:.0f}"),
    ]
    if "lockstep_numba_rtf" in res:
        rows += [
            ("lockstep, sim on the numba step (`--model-backend numba`): sim s per wall s",
             sp(res["lockstep_numba_rtf"])),
            ("lockstep, sim on numba: cycle / raw round trip",
             sp(res["lockstep_numba_cycle_over_raw"], ".2f")),
            ("lockstep, sim on numba: CPU per cycle in flight, sim / autopilot [µs]",
             f"{res['lockstep_numba_sim_cpu_per_cycle_us']['median']:.0f} / "
             f"{res['lockstep_numba_ap_cpu_per_cycle_us']['median']:.0f}"),
        ]
    if "lockstep_pinned_rtf" in res:
        rows += [
            ("lockstep, sim + autopilot pinned to one CPU: sim s per wall s",
             sp(res["lockstep_pinned_rtf"])),
            ("lockstep pinned: cycle / raw round trip", sp(res["lockstep_pinned_cycle_over_raw"],
                                                            ".2f")),
            ("lockstep pinned: CPU per cycle [µs]", sp(res["lockstep_pinned_cpu_per_cycle_us"])),
            ("lockstep pinned: autopilot latency p50 / p99 [µs]",
             ds(res["autopilot_latency_pinned_us"])),
        ]
    rows += [
        ("in-process, MAVLink bytes, no sockets: sim s per wall s",
         sp(res["inprocess_rtf"], ".0f")),
        ("in-process, message objects: sim s per wall s", sp(res["inprocess_direct_rtf"], ".0f")),
        ("in-process, MAVLink bytes: sim s per CPU s of the process",
         sp(res["inprocess_cpu_rtf"], ".0f")),
        ("in-process, message objects: sim s per CPU s",
         sp(res["inprocess_direct_cpu_rtf"], ".0f")),
    ]
    for key, label in (("inprocess_python_rtf", "Python model, MAVLink bytes"),
                       ("inprocess_python_direct_rtf", "Python model, message objects"),
                       ("inprocess_numba_rtf", "numba model, MAVLink bytes"),
                       ("inprocess_numba_direct_rtf", "numba model, message objects")):
        if key in res:
            rows.append((f"in-process, {label}: sim s per wall s", sp(res[key], ".0f")))
    rows += [
        ("model RK4 step (10 ms, in a dive), fast scalar Python [µs]", sp(res["model_step_us"])),
        *([("model RK4 step (10 ms, in a dive), numba [µs]", sp(res["model_step_numba_us"]))]
          if "model_step_numba_us" in res else []),
        ("model RK4 step (10 ms), numpy reference [µs]", sp(res["model_step_reference_us"], ".0f")),
    ]
    rows += [(f"codec {k.replace('_', ' ')} [µs]", sp(v)) for k, v in res["codec_us"].items()]
    rows += [
        ("autopilot latency, sensor in → actuator out, p50 / p99 [µs]",
         ds(res["autopilot_latency_us"])),
        ("real time 100 Hz: period error p50 / p99 [µs] (sim's default adaptive spin window)",
         ds(res["realtime_period_error_us"])),
        ("real time 100 Hz: period error p50 / p99 [µs], `--realtime-spin-us 5000`",
         ds(res["realtime_period_error_spin5ms_us"])),
    ]
    rows += [(f"link emulator delay error at {k}, p50 / p99 [µs]", ds(v))
             for k, v in res["link_delay_error_us"].items()]
    rows += [
        ("sweep: experiments per minute, 1 / 2 workers (lockstep points in-process, the "
         "default executor)",
         f"{sw['workers_1']:.1f} / {sw['workers_2']:.1f} ({sw['speedup_2_over_1']:.2f}×)"),
        *([("sweep, every point as programs (`--executor processes`): 1 / 2 workers",
            f"{sp_['workers_1']:.1f} / {sp_['workers_2']:.1f} "
            f"({sp_['speedup_2_over_1']:.2f}×)")]
          if (sp_ := res.get("sweep_programs_per_min")) else []),
        ("peak RSS per process [MB]",
         ", ".join(f"{k} {v:.0f}" for k, v in res["rss_mb"].items() if k != "children_max")),
    ]
    out = [
        f"Measured {m['date_utc']} on {m['nproc']} vCPU ({m['cpu_model']}), Python "
        f"{m['python']}, pymavlink {m['pymavlink']}; load average {la0[0]:.2f} at the start, "
        f"{la1[0]:.2f} at the end (other jobs were running); "
        f"{res['config']['trials']} trials, median (p10–p90 over trials); one run of "
        f"{res['wall_time_s']:.0f} s.",
        "",
        "| figure | value |",
        "|---|---|",
        *[f"| {a} | {b} |" for a, b in rows],
        "",
        "| target | measured | met |",
        "|---|---|---|",
        *[f"| {name} | {t['value']:.3g} | {'yes' if t['met'] else 'no'} |"
          for name, t in res["targets"].items()],
    ]
    return "\n".join(out) + "\n"


def _json_safe(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {str(k): _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_json_safe(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def to_json(res: dict[str, Any]) -> str:
    """The result as JSON text (non-finite numbers as null)."""
    return json.dumps(_json_safe(res), indent=2) + "\n"


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "--echo-child":
        raise SystemExit(_echo_main(sys.argv[2]))
    from ipi_mav.cli import main

    raise SystemExit(main(["bench", *sys.argv[1:]]))
