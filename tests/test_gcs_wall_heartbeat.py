"""The ground station keeps hearing the vehicle while sim time stands still (issue 7).

The autopilot process's ground-station side, sans sockets: GcsPort on an in-memory
transport, GcsCore, FailsafeMonitor and AutopilotCore on one VehicleState, driven with a
fake wall clock exactly as ``AutopilotProcess`` drives them (every side port serviced after
each simulator datagram and every ``idle_poll_s`` = 50 ms of wall time when nothing comes).
An IPDT plant answers the autopilot so sim time runs while the "simulator" talks.
And once with real processes: ``ipi-mav sim`` paused by SIGSTOP under ``ipi-mav
autopilot --gcs``, the ground station a UDP socket of the test (free loopback ports).
"""

from __future__ import annotations

import itertools
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from ipi_mav.autopilot.core import AutopilotCore
from ipi_mav.autopilot.failsafe import FailsafeMonitor
from ipi_mav.autopilot.modes import Mode
from ipi_mav.autopilot.vehicle_state import VehicleState
from ipi_mav.errors import ConfigError
from ipi_mav.gcs.core import GcsCore
from ipi_mav.gcs.port import GcsPort
from ipi_mav.mavlink.codec import MavCodec
from ipi_mav.mavlink.endpoint import parse_endpoint
from ipi_mav.mavlink.pressure import depth_to_pressure_hpa
from ipi_mav.mavlink.transport import Address, UdpTransport

M = mavlink2
_ROOT = Path(__file__).resolve().parents[1]
IDLE_POLL_S = 0.05
SIM_LOST = M.MAV_SYS_STATUS_SENSOR_3D_GYRO


class MemoryTransport:
    """A Transport that keeps what is sent (``udpout``: no peer learning needed)."""

    def __init__(self) -> None:
        self.sent: list[bytes] = []

    @property
    def peer(self) -> Address | None:
        return ("127.0.0.1", 9)

    def send(self, data: bytes, addr: Address | None = None) -> None:
        self.sent.append(data)

    def recv(self, timeout_s: float) -> tuple[bytes, Address] | None:
        return None

    def recv_all(self) -> list[tuple[bytes, Address]]:
        return []

    def close(self) -> None:
        pass


class Shell:
    """The autopilot process's loop, with a fake wall clock and an IPDT plant as simulator."""

    def __init__(self, *, speedup: float = 1.0) -> None:
        self.state = VehicleState(mode=Mode.ALT_HOLD, armed=True, depth_target_m=10.0)
        self.ap = AutopilotCore(state=self.state)
        self.tr = MemoryTransport()
        self.port = GcsPort(GcsCore(self.state), [parse_endpoint("udpout:127.0.0.1:9")],
                            transports=[self.tr])
        self.fs = FailsafeMonitor(self.state, sensor_count=lambda: self.ap.stats.sensor_messages,
                                  gate=self.ap.gate, on_sim_link=self.ap.set_sim_link_lost)
        self.codec = MavCodec(system_id=255, component_id=190)
        self.got: list[tuple[float, Any]] = []  # (wall time, message) at the ground station
        self.wall_s = 100.0
        self.t_us = 0
        self.depth_m = 10.0
        self.speedup = speedup

    def _service(self) -> None:
        sim_s = self.ap.sim_time_s
        for side in (self.fs, self.port):
            side.service(sim_time_s=sim_s, wall_s=self.wall_s)
        for data in self.tr.sent:
            self.got += [(self.wall_s, m) for m in self.codec.feed(data)]
        self.tr.sent.clear()

    def run(self, wall_duration_s: float) -> None:
        """The simulator talks: 100 Hz of sim time, ``speedup`` sim s per wall s."""
        dt_s = 0.01
        for _ in range(round(wall_duration_s * self.speedup / dt_s)):
            p = depth_to_pressure_hpa(self.depth_m)
            msg = M.MAVLink_hil_sensor_message(self.t_us, 0.0, 0.0, -9.8, 0.0, 0.0, 0.0, 0.2,
                                               0.0, 0.45, p, 0.0, 0.0, 10.0, 0x1FFF, 0)
            self.ap.handle(msg)
            self.ap.drain_records()
            self.t_us += round(dt_s * 1e6)
            self.wall_s += dt_s / self.speedup
            self._service()

    def silence(self, wall_duration_s: float) -> None:
        """The simulator is silent (paused, killed): idle polls only, sim time frozen."""
        for _ in range(round(wall_duration_s / IDLE_POLL_S)):
            self.wall_s += IDLE_POLL_S
            self._service()

    def heartbeats(self, t0: float, t1: float) -> list[tuple[float, Any]]:
        return [(t, m) for t, m in self.got if m.get_type() == "HEARTBEAT" and t0 <= t < t1]

    def sys_status(self, t0: float, t1: float) -> list[Any]:
        return [m for t, m in self.got if m.get_type() == "SYS_STATUS" and t0 <= t < t1]


