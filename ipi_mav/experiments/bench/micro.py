"""Micro figures: one model step (fast scalar, numba, numpy reference) and the codec.

``model_step_us``, ``model_step_reference_us``: one RK4 step of 10 ms,
:meth:`sim.vehicles.npsauv.dynamics_fast.FastNpsAuv.rk4_step` (the model the sim
runs) and :func:`sim.integrate.rk4_step` on the numpy reference
:func:`sim.vehicles.npsauv.dynamics.rhs` (``model_step_numba_us`` with numba).
``codec_us``: :class:`~ipi_mav.mavlink.codec.MavCodec` ``encode`` and ``feed``
per message, for HIL_SENSOR and HIL_ACTUATOR_CONTROLS.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from ipi_mav.errors import SimulationError
from ipi_mav.experiments.bench.common import spread
from ipi_mav.experiments.bench.config import BenchConfig

if TYPE_CHECKING:
    from sim.core import SimCore

__all__ = ["measure_micro"]

#: name -> (the call to time, calls per trial)
_Cases = dict[str, tuple[Callable[[], object], int]]


def measure_micro(cfg: BenchConfig) -> dict[str, Any]:
    """``model_step_us``, ``model_step_reference_us`` (``model_step_numba_us``) and
    ``codec_us``: per-trial medians over ``cfg.trials`` trials."""
    micro = _micro(cfg.trials, cfg.quick)
    res: dict[str, Any] = {"model_step_us": micro.pop("model_fast"),
                           "model_step_reference_us": micro.pop("model_reference")}
    if "model_numba" in micro:
        res["model_step_numba_us"] = micro.pop("model_numba")
    res["codec_us"] = micro
    return res


def _per_call_us(fn: Callable[[], object], n: int) -> float:
    clock = time.perf_counter
    t0 = clock()
    for _ in range(n):
        fn()
    return (clock() - t0) / n * 1e6


def _micro(trials: int, quick: bool) -> dict[str, Any]:
    """Model step and codec costs, per-trial medians."""
    plant = _manoeuvring_plant()
    n_fast, n_ref, n_codec = (500, 50, 1000) if quick else (2000, 200, 3000)
    codec_cases, decodes = _codec_cases(plant, n_codec)
    cases = {**_model_cases(plant, n_fast, n_ref), **codec_cases}
    per_trial: dict[str, list[float]] = {k: [] for k in cases}
    for fn, _n in cases.values():
        fn()  # warm caches (kernels, struct formats)
    for _ in range(trials):
        for name, (fn, n) in cases.items():
            per_trial[name].append(_per_call_us(fn, n))
    if not decodes():
        raise SimulationError("codec benchmark: a frame did not decode")
    return {k: spread(v) for k, v in per_trial.items()}


def _manoeuvring_plant() -> SimCore:
    """The NPS AUV II 5 s into a dive with 8.6 deg of stern plane.

    A state in a manoeuvre, not the level trim: there the cross-flow strips are all
    skipped and a step is ~30 % cheaper.
    """
    from sim.actuators import ActuatorCommand
    from sim.core import SimCore

    plant = SimCore()
    plant.set_command(ActuatorCommand(stern_rad=0.15, prop_rpm=plant.command.prop_rpm))
    for _ in range(500):
        plant.advance(0.01)
    return plant


def _model_cases(plant: SimCore, n_fast: int, n_ref: int) -> _Cases:
    import numpy as np

    from sim.environment import Environment
    from sim.integrate import rk4_step
    from sim.vehicles.npsauv.dynamics import rhs
    from sim.vehicles.npsauv.dynamics_fast import FastNpsAuv
    from sim.vehicles.npsauv.model_backend import make_model, numba_available

    params = plant.params
    assert params is not None
    x = [float(v) for v in plant.state_vector()]
    cmd = plant.command
    u = [cmd.rudder_rad, cmd.stern_rad, cmd.bow_port_rad, cmd.bow_stbd_rad, cmd.prop_rpm]
    fast = FastNpsAuv(params)
    jit = make_model(params, "numba") if numba_available() else None
    env = Environment()
    xa = np.asarray(x, dtype=np.float64)
    ua = np.asarray(u, dtype=np.float64)
    return {
        "model_fast": (lambda: fast.rk4_step(0.0, x, u, 0.01), n_fast),
        "model_reference": (lambda: rk4_step(rhs, 0.0, xa, ua, 0.01, params, env), n_ref),
        **({"model_numba": (lambda: jit.rk4_step(0.0, x, u, 0.01), n_fast)}
           if jit is not None else {}),
    }


def _codec_cases(plant: SimCore, n_codec: int) -> tuple[_Cases, Callable[[], bool]]:
    """The codec's cases, and a check that each frame still decodes to one message."""
    from ipi_mav.mavlink import hil
    from ipi_mav.mavlink.codec import MavCodec

    sim_codec = MavCodec(system_id=hil.SIM_SYSTEM_ID, component_id=hil.SIM_COMPONENT_ID)
    ap_codec = MavCodec(system_id=1, component_id=1)
    sensor_msg = hil.sensor_to_msg(plant.sensors(), time_usec=plant.time_usec)
    act_msg = ap_codec.mav.hil_actuator_controls_encode(
        0, [0.1, -0.2, 0.0, 0.0, 0.5] + [0.0] * 11, 0, 1)
    sensor_bytes = sim_codec.encode(sensor_msg)
    act_bytes = ap_codec.encode(act_msg)
    rx_ap = MavCodec(system_id=1, component_id=1)
    rx_sim = MavCodec(system_id=hil.SIM_SYSTEM_ID, component_id=hil.SIM_COMPONENT_ID)
    cases: _Cases = {
        "encode_hil_sensor": (lambda: sim_codec.encode(sensor_msg), n_codec),
        "decode_hil_sensor": (lambda: rx_ap.feed(sensor_bytes), n_codec),
        "encode_hil_actuator_controls": (lambda: ap_codec.encode(act_msg), n_codec),
        "decode_hil_actuator_controls": (lambda: rx_sim.feed(act_bytes), n_codec),
    }

    def decodes() -> bool:
        return len(rx_ap.feed(sensor_bytes)) == 1 and len(rx_sim.feed(act_bytes)) == 1

    return cases, decodes
