"""Tests of the sans-IO autopilot core: protocol rules and closed-loop physics, no sockets."""

from __future__ import annotations

import math
from collections import deque

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from ipi_mav.autopilot.core import (
    PLANE_LIMIT_RAD,
    AutopilotConfig,
    AutopilotCore,
    DepthLoopConfig,
    HeadingLoopConfig,
)
from ipi_mav.autopilot.modes import Mode
from ipi_mav.autopilot.schedule import parse_depth_steps
from ipi_mav.autopilot.vehicle_state import ManualInputs, VehicleState
from ipi_mav.errors import ConfigError
from ipi_mav.mavlink.pressure import depth_to_pressure_hpa


def _sensor(t_us: int, depth_m: float, *, q: float = 0.0, r: float = 0.0,
            sensor_id: int = 0, pressure: float | None = None) -> mavlink2.MAVLink_message:
    p = depth_to_pressure_hpa(depth_m) if pressure is None else pressure
    return mavlink2.MAVLink_hil_sensor_message(
        t_us, 0.0, 0.0, -9.8, 0.0, q, r, 0.2, 0.0, 0.45, p, 0.0, 0.0, 10.0,
        0x1FFF, sensor_id)


def _state(t_us: int, depth_m: float, *, yaw_rad: float = 0.0, u_m_s: float = 0.8,
           ) -> mavlink2.MAVLink_message:
    quat = [math.cos(yaw_rad / 2), 0.0, 0.0, math.sin(yaw_rad / 2)]
    vx = round(100 * u_m_s * math.cos(yaw_rad))
    vy = round(100 * u_m_s * math.sin(yaw_rad))
    return mavlink2.MAVLink_hil_state_quaternion_message(
        t_us, quat, 0.0, 0.0, 0.0, 0, 0, round(-1000 * depth_m), vx, vy, 0,
        round(100 * u_m_s), round(100 * u_m_s), 0, 0, -1000)


class IpdtPlant:
    """depth' = kp * stern(t - d): the IPDT model the loop is designed for (paper eq. (1))."""

    def __init__(self, *, kp: float, dead_time_s: float, dt_s: float, depth_m: float) -> None:
        self.kp, self.dt_s, self.depth_m = kp, dt_s, depth_m
        self.delay: deque[float] = deque([0.0] * round(dead_time_s / dt_s))

    def step(self, stern_rad: float) -> None:
        self.delay.append(stern_rad)
        self.depth_m += self.kp * self.delay.popleft() * self.dt_s


def _fly(core: AutopilotCore, plant: IpdtPlant, *, duration_s: float
         ) -> tuple[list[float], list[float], list[float]]:
    """Lockstep loop at the plant's step: sensor -> core -> actuator -> plant step."""
    t_us, step_us = 0, round(plant.dt_s * 1e6)
    times, depths, sterns = [], [], []
    for _ in range(round(duration_s / plant.dt_s)):
        out = core.handle(_sensor(t_us, plant.depth_m))
        assert len(out) == 1
        stern = out[0].controls[0] * PLANE_LIMIT_RAD
        times.append(t_us / 1e6)
        depths.append(plant.depth_m)
        sterns.append(stern)
        plant.step(stern)
        t_us += step_us
    return times, depths, sterns


def test_one_actuator_message_per_sensor_message_echoing_time() -> None:
    core = AutopilotCore(AutopilotConfig(), schedule=parse_depth_steps("0:10"))
    for k in range(250):
        t_us = 10_000 * k
        out = core.handle(_sensor(t_us, 10.0))
        assert [m.get_type() for m in out] == ["HIL_ACTUATOR_CONTROLS"]
        assert out[0].time_usec == t_us
        assert out[0].flags & mavlink2.HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP
        assert out[0].mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED
        assert len(out[0].controls) == 16
        # Ground truth and other sensor instances are never answered.
        assert core.handle(_state(t_us, 10.0)) == []
        assert core.handle(_sensor(t_us, 10.0, sensor_id=1)) == []
    assert core.stats.sensor_messages == core.stats.actuator_messages == 250
    # 100 Hz sensors, 10 Hz control in sim time: 25 updates in 2.5 s.
    assert core.stats.control_updates == 25
    assert len(core.drain_records()) == 25
    assert core.drain_records() == []


def test_output_is_held_between_control_updates() -> None:
    core = AutopilotCore(AutopilotConfig(), schedule=parse_depth_steps("0:20"))
    outs = [core.handle(_sensor(10_000 * k, 10.0))[0].controls[0] for k in range(40)]
    for block in range(4):
        chunk = outs[10 * block:10 * block + 10]
        assert len(set(chunk)) == 1
    # The target is deeper: the I term ramps the stern plane positive (nose down, dive).
    assert outs[0] > 0.0 and outs[39] > outs[0]


