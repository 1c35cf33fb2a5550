"""SitlCore as an in-memory pair with a scripted autopilot: PX4's lockstep rule, start-up,
bounded waits, actuator delay, real-time pacing, determinism."""

from __future__ import annotations

import math

import pytest

from ipi_mav.errors import ConfigError
from ipi_mav.mavlink import hil
from ipi_mav.mavlink.codec import MavCodec, mavlink2
from ipi_mav.mavlink.pressure import pressure_to_depth_m
from ipi_mav.mavlink.transport import MemoryTransport
from sim.core import SimConfig, SimCore
from sim.sensors import SensorConfig
from sim.sitl_core import SitlConfig, SitlCore

Msg = mavlink2.MAVLink_message


def _ipdt(**kw: object) -> SimCore:
    cfg = dict(vehicle="ipdt", ipdt_dead_time_s=0.0, initial_depth_m=10.0,
               sensors=SensorConfig.noiseless())
    cfg.update(kw)
    return SimCore(SimConfig(**cfg))  # type: ignore[arg-type]


class Autopilot:
    """A scripted autopilot on the far end of a MemoryTransport: P depth control on δs."""

    def __init__(self, *, setpoint_m: float = 12.0, gain: float = 0.2) -> None:
        self.codec = MavCodec(system_id=1, component_id=1)
        self.setpoint_m = setpoint_m
        self.gain = gain
        self.sensor_times: list[int] = []
        self.depths: list[float] = []
        self.last_answer: dict[int, Msg] = {}

    def answer(self, sensor: Msg) -> Msg:
        t = int(sensor.time_usec)
        if t in self.last_answer:  # a repeated HIL_SENSOR: repeat the answer, do not step
            return self.last_answer[t]
        depth = pressure_to_depth_m(sensor.abs_pressure)
        self.sensor_times.append(t)
        self.depths.append(depth)
        stern = max(-0.3, min(0.3, self.gain * (self.setpoint_m - depth)))
        msg = hil.actuator_command_to_msg(hil.HilCommand(stern_rad=stern), time_usec=t)
        self.last_answer[t] = msg
        return msg


class Pair:
    """Sim core + scripted autopilot joined by codecs over an in-memory transport."""

    def __init__(self, core: SitlCore, ap: Autopilot) -> None:
        self.core, self.ap = core, ap
        self.sim_codec = MavCodec(system_id=hil.SIM_SYSTEM_ID, component_id=hil.SIM_COMPONENT_ID)
        self.sim_end, self.ap_end = MemoryTransport.pair()
        self.now_s = 0.0
        self.sent_to_ap: list[Msg] = []
        self.wire: list[bytes] = []

    def _sim_send(self, msgs: list[Msg]) -> None:
        for m in msgs:
            data = self.sim_codec.encode(m)
            self.wire.append(data)
            self.sim_end.send(data)

    def ap_to_sim(self, msg: Msg) -> None:
        self.ap_end.send(self.ap.codec.encode(msg))
        got = self.sim_end.recv(0.0)
        assert got is not None
        for m in self.sim_codec.feed(got[0]):
            self._sim_send(self.core.handle(m, now_s=self.now_s))

    def poll(self, now_s: float) -> None:
        self.now_s = now_s
        self._sim_send(self.core.poll(now_s=now_s))

    def sim_to_ap(self) -> list[Msg]:
        msgs = [m for d, _ in self.ap_end.recv_all() for m in self.ap.codec.feed(d)]
        self.sent_to_ap += msgs
        return msgs

    def connect(self) -> None:
        self.ap_to_sim(self.ap.codec.mav.heartbeat_encode(
            mavlink2.MAV_TYPE_SUBMARINE, mavlink2.MAV_AUTOPILOT_GENERIC, 0, 0, 4))

    def cycle(self, dt_wall_s: float = 0.001) -> int:
        """Answer every HIL_SENSOR waiting; return how many were answered."""
        n = 0
        for m in self.sim_to_ap():
            if m.get_type() == "HIL_SENSOR":
                self.now_s += dt_wall_s
                self.ap_to_sim(self.ap.answer(m))
                n += 1
        return n


def _sensors(msgs: list[Msg]) -> list[Msg]:
    return [m for m in msgs if m.get_type() == "HIL_SENSOR"]


def test_waits_for_the_autopilot_to_speak_first() -> None:
    core = SitlCore(_ipdt())
    assert core.state == "waiting" and core.next_poll_s() == math.inf
    assert core.poll(now_s=100.0) == []


