"""Exact-delay closed-loop simulation of an IPDT plant under any sampled controller.

The plant is paper eq. (1), ``G(s) = Kp e^{-ds}/s``, with the load disturbance
``D`` entering at the plant input as in the paper's Fig. 2 / eq. (4)
(``C = G (U + D)``, so ``D`` passes through the dead time too). The loop is
sampled at a fixed ``dt_s``:

* at ``t_n = n dt_s`` the controller sees ``y(t_n)`` and the setpoint ``r(t_n)``
  and returns ``u_n``, held constant over ``[t_n, t_n + dt_s)`` (zero-order hold);
  the disturbance is sampled and held the same way, ``w_n = u_n + D(t_n)``;
* the plant input is ``w`` delayed by the *real* dead time ``d``; the integrator is
  integrated exactly over each step: ``y_{n+1} = y_n + Kp dt_s v_n`` where ``v_n``
  is the step average of the delayed input.

The delay line is exact for **any** ``d >= 0``, not only multiples of ``dt_s``:
writing ``d = (m + f) dt_s`` with integer ``m`` and ``0 <= f < 1``, the delayed,
held input over step ``n`` is ``w_{n-m-1}`` for the first ``f dt_s`` and
``w_{n-m}`` for the rest, so ``v_n = (1 - f) w_{n-m} + f w_{n-m-1}`` and, the
plant being a pure integrator, ``y`` at the sample instants is exact (no
interpolation error; the only approximation is the controller's sampling). Before
``t = 0`` the plant input is ``u0``.

Any object satisfying the :class:`~ipi_mav.control.ipi.Controller` protocol (defined in
:mod:`ipi_mav.control.ipi`, re-exported here) can be simulated: the I + PI and the peer PIDs.
"""

from __future__ import annotations

import csv
import dataclasses
import math
import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from ipi_mav.control.ipdt import IpdtModel
from ipi_mav.control.ipi import Controller, ControllerStep
from ipi_mav.errors import ConfigError, SimulationError
from ipi_mav.fileio import atomic_path
from ipi_mav.validate import finite, positive

__all__ = ["Controller", "ControllerStep", "LoopResult", "simulate_ipdt_loop"]

#: Upper bound on the number of steps of one run (a guard against t_end/dt typos).
MAX_STEPS = 5_000_000


Signal = float | Callable[[float], float]


def _readonly(values: list[float]) -> NDArray[np.float64]:
    arr = np.asarray(values, dtype=np.float64)
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class LoopResult:
    """A simulated closed-loop run; every signal is sampled at ``time_s``.

    Attributes
    ----------
    time_s : NDArray
        Sample instants ``t_n = n dt_s``, s.
    setpoint : NDArray
        ``r(t_n)``, output units.
    y : NDArray
        Plant output at ``t_n`` (exact), output units.
    u : NDArray
        Controller output ``u_n``, actuator units (held over ``[t_n, t_n + dt_s)``).
    disturbance : NDArray
        Load disturbance ``D(t_n)`` added to ``u`` at the plant input, actuator units.
    u_applied : NDArray
        Step average of the plant's integrator input ``(u + D)`` delayed by the real
        dead time, actuator units.
    terms : Mapping[str, NDArray]
        The controller's other step fields (e.g. ``ff_i``, ``fb_p``, ``fb_i``,
        ``integral``, ``u_unsat``, ``saturated`` as 0/1), when its step is a dataclass.
    plant : IpdtModel
        The simulated (real) plant, with the real dead time.
    dt_s : float
        Sample period, s.
    y_unit, u_unit : str
        Unit names used for the CSV headers (default ``m`` and ``rad``: depth control).
    """

    time_s: NDArray[np.float64]
    setpoint: NDArray[np.float64]
    y: NDArray[np.float64]
    u: NDArray[np.float64]
    disturbance: NDArray[np.float64]
    u_applied: NDArray[np.float64]
    plant: IpdtModel
    dt_s: float
    terms: Mapping[str, NDArray[np.float64]] = field(default_factory=dict)
    bool_terms: frozenset[str] = frozenset()
    y_unit: str = "m"
    u_unit: str = "rad"

    @property
    def error(self) -> NDArray[np.float64]:
        """Control error ``r - y``, output units."""
        return self.setpoint - self.y

    def columns(self) -> dict[str, NDArray[np.float64]]:
        """All signals keyed by their unit-suffixed CSV header."""
        yu, uu = self.y_unit, self.u_unit
        cols: dict[str, NDArray[np.float64]] = {
            "time_s": self.time_s,
            f"setpoint_{yu}": self.setpoint,
            f"y_{yu}": self.y,
            f"u_{uu}": self.u,
            f"disturbance_{uu}": self.disturbance,
            f"u_applied_{uu}": self.u_applied,
        }
        for name, values in self.terms.items():
            cols[name if name in self.bool_terms else f"{name}_{uu}"] = values
        return cols

    def to_csv(self, path: str | os.PathLike[str]) -> Path:
        """Write the run as CSV with unit-suffixed headers, atomically (temp file + replace)."""
        target = Path(path)
        cols = self.columns()
        names = list(cols)
        data = np.column_stack([cols[n] for n in names])
        with atomic_path(target) as tmp, open(tmp, "w", newline="") as fh:
            writer = csv.writer(fh)
            writer.writerow(names)
            for row in data:
                writer.writerow([repr(float(v)) for v in row])
        return target