def test_realtime_mode_clears_the_lockstep_flag() -> None:
    core = AutopilotCore(AutopilotConfig(lockstep=False))
    assert core.handle(_sensor(0, 5.0))[0].flags == 0


def test_depth_from_pressure_and_rejected_samples() -> None:
    core = AutopilotCore(AutopilotConfig())
    core.handle(_sensor(0, 12.5))
    assert core.state.telemetry.depth_m == pytest.approx(12.5, abs=1e-3)
    # ALT_HOLD with no target holds the depth measured on entry (ArduSub behaviour).
    assert core.state.depth_target_m == pytest.approx(12.5, abs=1e-3)
    out = core.handle(_sensor(100_000, 0.0, pressure=math.nan))
    assert len(out) == 1  # still answered
    assert core.stats.rejected_samples == 1
    assert core.state.telemetry.depth_m == pytest.approx(12.5, abs=1e-3)


@pytest.mark.parametrize(("kp", "dead_time_s"), [(0.7918, 2.0), (0.0506, 6.0)])
def test_closed_loop_on_ipdt_plant_is_the_design_second_order_response(
        kp: float, dead_time_s: float) -> None:
    """I + PI at ωn = 0.03, ζ = 0.7 on Kp e^{-ds}/s: reaches the target, ~5 % overshoot.

    ζ = 0.7 gives 4.6 % overshoot for the delay-free design (paper eq. (8)); a dead time
    small against 1/ωn adds a little. The unsaturated step is 0.5 m for the small Kp.
    """
    step_m = 2.0 if kp > 0.1 else 0.5
    cfg = AutopilotConfig(depth=DepthLoopConfig(kp_m_s_per_rad=kp, dead_time_s=dead_time_s))
    core = AutopilotCore(cfg, schedule=parse_depth_steps(f"0:10,10:{10 + step_m}"))
    plant = IpdtPlant(kp=kp, dead_time_s=dead_time_s, dt_s=0.02, depth_m=10.0)
    _t, depth, stern = _fly(core, plant, duration_s=400.0)
    peak = max(depth)
    overshoot = (peak - (10 + step_m)) / step_m
    assert 0.02 < overshoot < 0.15
    assert depth[-1] == pytest.approx(10 + step_m, abs=0.02 * step_m)
    assert max(abs(s) for s in stern) < PLANE_LIMIT_RAD  # this step does not saturate


def test_large_step_saturates_at_the_plane_limit_and_anti_windup_keeps_it_tame() -> None:
    cfg = AutopilotConfig(depth=DepthLoopConfig(kp_m_s_per_rad=0.7918, dead_time_s=2.0))
    core = AutopilotCore(cfg, schedule=parse_depth_steps("0:10,5:60"))
    plant = IpdtPlant(kp=0.7918, dead_time_s=2.0, dt_s=0.02, depth_m=10.0)
    _t, depth, stern = _fly(core, plant, duration_s=500.0)
    assert max(stern) == pytest.approx(PLANE_LIMIT_RAD)
    assert (max(depth) - 60.0) / 50.0 < 0.15
    assert depth[-1] == pytest.approx(60.0, abs=1.0)


def test_bumpless_engage_from_stabilize() -> None:
    state = VehicleState(mode=Mode.STABILIZE, armed=True)
    state.manual = ManualInputs(pitch=0.25, time_s=0.0, stale_after_s=1e9)
    core = AutopilotCore(AutopilotConfig(), state=state)
    for k in range(10):
        core.handle(_sensor(100_000 * k, 10.0))
    held = core.command.stern_rad
    assert held == pytest.approx(-0.25 * PLANE_LIMIT_RAD)  # pitch up: nose up (issue 15)
    state.commander.force_mode(Mode.ALT_HOLD)
    state.commander.set_depth_target(10.0)
    core.handle(_sensor(1_000_000, 10.0))
    # At the target, the first closed-loop output continues from the held plane.
    assert core.command.stern_rad == pytest.approx(held, abs=1e-12)
    assert core.controller.enabled


def test_disarmed_is_neutral_and_manual_maps_sticks() -> None:
    state = VehicleState(mode=Mode.ALT_HOLD, armed=False, depth_target_m=30.0)
    core = AutopilotCore(AutopilotConfig(), state=state)
    out = core.handle(_sensor(0, 10.0))[0]
    assert list(out.controls) == [0.0] * 16
    assert not out.mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED
    state.commander.force_armed(True)
    state.commander.force_mode(Mode.MANUAL)
    state.manual = ManualInputs(pitch=0.5, heave=-1.0, yaw=0.5, forward=1.0, time_s=0.0)
    out = core.handle(_sensor(100_000, 10.0))[0]
    assert out.controls[0] == pytest.approx(-0.5)  # pitch +0.5 = nose up: stern negative
    assert out.controls[2] == out.controls[3] == pytest.approx(-1.0)  # bow planes: down
    assert out.controls[1] == pytest.approx(-0.5)  # turn right: negative rudder
    assert out.controls[4] == pytest.approx(1.0)  # full ahead


