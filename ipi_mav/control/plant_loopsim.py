"""Closed-loop simulation of any linear plant (:class:`~ipi_mav.control.sampled_loop.LinearPlant`)
under a sampled controller, exact zero-order hold and exact input delay.

The time-domain twin of :mod:`ipi_mav.control.sampled_loop` (which gives the same loop's
margins): the controller (any :class:`~ipi_mav.control.ipi.Controller`, e.g. the I + PI
with its saturation and anti-windup) sees ``y_n = C x(t_n)`` at ``t_n = n h`` and
returns ``u_n``, held over ``[t_n, t_n + h)``; the plant's input is that held signal
delayed by ``tau`` = the plant's ``dead_time_s`` plus ``extra_delay_s`` (a link's). With
``tau = (m + f) h`` (integer ``m``, ``0 <= f < 1``) the input over step ``n`` is
``u_{n-m-1}`` for the first ``f h`` and ``u_{n-m}`` for the rest, so

.. math:: x_{n+1} = A_d x_n + (\\Gamma(h) - \\Gamma((1-f) h)) u_{n-m-1}
          + \\Gamma((1-f) h) u_{n-m},
          \\qquad \\Gamma(s) = \\int_0^s e^{A\\sigma} d\\sigma \\, B,

exact at the samples for any ``tau >= 0`` (before ``t = 0`` the input is 0). For
``Kp e^{-ds}/s`` this is :func:`ipi_mav.control.loopsim.simulate_ipdt_loop` exactly.
Units: those of the plant (the sweeps: stern plane rad -> depth m), s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ipi_mav.control.ipi import Controller
from ipi_mav.control.sampled_loop import LinearPlant, discretise_zoh
from ipi_mav.errors import ConfigError, SimulationError
from ipi_mav.validate import finite, nonnegative, positive

__all__ = ["PlantLoopRun", "simulate_plant_loop"]

FloatArray = NDArray[np.float64]
_MAX_STEPS = 5_000_000


@dataclass(frozen=True, eq=False)
class PlantLoopRun:
    """A simulated run: time (s), setpoint and output (output units), command ``u``."""

    time_s: FloatArray
    setpoint: FloatArray
    y: FloatArray
    u: FloatArray


def simulate_plant_loop(plant: LinearPlant, controller: Controller, *, t_end_s: float,
                        dt_s: float, setpoint: float = 1.0,
                        extra_delay_s: float = 0.0) -> PlantLoopRun:
    """Run ``controller`` against ``plant`` from rest for ``t_end_s`` (module docstring).

    The plant's first output (``C[0]``) is the controlled one.

    Raises
    ------
    ConfigError
        Bad arguments (too many steps).
    SimulationError
        The output became non-finite (the loop diverged).
    """
    h = positive("dt_s", dt_s, "s")
    n_steps = round(positive("t_end_s", t_end_s, "s") / h)
    if not 1 <= n_steps <= _MAX_STEPS:
        raise ConfigError(f"t_end_s / dt_s must give 1..{_MAX_STEPS} steps, got {n_steps}")
    tau = plant.dead_time_s + nonnegative("extra_delay_s", extra_delay_s, "s")
    r = finite("setpoint", setpoint)
    ratio = tau / h
    m = math.floor(ratio + 1e-9)
    f = ratio - m if ratio - m >= 1e-9 else 0.0
    ad, g_full = discretise_zoh(plant, h)
    g_late = discretise_zoh(plant, (1.0 - f) * h)[1] if f else g_full
    g_early = g_full - g_late
    c = plant.c[0]
    x = np.zeros(plant.a.shape[0])
    controller.reset(output=0.0, measurement=0.0)
    us: list[float] = []
    ys = np.empty(n_steps + 1)
    for n in range(n_steps + 1):
        y = float(c @ x)
        if not math.isfinite(y):
            raise SimulationError(f"the plant output became non-finite at t = {n * h:.6g} s: "
                                  "the loop diverged")
        ys[n] = y
        us.append(float(controller.step(y, r, h).u))
        j = n - m
        u_late = us[j] if j >= 0 else 0.0
        u_early = us[j - 1] if f and j >= 1 else 0.0
        x = ad @ x + g_late[:, 0] * u_late + g_early[:, 0] * u_early
    t: FloatArray = np.arange(n_steps + 1, dtype=np.float64) * h
    return PlantLoopRun(time_s=t, setpoint=np.full(n_steps + 1, r), y=ys,
                        u=np.asarray(us, dtype=np.float64))
