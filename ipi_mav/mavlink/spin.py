"""The adaptive busy-poll before a receive blocks: spin only where it pays.

A strictly serial lockstep exchange (sim → autopilot → sim) costs each process a
wake-up per datagram when it sleeps in the kernel for its peer's answer: on a VM an
idle vCPU halts, and waking it is a hypervisor round trip (tens of µs, on some hosts
far more). Busy-polling for a few tens of µs before sleeping keeps the vCPU awake and
catches the answer without the wake-up, but only while the peer runs on *another*
CPU: when both programs share one CPU, every µs spent spinning is a µs the peer does
not run, and the answer cannot come until the spinner is preempted.

:class:`AdaptiveSpin` decides the spin window from what it measures, no clock of its
own (the transport reports each wait):

* it collects, per epoch of ``epoch`` waits, how long each datagram took to arrive
  after the receive began (only waits where the first read found nothing);
* at the end of an epoch the window becomes ``margin ×`` the ``quantile`` of those
  waits plus ``pad_s``, if that is within ``max_s``;
* the first epoch only measures (no spin); then spinning must pay: once more than
  ``(1 - min_hit_ratio) × epoch`` of an epoch's spins have missed (the epoch is cut
  short there, so a probe that fails costs at most that many windows), or if fewer
  than ``min_hit_ratio`` of the epoch's spins caught their datagram, or the learned
  window would exceed ``max_s`` (the peer answers too slowly: real time, an idle
  link, a shared CPU), the window drops to 0 for a back-off of 1, 2, 4 …
  ``max_backoff`` epochs, then probes again with the last learned window (waits
  measured while blocking include the wake-up, so they over-estimate: the probe is
  generous and the next epoch corrects it).

* no idle CPU, no spin: while the host's load average (1 min) is at or above its CPU
  count (``host_busy``, checked once per epoch) the window stays 0: a spin then takes
  a CPU another runnable task wants, and the spinner is descheduled for longer after
  it (a bench run at load 14 on 2 CPUs fell from 23x to 2x real time while probing).

Bounded: the window never exceeds ``max_s`` and a spin never outlasts the receive's
timeout, so a spinning process burns at most ``max_s`` per datagram, and then only
while at least ``min_hit_ratio`` of its spins are caught.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable
from typing import TypeVar

from ipi_mav.errors import ConfigError

_T = TypeVar("_T")

__all__ = ["DEFAULT_SPIN_MAX_S", "AdaptiveSpin", "host_busy"]

#: Default bound of the adaptive window [s] (a lockstep answer comes in tens of µs).
DEFAULT_SPIN_MAX_S = 0.0004


def host_busy() -> bool:
    """True when the 1-minute load average is at or above the usable CPU count (no CPU
    is idle to spin on); False where the load average is not available."""
    try:
        load = os.getloadavg()[0]
        cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (
            os.cpu_count() or 1)
    except OSError:
        return False
    return load >= cpus


_host_busy = host_busy


class AdaptiveSpin:
    """The busy-poll window of one receiving socket (see the module docstring).

    Parameters
    ----------
    max_s
        Largest window [s], 0 < max_s <= 0.01.
    margin, pad_s
        Window = ``margin × quantile + pad_s`` of the measured waits [s].
    quantile
        Which wait of an epoch sets the window (0.9: nine in ten caught).
    epoch
        Waits per decision.
    min_hit_ratio
        Spins that must catch their datagram for the window to stay.
    max_backoff
        Longest pause of the spin, in epochs.
    host_busy
        True when no CPU is idle (default :func:`host_busy`: load average >= CPUs).
    """

    __slots__ = ("_backoff", "_busy", "_hits", "_idle", "_learned_s", "_margin",
                 "_max_backoff", "_max_misses", "_max_s", "_min_hit", "_pad_s", "_q",
                 "_spins", "_waits", "epoch", "epochs", "epochs_spinning", "spin_time_s",
                 "window_s")

    def __init__(self, max_s: float = DEFAULT_SPIN_MAX_S, *, margin: float = 1.5,
                 pad_s: float = 0.00001, quantile: float = 0.9, epoch: int = 128,
                 min_hit_ratio: float = 0.6, max_backoff: int = 64,
                 host_busy: Callable[[], bool] | None = None) -> None:
        if not (math.isfinite(max_s) and 0.0 < max_s <= 0.01):
            raise ConfigError(f"max_s={max_s!r} is out of range: use (0, 0.01] s")
        if not (0.0 < quantile <= 1.0 and 0.0 <= min_hit_ratio <= 1.0 and epoch >= 8
                and margin >= 1.0 and pad_s >= 0.0 and max_backoff >= 1):
            raise ConfigError("AdaptiveSpin: quantile in (0, 1], min_hit_ratio in [0, 1], "
                              "epoch >= 8, margin >= 1, pad_s >= 0, max_backoff >= 1")
        self._max_s = max_s
        self._margin = margin
        self._pad_s = pad_s
        self._q = quantile
        self.epoch = epoch
        self._min_hit = min_hit_ratio
        self._max_backoff = max_backoff
        self._busy = host_busy if host_busy is not None else _host_busy
        #: misses after which an epoch's spin cannot reach ``min_hit_ratio``
        self._max_misses = int((1.0 - min_hit_ratio) * epoch)
        self._waits: list[float] = []
        self._spins = 0
        self._hits = 0
        self._backoff = 1  # epochs of the next pause
        self._idle = 0  # epochs left in the current pause
        self._learned_s = max_s
        #: the current window [s]; the first epoch only measures (no spin): its waits,
        #: wake-ups included, give the first window
        self.window_s = 0.0
        self._idle = 1
        #: decisions taken, and those that left the spin on
        self.epochs = 0
        self.epochs_spinning = 0
        #: wall time spent spinning [s] (CPU the spin cost, caught or not)
        self.spin_time_s = 0.0

    @property
    def max_s(self) -> float:
        """The bound of the window [s]."""
        return self._max_s

    def poll(self, try_read: Callable[[], _T | None],
             timeout_s: float) -> tuple[_T | None, float, float]:
        """Busy-poll ``try_read`` (a non-blocking read: None when nothing is queued) for
        the window, at most ``timeout_s``; return what it read (None: nothing), the
        start on :func:`time.perf_counter` and the time spun [s]. A catch is recorded
        here; a miss is the caller's to record (:meth:`missed`) once the wait ends."""
        clock = time.perf_counter
        t0 = clock()
        window = self.window_s
        if window <= 0.0:
            return None, t0, 0.0
        end = t0 + (window if window < timeout_s else timeout_s)
        while True:
            got = try_read()
            now = clock()
            if got is not None:
                self.caught(now - t0)
                return got, t0, now - t0
            if now >= end:
                return None, t0, now - t0

    def caught(self, waited_s: float) -> None:
        """A spin caught its datagram ``waited_s`` after the receive began."""
        self._spins += 1
        self._hits += 1
        self.spin_time_s += waited_s
        self._add(waited_s)

    def missed(self, spun_s: float, waited_s: float) -> None:
        """The datagram came ``waited_s`` after the receive began (math.inf: none in the
        timeout), after ``spun_s`` of spinning (0: no spin) had not caught it."""
        if spun_s > 0.0:
            self._spins += 1
            self.spin_time_s += spun_s
            if self._spins - self._hits > self._max_misses:
                self._waits.append(waited_s)
                self._decide()  # this probe cannot pay any more: stop it now
                return
        self._add(waited_s)

    def _add(self, waited_s: float) -> None:
        waits = self._waits
        waits.append(waited_s)
        if len(waits) >= self.epoch:
            self._decide()

    def _decide(self) -> None:
        waits = sorted(self._waits)
        self._waits = []
        spins, hits = self._spins, self._hits
        self._spins = self._hits = 0
        self.epochs += 1
        want = self._margin * waits[min(len(waits) - 1, int(self._q * len(waits)))] + self._pad_s
        if self._idle:  # pausing: count down, keep what the waits say for the probe
            self._idle -= 1
            if want <= self._max_s:
                self._learned_s = want
            if self._idle == 0:
                if self._busy():
                    self._idle = 1  # no idle CPU: look again after the next epoch
                else:
                    self.window_s = self._learned_s
            return
        paid = spins == 0 or hits >= self._min_hit * spins
        if want <= self._max_s and paid and not self._busy():
            self._learned_s = self.window_s = want
            self._backoff = 1
            self.epochs_spinning += 1
            return
        self.window_s = 0.0  # spinning does not pay here: pause, then probe again
        self._idle = self._backoff
        self._backoff = min(2 * self._backoff, self._max_backoff)

    def report(self) -> dict[str, float | int]:
        """JSON-ready state: window and bound [µs], decisions, time spent spinning [s]."""
        return {"window_us": self.window_s * 1e6, "max_us": self._max_s * 1e6,
                "epochs": self.epochs, "epochs_spinning": self.epochs_spinning,
                "spin_time_s": self.spin_time_s}
