"""Depth and speed setpoint schedules: ``--depth-steps 0:20,60:30``, ``--speed-steps``.

A schedule is a piecewise-constant depth target in **sim time**: a sorted list
of ``(time_s, depth_m)`` steps, each holding from its time until the next.
``0:20,60:30`` means "from t = 0 s the target is 20 m, from t = 60 s it is
30 m". Depth is positive down (NED ``z``), in metres below the surface.

Before the first step (when it starts after t = 0) the schedule has no target:
:meth:`DepthSchedule.target_at` returns ``None`` and the autopilot holds the
depth it measures when it engages (bumpless, see :mod:`ipi_mav.autopilot.core`).
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Literal

from ipi_mav.errors import ConfigError

__all__ = ["MAX_DEPTH_M", "MAX_SPEED_M_S", "DepthSchedule", "DepthStep", "SpeedSchedule",
           "SpeedStep", "parse_depth_steps", "parse_speed_steps", "sim_surge"]

#: Deepest target a schedule accepts [m]. The NPS AUV II is rated to far less;
#: this only catches typos (``2000`` for ``20.00``) before a run starts.
MAX_DEPTH_M = 1000.0


@dataclass(frozen=True)
class DepthStep:
    """One step of a schedule: from ``time_s`` (sim time) on, hold ``depth_m``.

    Parameters
    ----------
    time_s
        Sim time at which the step takes effect [s], finite and >= 0.
    depth_m
        Target depth [m], positive down, in ``[0, MAX_DEPTH_M]``.
    """

    time_s: float
    depth_m: float

    def __post_init__(self) -> None:
        if not (math.isfinite(self.time_s) and self.time_s >= 0.0):
            raise ConfigError(
                f"depth step time_s={self.time_s!r} is invalid: it must be a finite time >= 0 s"
            )
        if not (math.isfinite(self.depth_m) and 0.0 <= self.depth_m <= MAX_DEPTH_M):
            raise ConfigError(
                f"depth step depth_m={self.depth_m!r} is invalid: it must be a finite depth "
                f"in [0, {MAX_DEPTH_M:g}] m (positive down)"
            )


@dataclass(frozen=True)
class DepthSchedule:
    """A piecewise-constant depth target over sim time.

    Parameters
    ----------
    steps
        The steps, strictly increasing in ``time_s``; at least one.
    """

    steps: tuple[DepthStep, ...]

    def __post_init__(self) -> None:
        if not self.steps:
            raise ConfigError("depth schedule steps=() is empty: give at least one TIME:DEPTH step")
        for prev, nxt in zip(self.steps, self.steps[1:], strict=False):
            if nxt.time_s <= prev.time_s:
                raise ConfigError(
                    f"depth schedule times must increase strictly: {nxt.time_s:g} s follows "
                    f"{prev.time_s:g} s"
                )

    @classmethod
    def from_pairs(cls, pairs: Iterable[tuple[float, float]]) -> DepthSchedule:
        """Build from ``(time_s, depth_m)`` pairs (validated like :func:`parse_depth_steps`)."""
        return cls(tuple(DepthStep(float(t), float(d)) for t, d in pairs))

    @classmethod
    def constant(cls, depth_m: float) -> DepthSchedule:
        """A schedule that holds ``depth_m`` from t = 0 s."""
        return cls((DepthStep(0.0, float(depth_m)),))

    @property
    def times_s(self) -> tuple[float, ...]:
        """Step times [s]."""
        return tuple(s.time_s for s in self.steps)

    @property
    def end_time_s(self) -> float:
        """Time of the last step [s]."""
        return self.steps[-1].time_s

    def target_at(self, time_s: float) -> float | None:
        """Target depth [m] at sim time ``time_s`` [s], or ``None`` before the first step."""
        idx = bisect.bisect_right(self.times_s, time_s) - 1
        if idx < 0:
            return None
        return self.steps[idx].depth_m

    def to_text(self) -> str:
        """The ``--depth-steps`` form, e.g. ``'0:20,60:30'`` (round-trips through the parser)."""
        return ",".join(f"{s.time_s!r}:{s.depth_m!r}" for s in self.steps)


def parse_depth_steps(text: str | Sequence[str]) -> DepthSchedule:
    """Parse ``"T:D,T:D,..."`` (seconds of sim time : metres of depth) into a schedule.

    Parameters
    ----------
    text
        The option value, e.g. ``"0:20,60:30"``; whitespace is ignored. A sequence
        of strings is joined with commas (for a repeated option).

    Returns
    -------
    DepthSchedule

    Raises
    ------
    ConfigError
        On a malformed item, a non-finite or negative number, a depth outside
        ``[0, MAX_DEPTH_M]`` or times that do not increase strictly.
    """
    if not isinstance(text, str):
        text = ",".join(text)
    items = [item.strip() for item in text.split(",")]
    if not text.strip() or any(not item for item in items):
        raise ConfigError(
            f"--depth-steps {text!r} is malformed: give TIME_S:DEPTH_M items separated by "
            "commas, e.g. 0:20,60:30"
        )
    steps: list[DepthStep] = []
    for item in items:
        parts = item.split(":")
        if len(parts) != 2:
            raise ConfigError(
                f"--depth-steps item {item!r} is malformed: expected TIME_S:DEPTH_M, e.g. 60:30"
            )
        try:
            time_s, depth_m = float(parts[0]), float(parts[1])
        except ValueError:
            raise ConfigError(
                f"--depth-steps item {item!r} is not numeric: expected TIME_S:DEPTH_M, e.g. 60:30"
            ) from None
        steps.append(DepthStep(time_s, depth_m))
    return DepthSchedule(tuple(steps))


#: Fastest speed target a speed schedule accepts [m/s] (the surge loop's range).
MAX_SPEED_M_S = 3.0


@dataclass(frozen=True)
class SpeedStep:
    """One step of a speed schedule: from ``time_s`` (sim time) on, the surge target is
    ``speed_m_s`` [m/s] in ``[0, MAX_SPEED_M_S]``."""

    time_s: float
    speed_m_s: float

    def __post_init__(self) -> None:
        if not (math.isfinite(self.time_s) and self.time_s >= 0.0):
            raise ConfigError(f"speed step time_s={self.time_s!r} is invalid: it must be a "
                              "finite time >= 0 s")
        if not (math.isfinite(self.speed_m_s) and 0.0 <= self.speed_m_s <= MAX_SPEED_M_S):
            raise ConfigError(f"speed step speed_m_s={self.speed_m_s!r} is invalid: it must "
                              f"be in [0, {MAX_SPEED_M_S:g}] m/s")


@dataclass(frozen=True)
class SpeedSchedule:
    """A piecewise-constant surge-speed target over sim time (``--speed-steps 0:0.8,100:1.5``).

    The commander sets the surge loop's target from it at each control update
    (:meth:`ipi_mav.autopilot.commander.Commander.advance`), as DO_CHANGE_SPEED would.
    """

    steps: tuple[SpeedStep, ...]

    def __post_init__(self) -> None:
        if not self.steps:
            raise ConfigError("speed schedule steps=() is empty: give at least one "
                              "TIME:SPEED step")
        for prev, nxt in zip(self.steps, self.steps[1:], strict=False):
            if nxt.time_s <= prev.time_s:
                raise ConfigError(f"speed schedule times must increase strictly: "
                                  f"{nxt.time_s:g} s follows {prev.time_s:g} s")

    @property
    def first_speed_m_s(self) -> float:
        """The first step's speed [m/s]."""
        return self.steps[0].speed_m_s

    def target_at(self, time_s: float) -> float | None:
        """Speed target [m/s] at sim time ``time_s`` [s], or ``None`` before the first step."""
        idx = bisect.bisect_right([s.time_s for s in self.steps], time_s) - 1
        return None if idx < 0 else self.steps[idx].speed_m_s

    def to_text(self) -> str:
        """The ``--speed-steps`` form, e.g. ``'0.0:0.8,100.0:1.5'``."""
        return ",".join(f"{s.time_s!r}:{s.speed_m_s!r}" for s in self.steps)


