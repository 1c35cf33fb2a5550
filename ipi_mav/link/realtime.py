"""The real-time link core: schedules each datagram's delivery in the caller's clock.

:class:`LinkCore` has no sockets and no clock: the shell (:mod:`ipi_mav.link.shell`)
pushes each datagram with its arrival time, sleeps until :meth:`LinkCore.next_due_s`
and sends what :meth:`LinkCore.pop_due` returns. All times are seconds in the
caller's (monotonic) clock.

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

from ipi_mav.errors import ConfigError
from ipi_mav.link.config import Direction, DirectionConfig, LinkConfig
from ipi_mav.link.stages import N_DRAWS, GilbertElliott, direction_rng, jitter_draw
from ipi_mav.link.stats import DirectionCounters, LinkStats

__all__ = ["LinkCore"]


class _RealtimeDirection:
    __slots__ = ("cfg", "counters", "fifo_due_s", "ge", "link_free_s", "rng")

    def __init__(self, cfg: DirectionConfig, seed: int, direction: Direction) -> None:
        self.cfg = cfg
        self.rng = direction_rng(seed, direction)
        self.ge = GilbertElliott(cfg)
        self.counters = DirectionCounters(seed, 0 if direction is Direction.UP else 1)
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
        u = st.rng.random(N_DRAWS)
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
        due = t_tx + cfg.delay_s + jitter_draw(cfg, float(u[5]))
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
            due2 = t_tx + cfg.delay_s + jitter_draw(cfg, float(u[6]))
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
