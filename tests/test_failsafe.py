"""The failsafes (issue 7), in memory: GcsCore + AutopilotCore + FailsafeMonitor, one state.

Sim time is the plant's; wall time is an argument the test chooses, so the
wall-clock timeouts are exercised without sleeping. Every failsafe: its
parameter-chosen action, a STATUSTEXT, HEARTBEAT.system_status CRITICAL, and
recovery when the cause clears. Plus the simulator side's actuator watchdog.
"""

from __future__ import annotations

import math
from collections import deque
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from ipi_mav.autopilot.core import NPSAUV_DEAD_TIME_S, NPSAUV_KP_M_S_PER_RAD, AutopilotCore
from ipi_mav.autopilot.failsafe import FailsafeMonitor, SensorGate
from ipi_mav.autopilot.modes import Mode
from ipi_mav.autopilot.params import ParamStore
from ipi_mav.autopilot.vehicle_state import VehicleState
from ipi_mav.gcs.core import GcsCore
from ipi_mav.gcs.port import params_from_depth_loop
from ipi_mav.mavlink import hil
from ipi_mav.mavlink.codec import MavCodec
from ipi_mav.mavlink.pressure import depth_to_pressure_hpa

M = mavlink2
DT_S = 0.05
KP = NPSAUV_KP_M_S_PER_RAD


class Rig:
    """IPDT plant <-> AutopilotCore <-> VehicleState <-> GcsCore, plus the FailsafeMonitor."""

    def __init__(self, *, depth_m: float = 10.0, target_m: float = 10.0, mode: Mode = Mode.ALT_HOLD,
                 armed: bool = True, **params: float) -> None:
        self.state = VehicleState(mode=mode, armed=armed, depth_target_m=target_m)
        self.ap = AutopilotCore(state=self.state)
        overrides = dict(params_from_depth_loop(self.ap.depth_config))
        overrides.update(params)
        self.gcs = GcsCore(self.state, ParamStore(overrides=overrides))
        self.fs = FailsafeMonitor(self.state, sensor_count=lambda: self.ap.stats.sensor_messages,
                                  gate=self.ap.gate, on_sim_link=self.ap.set_sim_link_lost)
        self.gcs_codec = MavCodec(system_id=255, component_id=190)
        self.ap_codec = MavCodec(system_id=1, component_id=1)
        self.depth_m = depth_m
        self.delay: deque[float] = deque([0.0] * round(NPSAUV_DEAD_TIME_S / DT_S))
        self.t_us = 0
        self.wall_s = 0.0
        self.received: list[Any] = []  # what the ground station got
        self.sterns: list[float] = []

    def gcs_heartbeat(self) -> None:
        hb = M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3)
        for m in self.ap_codec.feed(self.gcs_codec.encode(hb)):
            self.gcs.handle(m, self.t_us / 1e6)

    def service(self) -> None:
        self.fs.service(sim_time_s=self.t_us / 1e6, wall_s=self.wall_s)
        for msg in self.gcs.tick(self.t_us / 1e6):
            self.received.extend(self.gcs_codec.feed(self.ap_codec.encode(msg)))

    def sensor(self, pressure_hpa: float | None = None) -> Any:
        p = depth_to_pressure_hpa(self.depth_m) if pressure_hpa is None else pressure_hpa
        return M.MAVLink_hil_sensor_message(self.t_us, 0.0, 0.0, -9.8, 0.0, 0.0, 0.0, 0.2, 0.0,
                                            0.45, p, 0.0, 0.0, 10.0, 0x1FFF, 0)

    def step(self, *, pressure_hpa: float | None = None, wall_dt_s: float = DT_S) -> float:
        """One sensor exchange and plant step; return the stern plane commanded [rad]."""
        (act,) = self.ap.handle(self.sensor(pressure_hpa))
        stern = float(hil.msg_to_actuator_command(act).command.stern_rad)
        self.sterns.append(stern)
        self.service()
        self.delay.append(stern)
        self.depth_m += KP * self.delay.popleft() * DT_S
        self.t_us += round(DT_S * 1e6)
        self.wall_s += wall_dt_s
        return stern

    def fly(self, duration_s: float, **kw: Any) -> None:
        for _ in range(round(duration_s / DT_S)):
            self.step(**kw)

    def wait_wall(self, seconds: float, *, heartbeat_every_s: float | None = None) -> None:
        """Wall time passes with no sensor message (the simulator is silent)."""
        next_hb = 0.0
        for _ in range(round(seconds / 0.05)):
            self.wall_s += 0.05
            if heartbeat_every_s is not None and self.wall_s >= next_hb:
                self.gcs_heartbeat()
                next_hb = self.wall_s + heartbeat_every_s
            self.service()

    def texts(self) -> list[str]:
        return [m.text for m in self.received if m.get_type() == "STATUSTEXT"]

    def last_system_status(self) -> int:
        hbs = [m for m in self.received if m.get_type() == "HEARTBEAT"]
        assert hbs, "no HEARTBEAT sent"
        return int(hbs[-1].system_status)