def _signal(name: str, value: Signal) -> Callable[[float], float]:
    if callable(value):
        return value
    const = finite(name, value)
    return lambda _t: const


def simulate_ipdt_loop(
    plant: IpdtModel,
    controller: Controller,
    *,
    t_end_s: float,
    dt_s: float,
    setpoint: Signal = 1.0,
    disturbance: Signal = 0.0,
    disturbance_time_s: float = 0.0,
    y0: float = 0.0,
    u0: float = 0.0,
    real_dead_time_s: float | None = None,
    reset_controller: bool = True,
    y_unit: str = "m",
    u_unit: str = "rad",
) -> LoopResult:
    """Simulate ``controller`` in closed loop with the IPDT ``plant`` (exact delay, ZOH).

    Parameters
    ----------
    plant : IpdtModel
        The real plant ``Kp e^{-ds}/s`` (paper eq. (1)).
    controller : Controller
        Any object with ``step(measurement, setpoint, dt_s) -> .u`` and ``reset``.
    t_end_s : float
        Run length, s (> 0); ``round(t_end_s / dt_s)`` steps, ``+1`` samples.
    dt_s : float
        Sample period, s (> 0).
    setpoint : float or callable
        ``r`` (output units): a constant from ``t = 0``, or a function of time (s).
    disturbance : float or callable
        Load disturbance at the plant input (actuator units): a step of this size
        from ``disturbance_time_s`` on (sampled: it starts at the first sample
        ``t_n >= disturbance_time_s``), or a function of time (then
        ``disturbance_time_s`` is ignored).
    disturbance_time_s : float
        Time of the disturbance step, s.
    y0 : float
        Initial plant output (output units).
    u0 : float
        Plant input before ``t = 0`` and the controller's reset output.
    real_dead_time_s : float, optional
        Override the plant's dead time (the "real" dead time of a mismatch study,
        while the controller was tuned on ``plant``); None uses ``plant.dead_time_s``.
    reset_controller : bool
        Call ``controller.reset(output=u0, measurement=y0)`` first (default True).
    y_unit, u_unit : str
        Unit names for the CSV headers.

    Returns
    -------
    LoopResult

    Raises
    ------
    ConfigError
        Bad arguments.
    SimulationError
        The output became non-finite (a diverging loop run too long).
    """
    if not isinstance(plant, IpdtModel):
        raise ConfigError(f"plant must be an IpdtModel, got {type(plant).__name__}")
    dt = positive("dt_s", dt_s)
    n_steps = _step_count(positive("t_end_s", t_end_s), dt)
    if real_dead_time_s is not None:
        plant = plant.with_dead_time(real_dead_time_s)
    y = finite("y0", y0)
    u_before = finite("u0", u0)
    r_of_t = _signal("setpoint", setpoint)
    d_of_t = _disturbance(disturbance, disturbance_time_s, dt)
    if reset_controller:
        controller.reset(output=u_before, measurement=y)
    trace = _run(plant, controller, n_steps, dt, y, u_before, r_of_t, d_of_t)
    return trace.result(plant, dt, y_unit, u_unit)


def _step_count(t_end: float, dt: float) -> int:
    """``round(t_end / dt)``, checked against 1..MAX_STEPS."""
    n_steps = round(t_end / dt)
    if n_steps < 1 or n_steps > MAX_STEPS:
        raise ConfigError(
            f"t_end_s / dt_s must give 1..{MAX_STEPS} steps, "
            f"got {t_end!r} / {dt!r} = {t_end / dt:.6g}"
        )
    return n_steps