def parse_speed_steps(text: str) -> SpeedSchedule:
    """Parse ``"T:U,T:U,..."`` (seconds of sim time : m/s) into a :class:`SpeedSchedule`.

    ConfigError on a malformed item, a non-finite or negative number, a speed outside
    ``[0, MAX_SPEED_M_S]`` or times that do not increase strictly.
    """
    items = [item.strip() for item in text.split(",")]
    if not text.strip() or any(not item for item in items):
        raise ConfigError(f"--speed-steps {text!r} is malformed: give TIME_S:SPEED_M_S items "
                          "separated by commas, e.g. 0:0.8,100:1.5")
    steps: list[SpeedStep] = []
    for item in items:
        parts = item.split(":")
        try:
            if len(parts) != 2:
                raise ValueError
            time_s, speed = float(parts[0]), float(parts[1])
        except ValueError:
            raise ConfigError(f"--speed-steps item {item!r} is malformed: expected "
                              "TIME_S:SPEED_M_S, e.g. 100:1.5") from None
        steps.append(SpeedStep(time_s, speed))
    return SpeedSchedule(tuple(steps))


def sim_surge(schedule: SpeedSchedule | None, held_m_s: float, *,
              free_ok: bool = True) -> tuple[Literal["hold", "free"], float]:
    """The simulator's surge mode and initial speed [m/s] for a run: held at ``held_m_s``
    without a speed schedule; with one (and a vehicle with surge, ``free_ok``) free, driven
    by the propeller through the autopilot's surge loop, from the first step's speed."""
    if schedule is None:
        return "hold", held_m_s
    return ("free" if free_ok else "hold"), schedule.first_speed_m_s