# ============================================================== ground-station heartbeat loss
@pytest.mark.parametrize(("action", "armed_after", "mode_after"), [
    (1, True, Mode.MANUAL), (2, False, Mode.MANUAL), (3, True, Mode.ALT_HOLD),
    (4, True, Mode.SURFACE)])
def test_gcs_heartbeat_loss_takes_the_configured_action_and_clears(
        action: int, armed_after: bool, mode_after: Mode) -> None:
    rig = Rig(mode=Mode.MANUAL, FS_GCS_ENABLE=action, FS_GCS_TIMEOUT=2.0)
    for _ in range(3):
        rig.gcs_heartbeat()
        rig.fly(1.0)
    assert not rig.state.failsafes and rig.last_system_status() == M.MAV_STATE_ACTIVE
    rig.fly(2.5)  # the ground station went quiet for 2.5 s (> FS_GCS_TIMEOUT)
    assert "gcs" in rig.state.failsafes and rig.fs.stats.gcs_losses == 1
    assert any(t.startswith("GCS Failsafe") for t in rig.texts())
    rig.fly(0.5)
    assert rig.last_system_status() == M.MAV_STATE_CRITICAL
    assert rig.state.armed is armed_after
    assert rig.state.mode == mode_after
    rig.gcs_heartbeat()  # it is back
    rig.fly(1.0)
    assert "gcs" not in rig.state.failsafes and "GCS Failsafe Cleared" in rig.texts()
    assert rig.last_system_status() in (M.MAV_STATE_ACTIVE, M.MAV_STATE_STANDBY)
    assert rig.fs.stats.gcs_losses == 1


def test_pilot_input_from_mygcs_counts_as_its_heartbeat_as_in_ardusub() -> None:
    """ArduSub (GCS_Mavlink.cpp): MANUAL_CONTROL from SYSID_MYGCS refreshes the GCS failsafe."""

    def manual(rig: Rig, codec: MavCodec) -> None:
        mc = M.MAVLink_manual_control_message(1, 0, 0, 500, 0, 0)
        for m in rig.ap_codec.feed(codec.encode(mc)):
            rig.gcs.handle(m, rig.t_us / 1e6)

    for sysid, trips in ((255, False), (254, True)):
        rig = Rig(mode=Mode.MANUAL, FS_GCS_ENABLE=1, FS_GCS_TIMEOUT=2.0)
        rig.gcs_heartbeat()
        codec = MavCodec(system_id=sysid, component_id=190)
        for _ in range(8):  # 8 s without HEARTBEAT, pilot input at 2 Hz
            for _ in range(2):
                manual(rig, codec)
                rig.fly(0.5)
        assert ("gcs" in rig.state.failsafes) is trips, sysid


