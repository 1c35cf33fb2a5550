"""What the link emulator did: per-direction counters, delay samples and their snapshots.

The cores (:mod:`ipi_mav.link.realtime`, :mod:`ipi_mav.link.lockstep`) count into a
:class:`DirectionCounters` per direction and hand out frozen snapshots
(:class:`LinkStats`, with :class:`DirectionStats` and :class:`DelayStats`) whose
``to_dict`` is the statistics JSON ``ipi-mav link --stats-json`` writes.
Delays are kept exactly for the mean and maximum and in a seeded reservoir of
:data:`RESERVOIR` samples for the percentiles (bounded memory, reproducible).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ipi_mav.link.config import Direction

__all__ = [
    "RESERVOIR",
    "DelaySampler",
    "DelayStats",
    "DirectionCounters",
    "DirectionStats",
    "LinkStats",
    "LockstepStats",
]

#: Delay samples kept per statistic for the percentiles.
RESERVOIR = 200_000


@dataclass(frozen=True)
class DelayStats:
    """Summary of a sample of delays [s]; NaN fields when ``count`` is 0."""

    count: int
    mean_s: float
    p50_s: float
    p99_s: float
    max_s: float

    def to_dict(self) -> dict[str, float | int | None]:
        """JSON-ready dict (NaN -> None)."""
        return {k: (None if isinstance(v, float) and not math.isfinite(v) else v)
                for k, v in asdict(self).items()}


class DelaySampler:
    """Exact mean/max and a seeded reservoir of samples for percentiles (bounded memory)."""

    __slots__ = ("_rng", "count", "max", "samples", "total")

    def __init__(self, seed: list[int]) -> None:
        self._rng = np.random.default_rng(seed)
        self.samples: list[float] = []
        self.count = 0
        self.total = 0.0
        self.max = -math.inf

    def add(self, value: float) -> None:
        """Take one sample [s]."""
        self.count += 1
        self.total += value
        if value > self.max:
            self.max = value
        if len(self.samples) < RESERVOIR:
            self.samples.append(value)
        else:
            j = int(self._rng.integers(0, self.count))
            if j < RESERVOIR:
                self.samples[j] = value

    def summary(self) -> DelayStats:
        """Count, exact mean and maximum, reservoir percentiles (NaN when empty)."""
        if self.count == 0:
            nan = math.nan
            return DelayStats(count=0, mean_s=nan, p50_s=nan, p99_s=nan, max_s=nan)
        arr: NDArray[np.float64] = np.asarray(self.samples, dtype=np.float64)
        p50, p99 = np.percentile(arr, [50.0, 99.0])
        return DelayStats(count=self.count, mean_s=self.total / self.count, p50_s=float(p50),
                          p99_s=float(p99), max_s=self.max)


@dataclass(frozen=True)
class DirectionStats:
    """What one direction did (a snapshot).

    Attributes
    ----------
    packets_in, packets_out, bytes_in, bytes_out : int
        Datagrams and bytes pushed in and popped out (duplicates count out).
    dropped_loss, dropped_burst, dropped_queue : int
        Drops by cause: Bernoulli loss, Gilbert–Elliott loss, queue overflow.
    duplicated, reordered : int
        Extra copies made; datagrams selected for reordering.
    in_flight : int
        Datagrams scheduled but not yet popped.
    max_queue_bytes : int
        Largest serializer backlog seen [bytes].
    delay : DelayStats
        Delay applied, scheduled delivery minus push time [s] (lockstep: the
        actuator hold in sim seconds).
    late : DelayStats
        Pop time minus scheduled delivery [s]: how late the shell's clock
        released datagrams (real time only; the emulator's own error).
    """

    direction: str
    packets_in: int
    packets_out: int
    bytes_in: int
    bytes_out: int
    dropped_loss: int
    dropped_burst: int
    dropped_queue: int
    duplicated: int
    reordered: int
    in_flight: int
    max_queue_bytes: int
    delay: DelayStats
    late: DelayStats

    @property
    def dropped(self) -> int:
        """All drops."""
        return self.dropped_loss + self.dropped_burst + self.dropped_queue

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict."""
        out = {k: v for k, v in asdict(self).items() if k not in ("delay", "late")}
        out["dropped"] = self.dropped
        out["delay"] = self.delay.to_dict()
        out["late"] = self.late.to_dict()
        return out

    def summary_line(self) -> str:
        """One human line, e.g. for the exit report."""

        def ms(x: float) -> str:
            return "-" if not math.isfinite(x) else f"{x * 1e3:.3f}"

        d, lt = self.delay, self.late
        return (
            f"{self.direction}: in {self.packets_in} out {self.packets_out} "
            f"dropped {self.dropped} (loss {self.dropped_loss} burst {self.dropped_burst} "
            f"queue {self.dropped_queue}) dup {self.duplicated} reorder {self.reordered} "
            f"delay ms mean {ms(d.mean_s)} p50 {ms(d.p50_s)} p99 {ms(d.p99_s)} "
            f"late ms p50 {ms(lt.p50_s)} p99 {ms(lt.p99_s)}"
        )


@dataclass(frozen=True)
class LockstepStats:
    """Lockstep bookkeeping (see :class:`~ipi_mav.link.lockstep.LockstepLinkCore`).

    Attributes
    ----------
    k_steps : int
        Nominal actuator hold [sim steps].
    sensor_steps : int
        HIL_SENSOR (id 0) messages seen.
    replies : int
        Actuator messages sent to the sim (one per answered sensor message).
    initial_replies : int
        Replies sent before any command was released (the ``initial`` answer).
    repeated_replies : int
        Replies that repeated the last released command (nothing new was due).
    resent_sensors : int
        Sensor messages re-sent by the sim with the same ``time_usec``.
    unanswered_sensors : int
        Sensor messages the autopilot never answered before the next one.
    stray_actuators : int
        Actuator messages with no sensor message waiting (dropped).
    passthrough : int
        Other datagrams relayed at once, unchanged.
    """

    k_steps: int
    sensor_steps: int
    replies: int
    initial_replies: int
    repeated_replies: int
    resent_sensors: int
    unanswered_sensors: int
    stray_actuators: int
    passthrough: int


@dataclass(frozen=True)
class LinkStats:
    """Snapshot of both directions (and the lockstep bookkeeping in lockstep mode)."""

    mode: str
    seed: int
    up: DirectionStats
    down: DirectionStats
    lockstep: LockstepStats | None = None

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict."""
        return {
            "mode": self.mode,
            "seed": self.seed,
            "up": self.up.to_dict(),
            "down": self.down.to_dict(),
            "lockstep": None if self.lockstep is None else asdict(self.lockstep),
        }

    def summary_lines(self) -> list[str]:
        """One line per direction (plus one for lockstep)."""
        lines = [self.up.summary_line(), self.down.summary_line()]
        if self.lockstep is not None:
            ls = self.lockstep
            lines.append(
                f"lockstep: k {ls.k_steps} steps {ls.sensor_steps} replies {ls.replies} "
                f"initial {ls.initial_replies} "
                f"repeated {ls.repeated_replies} resent {ls.resent_sensors} "
                f"unanswered {ls.unanswered_sensors} stray {ls.stray_actuators}"
            )
        return lines


class DirectionCounters:
    """Mutable per-direction counters behind :class:`DirectionStats`."""

    __slots__ = ("bytes_in", "bytes_out", "delay", "dropped_burst", "dropped_loss",
                 "dropped_queue", "duplicated", "late", "max_queue_bytes", "packets_in",
                 "packets_out", "reordered")

    def __init__(self, seed: int, index: int) -> None:
        self.packets_in = self.packets_out = self.bytes_in = self.bytes_out = 0
        self.dropped_loss = self.dropped_burst = self.dropped_queue = 0
        self.duplicated = self.reordered = 0
        self.max_queue_bytes = 0
        self.delay = DelaySampler([seed, index, 1])
        self.late = DelaySampler([seed, index, 2])

    def snapshot(self, direction: Direction, in_flight: int) -> DirectionStats:
        """The frozen statistics of ``direction`` now, with ``in_flight`` datagrams held."""
        return DirectionStats(
            direction=direction.value, packets_in=self.packets_in, packets_out=self.packets_out,
            bytes_in=self.bytes_in, bytes_out=self.bytes_out, dropped_loss=self.dropped_loss,
            dropped_burst=self.dropped_burst, dropped_queue=self.dropped_queue,
            duplicated=self.duplicated, reordered=self.reordered, in_flight=in_flight,
            max_queue_bytes=self.max_queue_bytes, delay=self.delay.summary(),
            late=self.late.summary(),
        )