def test_lockstep_exactly_one_sensor_per_actuator_message() -> None:
    p = Pair(SitlCore(_ipdt(), SitlConfig(truth_rate_hz=0, heartbeat_rate_hz=0)), Autopilot())
    p.connect()
    first = _sensors(p.sim_to_ap())
    assert [m.time_usec for m in first] == [0]
    p.ap_to_sim(p.ap.answer(first[0]))
    for _ in range(200):
        new = _sensors(p.sim_to_ap())
        assert len(new) == 1  # one answer -> one sensor message, never more
        p.now_s += 0.0005
        p.poll(p.now_s)  # wall time passing below the timeout sends nothing
        assert p.sim_end.pending() == 0 and p.ap_end.pending() == 0
        p.ap_to_sim(p.ap.answer(new[0]))
    times = [m.time_usec for m in _sensors(p.sent_to_ap)]
    assert times == [10_000 * i for i in range(201)]
    assert p.core.stats.steps == 201 and p.core.stats.timeouts == 0
    assert p.core.stats.resends == 0 and p.core.stats.stale_actuators == 0
    # the loop closes over the link: in 2 s the vehicle dived toward the 12 m setpoint
    # (δs saturates at 0.3 rad after its 10 °/s rate limit: depth rate <= 0.015 m/s)
    assert 10.01 < p.ap.depths[-1] < 10.03
    assert p.ap.depths == sorted(p.ap.depths)


def test_free_wheel_start_resends_t0_until_the_first_answer() -> None:
    cfg = SitlConfig(truth_rate_hz=0, heartbeat_rate_hz=0, freewheel_resend_s=0.05)
    p = Pair(SitlCore(_ipdt(), cfg), Autopilot())
    p.connect()
    assert p.core.state == "starting"
    for k in range(1, 6):  # the autopilot is slow to start: it hears t = 0 again and again
        p.poll(0.051 * k)
    sensors = _sensors(p.sim_to_ap())
    assert [m.time_usec for m in sensors] == [0] * 6
    assert p.core.stats.resends == 5 and p.core.stats.timeouts == 0
    assert p.core.sim_time_usec == 0  # physics does not run while starting
    p.ap_to_sim(p.ap.answer(sensors[-1]))
    assert p.core.state == "running"
    assert [m.time_usec for m in _sensors(p.sim_to_ap())] == [10_000]


def test_autopilot_that_never_answers_is_given_up_on() -> None:
    cfg = SitlConfig(give_up_s=2.0)
    p = Pair(SitlCore(_ipdt(), cfg), Autopilot())
    p.connect()
    t = 0.0
    for _ in range(100):
        t += 0.05
        p.poll(t)
        if p.core.finished:
            break
    assert p.core.failed
    assert "never answered the first HIL_SENSOR" in (p.core.stop_reason or "")


def _running_pair(cfg: SitlConfig) -> Pair:
    p = Pair(SitlCore(_ipdt(), cfg), Autopilot())
    p.connect()
    p.cycle()
    p.cycle()
    return p


def test_late_autopilot_is_waited_for_reported_and_the_sensor_resent() -> None:
    p = _running_pair(SitlConfig(truth_rate_hz=0, heartbeat_rate_hz=0, lockstep_timeout_s=1.0,
                                 give_up_s=5.0))
    outstanding = _sensors(p.sim_to_ap())
    assert len(outstanding) == 1
    t_out = outstanding[0].time_usec
    steps = p.core.stats.steps
    start = p.now_s
    p.poll(start + 0.999)
    assert p.core.stats.timeouts == 0 and p.ap_end.pending() == 0
    p.poll(start + 1.001)
    events = p.core.drain_events()
    assert p.core.stats.timeouts == 1
    assert any("lockstep timeout #1" in e and "re-sending" in e for e in events)
    resent = _sensors(p.sim_to_ap())
    assert [m.time_usec for m in resent] == [t_out]  # the same question, no step taken
    assert p.core.stats.steps == steps
    # the autopilot wakes up and answers both copies: one step, the duplicate is stale
    p.ap_to_sim(p.ap.answer(outstanding[0]))
    p.ap_to_sim(p.ap.answer(resent[0]))
    assert p.core.stats.steps == steps + 1 and p.core.stats.stale_actuators == 1
    assert [m.time_usec for m in _sensors(p.sim_to_ap())] == [t_out + 10_000]
    # give up after give_up_s of waiting for one answer
    t = p.now_s
    for k in range(1, 10):
        p.poll(t + 1.0001 * k)
    assert p.core.failed and "giving up" in (p.core.stop_reason or "")


def test_on_timeout_hold_continues_with_the_last_values() -> None:
    p = _running_pair(SitlConfig(truth_rate_hz=0, heartbeat_rate_hz=0, on_timeout="hold"))
    (q,) = _sensors(p.sim_to_ap())
    held = p.core.applied_command
    steps = p.core.stats.steps
    p.poll(p.now_s + 1.01)
    assert p.core.stats.timeouts == 1 and p.core.stats.steps == steps + 1
    assert p.core.applied_command == held
    assert [m.time_usec for m in _sensors(p.sim_to_ap())] == [q.time_usec + 10_000]
    p.ap_to_sim(p.ap.answer(q))  # the late answer is now stale
    assert p.core.stats.stale_actuators == 1


