"""Real-time pacing of the sim's shell: how long before each step it stops sleeping,
and how long before it computes the step.

The shell sleeps until :attr:`SpinWindow.window_s` before each real-time step is due,
then busy-polls (:class:`RealtimePacer`); :class:`SpinWindow` keeps that window just
longer than the recent wake-up lateness of the sleeps. :class:`StepLead` is how long
before the due time the shell computes the step (physics, sensors, frames): it then
holds the frames and sends them at the due time, so a step's compute time (50–150 µs
with the Python model, longer on a cold cache) is not added to its send time. No
clock of its own: the shell's clock and receive are passed in.
"""

from __future__ import annotations

import math
from collections.abc import Callable

from ipi_mav.errors import ConfigError
from ipi_mav.program import Address

__all__ = ["LEAD_MAX_S", "PREEMPTED_S", "SPIN_MAX_S", "RealtimePacer", "SpinWindow", "StepLead",
           "set_timer_slack"]

_SPIN_MIN_S = 0.0002  # adaptive real-time spin window: floor ...
#: Ceiling of a fixed spin window [s] (half of a 100 Hz period).
SPIN_MAX_S = 0.005
_SPIN_AUTO_MAX_S = 0.003  # ceiling of the adaptive window; later wake-ups are ignored
#: A step this late [s] after a timely wake-up: the sim was preempted while spinning.
PREEMPTED_S = 0.0003


_PR_SET_TIMERSLACK = 29  # linux/prctl.h
_PR_GET_TIMERSLACK = 30


def set_timer_slack(slack_ns: int = 1000) -> int | None:
    """Set this thread's timer slack (Linux ``prctl(PR_SET_TIMERSLACK)``) to ``slack_ns``
    and return the slack now in force [ns] (None: not Linux, or refused).

    The kernel may end a sleep up to the timer slack late to merge wake-ups (default
    50 µs for a normal thread); a real-time pacer that sleeps to a deadline wants it
    near zero. Changes no output: only when the sleeps end.
    """
    import ctypes
    import ctypes.util
    import sys

    if not sys.platform.startswith("linux"):
        return None
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        if libc.prctl(_PR_SET_TIMERSLACK, ctypes.c_ulong(slack_ns), 0, 0, 0) != 0:
            return None
        return int(libc.prctl(_PR_GET_TIMERSLACK, 0, 0, 0, 0))
    except (OSError, AttributeError):
        return None


class _PeakWindow:
    """``margin × peak + pad`` clamped to [``lo_s``, ``hi_s``], where ``peak`` is the
    largest recent sample, decaying with a half-life of ``half_life`` samples; a sample
    above ``hi_s`` is not counted (no window that size would cover it). Starts where the
    window is ``start_s``."""

    __slots__ = ("_decay", "_hi_s", "_lo_s", "_margin", "_pad_s", "peak_s")

    def __init__(self, start_s: float, *, margin: float, pad_s: float, half_life: int,
                 lo_s: float, hi_s: float) -> None:
        self._margin = margin
        self._pad_s = pad_s
        self._lo_s = lo_s
        self._hi_s = hi_s
        self._decay = 0.5 ** (1.0 / half_life)
        self.peak_s = (start_s - pad_s) / margin

    def step(self, sample_s: float | None) -> float:
        """One sample's decay, and ``sample_s`` taken if it is the new peak (None: held,
        nothing taken); the window after it [s]."""
        peak = self.peak_s * self._decay
        if sample_s is not None and peak < sample_s <= self._hi_s:
            peak = sample_s
        self.peak_s = peak
        return self.window_s()

    def window_s(self) -> float:
        """The window for the current peak [s]."""
        w = self._margin * self.peak_s + self._pad_s
        return self._lo_s if w < self._lo_s else (self._hi_s if w > self._hi_s else w)


class SpinWindow:
    """How long before each real-time step the sim stops sleeping and busy-polls.

    Fixed (``fixed_s``), or adaptive: ``margin × peak + pad``, clamped to
    [0.2, 3] ms, where ``peak`` is the largest recent lateness of a sleep (how much
    later than asked ``select`` came back without data), decaying with a half-life of
    ``half_life_sleeps`` sleeps (5 s at 100 Hz) so that one late wake-up widens the
    window for a while and a quiet spell narrows it again. Starts at 2 ms.
    A sleep later than the 3 ms ceiling is not counted: that is other jobs holding
    the CPU, which no spin window covers, and widening it then only made things
    worse in a trial at load 2–3 (a longer spin is preempted more; period error p50
    1.7 ms against 0.2 ms with a fixed 1 ms). For the same reason a step that comes
    late although the sim woke in time (:meth:`preempted`: it lost the CPU while
    spinning) halves the window and holds it from widening for a while.
    No clock of its own: the shell reports each sleep's lateness.
    """

    __slots__ = ("_fixed", "_hold", "_hold_sleeps", "_peak", "preemptions", "window_s")

    def __init__(self, fixed_s: float | None = None, *, margin: float = 1.5,
                 pad_s: float = 0.0001, half_life_sleeps: int = 500) -> None:
        if fixed_s is not None and not (math.isfinite(fixed_s) and 0.0 <= fixed_s <= SPIN_MAX_S):
            raise ConfigError(f"fixed_s={fixed_s!r} is out of range: use 0..0.005 s")
        self._fixed = fixed_s
        self._peak = _PeakWindow(0.002, margin=margin, pad_s=pad_s, half_life=half_life_sleeps,
                                 lo_s=_SPIN_MIN_S, hi_s=_SPIN_AUTO_MAX_S)
        self._hold = 0
        self._hold_sleeps = half_life_sleeps // 2
        #: steps late although the sim woke in time (preempted while spinning)
        self.preemptions = 0
        self.window_s = 0.002 if fixed_s is None else fixed_s

    def observe(self, late_s: float) -> None:
        """One sleep came back ``late_s`` seconds after the time asked for (>= 0)."""
        if self._fixed is not None:
            return
        if self._hold:
            self._hold -= 1
            self.window_s = self._peak.step(None)
        else:
            self.window_s = self._peak.step(late_s)

    def preempted(self) -> None:
        """A step came late although the sim woke in time: it lost the CPU while
        spinning (other jobs want it). Spinning less helps more than spinning longer,
        so the window halves and does not widen for ``half_life_sleeps / 2`` sleeps."""
        self.preemptions += 1
        if self._fixed is not None:
            return
        self._peak.peak_s *= 0.5
        self._hold = self._hold_sleeps
        self.window_s = self._peak.window_s()


