"""The real-time step lead of ``ipi-mav sim`` (sim.pacing.StepLead): a step is computed
before it is due and its frames are sent at the due time, so the compute time of a step
is not added to the send time of each sensor message.

The shell runs on a simulated clock: a sleep (``recv`` with a timeout and nothing queued)
moves it by the timeout, every read of it by 1 µs (a busy loop's cost), and each step
the program computes by ``COMPUTE_S`` (the Python model's step on this machine kind is
50–150 µs).
"""

from __future__ import annotations

import math
from typing import Any

import pytest

from ipi_mav.errors import ConfigError
from ipi_mav.mavlink import hil
from ipi_mav.mavlink.codec import MavCodec
from sim.core import SimConfig
from sim.pacing import LEAD_MAX_S, StepLead
from sim.sitl import SimProcess, SimProcessConfig
from sim.sitl_core import SitlConfig

COMPUTE_S = 0.00012  # simulated compute time of one real-time step [s]
PERIOD_S = 0.01


class Clock:
    """Simulated wall clock [s]: each read costs 1 µs."""

    def __init__(self) -> None:
        self.t_s = 100.0

    def __call__(self) -> float:
        self.t_s += 1e-6
        return self.t_s


class AnsweringLink:
    """A memory transport whose far end answers every HIL_SENSOR 1 ms later; it records
    the simulated send time and the stamp of each sensor message."""

    local_address = ("memory", 1)
    peer = ("memory", 2)

    def __init__(self, clock: Clock) -> None:
        self.clock = clock
        self.codec = MavCodec(system_id=1, component_id=1)
        hello = self.codec.encode(self.codec.mav.heartbeat_encode(12, 3, 0, 0, 4))
        self.queue: list[tuple[float, bytes]] = [(clock.t_s, hello)]
        self.sent: list[tuple[float, int]] = []  # (wall s, time_usec)

    def send(self, data: bytes, addr: Any = None) -> None:
        now = self.clock.t_s
        for m in self.codec.feed(data):
            if m.get_type() != "HIL_SENSOR":
                continue
            self.sent.append((now, int(m.time_usec)))
            answer = hil.actuator_command_to_msg(hil.HilCommand(prop_rpm=636.6),
                                                 time_usec=m.time_usec, lockstep=False)
            self.queue.append((now + 0.001, self.codec.encode(answer)))

    def recv(self, timeout_s: float) -> tuple[bytes, tuple[str, int]] | None:
        if self.queue and self.queue[0][0] <= self.clock.t_s:
            return self.queue.pop(0)[1], self.peer
        wake = self.clock.t_s + timeout_s
        if self.queue:
            wake = min(wake, self.queue[0][0])
        self.clock.t_s = max(self.clock.t_s, wake)  # sleep (or a poll: timeout 0)
        if self.queue and self.queue[0][0] <= self.clock.t_s:
            return self.queue.pop(0)[1], self.peer
        return None

    def recv_all(self) -> list[tuple[bytes, tuple[str, int]]]:
        out = []
        while self.queue and self.queue[0][0] <= self.clock.t_s:
            out.append((self.queue.pop(0)[1], self.peer))
        return out

    def close(self) -> None:
        pass


def _fly(lead_s: float | None) -> tuple[list[float], float]:
    """One simulated second in real time: each sensor message's send time minus its due
    time [s], and the lead at the end [s]."""
    clock = Clock()
    link = AnsweringLink(clock)
    cfg = SimProcessConfig(port=0, sim=SimConfig(seed=5),
                           sitl=SitlConfig(mode="realtime", duration_s=1.0),
                           realtime_step_lead_s=lead_s)
    proc = SimProcess(cfg, transport=link, clock=clock)
    program_on_idle = proc.program.on_idle

    def slow_on_idle(now_s: float) -> Any:
        steps = proc.program.steps
        out = program_on_idle(now_s)
        if proc.program.steps != steps:
            clock.t_s += COMPUTE_S  # the step's physics, sensors and frames
        return out

    proc.program.on_idle = slow_on_idle  # type: ignore[method-assign]
    summary = proc.run()
    assert summary.steps >= 99 and not summary.failed
    # the step stamped time_usec is due one period after the first sensor message's send
    t0_s, t0_us = link.sent[0]
    late = [t - (t0_s + (us - t0_us) / 1e6) for t, us in link.sent[1:]]
    return late, summary.step_lead_us * 1e-6


def test_with_the_lead_each_step_goes_out_at_its_due_time() -> None:
    late, lead_s = _fly(None)
    steady = late[20:]  # after the lead adapted to the compute time
    assert max(abs(x) for x in steady) < 10e-6, max(steady)
    assert COMPUTE_S < lead_s < LEAD_MAX_S


def test_without_the_lead_the_compute_time_is_added_to_each_send() -> None:
    late, lead_s = _fly(0.0)
    steady = late[20:]
    assert min(steady) > 0.9 * COMPUTE_S
    assert lead_s == 0.0


def test_adaptive_lead_follows_the_compute_time_and_is_bounded() -> None:
    lead = StepLead()
    assert lead.lead_s == pytest.approx(0.0003)  # before any step was timed
    for _ in range(5000):
        lead.observe(0.00008)
    assert lead.lead_s == pytest.approx(1.5 * 0.00008 + 0.00005, rel=0.01)
    lead.observe(0.0009)  # a slow step widens it at once ...
    assert lead.lead_s == pytest.approx(1.5 * 0.0009 + 0.00005)
    lead.observe(0.0019)
    assert lead.lead_s == pytest.approx(LEAD_MAX_S)  # ... up to the ceiling
    for _ in range(5000):
        lead.observe(0.00008)  # and it narrows again (half-life 500 steps)
    assert lead.lead_s < 0.0002
    narrow = lead.lead_s
    lead.observe(0.005)  # preempted while computing: not a compute time to cover
    assert lead.lead_s == pytest.approx(narrow, rel=0.01)
    fixed = StepLead(0.0005)
    fixed.observe(0.0015)
    assert fixed.lead_s == 0.0005


@pytest.mark.parametrize("bad", [-1e-6, 0.0021, math.nan, math.inf])
def test_out_of_range_leads_are_refused(bad: float) -> None:
    with pytest.raises(ConfigError, match="fixed_s"):
        StepLead(bad)
    with pytest.raises(ConfigError, match="realtime_step_lead_s"):
        SimProcessConfig(realtime_step_lead_s=bad)
