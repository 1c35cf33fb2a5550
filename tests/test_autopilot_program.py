"""The autopilot program in memory: MAVLink bytes in, answers, tlog frames and records out.

:class:`ipi_mav.autopilot.program.AutopilotProgram` driven with sensor messages encoded
by a simulator's :class:`MavCodec`, and with a fake clock (``now_s``): no sockets, no
sleeps.
"""

from __future__ import annotations

from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from ipi_mav.autopilot.core import AutopilotConfig, AutopilotCore
from ipi_mav.autopilot.program import AutopilotProgram, AutopilotProgramConfig
from ipi_mav.autopilot.schedule import parse_depth_steps
from ipi_mav.errors import ConfigError, LinkTimeout
from ipi_mav.mavlink import hil
from ipi_mav.mavlink.codec import MavCodec
from ipi_mav.mavlink.pressure import depth_to_pressure_hpa
from ipi_mav.program import Output, Program

SIM = ("sim.in-memory", 0)  # an address label only: no socket is opened
PERIOD_US = 10_000  # a 100 Hz exchange


class Sim:
    """The simulator's side: its codec makes the datagrams, and decodes the answers."""

    def __init__(self) -> None:
        self.codec = MavCodec(system_id=hil.SIM_SYSTEM_ID, component_id=hil.SIM_COMPONENT_ID)

    def sensor(self, t_us: int, depth_m: float = 20.0) -> bytes:
        return self.codec.encode(mavlink2.MAVLink_hil_sensor_message(
            t_us, 0.0, 0.0, -9.8, 0.0, 0.0, 0.0, 0.2, 0.0, 0.45,
            depth_to_pressure_hpa(depth_m), 0.0, 0.0, 10.0, 0x1FFF, 0))

    def heartbeat(self) -> bytes:
        return self.codec.encode(mavlink2.MAVLink_heartbeat_message(
            mavlink2.MAV_TYPE_SUBMARINE, mavlink2.MAV_AUTOPILOT_GENERIC, 0, 0, 0, 3))

    def decode(self, data: bytes) -> list[Any]:
        return list(MavCodec(system_id=255, component_id=0).feed(data))


class Port:
    """A side port that records when it is serviced."""

    def __init__(self) -> None:
        self.calls: list[tuple[float, float]] = []
        self.closed = False

    def service(self, *, sim_time_s: float, wall_s: float) -> None:
        self.calls.append((sim_time_s, wall_s))

    def close(self) -> None:
        self.closed = True


def make(**config: Any) -> tuple[AutopilotProgram, Port]:
    core = AutopilotCore(AutopilotConfig(), schedule=parse_depth_steps("0:20,0.5:21"))
    port = Port()
    return AutopilotProgram(core, AutopilotProgramConfig(**config), side_ports=[port]), port


def exchange(prog: AutopilotProgram, data: bytes, now_s: float) -> tuple[list[bytes], Output]:
    """One datagram in: the answer frames (copied: the output is reused), then after_send."""
    datagrams = list(prog.on_datagram(data, SIM, now_s).datagrams)
    assert all(addr is None for _, addr in datagrams)  # to the simulator
    return [frame for frame, _ in datagrams], prog.after_send(now_s + 1e-4)


def tlog_types(out: Output) -> list[list[str]]:
    sim = Sim()
    return [[sim.decode(f)[0].get_type() for f in frames] for _, frames in out.tlog]


def test_it_is_a_program() -> None:
    prog, _ = make()
    face: Program = prog  # (mypy checks the protocol)
    assert face.deadline_s(5.0) == 5.0  # before the opening hello: due at once


def test_each_sensor_message_gets_one_answer_with_its_time() -> None:
    prog, _ = make()
    sim = Sim()
    prog.on_idle(0.0)
    for k in range(5):
        sent, _ = exchange(prog, sim.sensor(k * PERIOD_US), 0.01 * k)
        (answer,) = sent
        (msg,) = sim.decode(answer)
        assert msg.get_type() == "HIL_ACTUATOR_CONTROLS" and msg.time_usec == k * PERIOD_US
        assert msg.get_srcSystem() == prog.codec.system_id
    assert prog.stats.sensor_messages == 5 and prog.started
    assert len(prog.stats.processing_s) == 5 and len(prog.stats.cycle_s) == 4
    assert prog.stats.processing_s[0] == pytest.approx(1e-4)


