"""Lockstep speculation: the sim steps ahead under the last command while the autopilot works.

The property that matters is that it changes nothing: every byte each side sends
(hence every log) is the same with and without it, on hits, misses, foreign
messages, timeouts and stops. Plus the pieces it rests on: ``SimCore.snapshot`` /
``restore`` and ``MavCodec.encode_ahead`` / ``take_ahead``.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Literal

import pytest

from ipi_mav.autopilot.core import AutopilotConfig, AutopilotCore
from ipi_mav.autopilot.schedule import parse_depth_steps
from ipi_mav.mavlink import hil
from ipi_mav.mavlink.codec import EncodedAhead, MavCodec, mavlink2
from sim.core import ActuatorCommand, SimConfig, SimCore
from sim.sitl_core import SitlConfig, SitlCore


def _sim_codec() -> MavCodec:
    return MavCodec(system_id=hil.SIM_SYSTEM_ID, component_id=hil.SIM_COMPONENT_ID)


@pytest.mark.parametrize("vehicle", ["npsauv", "ipdt"])
def test_snapshot_restore_gives_the_same_future(vehicle: Literal["npsauv", "ipdt"]) -> None:
    a = SimCore(SimConfig(vehicle=vehicle, seed=3))
    b = SimCore(SimConfig(vehicle=vehicle, seed=3))
    for i in range(150):
        cmd = ActuatorCommand(stern_rad=0.02 * ((i // 10) % 3 - 1), prop_rpm=a.command.prop_rpm)
        snap = a.snapshot()
        a.set_command(ActuatorCommand(stern_rad=0.3, prop_rpm=1200.0))  # a wrong guess
        a.advance(0.01)
        a.sensors()  # draws noise: the generator must be put back too
        a.restore(snap)
        a.set_command(cmd)
        a.advance(0.01)
        b.set_command(cmd)
        b.advance(0.01)
        assert a.time_usec == b.time_usec
        assert a.sensors() == b.sensors()
        assert a.truth() == b.truth()
        assert a.state_vector().tolist() == b.state_vector().tolist()


def test_encode_ahead_uses_no_sequence_number_until_taken() -> None:
    ahead_codec, plain = _sim_codec(), _sim_codec()
    msgs = [hil.sim_heartbeat_msg(),
            mavlink2.MAVLink_hil_sensor_message(10_000, *([0.5] * 13), 0x3F, 0)]
    ahead = ahead_codec.encode_ahead(msgs)
    assert ahead is not None
    assert ahead_codec.mav.seq == 0 and ahead_codec.stats.messages_out == 0
    frames = ahead_codec.take_ahead(ahead, list(msgs))
    assert frames == tuple(plain.encode(m) for m in msgs)
    assert ahead_codec.mav.seq == plain.mav.seq == 2
    assert ahead_codec.stats.messages_out == 2
    assert ahead_codec.stats.bytes_out == plain.stats.bytes_out


def test_take_ahead_refuses_after_another_encode_or_other_messages() -> None:
    codec = _sim_codec()
    msgs = [hil.sim_heartbeat_msg()]
    ahead = codec.encode_ahead(msgs)
    assert ahead is not None
    assert codec.take_ahead(ahead, [hil.sim_heartbeat_msg()]) is None  # not the same objects
    codec.encode(hil.sim_heartbeat_msg())  # the sequence moved on
    assert codec.take_ahead(ahead, msgs) is None
    assert codec.mav.seq == 1


class _Loop:
    """Sim (SitlCore on a SimCore) and autopilot in one process, through MAVLink bytes,
    with or without speculation, driven the way sim/sitl.py drives its core."""

    def __init__(self, *, speculate: bool, vehicle: Literal["npsauv", "ipdt"] = "npsauv",
                 delay: int = 0) -> None:
        self.plant = SimCore(SimConfig(vehicle=vehicle, seed=7))
        self.sitl = SitlCore(self.plant, SitlConfig(duration_s=20.0, speculate=speculate,
                                                    actuator_delay_steps=delay))
        self.ap = AutopilotCore(AutopilotConfig(), schedule=parse_depth_steps("0:20,3:22,9:19"))
        self.sc, self.ac = _sim_codec(), MavCodec(system_id=1, component_id=1)
        self.ahead: EncodedAhead | None = None
        self.to_ap: list[bytes] = []  # every frame the sim sent, in order
        self.to_sim: list[bytes] = []

    def sim_gets(self, frames: list[bytes], now_s: float = 0.0) -> list[bytes]:
        out: list[mavlink2.MAVLink_message] = []
        for data in frames:
            for msg in self.sc.feed(data):
                out += self.sitl.handle(msg, now_s=now_s)
        out += self.sitl.poll(now_s=now_s)
        return self._send(out)

    def _send(self, out: list[mavlink2.MAVLink_message]) -> list[bytes]:
        if not out:
            return []
        taken = None if self.ahead is None else self.sc.take_ahead(self.ahead, out)
        self.ahead = None
        sent = list(taken) if taken is not None else [self.sc.encode(m) for m in out]
        self.to_ap += sent
        pre = self.sitl.speculate()
        if pre:
            self.ahead = self.sc.encode_ahead(pre)
        return sent

    def ap_gets(self, frames: list[bytes]) -> list[bytes]:
        answers: list[bytes] = []
        for data in frames:
            for msg in self.ac.feed(data):
                answers += [self.ac.encode(m) for m in self.ap.handle(msg)]
        self.to_sim += answers
        return answers

    def run(self, steps: int) -> None:
        to_sim = self.ap_gets([]) or [self.ac.encode(m) for m in self.ap.hello()]
        for _ in range(steps):
            to_sim = self.ap_gets(self.sim_gets(to_sim))
            if self.sitl.finished:
                break


@pytest.mark.parametrize("vehicle", ["npsauv", "ipdt"])
def test_speculation_changes_no_byte(vehicle: Literal["npsauv", "ipdt"]) -> None:
    plain, fast = _Loop(speculate=False, vehicle=vehicle), _Loop(speculate=True, vehicle=vehicle)
    plain.run(3000)
    fast.run(3000)
    assert plain.sitl.finished and fast.sitl.finished
    assert fast.to_ap == plain.to_ap
    assert fast.to_sim == plain.to_sim
    assert fast.plant.state_vector().tolist() == plain.plant.state_vector().tolist()
    st = fast.sitl.stats
    assert plain.sitl.stats.speculated == 0
    # a 10 Hz controller answering a 100 Hz exchange repeats itself 9 times in 10
    assert st.speculation_hits >= 0.8 * st.steps
    assert st.speculated > st.speculation_hits  # and the misses were put back
    assert st.steps == plain.sitl.stats.steps
    assert list(st.age_usec) == list(plain.sitl.stats.age_usec)


def test_control_updates_at_a_steady_period_are_not_speculated_on() -> None:
    # the autopilot's 10 Hz controller changes its output at every 10th answer: once the
    # sim has seen that period twice it stops taking those steps ahead (they would only
    # be undone), and takes every other step ahead as before
    loop = _Loop(speculate=True)
    loop.run(1000)
    st = loop.sitl.stats
    misses = st.speculated - st.speculation_hits
    assert st.speculation_skips >= 0.09 * st.steps
    assert misses <= 3  # only while learning the period
    assert st.speculation_hits >= 0.88 * st.steps


class _Scripted:
    """A sim (SitlCore on a SimCore) answered by a script: ``controls(k)`` for the k-th
    HIL_SENSOR, driven the way sim/sitl.py drives its core."""

    def __init__(self, *, speculate: bool) -> None:
        self.plant = SimCore(SimConfig(seed=11))
        self.sitl = SitlCore(self.plant, SitlConfig(speculate=speculate))
        self.sc, self.ac = _sim_codec(), MavCodec(system_id=1, component_id=1)
        self.sent: list[bytes] = []

    def run(self, controls: list[float]) -> None:
        out = self.sitl.handle(self.ac.feed(self.ac.encode(hil.sim_heartbeat_msg()))[0],
                               now_s=0.0)
        for stern in controls:
            sensor = out[-1]
            assert sensor.get_type() == "HIL_SENSOR"
            self.sent += [self.sc.encode(m) for m in out]
            self.sitl.speculate()
            answer = hil.actuator_command_to_msg(hil.HilCommand(stern_rad=stern, prop_rpm=600.0),
                                                 time_usec=sensor.time_usec)
            out = self.sitl.handle(self.ac.feed(self.ac.encode(answer))[0], now_s=0.0)


def test_an_expected_change_that_does_not_come_costs_nothing_but_the_skip() -> None:
    # changes every 10th answer for a while, then a hold (no change where one was
    # expected), then changes every 7th answer, then at every answer: the same bytes as
    # without speculation
    def stern(k: int) -> float:
        if k < 60:
            return 0.01 * (k // 10)
        if k < 100:
            return 0.05
        return 0.01 * (k // 7) if k < 150 else 0.02 * (k % 3)

    script = [stern(k) for k in range(200)]
    plain, fast = _Scripted(speculate=False), _Scripted(speculate=True)
    plain.run(script)
    fast.run(script)
    assert fast.sent == plain.sent
    assert fast.plant.state_vector().tolist() == plain.plant.state_vector().tolist()
    st = fast.sitl.stats
    # skipped: the 10-step changes from the third on and the one expected at k = 60 that
    # did not come, the 7-step changes from their third on, then (nearly) every step
    assert st.speculation_skips >= 45
    assert st.speculated + st.speculation_skips <= st.steps
    assert 0 < st.speculation_hits < st.speculated


def test_speculation_is_undone_by_any_other_message() -> None:
    plain, fast = _Loop(speculate=False), _Loop(speculate=True)
    for loop in (plain, fast):
        loop.run(50)
    t0 = fast.sitl.sim_time_usec
    assert fast.sitl.speculating  # a step is outstanding, taken ahead
    assert fast.plant.time_usec > t0
    # the autopilot says something else first (a heartbeat), then answers
    extra = [fast.ac.encode(fast.ap.heartbeat())]
    plain_extra = [plain.ac.encode(plain.ap.heartbeat())]
    assert fast.sim_gets(extra) == plain.sim_gets(plain_extra) == []
    assert fast.plant.time_usec == t0 == plain.plant.time_usec
    for loop in (plain, fast):
        loop.run(100)
    assert fast.to_ap == plain.to_ap and fast.to_sim == plain.to_sim


def test_speculation_is_undone_by_a_timeout_and_by_stop() -> None:
    plain, fast = _Loop(speculate=False), _Loop(speculate=True)
    for loop in (plain, fast):
        loop.run(40)
    t0 = fast.sitl.sim_time_usec
    # the answer is late: the timeout re-sends the same HIL_SENSOR, at the same sim time
    resent = fast.sim_gets([], now_s=5.0)
    assert resent == plain.sim_gets([], now_s=5.0)
    assert fast.sitl.stats.timeouts == 1 and fast.sitl.sim_time_usec == t0
    (msg,) = fast.ac.feed(resent[-1])
    assert msg.get_type() == "HIL_SENSOR" and msg.time_usec == t0
    # the shell speculated again after the re-send
    assert fast.sitl.speculating and fast.plant.time_usec > t0
    fast.sitl.stop("test")
    assert fast.plant.time_usec == t0 == fast.sitl.sim_time_usec


@pytest.mark.parametrize("config", [
    SitlConfig(speculate=False),
    SitlConfig(actuator_delay_steps=3),
    SitlConfig(mode="realtime"),
])
def test_no_speculation_where_it_does_not_apply(config: SitlConfig) -> None:
    plant = SimCore(SimConfig())
    sitl = SitlCore(plant, config)
    codec = MavCodec(system_id=1, component_id=1)
    ap = AutopilotCore(AutopilotConfig())
    now = 0.0
    out = sitl.handle(ap.hello()[0], now_s=now)
    for _ in range(20):
        answers = [m for s in out if s.get_type() == "HIL_SENSOR" for m in ap.handle(s)]
        out = []
        for m in answers:
            out += sitl.handle(codec.feed(codec.encode(m))[0], now_s=now)
        now += 0.01
        out += sitl.poll(now_s=now)
        assert sitl.speculate() == []
    assert sitl.stats.speculated == 0 and sitl.stats.steps > 0


def test_config_rejects_a_non_bool_speculate() -> None:
    with pytest.raises(ValueError, match="speculate"):
        SitlConfig(speculate="yes")  # type: ignore[arg-type]


def test_a_diverging_speculative_step_is_left_to_the_real_step() -> None:
    # a plant whose advance fails: speculation backs off without a trace, the real
    # step raises in its place
    class Failing(SimCore):
        fail = False

        def advance(self, dt_s: float) -> None:
            if self.fail:
                from ipi_mav.errors import SimulationError
                raise SimulationError("diverged")
            super().advance(dt_s)

    loop = _Loop(speculate=True)
    loop.plant = plant = Failing(SimConfig(seed=7))
    loop.sitl = SitlCore(plant, SitlConfig(duration_s=20.0))
    loop.run(30)
    t0 = plant.time_usec
    plant.fail = True
    assert loop.sitl.speculate() == [] or not loop.sitl.speculating
    assert plant.time_usec == t0 and math.isfinite(loop.sitl.sim_time_usec)


class _HoldingLink:
    """The far end of a real :class:`sim.sitl.SimProcess`: an in-process autopilot that
    answers every HIL_SENSOR and changes its controls only every 10th (a 10 Hz loop)."""

    local_address = ("memory", 1)
    peer = ("memory", 2)

    def __init__(self) -> None:
        self.codec = MavCodec(system_id=1, component_id=1)
        self.inbox: list[tuple[bytes, tuple[str, int]]] = [
            (self.codec.encode(self.codec.mav.heartbeat_encode(12, 3, 0, 0, 4)), self.peer)]
        self.sensors = 0
        self.received: list[bytes] = []
        self.cmd = hil.HilCommand(prop_rpm=636.6)

    def send(self, data: bytes, addr: tuple[str, int] | None = None) -> None:
        self.received.append(data)
        for m in self.codec.feed(data):
            if m.get_type() != "HIL_SENSOR":
                continue
            if self.sensors % 10 == 0:
                depth = (m.abs_pressure - 1013.25) * 100.0 / (1025.0 * 9.80665)
                self.cmd = hil.HilCommand(stern_rad=0.05 * (21.0 - depth), prop_rpm=636.6)
            self.sensors += 1
            answer = hil.actuator_command_to_msg(self.cmd, time_usec=m.time_usec)
            self.inbox.append((self.codec.encode(answer), self.peer))

    def recv(self, timeout_s: float) -> tuple[bytes, tuple[str, int]] | None:
        return self.inbox.pop(0) if self.inbox else None

    def recv_all(self) -> list[tuple[bytes, tuple[str, int]]]:
        out, self.inbox = self.inbox, []
        return out

    def close(self) -> None:
        pass


def test_sim_shell_with_speculation_and_predicted_answers_sends_the_same_bytes(
        tmp_path: Path) -> None:
    from sim.sitl import SimProcess, SimProcessConfig

    results = {}
    for spec in (False, True):
        csv = tmp_path / f"truth-{spec}.csv"
        link = _HoldingLink()
        proc = SimProcess(SimProcessConfig(port=0, sim=SimConfig(seed=5), truth_csv=csv,
                                           sitl=SitlConfig(duration_s=3.0, speculate=spec),
                                           adaptive_speculation=False),
                          transport=link)
        summary = proc.run()
        results[spec] = (link.received, csv.read_bytes(), summary, proc.program.codec.stats)
    (plain_rx, plain_csv, plain_sum, _), (fast_rx, fast_csv, fast_sum, stats) = (
        results[False], results[True])
    assert fast_rx == plain_rx  # every frame the sim sent, byte for byte
    assert fast_csv == plain_csv
    assert fast_sum.steps == plain_sum.steps == 300
    assert plain_sum.speculated == 0
    assert fast_sum.speculation_hits >= 0.85 * fast_sum.steps
    # the held answers were recognised by their bytes, not decoded
    assert stats.predicted >= 0.85 * fast_sum.steps
    assert stats.messages_in == plain_sum.steps + 1  # + the opening heartbeat


@pytest.mark.parametrize(("cost_on", "cost_off", "mostly_on"), [
    (100e-6, 200e-6, True),  # a free CPU: speculation pays
    (300e-6, 200e-6, False),  # both CPUs busy with other jobs: it costs
])
def test_chooser_settles_on_the_faster_mode_and_keeps_probing(
        cost_on: float, cost_off: float, mostly_on: bool) -> None:
    from sim.sitl import SpeculationChooser

    chooser = SpeculationChooser(epoch_steps=50, probe_every=8)
    now = 0.0

    def fly(steps: range, *, swapped: bool = False) -> float:
        """Steps flown; returns the share of them spent speculating."""
        nonlocal now
        spent_on = 0
        for step in steps:
            on = chooser.update(steps=step, now_s=now)
            spent_on += on
            faster_on = (cost_on < cost_off) != swapped
            now += min(cost_on, cost_off) if on == faster_on else max(cost_on, cost_off)
        return spent_on / len(steps)

    share = fly(range(50 * 200))
    assert (share > 0.9) if mostly_on else (share < 0.1)
    assert 0 < chooser.epochs_on < chooser.epochs  # never stuck: the other mode is probed
    # a wrong mode costs little: probes are short and get rarer while they lose
    late = fly(range(50 * 200, 50 * 300))
    assert (late > 0.97) if mostly_on else (late < 0.03)
    # and the measurement follows a change of load within a few probe intervals
    fly(range(50 * 300, 50 * 340), swapped=True)
    after = fly(range(50 * 340, 50 * 400), swapped=True)
    assert (after < 0.1) if mostly_on else (after > 0.9)


def test_chooser_is_not_flipped_by_noise() -> None:
    import numpy as np

    from sim.sitl import SpeculationChooser

    rng = np.random.default_rng(1)
    chooser = SpeculationChooser(epoch_steps=50, probe_every=8)
    now, spent_on = 0.0, 0
    for step in range(50 * 400):
        on = chooser.update(steps=step, now_s=now)
        spent_on += on
        # speculation 12 % faster, each step's time noisy by +-30 %
        now += (100e-6 if on else 112e-6) * (1.0 + 0.3 * (2.0 * rng.random() - 1.0))
    assert spent_on / (50 * 400) > 0.9


def test_chooser_ignores_the_start_up_epoch() -> None:
    from sim.sitl import SpeculationChooser

    chooser = SpeculationChooser(epoch_steps=50, probe_every=8)
    now, spent_on = 0.0, 0
    for step in range(50 * 100):
        on = chooser.update(steps=step, now_s=now)
        spent_on += on
        # the first steps stall (numba compiles the model at the first step) ...
        now += 0.01 if step < 20 else (100e-6 if on else 150e-6)
    # ... which says nothing about speculation: it is kept from the start
    assert spent_on / (50 * 100) > 0.9
