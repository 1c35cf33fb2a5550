"""The autopilot shell packs its next answer ahead; the bytes it sends and logs do not change.

A scripted simulator (a real :class:`sim.sitl_core.SitlCore` on a
:class:`sim.core.SimCore`, in process) drives a real
:class:`ipi_mav.autopilot.shell.AutopilotProcess`; the same run with
``MavCodec.encode_ahead`` switched off must send the same frames and write the
same ``.tlog`` and CSV, byte for byte.
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from ipi_mav.autopilot.core import AutopilotConfig, AutopilotCore
from ipi_mav.autopilot.schedule import parse_depth_steps
from ipi_mav.autopilot.shell import AutopilotProcConfig, AutopilotProcess
from ipi_mav.errors import LocalProtocolError
from ipi_mav.mavlink import hil
from ipi_mav.mavlink.codec import MavCodec
from ipi_mav.mavlink.endpoint import parse_endpoint
from ipi_mav.mavlink.pressure import depth_to_pressure_hpa
from sim.core import SimConfig, SimCore
from sim.sitl_core import SitlConfig, SitlCore

_SIM = ("127.0.0.1", 9)


class _SimLink:
    """The autopilot's transport: its far end is an in-process lockstep simulator."""

    local_address = ("127.0.0.1", 8)

    def __init__(self, duration_s: float) -> None:
        self.sitl = SitlCore(SimCore(SimConfig(seed=11)), SitlConfig(duration_s=duration_s))
        self.codec = MavCodec(system_id=hil.SIM_SYSTEM_ID, component_id=hil.SIM_COMPONENT_ID)
        self.inbox: list[bytes] = []
        self.sent: list[bytes] = []
        self.peer = _SIM

    def send(self, data: bytes, addr: tuple[str, int] | None = None) -> None:
        self.sent.append(data)
        for msg in self.codec.feed(data):
            self.inbox += [self.codec.encode(m) for m in self.sitl.handle(msg, now_s=0.0)]

    def recv(self, timeout_s: float) -> tuple[bytes, tuple[str, int]] | None:
        return (self.inbox.pop(0), _SIM) if self.inbox else None

    def recv_all(self) -> list[tuple[bytes, tuple[str, int]]]:
        out = [(d, _SIM) for d in self.inbox]
        self.inbox = []
        return out

    def close(self) -> None:
        pass


def _fly(tmp_path: Path) -> tuple[list[bytes], bytes, bytes, int]:
    tmp_path.mkdir()
    link = _SimLink(duration_s=4.0)
    core = AutopilotCore(AutopilotConfig(), schedule=parse_depth_steps("0:20,1:21"))
    cfg = AutopilotProcConfig(sim=parse_endpoint("udpout:127.0.0.1:9"), duration_s=3.0,
                              csv_path=tmp_path / "run.csv", tlog_path=tmp_path / "run.tlog",
                              start_timeout_s=5.0, sim_timeout_s=5.0)
    stats = AutopilotProcess(core, cfg, transport=link).run(install_signal_handlers=False)
    assert stats.sensor_messages == 301 and stats.stop_reason == "duration reached"
    return (link.sent, (tmp_path / "run.tlog").read_bytes(), (tmp_path / "run.csv").read_bytes(),
            stats.answers_packed_ahead)


def test_answers_packed_ahead_are_the_same_bytes(tmp_path: Path,
                                                 monkeypatch: pytest.MonkeyPatch) -> None:
    fast_sent, fast_tlog, fast_csv, packed = _fly(tmp_path / "fast")
    monkeypatch.setattr(MavCodec, "encode_ahead", lambda self, msgs: None)
    plain_sent, plain_tlog, plain_csv, none = _fly(tmp_path / "plain")
    assert none == 0
    # a 10 Hz depth loop answering a 100 Hz exchange holds its output 9 times in 10
    assert packed >= 0.85 * 300
    assert fast_sent == plain_sent
    assert fast_tlog == plain_tlog
    assert fast_csv == plain_csv


def test_a_held_command_reuses_its_controls_list() -> None:
    cmd = hil.HilCommand(stern_rad=0.1, prop_rpm=700.0)
    a = hil.actuator_command_to_msg(cmd, time_usec=10_000)
    b = hil.actuator_command_to_msg(cmd, time_usec=20_000)
    assert a.controls is b.controls and b.time_usec == 20_000
    # an equal but new command object gets its own list (identity is the contract)
    c = hil.actuator_command_to_msg(hil.HilCommand(stern_rad=0.1, prop_rpm=700.0),
                                    time_usec=30_000)
    assert c.controls == a.controls and c.controls is not a.controls
    assert a.controls[hil.CONTROL_STERN] == pytest.approx(0.1 / math.radians(20.0))
    with pytest.raises(LocalProtocolError):
        hil.actuator_command_to_msg(hil.HilCommand(stern_rad=math.nan), time_usec=1)


def _sensor(t_us: int, depth_m: float = 20.0) -> mavlink2.MAVLink_message:
    return mavlink2.MAVLink_hil_sensor_message(
        t_us, 0.0, 0.0, -9.8, 0.0, 0.0, 0.0, 0.2, 0.0, 0.45, depth_to_pressure_hpa(depth_m),
        0.0, 0.0, 10.0, 0x1FFF, 0)


def test_the_core_answers_with_the_message_it_promised_only_while_it_holds() -> None:
    core = AutopilotCore(AutopilotConfig(), schedule=parse_depth_steps("0:20"))
    assert core.answer_ahead(10_000) is None  # nothing flown yet: an update is due
    (first,) = core.handle(_sensor(0))  # control update at t = 0 (10 Hz: next at 0.1 s)
    promised = core.answer_ahead(10_000)
    assert promised is not None and promised.time_usec == 10_000
    (answer,) = core.handle(_sensor(10_000))
    assert answer is promised  # held output: the very object (the shell's frame packed ahead)
    assert answer.controls is first.controls and answer.flags == first.flags
    # promised for another time: a fresh message, with the right time
    core.answer_ahead(25_000)
    (other,) = core.handle(_sensor(20_000))
    assert other.time_usec == 20_000 and other is not promised
    # disarmed in between: the promise is not kept (the mode field changes)
    promised = core.answer_ahead(30_000)
    core.state.commander.force_armed(False)
    (disarmed,) = core.handle(_sensor(30_000))
    assert disarmed is not promised and disarmed.mode == 0 and promised.mode != 0
    core.state.commander.force_armed(True)
    # a control update is due at 0.1 s: no promise, and the answer there is a new command
    assert core.answer_ahead(100_000) is None
    (update,) = core.handle(_sensor(100_000))
    assert core.stats.control_updates == 2 and update.time_usec == 100_000
    # the simulator-link failsafe neutralises the command, and the next sensor message (one
    # period on: lockstep, nothing happened) restores the very command held: promise kept
    promised = core.answer_ahead(110_000)
    core.set_sim_link_lost(True)
    assert core.command.stern_rad == 0.0
    (back,) = core.handle(_sensor(110_000))
    assert back is promised and back.controls is update.controls
    # a restarted simulator (time back to 0): a new run, a new command, a fresh message
    promised = core.answer_ahead(120_000)
    (restart,) = core.handle(_sensor(0))
    assert restart is not promised and restart.time_usec == 0 and core.stats.sim_resets == 1
