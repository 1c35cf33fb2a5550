"""The link emulator's sans-IO core: impairments of a datagram link, no sockets, no clocks.

A link has two independent directions (:class:`Direction`): ``up`` carries what
arrives on the emulator's *listen* endpoint towards its *forward* endpoint,
``down`` carries the replies back. Each direction has its own
:class:`DirectionConfig` and its own random generator
(``numpy.random.default_rng([seed, 0])`` for up, ``[seed, 1]`` for down), so
the two directions never share a random stream and a run is reproducible for
a seed.

Two cores share one interface (``push``, ``pop_due``, ``next_due_s``,
``stats``):

* :class:`LinkCore` (real time): every datagram gets a delivery time in the
  caller's clock (seconds); the shell holds it until then.
* :class:`LockstepLinkCore` (lockstep): decodes the PX4 simulator messages
  (HIL_SENSOR, HIL_ACTUATOR_CONTROLS) and delays the actuator commands by a
  whole number of sim steps, answering every sensor message with exactly one
  actuator message, so the sim's lockstep contract holds and the result is a
  dead time in *sim* time, independent of the wall clock.

Real-time pipeline, per datagram and direction (``docs/link.md`` has the full
rationale):

1. seven uniform numbers are drawn, always, whatever the outcome (common random
   numbers: packet *i* gets the same jitter whether or not the loss settings
   change, which keeps sweeps comparable);
2. **bandwidth** (optional): a serializer of ``bandwidth_bytes_s`` behind a
   drop-tail queue of ``queue_bytes``; transmission ends at
   ``max(now, link_free) + (size + overhead_bytes) / bandwidth``; a datagram
   that does not fit in the queue is dropped (cause ``queue``);
3. **loss**: Bernoulli with probability ``loss`` (cause ``loss``), and the
   Gilbert–Elliott chain (cause ``burst``): before each datagram the state moves
   good→bad with probability ``ge_p`` and bad→good with ``ge_r``, then the
   datagram is lost with ``ge_loss_good`` or ``ge_loss_bad``. Stationary
   P(bad) = p/(p+r), mean bad sojourn 1/r datagrams;
4. **delay and jitter**: ``t = t_tx + delay_s + J`` where J is drawn from
   ``jitter_distribution`` with standard deviation ``jitter_s``:
   ``normal`` (default) truncated symmetrically at ±min(3σ, delay_s), so the
   mean delay is exactly ``delay_s`` and nothing is delivered before it was
   sent; ``uniform`` on ±min(√3σ, delay_s); ``exponential``: delay_s is the
   floor and J ~ Exp(mean σ), so the mean is delay_s + σ;
5. **FIFO**: unless ``jitter_reorders`` is set, the delivery time is
   ``max(previous FIFO delivery, t)``, so jitter alone never reorders;
6. **reordering**: with probability ``reorder`` a datagram gets
   ``reorder_delay_s`` extra and is exempt from the FIFO clamp, so the
   datagrams behind it overtake it;
7. **duplication**: with probability ``duplicate`` a copy follows the original
   through stage 4–5 with its own jitter (the copy uses no bandwidth).
"""

from __future__ import annotations

import heapq
import math
from collections import deque
from dataclasses import asdict, dataclass, field
from enum import StrEnum
from statistics import NormalDist
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from ipi_mav.errors import ConfigError

__all__ = [
    "DelayStats",
    "Direction",
    "DirectionConfig",
    "DirectionStats",
    "LinkConfig",
    "LinkCore",
    "LinkStats",
    "LockstepInitial",
    "LockstepLinkCore",
    "LockstepStats",
    "make_core",
]

JitterDistribution = Literal["normal", "uniform", "exponential"]
LinkMode = Literal["realtime", "lockstep"]
LockstepInitial = Literal["hold", "first", "neutral"]
_LOCKSTEP_INITIAL = ("hold", "first", "neutral")