def test_gcs_failsafe_needs_a_ground_station_seen_and_respects_off() -> None:
    never_seen = Rig(FS_GCS_TIMEOUT=1.0)
    never_seen.fly(10.0)
    assert not never_seen.state.failsafes and never_seen.state.armed
    off = Rig(FS_GCS_ENABLE=0, FS_GCS_TIMEOUT=1.0)
    off.gcs_heartbeat()
    off.fly(10.0)
    assert not off.state.failsafes and off.state.armed


def test_gcs_timeout_is_wall_time_so_high_speedup_does_not_fire_it() -> None:
    """Speed-up 100: 5 s of sim time per 0.05 s wall step, heartbeats at 1 Hz of wall time."""
    rig = Rig(FS_GCS_ENABLE=2, FS_GCS_TIMEOUT=2.0)
    next_hb = 0.0
    for _ in range(400):  # 20 s wall, 2000 s sim
        if rig.wall_s >= next_hb:
            rig.gcs_heartbeat()
            next_hb += 1.0
        rig.ap.handle(rig.sensor())
        rig.service()
        rig.t_us += 5_000_000
        rig.wall_s += 0.05
    assert not rig.state.failsafes and rig.state.armed
    # ... and a paused simulator (sim time frozen) with a live GCS is not a lost GCS either
    rig.wait_wall(5.0, heartbeat_every_s=1.0)
    assert "gcs" not in rig.state.failsafes and rig.state.armed
    assert "sim_link" in rig.state.failsafes


# ============================================================== simulator link loss
def test_sim_link_loss_neutral_planes_frozen_controller_and_exact_resume_in_lockstep() -> None:
    """A silent (paused) lockstep simulator: neutral, no wind-up, resume as if nothing happened."""
    ref = Rig(depth_m=10.0, target_m=14.0)
    ref.fly(40.0)
    rig = Rig(depth_m=10.0, target_m=14.0)
    rig.fly(20.0)
    held = rig.ap.command.stern_rad
    fb_i = rig.ap.controller.state()
    assert abs(held) > 0.01
    rig.wait_wall(0.9)
    assert not rig.state.failsafes  # FS_SIM_TIMEOUT = 1 s of wall time
    rig.wait_wall(0.5)
    assert "sim_link" in rig.state.failsafes and rig.ap.sim_link_lost
    assert rig.ap.command.stern_rad == 0.0 and rig.ap.command.rudder_rad == 0.0
    assert not rig.state.telemetry.sim_link_ok
    sys_status = rig.gcs._sys_status(rig.t_us / 1e6)
    healthy = int(sys_status.onboard_control_sensors_health)
    assert healthy & int(sys_status.onboard_control_sensors_present) != int(
        sys_status.onboard_control_sensors_present)  # the simulated sensors show unhealthy
    assert any(t.startswith("Simulator link lost") for t in rig.texts())
    rig.wait_wall(30.0)  # blind for 30 s: the controller does not integrate
    assert rig.ap.controller.state() == fb_i
    # (the GcsCore paces its HEARTBEAT in sim time, which is frozen here: ask it directly)
    assert int(rig.gcs.heartbeat().system_status) == M.MAV_STATE_CRITICAL
    rig.fly(20.0)  # the simulator resumes where it stopped (no sim time passed)
    assert "sim_link" not in rig.state.failsafes and "Simulator link restored" in rig.texts()
    assert rig.state.telemetry.sim_link_ok
    assert rig.sterns == ref.sterns  # bit-identical: lockstep stays deterministic
    assert rig.fs.stats.sim_link_losses == 1