def test_heartbeats_continue_in_wall_time_with_critical_status_while_the_sim_is_silent() -> None:
    sh = Shell()
    sh.run(5.0)
    t_stop = sh.wall_s
    before = sh.heartbeats(0.0, t_stop)
    assert len(before) in (5, 6)  # 1 Hz of sim time = 1 Hz of wall time at speed-up 1
    assert {int(m.system_status) for _, m in before} == {M.MAV_STATE_ACTIVE}
    assert sh.port.stats["wall_heartbeats"] == 0  # running normally: no extra ones

    sh.silence(10.0)  # the simulator stops for 10 s of wall time
    t_resume = sh.wall_s
    during = sh.heartbeats(t_stop, t_resume)
    times = [t for t, _ in during]
    # the first one 1.5 s into the silence, then one per wall second
    assert 8 <= len(during) <= 10
    assert times[0] - t_stop == pytest.approx(1.5, abs=IDLE_POLL_S + 1e-9)
    gaps = [b - a for a, b in itertools.pairwise(times)]
    assert all(abs(g - 1.0) <= IDLE_POLL_S + 1e-9 for g in gaps)
    # the sim-link failsafe (FS_SIM_TIMEOUT = 1 s) is active: CRITICAL, sensors unhealthy
    assert {int(m.system_status) for _, m in during} == {M.MAV_STATE_CRITICAL}
    statuses = sh.sys_status(t_stop, t_resume)
    assert len(statuses) == len(during)
    assert all(not int(s.onboard_control_sensors_health) & SIM_LOST for s in statuses)
    assert sh.port.stats["wall_heartbeats"] == len(during)

    sh.run(5.0)  # the simulator resumes
    after = sh.heartbeats(t_resume, sh.wall_s)
    assert len(after) in (4, 5, 6)
    assert int(after[-1][1].system_status) == M.MAV_STATE_ACTIVE
    assert sh.port.stats["wall_heartbeats"] == len(during)  # back to sim-time pacing alone
    texts = [m.text for _, m in sh.got if m.get_type() == "STATUSTEXT"]
    assert any(t.startswith("Simulator link lost") for t in texts)
    assert "Simulator link restored" in texts


def test_no_wall_heartbeats_at_high_speedup() -> None:
    """At speed-up 50 the sim-time schedule sends 50 heartbeats per wall second; no extra."""
    sh = Shell(speedup=50.0)
    sh.run(2.0)
    assert len(sh.heartbeats(0.0, sh.wall_s)) >= 99
    assert sh.port.stats["wall_heartbeats"] == 0


def test_before_the_simulator_starts_the_vehicle_heartbeats_as_booting() -> None:
    sh = Shell()
    sh.silence(4.0)
    hbs = sh.heartbeats(0.0, sh.wall_s)
    assert len(hbs) >= 3  # one at sim time 0, then the wall-time ones from 1.5 s
    assert {int(m.system_status) for _, m in hbs} == {M.MAV_STATE_BOOT}


@pytest.mark.parametrize("bad", [0.0, -1.0, float("nan"), 61.0])
def test_stall_settings_are_range_checked(bad: float) -> None:
    st = VehicleState()
    with pytest.raises(ConfigError, match="stall_after_s"):
        GcsPort(GcsCore(st), [parse_endpoint("udpout:127.0.0.1:9")],
                transports=[MemoryTransport()], stall_after_s=bad)


# ====================================================================== with real processes
def _collect(gcs: Any, codec: MavCodec, seconds: float) -> list[tuple[float, Any]]:
    """HEARTBEATs from the vehicle (sys 1) for ``seconds`` of wall time, with arrival times."""
    out: list[tuple[float, Any]] = []
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:  # bounded in time
        got = gcs.recv(0.05)
        if got is None:
            continue
        for m in codec.feed(got[0]):
            if m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 1:
                out.append((time.monotonic(), m))
    return out


@pytest.mark.integration
def test_paused_simulator_vehicle_keeps_heartbeating_critical_then_active(tmp_path: Path) -> None:
    """ipi-mav sim + ipi-mav autopilot --gcs; SIGSTOP the sim for 5 s, then SIGCONT."""
    gcs = UdpTransport.open(parse_endpoint("udpin:127.0.0.1:0"))
    codec = MavCodec(system_id=255, component_id=190)
    procs: list[subprocess.Popen[bytes]] = []
    try:
        sim = subprocess.Popen(
            [sys.executable, "-m", "ipi_mav", "sim", "--port", "0", "--duration-s", "3000",
             "--ready-file", str(tmp_path / "sim.json")],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=_ROOT)
        procs.append(sim)
        deadline = time.monotonic() + 30.0
        while not (tmp_path / "sim.json").exists() and time.monotonic() < deadline:
            time.sleep(0.05)
        port = json.loads((tmp_path / "sim.json").read_text())["port"]
        ap = subprocess.Popen(
            [sys.executable, "-m", "ipi_mav", "autopilot", "--sim", f"udpout:127.0.0.1:{port}",
             "--depth-steps", "0:20", "--gcs", f"udpout:127.0.0.1:{gcs.local_address[1]}"],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=_ROOT)
        procs.append(ap)
        running = _collect(gcs, codec, 4.0)
        assert running and int(running[-1][1].system_status) == M.MAV_STATE_ACTIVE
        os.kill(sim.pid, signal.SIGSTOP)
        t_stop = time.monotonic()
        paused = _collect(gcs, codec, 5.0)
        os.kill(sim.pid, signal.SIGCONT)
        resumed = _collect(gcs, codec, 3.0)
    finally:
        for p in procs:
            if p.poll() is None:
                os.kill(p.pid, signal.SIGCONT)
                p.kill()
                p.wait(timeout=10)
        gcs.close()
    # lockstep runs faster than real time, so heartbeats in sim time come many per second;
    # during the pause: none for the first ~1.5 s, then about one per wall second, CRITICAL
    late = [(t, m) for t, m in paused if t - t_stop > 2.0]
    assert 2 <= len(late) <= 4, [round(t - t_stop, 2) for t, _ in paused]
    assert {int(m.system_status) for _, m in late} == {M.MAV_STATE_CRITICAL}
    assert len(paused) <= 6  # wall-time paced, not a burst
    assert resumed and int(resumed[-1][1].system_status) == M.MAV_STATE_ACTIVE
