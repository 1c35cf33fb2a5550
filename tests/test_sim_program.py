"""The sim's program (sim.program.SimProgram), driven in memory: no sockets, no clock.

The program owns everything a datagram causes in ``ipi-mav sim``: the peer latch, the
core's answer, the truth rows, the answers packed ahead for speculation, the real-time
steps. These tests feed it datagrams with a source and a time, as the shell and the
in-process router do, and read what it returns.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from ipi_mav.mavlink import hil
from ipi_mav.mavlink.codec import MavCodec, mavlink2
from ipi_mav.program import Address
from sim.core import SimConfig
from sim.process_config import SimProcessConfig
from sim.program import SimProgram
from sim.sitl_config import SitlConfig
from sim.truth_csv import TruthRow

AP: Address = ("127.0.0.1", 14001)
STRANGER: Address = ("127.0.0.1", 14002)


def _program(*, truth: bool = False, **sitl: object) -> SimProgram:
    sitl.setdefault("duration_s", 2.0)
    return SimProgram(SimProcessConfig(
        port=0, sim=SimConfig(seed=5), sitl=SitlConfig(**sitl),  # type: ignore[arg-type]
        truth_csv=Path("truth.csv") if truth else None, adaptive_speculation=False))


class Autopilot:
    """A zero-order-hold autopilot: answers every HIL_SENSOR, changing its controls at
    every 10th (a 10 Hz loop at a 100 Hz exchange), repeating its answer to a re-sent one."""

    def __init__(self) -> None:
        self.codec = MavCodec(system_id=1, component_id=1)
        self.sensors: list[int] = []
        self.answers: dict[int, bytes] = {}
        self.cmd = hil.HilCommand(prop_rpm=636.6)

    def hello(self) -> bytes:
        return self.codec.encode(self.codec.mav.heartbeat_encode(12, 3, 0, 0, 4))

    def receive(self, data: bytes) -> list[bytes]:
        out = []
        for m in self.codec.feed(data):
            if m.get_type() != "HIL_SENSOR":
                continue
            t = int(m.time_usec)
            if t not in self.answers:
                if len(self.sensors) % 10 == 0:
                    depth = (m.abs_pressure - 1013.25) * 100.0 / (1025.0 * 9.80665)
                    self.cmd = hil.HilCommand(stern_rad=0.05 * (21.0 - depth), prop_rpm=636.6)
                self.sensors.append(t)
                self.answers[t] = self.codec.encode(hil.actuator_command_to_msg(
                    self.cmd, time_usec=t))
            out.append(self.answers[t])
        return out


def _types(datagrams: list[tuple[bytes, Address | None]]) -> list[str]:
    codec = MavCodec(system_id=1, component_id=1)
    return [m.get_type() for data, _ in datagrams for m in codec.feed(data)]


def fly(prog: SimProgram, ap: Autopilot, *, now_s: float = 0.0, source: Address = AP,
        inbox: list[bytes] | None = None) -> tuple[list[bytes], list[TruthRow]]:
    """Hand datagrams both ways (starting with ``inbox``, by default the autopilot's
    hello) until the program has finished or nothing is left; return every datagram
    the program sent and every record it returned."""
    sent: list[bytes] = []
    records: list[TruthRow] = []
    inbox = [ap.hello()] if inbox is None else inbox
    while inbox and not prog.finished:
        out = prog.on_datagram(inbox.pop(0), source, now_s)
        frames = [data for data, addr in out.datagrams]
        assert all(addr is None for _, addr in out.datagrams)  # to the adopted peer
        if frames:
            records += prog.after_send(now_s).records
        sent += frames
        for data in frames:
            inbox += ap.receive(data)
    return sent, records


def test_the_first_valid_sender_is_adopted() -> None:
    prog, ap = _program(), Autopilot()
    out = prog.on_datagram(b"\x00garbage", STRANGER, 0.0)
    assert out.datagrams == [] and prog.peer is None and prog.latch.refused == 1
    out = prog.on_datagram(ap.hello(), AP, 0.25)
    assert prog.peer == AP and prog.connected_s == 0.25
    assert _types(out.datagrams) == ["HEARTBEAT", "HIL_STATE_QUATERNION", "HIL_SENSOR"]
    assert [addr for _, addr in out.datagrams] == [None] * 3


def listen(prog: SimProgram, t0: float, t1: float) -> None:
    """The shell's looks at the socket between ``t0`` and ``t1`` (every 0.1 s, nothing read)."""
    for i in range(round((t1 - t0) / 0.1) + 1):
        prog.deadline_s(t0 + 0.1 * i)