#: Ceiling of the step lead [s] (a fixed one, and the adaptive one's).
LEAD_MAX_S = 0.002
_LEAD_START_S = 0.0003  # the adaptive lead before any step was timed


class StepLead:
    """How long before a real-time step is due the shell computes it [s].

    The shell computes the step ``lead_s`` before it is due (telling the program the
    due time) and holds its frames until the due time; an actuator command that
    arrives inside that lead takes effect one step later than it would have (the
    sampling instant moves by ``lead_s``, well under a millisecond). Fixed
    (``fixed_s``; 0: compute at the due time, the behaviour before the lead), or
    adaptive: ``margin × peak + pad`` of the recent compute times, clamped to
    [``pad_s``, :data:`LEAD_MAX_S`], the peak decaying with a half-life of
    ``half_life_steps`` steps (5 s at 100 Hz). A compute time longer than the ceiling
    is not counted (the sim lost the CPU while computing: no lead covers that, and a
    long one would only move every step's sampling instant). No clock of its own: the
    shell reports each step's compute time.
    """

    __slots__ = ("_fixed", "_peak", "lead_s")

    def __init__(self, fixed_s: float | None = None, *, margin: float = 1.5,
                 pad_s: float = 0.00005, half_life_steps: int = 500) -> None:
        if fixed_s is not None and not (math.isfinite(fixed_s) and 0.0 <= fixed_s <= LEAD_MAX_S):
            raise ConfigError(f"fixed_s={fixed_s!r} is out of range: use 0..0.002 s")
        self._fixed = fixed_s
        self._peak = _PeakWindow(_LEAD_START_S, margin=margin, pad_s=pad_s,
                                 half_life=half_life_steps, lo_s=pad_s, hi_s=LEAD_MAX_S)
        self.lead_s = _LEAD_START_S if fixed_s is None else fixed_s

    def observe(self, compute_s: float) -> None:
        """One step took ``compute_s`` seconds to compute (its frames ready)."""
        if self._fixed is not None:
            return
        self.lead_s = self._peak.step(compute_s)


class RealtimePacer:
    """The real-time wait of the sim's shell: for a datagram or the next step.

    Sleeps in ``recv`` until :attr:`SpinWindow.window_s` before the step is due, then
    busy-polls (``recv(0)``) to it; reports each sleep's lateness to the window, and a
    step that came late although the sleep ended in time (the sim lost the CPU while
    spinning) as :meth:`SpinWindow.preempted`.

    Parameters
    ----------
    window
        The spin window (fixed or adaptive).
    recv
        The transport's receive: a datagram and its source, or None after the timeout [s].
    clock
        The shell's clock [s].
    """

    __slots__ = ("_clock", "_recv", "_spun_in_time", "window")

    def __init__(self, window: SpinWindow,
                 recv: Callable[[float], tuple[bytes, Address] | None],
                 clock: Callable[[], float]) -> None:
        self.window = window
        self._recv = recv
        self._clock = clock
        self._spun_in_time = False  # the last sleep ended before its step was due

    def wait(self, now_s: float, due_s: float,
             max_wait_s: float) -> tuple[tuple[bytes, Address] | None, float]:
        """Wait from ``now_s`` for a datagram, at most to ``due_s`` (the next step) or
        ``max_wait_s``; return what arrived (None: nothing) and the clock after."""
        wait = min(due_s - now_s, max_wait_s)
        window = self.window.window_s
        if wait <= window:
            return self._recv(0.0), self._clock()
        sleep = wait - window
        got = self._recv(sleep)
        after = self._clock()
        if got is None:
            late = after - now_s - sleep
            self.window.observe(late if late > 0.0 else 0.0)
            # woken in time: from here on it spins to the step
            self._spun_in_time = after < due_s
        return got, after

    def stepped(self, now_s: float, due_s: float) -> None:
        """A step was taken at ``now_s``, due at ``due_s``."""
        if self._spun_in_time and now_s - due_s > PREEMPTED_S:
            self.window.preempted()  # woken in time, yet the step is late
        self._spun_in_time = False
