"""The real-time busy-poll window of ``ipi-mav sim`` (sim.sitl.SpinWindow): adaptive by default."""

from __future__ import annotations

import pytest

from ipi_mav.errors import ConfigError
from sim.sitl import SimProcessConfig, SpinWindow


def test_adaptive_window_follows_the_wake_up_lateness() -> None:
    w = SpinWindow()
    assert w.window_s == pytest.approx(0.002)  # before any evidence
    for _ in range(5000):  # prompt wake-ups (0.1 ms late): the window narrows ...
        w.observe(0.0001)
    assert 0.0002 <= w.window_s <= 0.0003
    w.observe(0.0015)  # ... one 1.5 ms late wake-up widens it at once, past the lateness
    assert w.window_s > 0.0015
    wide = w.window_s
    for _ in range(499):  # and it stays wide for a while (half-life 500 sleeps) ...
        w.observe(0.0001)
    assert wide / 2.0 < w.window_s < wide
    for _ in range(5000):  # ... then narrows again
        w.observe(0.0001)
    assert w.window_s < 0.0003


def test_adaptive_window_is_bounded() -> None:
    w = SpinWindow()
    w.observe(0.0029)
    assert w.window_s == pytest.approx(0.003)  # never more than 3 ms ...
    w.observe(0.5)  # ... and a stall (other jobs, SIGSTOP) is not covered by any spin
    assert w.window_s == pytest.approx(0.003)
    for _ in range(20_000):
        w.observe(0.0)
    assert w.window_s == pytest.approx(0.0002)  # never less than the floor


def test_fixed_window_does_not_adapt() -> None:
    w = SpinWindow(0.001)
    for late in (0.0, 0.004, 0.0):
        w.observe(late)
        assert w.window_s == 0.001
    assert SpinWindow(0.0).window_s == 0.0


@pytest.mark.parametrize("bad", [-1e-6, 0.0051, float("nan")])
def test_out_of_range_windows_are_refused(bad: float) -> None:
    with pytest.raises(ConfigError, match=r"0\.\.0\.005"):
        SpinWindow(bad)
    with pytest.raises(ConfigError, match="realtime_spin_s"):
        SimProcessConfig(realtime_spin_s=bad)


def test_adaptive_window_does_not_chase_wake_ups_no_spin_could_cover() -> None:
    w = SpinWindow()
    for _ in range(3000):  # prompt wake-ups, then a crowded machine: 5-10 ms late sleeps
        w.observe(0.0001)
    narrow = w.window_s
    for i in range(200):
        w.observe(0.005 + 0.00002 * i)
    assert w.window_s <= narrow  # spinning longer would only be preempted more


def test_a_spin_that_loses_the_cpu_narrows_the_window_for_a_while() -> None:
    w = SpinWindow()
    for _ in range(100):
        w.observe(0.0015)  # late wake-ups: a wide window
    wide = w.window_s
    w.preempted()  # woke in time, yet the step was late: other jobs want the CPU
    assert w.preemptions == 1
    assert w.window_s < 0.6 * wide
    narrowed = w.window_s
    for _ in range(100):  # late wake-ups do not widen it again at once ...
        w.observe(0.0015)
    assert w.window_s <= narrowed
    for _ in range(400):  # ... only after the hold (half a half-life)
        w.observe(0.0015)
    assert w.window_s > narrowed
    fixed = SpinWindow(0.001)
    fixed.preempted()
    assert fixed.window_s == 0.001 and fixed.preemptions == 1