def test_a_stranger_is_refused_while_the_peer_lives_and_adopted_after_its_silence() -> None:
    # (no start-up re-sends within the test's times: every output is an answer)
    prog, ap, other = _program(freewheel_resend_s=10.0), Autopilot(), Autopilot()
    prog.on_datagram(ap.hello(), AP, 0.0)
    prog.after_send(0.0)
    # a stranger's valid frame, while the autopilot is alive: refused, not answered
    listen(prog, 0.0, 0.5)
    assert prog.on_datagram(other.hello(), STRANGER, 0.5).datagrams == []
    assert prog.peer == AP and prog.latch.refused == 1
    prog.on_datagram(ap.hello(), AP, 0.6)  # the autopilot speaks again
    listen(prog, 0.6, 1.5)
    assert prog.on_datagram(other.hello(), STRANGER, 1.5).datagrams == []  # 0.9 s silent
    assert prog.latch.refused == 2
    # 1.1 s of silence while the sim listened (killed; restarted on a new port of the same
    # host, its first HEARTBEAT as the same system): adopted
    listen(prog, 1.5, 1.7)
    out = prog.on_datagram(other.hello(), STRANGER, 1.7)
    assert prog.peer == STRANGER and prog.latch.adopted == 2 and prog.connected_s == 0.0
    assert out.datagrams == []
    # ... and gets the outstanding HIL_SENSOR again at the next (start-up) re-send
    out = prog.on_idle(10.1)
    assert _types(out.datagrams) == ["HIL_SENSOR"]
    resent = [data for data, _ in out.datagrams]
    prog.after_send(10.1)
    fly(prog, other, now_s=10.1, source=STRANGER, inbox=other.receive(resent[0]))
    assert other.sensors[:2] == [0, 10_000]  # the new autopilot flies from t = 0
    assert ap.sensors == []  # the old one never answered
    assert prog.finished and prog.steps == 200


def test_the_sims_own_stall_is_not_the_autopilots_silence() -> None:
    """Issue 14 item 3: what queued while the sim did not listen (SIGSTOP, a starved CPU)
    meets a live autopilot: a stranger's valid frames are refused, whatever the stall."""
    prog, ap, other = _program(freewheel_resend_s=10.0), Autopilot(), Autopilot()
    prog.on_datagram(ap.hello(), AP, 0.0)
    prog.after_send(0.0)
    listen(prog, 0.0, 0.3)
    # stopped from 0.3 s to 5.3 s; the stranger's frames queued meanwhile are read first
    for i in range(20):
        assert prog.on_datagram(other.hello(), STRANGER, 5.3 + 0.001 * i).datagrams == []
    assert prog.peer == AP and prog.latch.refused == 20 and prog.latch.stalls == 1
    prog.on_datagram(ap.hello(), AP, 5.33)  # the autopilot's own hello, queued behind them
    listen(prog, 5.33, 6.2)
    prog.on_datagram(other.hello(), STRANGER, 6.2)  # 0.87 s of listening silence: too soon
    assert prog.peer == AP and prog.latch.adopted == 1
    assert prog.summary(wall_time_s=1.0).stalls == 1


def test_only_the_restart_sign_replaces_a_gone_autopilot() -> None:
    """After the silence: another host, another system id, or no HEARTBEAT is refused."""
    prog, ap = _program(freewheel_resend_s=10.0), Autopilot()
    prog.on_datagram(ap.hello(), AP, 0.0)
    listen(prog, 0.0, 2.0)
    assert prog.latch.gone(2.0)
    far, intruder = ("127.0.0.2", 14003), Autopilot()
    other_system = MavCodec(system_id=7, component_id=1)
    tries = [(intruder.hello(), far),  # another host
             (other_system.encode(ap.codec.mav.heartbeat_encode(12, 3, 0, 0, 4)),
              STRANGER),  # another system id
             (intruder.codec.encode(hil.actuator_command_to_msg(hil.HilCommand(), time_usec=0)),
              STRANGER),  # no HEARTBEAT
             (b"\xfd\x00garbage", STRANGER)]
    for refused, (data, source) in enumerate(tries, start=1):
        assert prog.on_datagram(data, source, 2.0).datagrams == []
        assert prog.peer == AP and prog.latch.refused == refused
    prog.on_datagram(intruder.hello(), STRANGER, 2.0)  # same host, system 1, HEARTBEAT
    assert prog.peer == STRANGER and prog.summary(wall_time_s=1.0).peers_adopted == 2