def test_heading_loop_turns_back_toward_the_reference() -> None:
    core = AutopilotCore(AutopilotConfig(heading=HeadingLoopConfig(k_psi=1.0, k_r_s=0.0)),
                         schedule=parse_depth_steps("0:10"))
    core.handle(_state(0, 10.0, yaw_rad=0.0))
    core.handle(_sensor(0, 10.0))
    core.handle(_state(100_000, 10.0, yaw_rad=0.1))
    core.handle(_sensor(100_000, 10.0))
    # Heading 0.1 rad to starboard of the reference: positive rudder (negative yaw moment).
    assert core.command.rudder_rad == pytest.approx(0.1, rel=1e-6)
    rec = core.drain_records()[-1]
    assert rec.heading_rad == pytest.approx(0.1, rel=1e-6)
    assert rec.heading_setpoint_rad == 0.0


def test_surge_loop_adds_thrust_when_slow() -> None:
    core = AutopilotCore(AutopilotConfig(), schedule=parse_depth_steps("0:10"))
    core.handle(_state(0, 10.0, u_m_s=0.8))
    core.handle(_sensor(0, 10.0))
    at_speed = core.command.prop_rpm
    assert at_speed == pytest.approx(0.8 * 60 / (2 * math.pi * 0.012), rel=0.01)
    core.handle(_state(100_000, 10.0, u_m_s=0.6))
    core.handle(_sensor(100_000, 10.0))
    assert core.command.prop_rpm > at_speed + 50


def test_sim_restart_resets_the_run() -> None:
    core = AutopilotCore(AutopilotConfig(), schedule=parse_depth_steps("0:20"))
    for k in range(30):
        core.handle(_sensor(100_000 * k, 10.0))
    assert core.command.stern_rad > 0.0
    core.handle(_sensor(0, 10.0))
    assert core.stats.sim_resets == 1
    assert core.sim_time_us == 0


def test_retune_is_bumpless_and_validated() -> None:
    core = AutopilotCore(AutopilotConfig(), schedule=parse_depth_steps("0:12"))
    for k in range(50):
        core.handle(_sensor(100_000 * k, 10.0 + 0.01 * k))
    before = core.controller.output
    core.retune(zeta=1.0, wn_rad_s=0.05)
    assert core.controller.kc == pytest.approx(2 * 1.0 * 0.05 / core.depth_config.kp_m_s_per_rad)
    assert core.controller.output == before
    with pytest.raises(ConfigError, match="zeta"):
        core.retune(zeta=-1.0)
    with pytest.raises(ConfigError, match="unknown"):
        core.retune(gain=3.0)
    core.state.params = {"IPI_ZETA": 0.9, "IPI_WN": 0.04}
    core.state.params_revision += 1
    core.handle(_sensor(5_000_000, 10.5))
    assert core.depth_config.zeta == 0.9 and core.depth_config.wn_rad_s == 0.04


@pytest.mark.parametrize(
    ("kwargs", "needle"),
    [
        ({"rate_hz": 0.0}, "rate_hz"),
        ({"kp_m_s_per_rad": 0.0}, "kp_m_s_per_rad"),
        ({"stern_limit_rad": 1.0}, "stern_limit_rad"),
        ({"zeta": math.nan}, "zeta"),
    ],
)
def test_bad_config_raises(kwargs: dict[str, float], needle: str) -> None:
    with pytest.raises(ConfigError, match=needle):
        DepthLoopConfig(**kwargs)  # type: ignore[arg-type]


def test_documented_npsauv_model_matches_a_fresh_identification() -> None:
    """The demo's Kp and d constants are what `ipi-mav identify` finds at 0.8 m/s (2° step)."""
    from ipi_mav.autopilot.core import NPSAUV_DEAD_TIME_S, NPSAUV_KP_M_S_PER_RAD
    from sim.identify import IdentifyConfig, identify_ipdt

    result = identify_ipdt(IdentifyConfig(speed_m_s=0.8))
    assert result.steady
    assert result.kp == pytest.approx(NPSAUV_KP_M_S_PER_RAD, rel=2e-3)
    assert result.dead_time_s == pytest.approx(NPSAUV_DEAD_TIME_S, abs=0.05)