def test_on_timeout_stop_ends_the_run_with_an_error() -> None:
    p = _running_pair(SitlConfig(on_timeout="stop"))
    p.poll(p.now_s + 1.5)
    assert p.core.finished and p.core.failed
    assert "stopping (on_timeout=stop)" in (p.core.stop_reason or "")


def test_actuator_delay_of_k_steps() -> None:
    k = 3
    p = Pair(SitlCore(_ipdt(), SitlConfig(actuator_delay_steps=k, truth_rate_hz=0)),
             Autopilot(setpoint_m=15.0, gain=0.01))
    p.connect()
    answers: list[float] = []
    applied: list[float] = []
    for _ in range(20):
        for m in _sensors(p.sim_to_ap()):
            a = p.ap.answer(m)
            answers.append(hil.msg_to_actuator_command(a).command.stern_rad)
            p.ap_to_sim(a)
            applied.append(p.core.applied_command.stern_rad)
    start = 0.0  # the IPDT vehicle starts with its planes at zero
    assert applied[:k] == [start] * k
    assert applied[k:] == pytest.approx(answers[: len(applied) - k], rel=1e-6)
    assert p.core.stats.age_usec[-1] == 0  # age at receipt; the delay is applied on top


def test_truth_heartbeat_rates_and_duration() -> None:
    cfg = SitlConfig(truth_rate_hz=25.0, heartbeat_rate_hz=1.0, duration_s=2.0)
    p = Pair(SitlCore(_ipdt(), cfg), Autopilot())
    p.connect()
    for _ in range(1000):
        if p.core.finished or p.cycle() == 0:
            break
    assert p.core.finished and not p.core.failed
    assert "duration reached" in (p.core.stop_reason or "")
    types = [m.get_type() for m in p.sent_to_ap]
    assert types.count("HIL_SENSOR") == 200  # t = 0 .. 1.99 s; the 2.00 s sample is not sent
    assert types.count("HIL_STATE_QUATERNION") == 50
    assert types.count("HEARTBEAT") == 2
    hb = next(m for m in p.sent_to_ap if m.get_type() == "HEARTBEAT")
    assert hb.type == mavlink2.MAV_TYPE_ONBOARD_CONTROLLER
    truth = [hil.msg_to_truth(m) for m in p.sent_to_ap if m.get_type() == "HIL_STATE_QUATERNION"]
    assert truth[0].depth_m == pytest.approx(10.0, abs=1e-3)
    # the truth message precedes the sensor message of the same sim time
    i = types.index("HIL_STATE_QUATERNION", 1)
    assert p.sent_to_ap[i + 1].time_usec == p.sent_to_ap[i].time_usec


def test_set_message_interval_changes_the_truth_rate_and_is_acked() -> None:
    p = Pair(SitlCore(_ipdt(), SitlConfig(truth_rate_hz=0, heartbeat_rate_hz=0)), Autopilot())
    p.connect()
    p.ap_to_sim(p.ap.codec.mav.command_long_encode(
        hil.SIM_SYSTEM_ID, 0, mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
        mavlink2.MAVLINK_MSG_ID_HIL_STATE_QUATERNION, 50_000, 0, 0, 0, 0, 0))
    got = p.sim_to_ap()
    acks = [m for m in got if m.get_type() == "COMMAND_ACK"]
    assert acks and acks[0].result == mavlink2.MAV_RESULT_ACCEPTED
    p.ap_to_sim(p.ap.answer(_sensors(got)[0]))
    for _ in range(100):
        p.cycle()
    types = [m.get_type() for m in p.sent_to_ap]
    assert 19 <= types.count("HIL_STATE_QUATERNION") <= 21  # 20 Hz over ~1 s


def _lockstep_wire(seed: int, wall_dt_s: float, pause_at: int | None,
                   ) -> tuple[list[bytes], int]:
    core = SitlCore(SimCore(SimConfig(seed=seed)), SitlConfig(truth_rate_hz=50))
    p = Pair(core, Autopilot(setpoint_m=21.0))
    p.connect()
    for i in range(150):
        if pause_at is not None and i == pause_at:  # the autopilot is paused for 3.5 s
            p.poll(p.now_s + 1.2)
            p.poll(p.now_s + 1.2)
            p.poll(p.now_s + 1.2)
        p.cycle(dt_wall_s=wall_dt_s)
    assert core.stats.steps >= 150
    payloads = [bytes(m.get_payload()) for m in p.sent_to_ap]  # sequence numbers differ
    return payloads, core.stats.resends