_JITTER_DISTRIBUTIONS = ("normal", "uniform", "exponential")
_MAX_DELAY_S = 3600.0
_N_DRAWS = 7  # uniform numbers drawn per datagram, whatever happens to it
_RESERVOIR = 200_000  # delay samples kept for percentiles
_STD_NORMAL = NormalDist()


class Direction(StrEnum):
    """Direction of travel: ``up`` = listen endpoint -> forward endpoint, ``down`` = replies."""

    UP = "up"
    DOWN = "down"

    @property
    def opposite(self) -> Direction:
        """The other direction."""
        return Direction.DOWN if self is Direction.UP else Direction.UP


def _check_prob(name: str, value: float) -> None:
    if not (math.isfinite(value) and 0.0 <= value <= 1.0):
        raise ConfigError(f"{name}={value!r} is not a probability; use 0..1")


def _check_nonneg(name: str, value: float, upper: float) -> None:
    if not (math.isfinite(value) and 0.0 <= value <= upper):
        raise ConfigError(f"{name}={value!r} is out of range; use 0..{upper:g}")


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
        _check_nonneg("delay_s", self.delay_s, _MAX_DELAY_S)
        _check_nonneg("jitter_s", self.jitter_s, _MAX_DELAY_S)
        if self.jitter_distribution not in _JITTER_DISTRIBUTIONS:
            raise ConfigError(
                f"jitter_distribution={self.jitter_distribution!r} is unknown; "
                f"use one of {', '.join(_JITTER_DISTRIBUTIONS)}"
            )
        for name in ("loss", "ge_p", "ge_r", "ge_loss_good", "ge_loss_bad", "duplicate",
                     "reorder"):
            _check_prob(name, getattr(self, name))
        if self.ge_p > 0.0 and self.ge_r == 0.0:
            raise ConfigError("ge_r=0 with ge_p>0 never leaves the bad state; use ge_r in (0, 1]")
        _check_nonneg("reorder_delay_s", self.reorder_delay_s, _MAX_DELAY_S)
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


# ----------------------------------------------------------------------------- statistics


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