def _disturbance(disturbance: Signal, disturbance_time_s: float,
                 dt: float) -> Callable[[float], float]:
    """The load disturbance as a function of time: the given one, or a sampled step."""
    if callable(disturbance):
        return disturbance
    d_amp = finite("disturbance", disturbance)
    t_dist = finite("disturbance_time_s", disturbance_time_s)
    # Compare on the sample grid so a step at an exact multiple of dt starts there.
    n_dist = math.ceil(t_dist / dt - 1e-9)

    def d_of_t(t: float) -> float:
        return d_amp if round(t / dt) >= n_dist else 0.0

    return d_of_t


def _delay_split(dead_time_s: float, dt: float) -> tuple[int, float]:
    """The dead time as ``m`` whole samples plus a fraction ``f`` of one (0 below 1e-9)."""
    ratio = dead_time_s / dt
    m = math.floor(ratio + 1e-9)
    f = ratio - m
    if f < 1e-9:
        f = 0.0
    return m, f


def _step_terms(step: object) -> tuple[list[str], set[str]]:
    """The numeric fields of a controller step other than ``u`` (and which are bools)."""
    names: list[str] = []
    bools: set[str] = set()
    if dataclasses.is_dataclass(step) and not isinstance(step, type):
        for fld in dataclasses.fields(step):
            val = getattr(step, fld.name)
            if fld.name != "u" and isinstance(val, int | float):
                names.append(fld.name)
                if isinstance(val, bool):
                    bools.add(fld.name)
    return names, bools


class _Trace:
    """The signals of a run as lists, one entry per sample."""

    __slots__ = ("bool_names", "ds", "rs", "term_values", "times", "us", "vs", "ys")

    def __init__(self) -> None:
        self.times: list[float] = []
        self.rs: list[float] = []
        self.ys: list[float] = []
        self.us: list[float] = []
        self.ds: list[float] = []
        self.vs: list[float] = []
        self.term_values: dict[str, list[float]] = {}
        self.bool_names: set[str] = set()

    def result(self, plant: IpdtModel, dt: float, y_unit: str, u_unit: str) -> LoopResult:
        return LoopResult(
            time_s=_readonly(self.times),
            setpoint=_readonly(self.rs),
            y=_readonly(self.ys),
            u=_readonly(self.us),
            disturbance=_readonly(self.ds),
            u_applied=_readonly(self.vs),
            plant=plant,
            dt_s=dt,
            terms={name: _readonly(vals) for name, vals in self.term_values.items()},
            bool_terms=frozenset(self.bool_names),
            y_unit=y_unit,
            u_unit=u_unit,
        )


def _run(plant: IpdtModel, controller: Controller, n_steps: int, dt: float, y: float,
         u_before: float, r_of_t: Callable[[float], float],
         d_of_t: Callable[[float], float]) -> _Trace:
    """The loop of :func:`simulate_ipdt_loop` (checked arguments): exact delay, ZOH."""
    m, f = _delay_split(plant.dead_time_s, dt)
    kp = plant.kp
    trace = _Trace()
    times, rs, ys, us, ds, vs = trace.times, trace.rs, trace.ys, trace.us, trace.ds, trace.vs
    w: list[float] = []  # w_n = u_n + D(t_n), the undelayed plant input
    term_names: list[str] | None = None
    term_values = trace.term_values

    for n in range(n_steps + 1):
        t = n * dt
        r = float(r_of_t(t))
        step = controller.step(y, r, dt)
        u = float(step.u)
        dist = float(d_of_t(t))
        w.append(u + dist)
        if term_names is None:
            term_names, trace.bool_names = _step_terms(step)
            for name in term_names:
                term_values[name] = []
        for name in term_names:
            term_values[name].append(float(getattr(step, name)))
        j = n - m
        w_j = w[j] if j >= 0 else u_before
        if f:
            w_jm1 = w[j - 1] if j - 1 >= 0 else u_before
            v = (1.0 - f) * w_j + f * w_jm1
        else:
            v = w_j
        times.append(t)
        rs.append(r)
        ys.append(y)
        us.append(u)
        ds.append(dist)
        vs.append(v)
        y = y + kp * v * dt
        if not math.isfinite(y):
            raise SimulationError(
                f"the plant output became non-finite at t = {t:.6g} s: the loop diverged; "
                "shorten t_end_s or check the tuning"
            )
    return trace
