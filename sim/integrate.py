"""Fixed-step classical Runge-Kutta (RK4) integration, separate from the model.

The physics step ``dt_s`` is independent of any control rate: a shell that
runs control at 10 Hz with 100 Hz physics calls :func:`rk4_step` ten times per
control tick with the actuator positions held (zero-order hold over the
step). Classical RK4 has global error O(dt^4) (Butcher 2016, §3.2).

Two flavours with the same arithmetic:

* :func:`rk4_step`: numpy arrays, for any ``f(t_s, x, u, *args) -> xdot``
  (e.g. the reference :func:`sim.vehicles.npsauv.dynamics.rhs` with ``args=(params, env)``).
* :func:`rk4_step_list`: plain Python lists of floats, for the fast model
  (:class:`sim.vehicles.npsauv.dynamics_fast.FastNpsAuv`), which avoids numpy's per-call
  overhead on 12-element vectors.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ipi_mav.validate import positive

__all__ = ["rk4_step", "rk4_step_list"]


def rk4_step(
    f: Callable[..., ArrayLike],
    t_s: float,
    x: ArrayLike,
    u: ArrayLike,
    dt_s: float,
    *args: Any,
) -> NDArray[np.float64]:
    """One classical RK4 step of ``x_dot = f(t_s, x, u, *args)`` with ``u`` held.

    Parameters
    ----------
    f : callable
        Right-hand side ``f(t_s, x, u, *args) -> x_dot`` (python-control
        ``updfcn`` order).
    t_s : float
        Time at the start of the step (s).
    x : array_like
        State at ``t_s``.
    u : array_like
        Input, held constant over the step.
    dt_s : float
        Step (s), > 0.
    *args
        Passed on to ``f`` (e.g. ``params, env``).

    Returns
    -------
    ndarray
        State at ``t_s + dt_s`` (a new array).
    """
    positive("dt_s", dt_s, "s")
    x0 = np.asarray(x, dtype=np.float64)
    h = dt_s
    k1 = np.asarray(f(t_s, x0, u, *args), dtype=np.float64)
    k2 = np.asarray(f(t_s + 0.5 * h, x0 + 0.5 * h * k1, u, *args), dtype=np.float64)
    k3 = np.asarray(f(t_s + 0.5 * h, x0 + 0.5 * h * k2, u, *args), dtype=np.float64)
    k4 = np.asarray(f(t_s + h, x0 + h * k3, u, *args), dtype=np.float64)
    out: NDArray[np.float64] = x0 + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return out


def rk4_step_list(
    f: Callable[..., Sequence[float]],
    t_s: float,
    x: Sequence[float],
    u: Sequence[float],
    dt_s: float,
    *args: Any,
) -> list[float]:
    """:func:`rk4_step` on plain lists of floats (for the pure-Python fast model).

    ``f(t_s, x, u, *args)`` must return a sequence of floats as long as ``x``.
    ``dt_s`` is not validated here (hot path); pass a finite positive step.
    """
    h = dt_s
    hh = 0.5 * h
    k1 = f(t_s, x, u, *args)
    x1 = [xi + hh * ki for xi, ki in zip(x, k1, strict=True)]
    k2 = f(t_s + hh, x1, u, *args)
    x2 = [xi + hh * ki for xi, ki in zip(x, k2, strict=True)]
    k3 = f(t_s + hh, x2, u, *args)
    x3 = [xi + h * ki for xi, ki in zip(x, k3, strict=True)]
    k4 = f(t_s + h, x3, u, *args)
    h6 = h / 6.0
    return [xi + h6 * (a + 2.0 * b + 2.0 * c + d)
            for xi, a, b, c, d in zip(x, k1, k2, k3, k4, strict=True)]