class _Sampler:
    """Exact mean/max and a seeded reservoir of samples for percentiles (bounded memory)."""

    __slots__ = ("_rng", "count", "max", "samples", "total")

    def __init__(self, seed: list[int]) -> None:
        self._rng = np.random.default_rng(seed)
        self.samples: list[float] = []
        self.count = 0
        self.total = 0.0
        self.max = -math.inf

    def add(self, value: float) -> None:
        self.count += 1
        self.total += value
        if value > self.max:
            self.max = value
        if len(self.samples) < _RESERVOIR:
            self.samples.append(value)
        else:
            j = int(self._rng.integers(0, self.count))
            if j < _RESERVOIR:
                self.samples[j] = value

    def summary(self) -> DelayStats:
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
    """Lockstep bookkeeping (see :class:`LockstepLinkCore`).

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


class _Counters:
    """Mutable per-direction counters behind :class:`DirectionStats`."""

    __slots__ = ("bytes_in", "bytes_out", "delay", "dropped_burst", "dropped_loss",
                 "dropped_queue", "duplicated", "late", "max_queue_bytes", "packets_in",
                 "packets_out", "reordered")

    def __init__(self, seed: int, index: int) -> None:
        self.packets_in = self.packets_out = self.bytes_in = self.bytes_out = 0
        self.dropped_loss = self.dropped_burst = self.dropped_queue = 0
        self.duplicated = self.reordered = 0
        self.max_queue_bytes = 0
        self.delay = _Sampler([seed, index, 1])
        self.late = _Sampler([seed, index, 2])

    def snapshot(self, direction: Direction, in_flight: int) -> DirectionStats:
        return DirectionStats(
            direction=direction.value, packets_in=self.packets_in, packets_out=self.packets_out,
            bytes_in=self.bytes_in, bytes_out=self.bytes_out, dropped_loss=self.dropped_loss,
            dropped_burst=self.dropped_burst, dropped_queue=self.dropped_queue,
            duplicated=self.duplicated, reordered=self.reordered, in_flight=in_flight,
            max_queue_bytes=self.max_queue_bytes, delay=self.delay.summary(),
            late=self.late.summary(),
        )


# ----------------------------------------------------------------------------- random stages


def _jitter(cfg: DirectionConfig, u: float) -> float:
    """Jitter [s] from one uniform number ``u`` in [0, 1), by inverse CDF (one draw, no loop)."""
    sigma = cfg.jitter_s
    if sigma == 0.0:
        return 0.0
    dist = cfg.jitter_distribution
    if dist == "exponential":
        return -sigma * math.log1p(-u)
    if dist == "uniform":
        half = min(math.sqrt(3.0) * sigma, cfg.delay_s)
        return (2.0 * u - 1.0) * half
    cut = min(3.0 * sigma, cfg.delay_s) / sigma
    if cut == 0.0:
        return 0.0
    lo = _STD_NORMAL.cdf(-cut)
    p = lo + u * (1.0 - 2.0 * lo)
    return sigma * _STD_NORMAL.inv_cdf(min(max(p, 1e-300), 1.0 - 1e-16))


class _GilbertElliott:
    """Two-state loss chain, one transition per datagram."""

    __slots__ = ("bad", "cfg")

    def __init__(self, cfg: DirectionConfig) -> None:
        self.cfg = cfg
        self.bad = False

    def lost(self, u_transition: float, u_loss: float) -> bool:
        cfg = self.cfg
        if cfg.ge_p > 0.0:
            if self.bad:
                if u_transition < cfg.ge_r:
                    self.bad = False
            elif u_transition < cfg.ge_p:
                self.bad = True
        p_loss = cfg.ge_loss_bad if self.bad else cfg.ge_loss_good
        return u_loss < p_loss


def _direction_rng(seed: int, direction: Direction) -> np.random.Generator:
    return np.random.default_rng([seed, 0 if direction is Direction.UP else 1])


# ----------------------------------------------------------------------------- real time


class _RealtimeDirection:
    __slots__ = ("cfg", "counters", "fifo_due_s", "ge", "link_free_s", "rng")

    def __init__(self, cfg: DirectionConfig, seed: int, direction: Direction) -> None:
        self.cfg = cfg
        self.rng = _direction_rng(seed, direction)
        self.ge = _GilbertElliott(cfg)
        self.counters = _Counters(seed, 0 if direction is Direction.UP else 1)
        self.fifo_due_s = -math.inf
        self.link_free_s = -math.inf


class LinkCore:
    """Real-time link emulator core: schedules each datagram's delivery; no sockets, no clocks.

    The caller owns the clock: it calls :meth:`push` with the arrival time,
    sleeps until :meth:`next_due_s`, and sends what :meth:`pop_due` returns.
    All times are seconds in the caller's (monotonic) clock.

    Parameters
    ----------
    config : LinkConfig
        Both directions and the seed (``mode`` must be ``"realtime"``).

    Examples
    --------
    >>> core = LinkCore(LinkConfig(up=DirectionConfig(delay_s=0.010)))
    >>> core.push(Direction.UP, b"hello", 1.0)
    >>> core.next_due_s()
    1.01
    >>> core.pop_due(1.005), core.pop_due(1.010)
    ([], [(<Direction.UP: 'up'>, b'hello')])
    """

    def __init__(self, config: LinkConfig) -> None:
        if config.mode != "realtime":
            raise ConfigError(f"LinkCore needs mode='realtime', got mode={config.mode!r}; "
                              "use LockstepLinkCore (or make_core) for lockstep")
        self.config = config
        self._dirs = {d: _RealtimeDirection(config.direction(d), config.seed, d)
                      for d in Direction}
        self._heap: list[tuple[float, int, Direction, bytes, float]] = []
        self._seq = 0
        self._in_flight = {Direction.UP: 0, Direction.DOWN: 0}

    def _schedule(self, direction: Direction, datagram: bytes, due_s: float,
                  push_s: float) -> None:
        heapq.heappush(self._heap, (due_s, self._seq, direction, datagram, push_s))
        self._seq += 1
        self._in_flight[direction] += 1

    def push(self, direction: Direction, datagram: bytes, now_s: float) -> None:
        """Take one datagram that arrived at ``now_s`` [s] travelling in ``direction``.

        It is dropped, or scheduled (once, or twice if duplicated) for
        :meth:`pop_due`; see the module docstring for the pipeline.
        """
        st = self._dirs[direction]
        cfg = st.cfg
        c = st.counters
        size = len(datagram)
        c.packets_in += 1
        c.bytes_in += size
        u = st.rng.random(_N_DRAWS)
        # 2. bandwidth: serializer behind a drop-tail queue
        t_tx = now_s
        bw = cfg.bandwidth_bytes_s
        if bw is not None:
            backlog = max(0.0, st.link_free_s - now_s) * bw
            wire = size + cfg.overhead_bytes
            if backlog + wire > cfg.queue_bytes:
                c.dropped_queue += 1
                st.ge.lost(float(u[1]), float(u[2]))  # the chain moves on regardless
                return
            c.max_queue_bytes = max(c.max_queue_bytes, math.ceil(backlog + wire))
            t_tx = max(now_s, st.link_free_s) + wire / bw
            st.link_free_s = t_tx
        # 3. loss: Bernoulli, then Gilbert–Elliott (its chain always advances)
        burst = st.ge.lost(float(u[1]), float(u[2]))
        if u[0] < cfg.loss:
            c.dropped_loss += 1
            return
        if burst:
            c.dropped_burst += 1
            return
        # 4.-6. delay, jitter, FIFO, reordering
        reordered = bool(u[4] < cfg.reorder)
        due = t_tx + cfg.delay_s + _jitter(cfg, float(u[5]))
        if reordered:
            c.reordered += 1
            due += cfg.reorder_delay_s
        elif not cfg.jitter_reorders:
            due = max(due, st.fifo_due_s)
            st.fifo_due_s = due
        self._schedule(direction, datagram, due, now_s)
        # 7. duplication: a copy with its own jitter, behind the original
        if u[3] < cfg.duplicate:
            c.duplicated += 1
            due2 = t_tx + cfg.delay_s + _jitter(cfg, float(u[6]))
            if reordered:
                due2 += cfg.reorder_delay_s
            if not cfg.jitter_reorders:
                due2 = max(due2, due)
                if not reordered:
                    st.fifo_due_s = due2
            self._schedule(direction, datagram, due2, now_s)

    def next_due_s(self) -> float | None:
        """Earliest scheduled delivery time [s], or ``None`` when nothing is in flight."""
        return self._heap[0][0] if self._heap else None

    def pop_due(self, now_s: float) -> list[tuple[Direction, bytes]]:
        """Remove and return every datagram due at or before ``now_s`` [s], in delivery order.

        The lateness ``now_s - due`` of each is recorded in the ``late`` statistics.
        """
        heap = self._heap
        out: list[tuple[Direction, bytes]] = []
        while heap and heap[0][0] <= now_s:
            due, _, direction, datagram, push_s = heapq.heappop(heap)
            c = self._dirs[direction].counters
            c.packets_out += 1
            c.bytes_out += len(datagram)
            c.delay.add(due - push_s)
            c.late.add(now_s - due)
            self._in_flight[direction] -= 1
            out.append((direction, datagram))
        return out

    def stats(self) -> LinkStats:
        """A snapshot of what the link did so far."""
        return LinkStats(
            mode="realtime", seed=self.config.seed,
            up=self._dirs[Direction.UP].counters.snapshot(Direction.UP,
                                                          self._in_flight[Direction.UP]),
            down=self._dirs[Direction.DOWN].counters.snapshot(Direction.DOWN,
                                                              self._in_flight[Direction.DOWN]),
        )


# ----------------------------------------------------------------------------- lockstep

_HIL_SENSOR = 107
_HIL_ACTUATOR_CONTROLS = 93
_LOCKSTEP_FLAG = 1  # HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP


@dataclass(frozen=True)
class _Command:
    """A held actuator command: what is needed to re-stamp it for another sensor message."""

    controls: tuple[float, ...]
    mode: int
    flags: int
    system_id: int
    component_id: int


class LockstepLinkCore:
    """Lockstep link emulator core: delays actuator commands by whole sim steps.

    In PX4's lockstep the sim sends HIL_SENSOR (id 0), waits for the
    HIL_ACTUATOR_CONTROLS that answers it (``time_usec`` echoed), then steps.
    A wall-clock hold would only slow the run down (or trip the sim's
    timeout), never create dead time in sim time. So this core:

    * relays each HIL_SENSOR (id 0) at once (unless lost) and notes its
      ``time_usec`` t_n: the link's clock is the sensor's sim time;
    * takes the autopilot's HIL_ACTUATOR_CONTROLS that echoes t_n as the
      answer, and schedules its command for release at sim time
      ``t_n + k_n·step_s``, ``k_n = max(0, round((up.delay_s + down.delay_s +
      J_up + J_down) / step_s))`` (J: each direction's jitter draw), FIFO;
    * answers the sim at once with exactly one HIL_ACTUATOR_CONTROLS stamped
      t_n (so the sim accepts it as the answer): the controls, mode and flags
      of the last command released by t_n (released: due within half a step),
      the previous one again if nothing new is due, and for the first k steps,
      before anything is released, the *initial* answer (``initial``):

      - ``"hold"`` (default): every control NaN (mode 0, flags LOCKSTEP). The
        ipi-mav sim keeps the previous value of a non-finite channel
        (:mod:`ipi_mav.mavlink.hil`), so it flies its own initial command for k steps,
        exactly as with its ``actuator_delay_steps`` and as in real time
        before the first command arrives (it counts them as rejected values);
      - ``"first"``: the autopilot's first command (neutral until one exists);
      - ``"neutral"``: every control 0, mode 0 (disarmed), flags LOCKSTEP;
        for sims that cannot take NaN.

    Loss keeps the exchange alive: a lost sensor message is not relayed and the
    link answers the sim itself (the autopilot never saw it); a lost actuator
    message is never released (the sim keeps the previous command, as a real
    actuator holding its last input). A sensor message re-sent with the same
    ``time_usec`` (the sim's start-up and timeout re-sends) draws no random
    number: if it is still unanswered it is relayed again, else the link's
    answer is repeated; an autopilot answer that echoes nothing outstanding is
    dropped (``stray_actuators``). Which direction is which is learnt from the
    traffic: the direction that carries HIL_SENSOR is the sensor direction, the
    answer goes back the way the actuator message came. Every other datagram
    (HEARTBEAT, HIL_STATE_QUATERNION, commands, garbage) is relayed at once,
    unchanged and unimpaired.

    ``now_s`` is accepted for interface compatibility and only stamps the
    outputs as due at once; results depend on the message sequence and the
    seed alone (bit-reproducible).

    Parameters
    ----------
    config : LinkConfig
        ``mode="lockstep"`` with ``step_s``.
    initial : {"hold", "first", "neutral"}
        Answer for the first k steps (see above).
    """

    def __init__(self, config: LinkConfig, *, initial: LockstepInitial = "hold") -> None:
        if config.mode != "lockstep":
            raise ConfigError(f"LockstepLinkCore needs mode='lockstep', got mode={config.mode!r}")
        if initial not in _LOCKSTEP_INITIAL:
            raise ConfigError(f"initial={initial!r} is unknown; use one of "
                              f"{', '.join(_LOCKSTEP_INITIAL)}")
        from ipi_mav.mavlink.codec import MavCodec  # pymavlink is heavy; only lockstep needs it

        assert config.step_s is not None  # validated by LinkConfig
        self.config = config
        self._step_s = config.step_s
        self._step_us = config.step_s * 1e6
        self._k = config.lockstep_k
        self._initial = initial
        self._codec_cls = MavCodec
        self._decoders = {d: MavCodec(system_id=255, component_id=0) for d in Direction}
        self._encoders: dict[tuple[int, int], Any] = {}
        self._rngs = {d: _direction_rng(config.seed, d) for d in Direction}
        self._ge = {d: _GilbertElliott(config.direction(d)) for d in Direction}
        self._counters = {d: _Counters(config.seed, 0 if d is Direction.UP else 1)
                          for d in Direction}
        self._out: list[tuple[Direction, bytes]] = []
        self._out_due_s = math.inf
        self._last_sensor_us: int | None = None  # time_usec of the latest sensor message
        self._pending = False  # is it still waiting for the autopilot's answer?
        self._last_reply: tuple[Direction, bytes] | None = None
        self._held: deque[tuple[float, _Command]] = deque()  # (release time_usec, command)
        self._fifo_release_us = -math.inf
        self._current: _Command | None = None
        self._first: _Command | None = None
        self._actuator_dir = Direction.UP  # learnt from the traffic
        self._ls = {"sensor_steps": 0, "replies": 0, "initial_replies": 0,
                    "repeated_replies": 0, "resent_sensors": 0, "unanswered_sensors": 0,
                    "stray_actuators": 0, "passthrough": 0}

    def _emit(self, direction: Direction, datagram: bytes, now_s: float) -> None:
        c = self._counters[direction]
        c.packets_out += 1
        c.bytes_out += len(datagram)
        self._out.append((direction, datagram))
        self._out_due_s = min(self._out_due_s, now_s)

    def _draws(self, direction: Direction) -> NDArray[np.float64]:
        return self._rngs[direction].random(_N_DRAWS)

    def _lost(self, direction: Direction, u: NDArray[np.float64]) -> bool:
        cfg = self.config.direction(direction)
        c = self._counters[direction]
        burst = self._ge[direction].lost(float(u[1]), float(u[2]))
        if u[0] < cfg.loss:
            c.dropped_loss += 1
            return True
        if burst:
            c.dropped_burst += 1
            return True
        return False

    def _encode(self, cmd: _Command | None, time_usec: int, *, hold: bool = False) -> bytes:
        controls: tuple[float, ...]
        if cmd is None:
            key, controls, mode, flags = (1, 1), (math.nan if hold else 0.0,) * 16, 0, \
                _LOCKSTEP_FLAG
        else:
            key = (cmd.system_id, cmd.component_id)
            controls, mode, flags = cmd.controls, cmd.mode, cmd.flags
        codec = self._encoders.get(key)
        if codec is None:
            codec = self._codec_cls(system_id=key[0], component_id=key[1])
            self._encoders[key] = codec
        msg = codec.mav.hil_actuator_controls_encode(time_usec, list(controls), mode, flags)
        data: bytes = codec.encode(msg)
        return data

    def _reply(self, sim_direction: Direction, t_us: int, now_s: float) -> None:
        """Answer the sim's sensor message stamped ``t_us`` with exactly one command."""
        limit = t_us + 0.5 * self._step_us
        released = False
        held = self._held
        while held and held[0][0] <= limit:
            self._current = held.popleft()[1]
            released = True
        ls = self._ls
        ls["replies"] += 1
        cmd = self._current
        hold = False
        if cmd is None:
            if self._initial == "first" and self._first is not None:
                cmd = self._first
            elif self._initial == "hold":
                hold = True
            ls["initial_replies"] += 1
        elif not released:
            ls["repeated_replies"] += 1
        data = self._encode(cmd, t_us, hold=hold)
        self._last_reply = (sim_direction, data)
        self._emit(sim_direction, data, now_s)

    def push(self, direction: Direction, datagram: bytes, now_s: float) -> None:
        """Take one datagram travelling in ``direction``; what it causes is due at ``now_s``."""
        c = self._counters[direction]
        c.packets_in += 1
        c.bytes_in += len(datagram)
        msgs = self._decoders[direction].feed(datagram)
        sensor = next((m for m in msgs if m.get_msgId() == _HIL_SENSOR and m.id == 0), None)
        actuator = next((m for m in msgs if m.get_msgId() == _HIL_ACTUATOR_CONTROLS), None)
        ls = self._ls
        if sensor is not None:
            self._on_sensor(direction, datagram, int(sensor.time_usec), now_s)
        elif actuator is not None:
            self._on_actuator(direction, actuator, now_s)
        else:
            ls["passthrough"] += 1
            self._emit(direction, datagram, now_s)

    def _on_sensor(self, direction: Direction, datagram: bytes, t_us: int, now_s: float) -> None:
        ls = self._ls
        if t_us == self._last_sensor_us:  # a re-send: no new step, no random draw
            ls["resent_sensors"] += 1
            if self._pending:
                self._emit(direction, datagram, now_s)
            elif self._last_reply is not None:
                self._emit(*self._last_reply, now_s)
            return
        ls["sensor_steps"] += 1
        if self._pending:
            ls["unanswered_sensors"] += 1
        self._last_sensor_us = t_us
        self._counters[direction].delay.add(0.0)
        if self._lost(direction, self._draws(direction)):
            self._pending = False
            self._reply(direction.opposite, t_us, now_s)
        else:
            self._pending = True
            self._emit(direction, datagram, now_s)

    def _on_actuator(self, direction: Direction, msg: Any, now_s: float) -> None:
        ls = self._ls
        t_n = self._last_sensor_us
        if not self._pending or t_n is None or int(msg.time_usec) != t_n:
            ls["stray_actuators"] += 1
            return
        self._pending = False
        self._actuator_dir = direction
        cmd = _Command(controls=tuple(float(x) for x in msg.controls), mode=int(msg.mode),
                       flags=int(msg.flags), system_id=int(msg.get_srcSystem()) or 1,
                       component_id=int(msg.get_srcComponent()))
        if self._first is None:
            self._first = cmd
        u = self._draws(direction)
        u_other = self._draws(direction.opposite)
        if not self._lost(direction, u):
            cfg, other = self.config.direction(direction), self.config.direction(direction.opposite)
            # the whole loop delay sits on the actuator path; both directions' jitters add
            delay = (cfg.delay_s + other.delay_s + _jitter(cfg, float(u[5]))
                     + _jitter(other, float(u_other[5])))
            k_n = max(0, round(delay / self._step_s))
            release = max(t_n + k_n * self._step_us, self._fifo_release_us)
            self._fifo_release_us = release
            self._held.append((release, cmd))
            self._counters[direction].delay.add((release - t_n) * 1e-6)
        self._reply(direction, t_n, now_s)

    def next_due_s(self) -> float | None:
        """``now_s`` of the earliest pending output, or ``None`` when there is none."""
        return self._out_due_s if self._out else None

    def pop_due(self, now_s: float) -> list[tuple[Direction, bytes]]:
        """Return every pending output (lockstep outputs are due at once), in order."""
        if not self._out or now_s < self._out_due_s:
            return []
        out, self._out = self._out, []
        self._out_due_s = math.inf
        return out

    def stats(self) -> LinkStats:
        """A snapshot of what the link did so far."""
        held = {d: (len(self._held) if d is self._actuator_dir else 0) for d in Direction}
        return LinkStats(
            mode="lockstep", seed=self.config.seed,
            up=self._counters[Direction.UP].snapshot(Direction.UP, held[Direction.UP]),
            down=self._counters[Direction.DOWN].snapshot(Direction.DOWN, held[Direction.DOWN]),
            lockstep=LockstepStats(k_steps=self._k, **self._ls),
        )


def make_core(config: LinkConfig, *, initial: LockstepInitial = "hold"
              ) -> LinkCore | LockstepLinkCore:
    """The core for ``config.mode``: :class:`LinkCore` or :class:`LockstepLinkCore`.

    ``initial`` is passed to :class:`LockstepLinkCore` (ignored in real time).
    """
    if config.mode == "lockstep":
        return LockstepLinkCore(config, initial=initial)
    return LinkCore(config)