def test_the_first_sensor_message_logs_our_heartbeat_then_itself_and_the_answer() -> None:
    prog, _ = make()
    sim = Sim()
    prog.on_idle(0.0)
    _, out = exchange(prog, sim.heartbeat(), 0.001)  # before the first sensor: logged too
    assert tlog_types(out) == [["HEARTBEAT"]]
    sensor = sim.sensor(0)
    sent, out = exchange(prog, sensor, 0.002)
    assert tlog_types(out) == [["HEARTBEAT"], ["HIL_SENSOR", "HIL_ACTUATOR_CONTROLS"]]
    (hb,) = sim.decode(out.tlog[0][1][0])
    assert hb.get_srcSystem() == prog.codec.system_id and hb.type == mavlink2.MAV_TYPE_SUBMARINE
    # logged as received and as sent, stamped with the sensor's time
    assert out.tlog[1] == (0, [sensor, *sent])
    # our heartbeat took the first sequence number of the link's codec, the answer the next
    assert [sim.decode(f)[0].get_seq() for f in (out.tlog[0][1][0], sent[0])] == [0, 1]


def test_a_resent_sensor_message_is_answered_byte_for_byte_and_not_logged_again() -> None:
    prog, port = make()
    sim = Sim()
    prog.on_idle(0.0)
    exchange(prog, sim.sensor(0), 0.0)
    sensor = sim.sensor(PERIOD_US)
    first, out = exchange(prog, sensor, 0.01)
    assert len(out.tlog) == 1
    serviced = len(port.calls)
    again, out = exchange(prog, sensor, 0.5)  # the sim timed out and re-sent it
    assert again == first
    assert out.tlog == [] and out.records == []
    assert prog.stats.duplicate_sensors == 1 and prog.stats.sensor_messages == 2
    assert len(port.calls) == serviced + 1  # a sensor datagram: the side ports run
    # the next new sensor message gets the next sequence number, and is logged
    nxt, out = exchange(prog, sim.sensor(2 * PERIOD_US), 0.51)
    assert sim.decode(nxt[0])[0].get_seq() == (sim.decode(first[0])[0].get_seq() + 1) & 0xFF
    assert len(out.tlog) == 1


def test_the_answer_packed_ahead_is_sent_while_the_core_holds_its_output(
        monkeypatch: pytest.MonkeyPatch) -> None:
    def fly() -> tuple[list[bytes], list[Any], int]:
        prog, _ = make()
        sim = Sim()
        prog.on_idle(0.0)
        sent: list[bytes] = []
        logged: list[Any] = []
        for k in range(40):  # 0.4 s: four control updates at 10 Hz
            answer, out = exchange(prog, sim.sensor(k * PERIOD_US), 0.01 * k)
            sent += answer
            logged += [(t, list(frames)) for t, frames in out.tlog]
        return sent, logged, prog.stats.answers_packed_ahead

    fast_sent, fast_log, packed = fly()
    # the core holds its output between its updates: 9 answers in 10 were packed ahead
    # (not the first two: the period is known after the second sensor message)
    assert packed == 40 - 4 - 2 + 1
    monkeypatch.setattr(MavCodec, "encode_ahead", lambda self, msgs: None)
    plain_sent, plain_log, none = fly()
    assert none == 0
    assert fast_sent == plain_sent and fast_log == plain_log


def test_records_come_after_the_send_of_each_control_update() -> None:
    prog, _ = make()
    sim = Sim()
    prog.on_idle(0.0)
    counts = []
    for k in range(21):
        counts.append(len(exchange(prog, sim.sensor(k * PERIOD_US), 0.01 * k)[1].records))
    assert [k for k, n in enumerate(counts) if n] == [0, 10, 20]  # 10 Hz


def test_the_hello_is_repeated_while_the_simulator_is_silent() -> None:
    prog, port = make(hello_interval_s=0.2, idle_poll_s=0.05)
    sim = Sim()

    def hellos(now_s: float) -> list[str]:
        out = prog.on_idle(now_s)
        return [m.get_type() for data, _ in out.datagrams for m in sim.decode(data)]

    assert hellos(0.0) == ["HEARTBEAT"]
    assert prog.deadline_s(0.0) == pytest.approx(0.05)
    assert hellos(0.1) == []
    assert hellos(0.2) == ["HEARTBEAT"]
    assert hellos(0.3) == [] and hellos(0.4) == ["HEARTBEAT"]
    # the hellos have a codec of their own: 0, 1, 2
    assert prog.hello_codec.mav.seq == 3 and prog.codec.mav.seq == 0
    exchange(prog, sim.sensor(0), 0.45)
    assert hellos(0.5) == [] and hellos(1.4) == []  # the link is alive: no hello
    assert hellos(1.5) == ["HEARTBEAT"]  # > 1 s of silence: the simulator may have restarted
    assert prog.stats.hellos_sent == 4
    assert port.calls[-1] == (0.0, 1.5)  # idle: the side ports, with the caller's time


