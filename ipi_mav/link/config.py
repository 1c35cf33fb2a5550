"""The link emulator's configuration: the two directions, their impairments, seed and mode.

A link has two independent directions (:class:`Direction`): ``up`` carries what
arrives on the emulator's *listen* endpoint towards its *forward* endpoint,
``down`` carries the replies back. Each direction has its own
:class:`DirectionConfig`; :class:`LinkConfig` holds both, the seed and the clock
mode (``realtime``: :class:`~ipi_mav.link.realtime.LinkCore`, ``lockstep``:
:class:`~ipi_mav.link.lockstep.LockstepLinkCore`). Values are checked with
:mod:`ipi_mav.validate` (a bad one raises :class:`~ipi_mav.errors.ConfigError`
naming the field).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Literal

from ipi_mav.errors import ConfigError
from ipi_mav.validate import in_range, probability

__all__ = [
    "LOCKSTEP_INITIAL",
    "Direction",
    "DirectionConfig",
    "JitterDistribution",
    "LinkConfig",
    "LinkMode",
    "LockstepInitial",
]

JitterDistribution = Literal["normal", "uniform", "exponential"]
LinkMode = Literal["realtime", "lockstep"]
LockstepInitial = Literal["hold", "first", "neutral"]
#: The lockstep core's choices of answer for the first k steps.
LOCKSTEP_INITIAL = ("hold", "first", "neutral")

_JITTER_DISTRIBUTIONS = ("normal", "uniform", "exponential")
_MAX_DELAY_S = 3600.0


class Direction(StrEnum):
    """Direction of travel: ``up`` = listen endpoint -> forward endpoint, ``down`` = replies."""

    UP = "up"
    DOWN = "down"

    @property
    def opposite(self) -> Direction:
        """The other direction."""
        return Direction.DOWN if self is Direction.UP else Direction.UP


@dataclass(frozen=True)
class DirectionConfig:
    """Impairments of one direction of the link.

    Parameters
    ----------
    delay_s : float
        Constant one-way delay [s], 0..3600. In lockstep the two directions'
        delays add up to the actuator hold (see :class:`LockstepLinkCore`).
    jitter_s : float
        Standard deviation of the delay variation [s], 0..3600 (see
        ``jitter_distribution``).
    jitter_distribution : {"normal", "uniform", "exponential"}
        ``normal``: truncated normal, symmetric at ±min(3σ, delay_s), mean
        exactly ``delay_s`` (its standard deviation is slightly below σ:
        0.987σ at 3σ, less when ``delay_s`` < 3σ). ``uniform``: on
        ±min(√3σ, delay_s). ``exponential``: ``delay_s`` is the minimum and the
        excess is exponential with mean σ (a queueing-like right tail).
    jitter_reorders : bool
        If true, jitter may reorder datagrams (netem-like); by default delivery
        is FIFO: ``max(previous delivery, send + delay + jitter)``.
    loss : float
        Bernoulli loss probability per datagram, 0..1.
    ge_p, ge_r : float
        Gilbert–Elliott transition probabilities per datagram, good→bad and
        bad→good, 0..1; the chain is off while ``ge_p`` is 0. ``ge_r`` must be
        > 0 when ``ge_p`` > 0 (else the link dies for ever).
    ge_loss_good, ge_loss_bad : float
        Loss probability in the good and the bad state, 0..1.
    duplicate : float
        Probability that a delivered datagram is delivered twice, 0..1.
    reorder : float
        Probability that a datagram is held back by ``reorder_delay_s`` and
        overtaken by those behind it, 0..1.
    reorder_delay_s : float
        Extra delay of a reordered datagram [s], 0..3600; must be > 0 when
        ``reorder`` > 0.
    bandwidth_bytes_s : float or None
        Serialization rate [bytes/s] (> 0), or ``None`` for no cap.
    queue_bytes : int
        Capacity of the drop-tail queue in front of the serializer [bytes], >= 1.
    overhead_bytes : int
        Bytes added to each datagram's size for serialization (e.g. 28 for
        IPv4 + UDP headers), 0..65535.
    """

    delay_s: float = 0.0
    jitter_s: float = 0.0
    jitter_distribution: JitterDistribution = "normal"
    jitter_reorders: bool = False
    loss: float = 0.0
    ge_p: float = 0.0
    ge_r: float = 1.0
    ge_loss_good: float = 0.0
    ge_loss_bad: float = 1.0
    duplicate: float = 0.0
    reorder: float = 0.0
    reorder_delay_s: float = 0.0
    bandwidth_bytes_s: float | None = None
    queue_bytes: int = 65536
    overhead_bytes: int = 0

    def __post_init__(self) -> None:
        in_range("delay_s", self.delay_s, 0.0, _MAX_DELAY_S, "s")
        in_range("jitter_s", self.jitter_s, 0.0, _MAX_DELAY_S, "s")
        if self.jitter_distribution not in _JITTER_DISTRIBUTIONS:
            raise ConfigError(
                f"jitter_distribution={self.jitter_distribution!r} is unknown; "
                f"use one of {', '.join(_JITTER_DISTRIBUTIONS)}"
            )
        for name in ("loss", "ge_p", "ge_r", "ge_loss_good", "ge_loss_bad", "duplicate",
                     "reorder"):
            probability(name, getattr(self, name))
        if self.ge_p > 0.0 and self.ge_r == 0.0:
            raise ConfigError("ge_r=0 with ge_p>0 never leaves the bad state; use ge_r in (0, 1]")
        in_range("reorder_delay_s", self.reorder_delay_s, 0.0, _MAX_DELAY_S, "s")
        if self.reorder > 0.0 and self.reorder_delay_s == 0.0:
            raise ConfigError(
                f"reorder={self.reorder} needs reorder_delay_s > 0 (the extra hold of a "
                "reordered datagram); set it, e.g. to a few packet intervals"
            )
        bw = self.bandwidth_bytes_s
        if bw is not None and not (math.isfinite(bw) and bw > 0.0):
            raise ConfigError(f"bandwidth_bytes_s={bw!r} is out of range; use > 0, or None")
        if not 1 <= self.queue_bytes <= 2**31:
            raise ConfigError(f"queue_bytes={self.queue_bytes} is out of range; use 1..2**31")
        if not 0 <= self.overhead_bytes <= 65535:
            raise ConfigError(f"overhead_bytes={self.overhead_bytes} is out of range; use 0..65535")

    @property
    def mean_loss(self) -> float:
        """Expected loss fraction from ``loss`` and the Gilbert–Elliott chain (no queue drops)."""
        if self.ge_p > 0.0:
            p_bad = self.ge_p / (self.ge_p + self.ge_r)
            ge = (1.0 - p_bad) * self.ge_loss_good + p_bad * self.ge_loss_bad
        else:
            ge = self.ge_loss_good
        return 1.0 - (1.0 - self.loss) * (1.0 - ge)

    @property
    def is_identity(self) -> bool:
        """True when this direction changes nothing (a pure relay)."""
        return self == DirectionConfig()


@dataclass(frozen=True)
class LinkConfig:
    """Both directions, the seed and the clock mode of a link emulator.

    Parameters
    ----------
    up, down : DirectionConfig
        Impairments of the listen→forward and the forward→listen directions.
    seed : int
        Seed, >= 0; direction ``up`` uses ``default_rng([seed, 0])``, ``down``
        ``default_rng([seed, 1])``.
    mode : {"realtime", "lockstep"}
        ``realtime``: :class:`LinkCore`, delays in the caller's clock.
        ``lockstep``: :class:`LockstepLinkCore`, delays in whole sim steps.
    step_s : float or None
        The sim's step [s] (lockstep only, required there, 1e-6..10): the
        actuator hold is ``k = round((up.delay_s + down.delay_s) / step_s)``.
    """

    up: DirectionConfig = field(default_factory=DirectionConfig)
    down: DirectionConfig = field(default_factory=DirectionConfig)
    seed: int = 0
    mode: LinkMode = "realtime"
    step_s: float | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.seed, int) or self.seed < 0:
            raise ConfigError(f"seed={self.seed!r} is out of range; use an integer >= 0")
        if self.mode not in ("realtime", "lockstep"):
            raise ConfigError(f"mode={self.mode!r} is unknown; use 'realtime' or 'lockstep'")
        if self.mode == "lockstep":
            st = self.step_s
            if st is None or not (math.isfinite(st) and 1e-6 <= st <= 10.0):
                raise ConfigError(
                    f"step_s={st!r} is out of range for lockstep; give the sim step in "
                    "seconds, 1e-6..10 (e.g. 0.01 for a 100 Hz sim)"
                )
            for name in ("up", "down"):
                d: DirectionConfig = getattr(self, name)
                for attr in ("duplicate", "reorder"):
                    if getattr(d, attr) != 0.0:
                        raise ConfigError(
                            f"{name}.{attr}={getattr(d, attr)} has no meaning in lockstep "
                            "(the sim gets exactly one actuator message per sensor message); "
                            "set it to 0 or use mode='realtime'"
                        )
                if d.bandwidth_bytes_s is not None:
                    raise ConfigError(
                        f"{name}.bandwidth_bytes_s={d.bandwidth_bytes_s} has no meaning in "
                        "lockstep (no wall clock); remove it or use mode='realtime'"
                    )
                if d.jitter_reorders:
                    raise ConfigError(
                        f"{name}.jitter_reorders=True is not supported in lockstep; "
                        "set it to False or use mode='realtime'"
                    )
        elif self.step_s is not None and not (math.isfinite(self.step_s) and self.step_s > 0):
            raise ConfigError(f"step_s={self.step_s!r} is out of range; use > 0 or None")

    def direction(self, direction: Direction) -> DirectionConfig:
        """The configuration of ``direction``."""
        return self.up if direction is Direction.UP else self.down

    @property
    def lockstep_k(self) -> int:
        """Nominal actuator hold in sim steps, ``round(total delay / step_s)`` (lockstep)."""
        if self.step_s is None:
            raise ConfigError("lockstep_k needs step_s; set step_s to the sim step in seconds")
        return round((self.up.delay_s + self.down.delay_s) / self.step_s)