def test_lockstep_is_bit_identical_whatever_the_wall_clock() -> None:
    a, _ = _lockstep_wire(seed=7, wall_dt_s=0.0001, pause_at=None)
    b, _ = _lockstep_wire(seed=7, wall_dt_s=0.02, pause_at=None)
    c, resends = _lockstep_wire(seed=7, wall_dt_s=0.0001, pause_at=40)  # timeouts, re-sends
    assert resends == 3
    c_dedup = [x for i, x in enumerate(c) if i == 0 or x != c[i - 1]]
    assert a == b
    assert a == c_dedup
    assert a != _lockstep_wire(seed=8, wall_dt_s=0.0001, pause_at=None)[0]  # noise: the seed


def test_realtime_paces_by_wall_clock_and_applies_answers_on_arrival() -> None:
    cfg = SitlConfig(mode="realtime", speedup=2.0, truth_rate_hz=0, heartbeat_rate_hz=0)
    p = Pair(SitlCore(_ipdt(), cfg), Autopilot())
    p.connect()  # t0 at wall 0
    assert [m.time_usec for m in _sensors(p.sim_to_ap())] == [0]
    p.poll(0.0049)  # 2x speed-up: 10 ms of sim time every 5 ms of wall time
    assert _sensors(p.sim_to_ap()) == []
    p.poll(0.0051)
    s1 = _sensors(p.sim_to_ap())
    assert [m.time_usec for m in s1] == [10_000]
    assert p.core.next_poll_s() == pytest.approx(0.010)
    p.poll(0.0251)  # 4 more periods due at once: sent back to back
    assert [m.time_usec for m in _sensors(p.sim_to_ap())] == [20_000, 30_000, 40_000, 50_000]
    p.ap_to_sim(p.ap.answer(s1[0]))  # an answer 40 ms of sim time late
    assert p.core.stats.age_usec[-1] == 40_000
    stern = hil.msg_to_actuator_command(p.ap.answer(s1[0])).command.stern_rad
    assert p.core.applied_command.stern_rad == 0.0  # applied at the next step
    p.poll(0.0301)
    assert p.core.applied_command.stern_rad == pytest.approx(stern, rel=1e-6)
    p.ap_to_sim(p.ap.answer(s1[0]))  # a duplicate (or reordered) answer is stale
    assert p.core.stats.stale_actuators == 1


def test_realtime_overrun_skips_ahead_instead_of_bursting() -> None:
    cfg = SitlConfig(mode="realtime", max_catchup_steps=5, truth_rate_hz=0, heartbeat_rate_hz=0)
    p = Pair(SitlCore(_ipdt(), cfg), Autopilot())
    p.connect()
    p.poll(0.5)  # the shell was stalled for 50 periods
    assert p.core.stats.overruns == 1 and p.core.stats.steps == 1
    assert len(_sensors(p.sim_to_ap())) == 2
    assert p.core.next_poll_s() == pytest.approx(0.51)


@pytest.mark.parametrize(
    ("kwargs", "needle"),
    [
        ({"mode": "fast"}, "mode="),
        ({"rate_hz": 0.5}, "rate_hz="),
        ({"rate_hz": 300.0}, "whole number of µs"),
        ({"truth_rate_hz": 500.0}, "truth_rate_hz="),
        ({"on_timeout": "ignore"}, "on_timeout="),
        ({"give_up_s": 0.5}, "give_up_s="),
        ({"mode": "realtime", "actuator_delay_steps": 2}, "lockstep-only"),
        ({"speedup": 0.0}, "speedup="),
        ({"duration_s": -1.0}, "duration_s="),
    ],
)
def test_bad_config_names_the_field(kwargs: dict[str, object], needle: str) -> None:
    with pytest.raises(ConfigError, match=needle):
        SitlConfig(**kwargs)  # type: ignore[arg-type]


def test_repeated_and_non_finite_controls_are_decoded_consistently() -> None:
    p = Pair(SitlCore(_ipdt(), SitlConfig(truth_rate_hz=0, heartbeat_rate_hz=0)), Autopilot())
    p.connect()
    controls = [0.5, 0.0, 0.0, 0.0, 0.4] + [0.0] * 11
    nan_controls = [math.nan, 0.0, 0.0, 0.0, 0.4] + [0.0] * 11
    applied = []
    for i in range(6):
        (s,) = _sensors(p.sim_to_ap())
        c = nan_controls if i in (3, 4) else controls
        p.ap_to_sim(mavlink2.MAVLink_hil_actuator_controls_message(s.time_usec, c, 129, 1))
        applied.append(p.core.applied_command)
    assert p.core.stats.rejected_values == 2  # each NaN answer counted, none cached
    stern = 0.5 * math.radians(20.0)
    assert all(a.stern_rad == pytest.approx(stern) for a in applied)  # NaN: previous value
    assert all(a.prop_rpm == pytest.approx(600.0) for a in applied)