def test_no_sensor_message_within_the_start_timeout_raises() -> None:
    prog, _ = make(start_timeout_s=2.0)
    prog.on_idle(10.0)
    prog.on_idle(12.0)
    with pytest.raises(LinkTimeout, match="no sensor message from the simulator"):
        prog.on_idle(12.01)
    assert prog.stats.stop_reason == "start timeout"


def test_a_silent_simulator_raises_the_sim_timeout() -> None:
    prog, _ = make(sim_timeout_s=3.0, sim_label="udpout:sim.in-memory:0")
    prog.on_idle(0.0)
    exchange(prog, Sim().sensor(0), 0.1)
    prog.on_idle(3.1)
    with pytest.raises(LinkTimeout, match=r"udpout:sim\.in-memory:0 sent nothing for 3 s"):
        prog.on_idle(3.11)
    assert prog.stats.stop_reason == "sim timeout"


def test_the_duration_stops_after_the_first_answer_at_or_past_it() -> None:
    prog, _ = make(duration_s=0.05)
    sim = Sim()
    prog.on_idle(0.0)
    stops = []
    for k in range(6):
        sent, out = exchange(prog, sim.sensor(k * PERIOD_US), 0.01 * k)
        assert len(sent) == 1
        stops.append(out.stop)
    assert stops == [None] * 5 + ["duration reached"]
    assert prog.stats.stop_reason == "duration reached"


def test_side_ports_run_after_sensor_datagrams_and_every_idle_poll() -> None:
    prog, port = make(idle_poll_s=0.05)
    sim = Sim()
    prog.on_idle(0.0)
    exchange(prog, sim.sensor(0), 0.01)
    assert port.calls == [(0.0, 0.01)]
    exchange(prog, sim.heartbeat(), 0.02)  # not a sensor message, soon after: nothing
    assert len(port.calls) == 1
    exchange(prog, sim.heartbeat(), 0.07)  # idle_poll_s since the last service
    assert port.calls[-1] == (0.0, 0.07)
    assert prog.deadline_s(0.08) == pytest.approx(0.12)
    assert prog.side_ports[0] is prog.failsafe
    prog.close()
    assert port.closed


def test_the_stats_report_has_the_keys_the_runner_reads() -> None:
    prog, _ = make()
    sim = Sim()
    prog.on_idle(0.0)
    for k in range(3):
        exchange(prog, sim.sensor(k * PERIOD_US), 0.01 * k)
    data = prog.stats_report()
    assert data["sensor_messages"] == 3 and data["datagrams_in"] == 3
    assert data["control_updates"] == 1 and data["processing_us"]["count"] == 3
    assert {"cpu_s", "core", "codec", "failsafe", "realtime_factor"} <= set(data)
    # the recent intervals (tools/flood.py): each end in whole µs of the shell's clock
    recent = data["sensor_interval_recent"]
    assert recent["clock"] == "monotonic" and recent["us"] == [10_000, 10_000]
    assert recent["end_us"] == [10_000, 20_000] and data["codec"]["tlog_repacked"] == 0


def test_bad_settings_are_refused() -> None:
    with pytest.raises(ConfigError):
        AutopilotProgramConfig(idle_poll_s=0.0)
    with pytest.raises(ConfigError):
        AutopilotProgramConfig(duration_s=-1.0)
    with pytest.raises(ConfigError):
        AutopilotProgramConfig(sim_timeout_s=float("nan"))


def test_without_a_tlog_nothing_is_packed_and_no_heartbeat_takes_a_sequence_number() -> None:
    prog, _ = make(tlog=False)
    sim = Sim()
    prog.on_idle(0.0)
    sent, out = exchange(prog, sim.sensor(0), 0.0)
    assert out.tlog == [] and len(out.records) == 1
    assert sim.decode(sent[0])[0].get_seq() == 0  # (with a tlog: 1, after the heartbeat)