def test_sim_link_loss_with_sim_time_passing_reengages_bumplessly_without_windup() -> None:
    """Real time: 30 s of sim time lost while blind; no integrator jump over the gap."""
    rig = Rig(depth_m=10.0, target_m=10.0)
    rig.fly(20.0)
    rig.wait_wall(1.5)
    assert rig.ap.sim_link_lost
    rig.state.commander.set_depth_target(20.0)  # a large error appears while blind
    rig.t_us += 30_000_000  # sim time ran on without us (messages lost)
    first = rig.step()
    # Re-engaged from the neutral command with one nominal period of integration:
    # without the freeze, 30 s x Kc/Ti x 10 m would saturate the plane at 20 deg.
    kc_over_ti = rig.ap.depth_config.tuning().kc / rig.ap.depth_config.tuning().ti_s
    assert abs(first) < abs(rig.ap.depth_config.tuning().kc) * 10.0 + kc_over_ti * 10.0 * 0.2
    assert abs(first) < math.radians(20.0) * 0.99
    assert rig.ap.controller.enabled and not rig.ap.sim_link_lost
    rig.fly(200.0)
    assert abs(rig.depth_m - 20.0) < 1.0  # it flies on to the new target


# ============================================================== depth limit and sensor
def test_depth_limit_surfaces_and_clears() -> None:
    rig = Rig(depth_m=25.0, target_m=25.0, FS_DEPTH_MAX=20.0)
    rig.fly(1.0)
    assert "depth_limit" in rig.state.failsafes and rig.state.mode == Mode.SURFACE
    assert any(t.startswith("Depth limit") for t in rig.texts())
    assert rig.last_system_status() == M.MAV_STATE_CRITICAL
    rig.fly(90.0)  # SURFACE flies the vehicle up, back above the limit
    assert rig.depth_m < 19.6
    assert "depth_limit" not in rig.state.failsafes and not rig.state.failsafes
    assert "Depth limit failsafe cleared" in rig.texts()


def test_implausible_samples_rejected_counted_then_ardusub_manual_and_recover() -> None:
    """FS_PRESS_ACTION = 1: ArduSub's behaviour, MANUAL with planes neutral, propeller off."""
    rig = Rig(depth_m=10.0, target_m=10.0, FS_BAD_SAMPLES=5, FS_PRESS_ACTION=1)
    rig.fly(2.0)
    depth_before = rig.state.telemetry.depth_m
    for bad in (math.nan, math.inf, -5.0, depth_to_pressure_hpa(60.0)):  # a 50 m jump
        rig.step(pressure_hpa=bad)
        assert rig.state.telemetry.depth_m == depth_before  # rejected: depth unchanged
    assert rig.ap.gate.rejected == 4 and rig.ap.stats.rejected_samples == 4
    assert not rig.state.failsafes and rig.state.mode == Mode.ALT_HOLD  # 4 < FS_BAD_SAMPLES
    for _ in range(5):
        rig.step(pressure_hpa=math.nan)
    rig.service()  # the GcsCore applies the failsafe's mode request at its next tick
    assert "depth_sensor" in rig.state.failsafes and rig.state.mode in (Mode.MANUAL,)
    health = int(rig.gcs._sys_status(rig.t_us / 1e6).onboard_control_sensors_health)
    assert not health & M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE  # SYS_STATUS: unhealthy
    assert int(rig.gcs.heartbeat().system_status) == M.MAV_STATE_CRITICAL
    rig.fly(0.2)
    assert rig.ap.command.stern_rad == 0.0 and rig.ap.command.prop_rpm == 0.0
    assert any(t.startswith("Depth sensor error!") for t in rig.texts())
    assert rig.ap.gate.rejected == 9
    assert not rig.state.open_loop_surface
    rig.fly(1.0)  # plausible again, but not yet for SENSOR_RECOVERY_S (2 s)
    assert "depth_sensor" in rig.state.failsafes
    rig.fly(1.5)
    assert "depth_sensor" not in rig.state.failsafes
    assert rig.state.mode == Mode.MANUAL  # stays MANUAL until the pilot changes it
    health = int(rig.gcs._sys_status(rig.t_us / 1e6).onboard_control_sensors_health)
    assert health & M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE


def test_sensor_gate_accepts_true_motion_and_noise() -> None:
    gate = SensorGate()
    assert gate.accept(now_s=0.0, depth_m=10.0, max_rate_m_s=5.0)
    assert gate.accept(now_s=0.01, depth_m=10.03, max_rate_m_s=5.0)  # noise
    assert not gate.accept(now_s=0.02, depth_m=12.0, max_rate_m_s=5.0)  # 200 m/s
    assert gate.accept(now_s=1.0, depth_m=12.0, max_rate_m_s=5.0)  # plausible after 1 s
    assert (gate.rejected, gate.consecutive) == (1, 0)


def test_sensor_gate_cross_check_catches_a_stuck_sensor_and_tolerates_a_dvl_bias() -> None:
    """FS_PRESS_XTOL: depth vs the INS vertical velocity over a 20 s high-pass window."""
    dt, vd = 0.01, 0.2  # 100 Hz, descending at 0.2 m/s
    gate = SensorGate()
    t, z = 0.0, 10.0
    for _ in range(1000):  # 10 s healthy (the INS reads 1 cm/s too much: a DVL bias)
        assert gate.accept(now_s=t, depth_m=z, max_rate_m_s=5.0, vd_m_s=vd + 0.01, xtol_m=1.0)
        t, z = t + dt, z + vd * dt
    stuck = z
    caught_s = None
    for k in range(3000):  # the sensor sticks while the vehicle dives on
        if not gate.accept(now_s=t, depth_m=stuck, max_rate_m_s=5.0, vd_m_s=vd, xtol_m=1.0):
            caught_s = k * dt
            break
        t += dt
    # |residual| = vd tau (1 - exp(-t/tau)) reaches 1 m after -20 ln(1 - 1/4) = 5.75 s
    assert caught_s is not None and 5.0 < caught_s < 6.5, caught_s
    assert gate.last_reason == "cross-check"
    # long bias run: 1000 s level flight with a 1 cm/s INS bias never trips (0.2 m residual)
    level = SensorGate()
    for k in range(100_000):
        assert level.accept(now_s=k * dt, depth_m=30.0, max_rate_m_s=5.0, vd_m_s=0.01,
                            xtol_m=1.0)
    # off (xtol 0) or no INS (NaN): a stuck sensor passes, as before
    for xtol, v in ((0.0, vd), (1.0, math.nan)):
        g = SensorGate()
        assert all(g.accept(now_s=k * dt, depth_m=stuck, max_rate_m_s=5.0, vd_m_s=v,
                            xtol_m=xtol) for k in range(2000))


def test_sensor_gate_latched_needs_agreement_with_dead_reckoning() -> None:
    """Once tripped, a stuck reading at rest must not look good again; a true one does."""
    dt = 0.01
    gate = SensorGate()
    for k in range(200):
        gate.accept(now_s=k * dt, depth_m=30.0, max_rate_m_s=5.0, vd_m_s=0.0, xtol_m=1.0)
    t = 2.0
    for _ in range(10):  # NaN: the failsafe trips
        assert not gate.accept(now_s=t, depth_m=math.nan, max_rate_m_s=5.0, vd_m_s=-0.2,
                               xtol_m=1.0)
        t += dt
    gate.latch()
    z = 30.0 - 0.2 * 0.1
    for _ in range(10_000):  # 100 s of climbing at 0.2 m/s without a depth
        gate.accept(now_s=t, depth_m=math.nan, max_rate_m_s=5.0, vd_m_s=-0.2, xtol_m=1.0)
        t, z = t + dt, z - 0.2 * dt
    assert gate.dead_reckoned_depth_m == pytest.approx(z, abs=0.05)
    # at rest now (after a 10 s gap, say); a reading stuck at 30 m would pass the rate and
    # cross-check tests once the high-pass window has forgotten the climb ...
    t += 10.0
    for _ in range(3000):
        assert not gate.accept(now_s=t, depth_m=30.0, max_rate_m_s=5.0, vd_m_s=0.0,
                               xtol_m=1.0)
        t += dt
    assert gate.last_reason == "dead reckoning"
    # the true depth again: the cross-check's window first has to forget the stuck readings
    # (they were self-consistent); within a minute and a bit it is accepted, and stays so
    verdicts = []
    for _ in range(7000):
        verdicts.append(gate.accept(now_s=t, depth_m=z, max_rate_m_s=5.0, vd_m_s=0.0,
                                    xtol_m=1.0))
        t += dt
    first = verdicts.index(True)
    assert 30.0 < first * dt < 65.0 and all(verdicts[first:])
    gate.unlatch()
    assert not gate.latched
    # a sensor back from a dropout (NaN) is accepted at once: the window dead-reckoned on
    fresh = SensorGate()
    for k in range(200):
        fresh.accept(now_s=k * dt, depth_m=30.0, max_rate_m_s=5.0, vd_m_s=0.0, xtol_m=1.0)
    t, z = 2.0, 30.0
    for _ in range(3000):
        assert not fresh.accept(now_s=t, depth_m=math.nan, max_rate_m_s=5.0, vd_m_s=-0.2,
                                xtol_m=1.0)
        t, z = t + dt, z - 0.2 * dt
    fresh.latch()
    assert fresh.accept(now_s=t, depth_m=z, max_rate_m_s=5.0, vd_m_s=-0.2, xtol_m=1.0)