def test_one_sensor_per_answer_in_lockstep() -> None:
    prog, ap = _program(speculate=False), Autopilot()
    sent, _ = fly(prog, ap)
    assert ap.sensors == [10_000 * i for i in range(200)]  # t = 0 .. 1.99 s, each once
    assert prog.finished and prog.core.stop_reason is not None
    assert "duration reached" in prog.core.stop_reason
    assert prog.steps == 200 and prog.core.stats.resends == 0
    assert _types([(d, None) for d in sent]).count("HIL_SENSOR") == 200


def test_truth_rows_are_records_one_per_truth_message() -> None:
    prog, ap = _program(truth=True), Autopilot()
    sent, records = fly(prog, ap)
    codec = MavCodec(system_id=1, component_id=1)
    truth_times = [int(m.time_usec) for d in sent for m in codec.feed(d)
                   if m.get_msgId() == mavlink2.MAVLINK_MSG_ID_HIL_STATE_QUATERNION]
    assert len(records) == len(truth_times) == 50  # 25 Hz over 2 s
    assert [r.truth.time_usec for r in records] == truth_times
    assert all(isinstance(r, TruthRow) for r in records)
    assert abs(records[0].truth.position_ned_m[2] - 20.0) < 1e-9  # the initial depth
    # without a truth file the program reads no rows
    assert fly(_program(), Autopilot())[1] == []


def test_speculation_packed_ahead_sends_the_same_bytes() -> None:
    runs = {}
    for spec in (False, True):
        prog = _program(truth=True, speculate=spec)
        runs[spec] = (*fly(prog, Autopilot()), prog)
    (plain, plain_rows, plain_prog), (fast, fast_rows, fast_prog) = runs[False], runs[True]
    assert fast == plain  # every frame, byte for byte
    assert fast_rows == plain_rows
    st = fast_prog.core.stats
    assert plain_prog.core.stats.speculated == 0
    assert st.speculation_hits >= 0.85 * st.steps  # held answers: mostly confirmed ...
    assert fast_prog.codec.stats.predicted >= 0.85 * st.steps  # ... and recognised by bytes


def test_realtime_steps_come_from_on_idle_at_their_wall_times() -> None:
    prog, ap = _program(mode="realtime", speedup=1.0), Autopilot()
    out = prog.on_datagram(ap.hello(), AP, 10.0)  # sim t = 0 at wall 10 s
    assert _types(out.datagrams)[-1] == "HIL_SENSOR"
    prog.after_send(10.0)
    assert prog.deadline_s(10.0) == pytest.approx(10.01)  # the next step, one period on
    assert prog.on_idle(10.005).datagrams == []  # not due yet
    out = prog.on_idle(10.0505)  # five periods later: five steps, one sensor each
    assert _types(out.datagrams).count("HIL_SENSOR") == 5 and prog.steps == 5
    prog.after_send(10.0505)
    assert prog.deadline_s(10.0505) == pytest.approx(10.06)


def test_no_autopilot_ends_the_run_at_the_connect_timeout() -> None:
    prog = SimProgram(SimProcessConfig(port=0, connect_timeout_s=0.5))
    assert prog.deadline_s(3.0) == pytest.approx(3.5)  # the wait starts at the first call
    assert prog.on_idle(3.2).stop is None and not prog.finished
    out = prog.on_idle(3.5)
    assert out.stop is not None and "no autopilot spoke within 0.5 s" in out.stop
    assert prog.finished and prog.connect_timed_out


def test_a_re_sent_sensor_message_goes_out_as_the_same_bytes() -> None:
    """A start-up re-send is a retransmission: the same frame, sequence number included,
    so the next frame's number follows the first send's (the autopilot logs the frames
    of each source numbered contiguously and would otherwise re-pack every later one)."""
    prog, ap = _program(freewheel_resend_s=0.05), Autopilot()
    first = prog.on_datagram(ap.hello(), AP, 0.0)
    sensor = [data for data, _ in first.datagrams][-1]
    prog.after_send(0.0)
    out = prog.on_idle(0.06)
    assert _types(out.datagrams) == ["HIL_SENSOR"]
    assert [data for data, _ in out.datagrams] == [sensor]
    prog.after_send(0.06)
    nxt = prog.on_datagram(ap.receive(sensor)[0], AP, 0.07)
    seqs = [data[4] for data, _ in nxt.datagrams]
    assert seqs[0] == (sensor[4] + 1) & 0xFF  # no number used up by the re-send
    assert prog.core.stats.resends == 1
