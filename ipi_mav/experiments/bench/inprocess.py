"""The same cores in one process, without sockets: MAVLink bytes or message objects.

:class:`sim.core.SimCore` + :class:`sim.sitl_core.SitlCore` and
:class:`ipi_mav.autopilot.core.AutopilotCore` wired in one process:
``inprocess_rtf`` passes every message through MAVLink bytes
(:class:`~ipi_mav.mavlink.codec.MavCodec` encode and feed, as over UDP);
``inprocess_direct_rtf`` hands the message objects over directly. Each on the
default model step and, beside it, on the other one (Python or numba) when it
is available.
"""

from __future__ import annotations

import math
import time
from typing import TYPE_CHECKING, Any

from ipi_mav.errors import SimulationError
from ipi_mav.experiments.bench.common import dist, spread
from ipi_mav.experiments.bench.config import RATE_HZ, BenchConfig

if TYPE_CHECKING:
    from sim.vehicles.npsauv.model_backend import ModelBackend

__all__ = ["measure_inprocess"]


def _inprocess_trial(sim_s: float, *, codec: bool, seed: int,
                     model_backend: ModelBackend = "auto") -> tuple[float, list[float], float]:
    """Fly ``sim_s`` in one process with the vehicle model ``model_backend``.

    What it measures: the bare cores (:class:`sim.core.SimCore` +
    :class:`sim.sitl_core.SitlCore`, NPS AUV II, lockstep at ``RATE_HZ``, and
    :class:`ipi_mav.autopilot.core.AutopilotCore`, the default depth loop) and, with
    ``codec``, the MAVLink codec: each core is wrapped as a program
    (:class:`ipi_mav.router.CoreProgram`: ``MavCodec.feed``, the core, ``MavCodec.encode``)
    and the in-process router (:class:`ipi_mav.router.Router`, the one that flies
    in-process runs) moves the bytes, the sim's queue first; the autopilot's records are
    drained after each datagram and discarded. No tlog, no CSV, no truth rows, no
    answers ahead or speculation (the programs' logs and tricks are not in this figure).
    Without ``codec`` the message objects are handed over directly (no bytes, no router).

    Returns (RTF in sim s per wall s, autopilot latencies [s] (codec path only: one
    ``on_datagram`` of the autopilot, i.e. feed, core, encode), sim s per CPU second of
    this process: what a free core would give).
    """
    from ipi_mav.autopilot.core import AutopilotConfig, AutopilotCore
    from ipi_mav.autopilot.schedule import parse_depth_steps
    from sim.core import SimConfig, SimCore
    from sim.sitl_core import SitlConfig, SitlCore

    plant = SimCore(SimConfig(seed=seed, model_backend=model_backend))
    sitl = SitlCore(plant, SitlConfig(duration_s=sim_s, rate_hz=RATE_HZ))
    ap = AutopilotCore(AutopilotConfig(), schedule=parse_depth_steps("0:20,5:30"))
    lat: list[float] = []
    cpu0 = time.process_time()
    t0 = time.perf_counter()
    if codec:
        _inprocess_routed(sitl, ap, sim_s, lat)
    else:
        _inprocess_direct(sitl, ap)
    wall = time.perf_counter() - t0
    cpu = time.process_time() - cpu0
    sim_done_s = plant.time_usec / 1e6
    return sim_done_s / wall, lat, sim_done_s / cpu if cpu > 0.0 else math.nan


class _Timed:
    """A program whose ``on_datagram`` calls are timed into ``samples`` [s]."""

    def __init__(self, program: Any, samples: list[float]) -> None:
        self._on_datagram = program.on_datagram
        self.after_send = program.after_send
        self.on_idle = program.on_idle
        self.deadline_s = program.deadline_s
        self._samples = samples

    def on_datagram(self, data: bytes, source: tuple[str, int], now_s: float) -> Any:
        clock = time.perf_counter
        t = clock()
        out = self._on_datagram(data, source, now_s)
        self._samples.append(clock() - t)
        return out


def _inprocess_routed(sitl: Any, ap: Any, sim_s: float, lat: list[float]) -> None:
    """The codec path of :func:`_inprocess_trial`: the bare cores as programs, routed."""
    from ipi_mav.mavlink import hil
    from ipi_mav.mavlink.codec import MavCodec
    from ipi_mav.router import CoreProgram, Router

    sim_at, ap_at = ("sim", 0), ("autopilot", 0)  # router labels: no socket is opened
    sim_codec = MavCodec(system_id=hil.SIM_SYSTEM_ID, component_id=hil.SIM_COMPONENT_ID)
    ap_codec = MavCodec(system_id=1, component_id=1)
    router = Router()
    router.add(CoreProgram(sim_codec, sitl.handle),
               sim_at, peer=ap_at)
    router.add(_Timed(CoreProgram(ap_codec, ap.handle, timed=False,
                                  drain=ap.drain_records), lat), ap_at, peer=sim_at)
    for msg in ap.hello():
        router.send(ap_codec.encode(msg), source=ap_at, dest=sim_at)
    budget = round(sim_s * RATE_HZ) * 4 + 400
    result = router.run(budget=budget, until=lambda: bool(sitl.finished))
    if result.reason != "until":
        raise SimulationError(f"in-process loop stalled ({result.reason} after "
                              f"{result.delivered} datagrams, the sim not finished)")


def _inprocess_direct(sitl: Any, ap: Any) -> None:
    """The direct path of :func:`_inprocess_trial`: message objects handed over."""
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


def measure_inprocess(cfg: BenchConfig) -> dict[str, Any]:
    """``inprocess_*`` and ``autopilot_latency_inprocess_us``: ``cfg.trials`` trials of
    each path on the default model step (and on the other one), in report order."""
    from sim.vehicles.npsauv.model_backend import numba_available, resolve_model_backend

    in_sim_s = cfg.inprocess_sim_s
    backend = resolve_model_backend("auto")
    other: ModelBackend | None = (
        "python" if backend == "numba" else ("numba" if numba_available() else None))
    rtf_codec: list[float] = []
    rtf_direct: list[float] = []
    cpu_codec: list[float] = []
    cpu_direct: list[float] = []
    lat_all: list[float] = []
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
    res: dict[str, Any] = {"inprocess_model_backend": backend}
    if other is not None:
        res[f"inprocess_{other}_rtf"] = spread(rtf_other)
        res[f"inprocess_{other}_direct_rtf"] = spread(rtf_other_direct)
    res["inprocess_cpu_rtf"] = spread(cpu_codec)
    res["inprocess_cpu_rtf"]["path"] = ("as inprocess_rtf, per CPU second of the process "
                                        "(time.process_time): the figure a free core gives")
    res["inprocess_direct_cpu_rtf"] = spread(cpu_direct)
    res["inprocess_rtf"] = spread(rtf_codec)
    res["inprocess_rtf"]["path"] = "MAVLink bytes (MavCodec encode + feed), no sockets"
    res["inprocess_direct_rtf"] = spread(rtf_direct)
    res["inprocess_direct_rtf"]["path"] = "message objects handed over, no codec"
    res["autopilot_latency_inprocess_us"] = dist([v * 1e6 for v in lat_all])
    return res
