"""A pure integrating-plus-dead-time (IPDT) plant, ``y' = Kp · u(t − d)``.

The process of Kadam's paper (eq. (1), ``G(s) = Kp e^{−ds}/s``) as a stepping
simulator, so the paper's IPDT example (``Kp = 0.0506, d = 6 s``, eq. (14)) can be
flown through the same SITL as the NPS AUV II: :class:`sim.core.SimCore` feeds it the
*stern-plane* actuator position (rad) and reports ``y`` as depth (m), with every other
state zero and the attitude level.

Integration is exact for a zero-order-hold input: the input ``u_k`` is constant on
``[k·h, (k+1)·h)``; write ``d = (m + f)·h`` with integer ``m >= 0`` and ``0 <= f < 1``;
the delayed input on step ``k`` is ``u_{k−m−1}`` for the first ``f·h`` seconds and
``u_{k−m}`` for the rest, so::

    y_{k+1} = y_k + Kp · h · (f · u_{k−m−1} + (1 − f) · u_{k−m})

A delay line of ``m + 2`` past inputs holds the history (initialised with
``initial_input``, i.e. the plant was at rest at that input before t = 0). A dead time
that is not a whole number of steps is therefore still exact, not rounded.

The vehicle ``"ipdt"`` (profile :data:`ipi_mav.vehicles.IPDT`): :class:`IpdtVehicle`
is this plant as a :class:`sim.vehicles.base.Plant`, built by :func:`make_plant` with
``SimConfig.ipdt_kp`` and ``ipdt_dead_time_s``, starting at rest at
``initial_depth_m`` and ``heading_rad``. Position, attitude and rates stay zero/level;
the body heave velocity is the depth rate.
"""

from __future__ import annotations

import copy
import math
from collections import deque
from collections.abc import Sequence
from typing import TYPE_CHECKING

from ipi_mav.errors import ConfigError
from ipi_mav.validate import finite
from sim.environment import Environment
from sim.vehicles.base import PlantStart, StepFunction

if TYPE_CHECKING:
    from sim.config import SimConfig

__all__ = ["IpdtPlant", "IpdtVehicle", "make_plant"]



class IpdtPlant:
    """Stepping IPDT process with an exact ZOH delay line.

    Parameters
    ----------
    kp
        Process gain, output units per second per input unit (m/s of depth rate per rad
        of stern plane); finite and non-zero (negative = reverse acting).
    dead_time_s
        Dead time d, s, finite and >= 0.
    dt_s
        Fixed step h, s, finite and > 0.
    initial_output
        y at t = 0 (depth, m).
    initial_input
        The input the plant is assumed to have seen before t = 0 (fills the delay line).
    """

    __slots__ = ("_buf", "_dt_s", "_frac", "_kp", "_rate", "_steps", "_t_steps", "_y")

    def __init__(self, *, kp: float, dead_time_s: float, dt_s: float,
                 initial_output: float = 0.0, initial_input: float = 0.0) -> None:
        self._kp = finite("kp", kp)
        if self._kp == 0.0:
            raise ConfigError("kp=0.0 is invalid: an IPDT plant needs a non-zero gain")
        d = finite("dead_time_s", dead_time_s)
        if d < 0.0:
            raise ConfigError(f"dead_time_s={d!r} is invalid: must be >= 0 s")
        h = finite("dt_s", dt_s)
        if h <= 0.0:
            raise ConfigError(f"dt_s={h!r} is invalid: must be > 0 s")
        ratio = d / h
        m = round(ratio)
        if abs(ratio - m) <= 1e-9 * max(1.0, ratio):
            frac = 0.0  # a whole number of steps (up to round-off of d/h)
        else:
            m = math.floor(ratio)
            frac = ratio - m
        self._steps = int(m)
        self._frac = frac
        self._dt_s = h
        self._y = finite("initial_output", initial_output)
        u0 = finite("initial_input", initial_input)
        self._buf: deque[float] = deque([u0] * (self._steps + 2), maxlen=self._steps + 2)
        self._rate = self._kp * u0
        self._t_steps = 0

    @property
    def kp(self) -> float:
        """Process gain (output units / s per input unit)."""
        return self._kp

    @property
    def dead_time_s(self) -> float:
        """Dead time d, s (as ``(m + f)·h``)."""
        return (self._steps + self._frac) * self._dt_s

    @property
    def dt_s(self) -> float:
        """Fixed step h, s."""
        return self._dt_s

    @property
    def output(self) -> float:
        """Current output y (depth, m)."""
        return self._y

    @property
    def rate(self) -> float:
        """Mean output rate over the last step, (y_{k+1} − y_k)/h (depth rate, m/s)."""
        return self._rate

    @property
    def steps_taken(self) -> int:
        """Number of steps since construction."""
        return self._t_steps

    def copy(self) -> IpdtPlant:
        """An independent copy (the delay line is its only mutable member)."""
        dup = copy.copy(self)
        dup._buf = copy.copy(self._buf)
        return dup

    def step(self, u: float) -> float:
        """Hold input ``u`` for one step h and return the new output.

        Raises
        ------
        ConfigError
            If ``u`` is not finite (the state is left unchanged).
        """
        if not math.isfinite(u):
            raise ConfigError(f"u={u!r} is invalid: the IPDT plant input must be finite")
        buf = self._buf
        buf.append(u)
        f = self._frac
        delayed = buf[1] if f == 0.0 else f * buf[0] + (1.0 - f) * buf[1]
        self._rate = self._kp * delayed
        self._y += self._rate * self._dt_s
        self._t_steps += 1
        return self._y


class IpdtVehicle:
    """The IPDT plant as a :class:`sim.vehicles.base.Plant`: the stern-plane position
    (model input 1) drives the depth (state 2), whose rate is the heave velocity (state 8).
    """

    def __init__(self, config: SimConfig, dt_s: float) -> None:
        self._plant = IpdtPlant(kp=config.ipdt_kp, dead_time_s=config.ipdt_dead_time_s,
                                dt_s=dt_s, initial_output=config.initial_depth_m)
        x = [0.0] * 12
        x[2] = config.initial_depth_m
        x[5] = config.heading_rad
        self._x0 = x

    @property
    def backend(self) -> None:
        """None: one implementation."""
        return None

    @property
    def params(self) -> None:
        """None: the plant is its gain and dead time."""
        return None

    @property
    def plant(self) -> IpdtPlant:
        """The IPDT process."""
        return self._plant

    def start(self) -> PlantStart:
        """At rest at the initial depth and heading, planes at zero, no trim rpm."""
        return list(self._x0), 0.0, None

    def stepper(self) -> StepFunction:
        """One exact ZOH step of the process (the time, the step and ``env`` are unused)."""
        return self._step

    def _step(self, t_s: float, x: Sequence[float], u: Sequence[float], dt_s: float,
              env: Environment) -> list[float]:
        plant = self._plant
        out = list(x)
        out[2] = plant.step(u[1])
        out[8] = plant.rate
        return out

    def snapshot(self) -> object:
        """A copy of the process (its delay line)."""
        return self._plant.copy()

    def restore(self, snapshot: object) -> None:
        """Return to a :meth:`snapshot` (a copy of it: the snapshot stays reusable)."""
        if not isinstance(snapshot, IpdtPlant):
            raise ConfigError("not a snapshot of an IPDT plant")
        self._plant = snapshot.copy()


def make_plant(config: SimConfig, dt_s: float) -> IpdtVehicle:
    """The plant factory of ``"ipdt"``: the process of ``config`` with steps of ``dt_s``."""
    return IpdtVehicle(config, dt_s)