# ============================================================== the simulator's actuator watchdog
def _realtime_pair(action: str) -> Any:
    from sim.core import SimConfig, SimCore
    from sim.sensors import SensorConfig
    from sim.sitl_core import SitlConfig, SitlCore

    plant = SimCore(SimConfig(vehicle="ipdt", ipdt_dead_time_s=0.0, initial_depth_m=10.0,
                              sensors=SensorConfig.noiseless()))
    return SitlCore(plant, SitlConfig(mode="realtime", truth_rate_hz=0, heartbeat_rate_hz=0,
                                      silence_action=action))  # type: ignore[arg-type]


@pytest.mark.parametrize(("action", "prop_after"), [("neutral", 500.0), ("stop", 0.0),
                                                    ("hold", 500.0)])
def test_sim_applies_neutral_when_commands_stop_and_resumes(action: str,
                                                            prop_after: float) -> None:
    core = _realtime_pair(action)
    sim_codec = MavCodec(system_id=hil.SIM_SYSTEM_ID, component_id=hil.SIM_COMPONENT_ID)
    ap_codec = MavCodec(system_id=1, component_id=1)

    def to_sim(msg: Any, now_s: float) -> list[Any]:
        (m,) = sim_codec.feed(ap_codec.encode(msg))
        return list(core.handle(m, now_s=now_s))

    out = to_sim(M.MAVLink_heartbeat_message(M.MAV_TYPE_SUBMARINE, 0, 0, 0, 4, 3), 0.0)
    cmd = hil.HilCommand(stern_rad=0.2, prop_rpm=500.0)
    t_last = 0
    now = 0.0
    for _ in range(50):  # 0.5 s of answered exchange
        now += 0.01
        for m in out + core.poll(now_s=now):
            if m.get_type() == "HIL_SENSOR":
                t_last = int(m.time_usec)
        out = to_sim(hil.actuator_command_to_msg(cmd, time_usec=t_last), now)
    assert core.applied_command.stern_rad == pytest.approx(0.2, rel=1e-6)
    for _ in range(150):  # 1.5 s of silence from the autopilot
        now += 0.01
        core.poll(now_s=now)
    applied = core.applied_command
    if action == "hold":
        assert applied.stern_rad == pytest.approx(0.2, rel=1e-6)
    else:
        assert applied.stern_rad == 0.0 and applied.rudder_rad == 0.0
    assert applied.prop_rpm == pytest.approx(prop_after, rel=1e-6)
    assert core.stats.timeouts >= 1 and core.drain_events()
    t_last = core.sim_time_usec
    to_sim(hil.actuator_command_to_msg(cmd, time_usec=t_last), now)  # commands return
    now += 0.011
    core.poll(now_s=now)
    assert core.applied_command.stern_rad == pytest.approx(0.2, rel=1e-6)
