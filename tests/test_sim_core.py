"""SimCore: time keeping, determinism, actuator and disturbance wiring, sensors vs truth, both
vehicles, surge modes, divergence."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ipi_mav.errors import ConfigError, SimulationError
from ipi_mav.mavlink.pressure import pressure_to_depth_m
from sim.actuators import ActuatorConfig
from sim.core import ActuatorCommand, LoadDisturbance, SimConfig, SimCore, rpm_for_speed
from sim.environment import Environment
from sim.sensors import SensorConfig, SensorSample, quaternion_to_euler

QUIET = SensorConfig.noiseless()
G_SENSOR = QUIET.gravity_m_s2


def test_rpm_for_speed_is_the_self_propulsion_point() -> None:
    assert rpm_for_speed(0.8) == pytest.approx(0.8 / 0.012 * 60 / (2 * math.pi))
    assert rpm_for_speed(0.8) == pytest.approx(636.6, abs=0.05)


def test_time_is_integer_microseconds_and_advance_takes_whole_steps() -> None:
    core = SimCore(SimConfig(sensors=QUIET))
    for _ in range(1000):
        core.advance(0.01)
    assert core.time_usec == 10_000_000 and core.t_s == 10.0
    assert core.physics_steps == 1000
    core.advance(0.05)
    assert core.physics_steps == 1005 and core.sensors().time_usec == 10_050_000
    for bad in (0.015, 0.0, -0.01, math.nan, 0.001):
        with pytest.raises(ConfigError, match="dt_s"):
            core.advance(bad)


def test_level_trim_stays_level_and_sensors_read_rest() -> None:
    core = SimCore(SimConfig(initial_depth_m=20.0, sensors=QUIET))
    for _ in range(60):
        core.advance(1.0)
    tr = core.truth()
    assert tr.depth_m == pytest.approx(20.0, abs=1e-9)
    assert tr.euler_rad == pytest.approx((0.0, 0.0, 0.0), abs=1e-12)
    assert tr.velocity_body_m_s == pytest.approx((0.8, 0.0, 0.0), abs=1e-12)
    assert tr.position_ned_m[0] == pytest.approx(48.0, rel=1e-9)  # 60 s at 0.8 m/s north
    s = core.sensors()
    assert pressure_to_depth_m(s.abs_pressure_hpa) == pytest.approx(20.0, abs=1e-9)
    assert s.accel_body_m_s2 == pytest.approx((0.0, 0.0, -G_SENSOR), abs=1e-9)
    assert s.gyro_body_rad_s == pytest.approx((0.0, 0.0, 0.0), abs=1e-12)


def test_same_seed_is_bit_identical_and_seed_changes_only_noise() -> None:
    def run(seed: int) -> tuple[list[SensorSample], list[float]]:
        core = SimCore(SimConfig(seed=seed))
        samples, depths = [], []
        for k in range(300):
            core.set_command(ActuatorCommand(stern_rad=0.05 * math.sin(0.05 * k),
                                             prop_rpm=636.6))
            samples.append(core.sensors())
            core.advance(0.01)
            depths.append(core.truth().depth_m)
        return samples, depths

    a, b, c = run(3), run(3), run(4)
    assert a == b
    assert a[0] != c[0]
    assert a[1] == c[1]  # the truth does not depend on the sensor seed


def test_sensors_and_truth_are_built_once_per_sim_time() -> None:
    core = SimCore(SimConfig(seed=1))
    first, truth = core.sensors(), core.truth()
    assert core.sensors() is first and core.truth() is truth
    snap = core.snapshot()
    core.set_command(ActuatorCommand(stern_rad=0.1, prop_rpm=700.0))
    assert core.truth() is truth  # a new command moves nothing before the next advance
    core.advance(0.01)
    assert core.sensors() != first
    assert core.truth().time_usec == 10_000 and core.truth().actuators != truth.actuators
    core.restore(snap)
    assert core.truth() == truth and core.sensors() == first


def test_actuator_lag_acts_inside_the_core() -> None:
    cfg = SimConfig(sensors=QUIET, actuators=ActuatorConfig(surface_rate_limit_rad_s=None))
    core = SimCore(cfg)
    core.set_command(ActuatorCommand(stern_rad=0.1, prop_rpm=core.command.prop_rpm))
    core.advance(0.1)
    assert core.truth().actuators.stern_rad == pytest.approx(0.1 * (1 - math.exp(-1)), rel=1e-12)
    core.set_command(ActuatorCommand(stern_rad=5.0))  # saturates at 20°
    for _ in range(20):
        core.advance(0.1)
    assert core.truth().actuators.stern_rad == pytest.approx(math.radians(20.0), rel=1e-6)
    with pytest.raises(ConfigError, match="ActuatorCommand"):
        core.set_command((0.0, 0.1, 0.0, 0.0, 600.0))  # type: ignore[arg-type]


def test_positive_stern_plane_dives_and_truth_is_self_consistent() -> None:
    core = SimCore(SimConfig(sensors=QUIET))
    core.set_command(ActuatorCommand(stern_rad=math.radians(5.0), prop_rpm=636.6))
    for _ in range(400):
        core.advance(0.1)
    tr1 = core.truth()
    core.advance(0.1)
    tr2 = core.truth()
    assert tr2.depth_m > 21.0
    assert tr2.euler_rad[1] < 0.0  # nose down
    # NED velocity: its down component is the depth rate
    assert tr2.velocity_ned_m_s[2] == pytest.approx((tr2.depth_m - tr1.depth_m) / 0.1, rel=1e-3)
    speed_body = math.hypot(*tr2.velocity_body_m_s)
    assert math.hypot(*tr2.velocity_ned_m_s) == pytest.approx(speed_body, rel=1e-12)
    assert quaternion_to_euler(tr2.quaternion) == pytest.approx(tr2.euler_rad, abs=1e-12)
    # in the steady dive the vehicle is unaccelerated: the IMU reads minus gravity in body axes
    theta, phi = tr2.euler_rad[1], tr2.euler_rad[0]
    expected = (G_SENSOR * math.sin(theta), -G_SENSOR * math.cos(theta) * math.sin(phi),
                -G_SENSOR * math.cos(theta) * math.cos(phi))
    assert tr2.specific_force_body_m_s2 == pytest.approx(expected, abs=2e-4)
    assert core.sensors().accel_body_m_s2 == tr2.specific_force_body_m_s2


def test_ipdt_vehicle_flies_the_exact_delayed_ramp() -> None:
    cfg = SimConfig(vehicle="ipdt", ipdt_kp=0.0506, ipdt_dead_time_s=6.0, initial_depth_m=5.0,
                    actuators=ActuatorConfig.ideal(), sensors=QUIET)
    core = SimCore(cfg)
    core.set_command(ActuatorCommand(stern_rad=0.2))
    depths = []
    for _ in range(200):
        core.advance(0.1)
        depths.append(core.truth().depth_m)
    t = 0.1 * np.arange(1, 201)
    assert np.max(np.abs(np.array(depths) - (5.0 + 0.0506 * 0.2 * np.maximum(0, t - 6.0)))) < 1e-12
    tr = core.truth()
    assert tr.euler_rad == (0.0, 0.0, 0.0) and tr.rates_body_rad_s == (0.0, 0.0, 0.0)
    assert tr.velocity_ned_m_s[2] == pytest.approx(0.0506 * 0.2)
    assert pressure_to_depth_m(core.sensors().abs_pressure_hpa) == pytest.approx(tr.depth_m)


def test_ipdt_input_disturbance_switches_on_at_its_time() -> None:
    cfg = SimConfig(vehicle="ipdt", ipdt_kp=1.0, ipdt_dead_time_s=0.0, initial_depth_m=10.0,
                    actuators=ActuatorConfig.ideal(), sensors=QUIET,
                    disturbance=LoadDisturbance(start_s=2.0, stern_offset_rad=0.1))
    core = SimCore(cfg)
    core.advance(2.0)
    assert core.truth().depth_m == 10.0
    core.advance(1.0)
    assert core.truth().depth_m == pytest.approx(10.1, abs=1e-12)


def test_npsauv_heave_force_disturbance_pushes_it_down_after_the_switch() -> None:
    dist = LoadDisturbance(start_s=5.0, tau_body=(0.0, 0.0, 500.0, 0.0, 0.0, 0.0))
    core = SimCore(SimConfig(sensors=QUIET, disturbance=dist))
    core.advance(5.0)
    assert core.truth().depth_m == pytest.approx(20.0, abs=1e-9)
    core.advance(20.0)
    assert core.truth().depth_m > 20.05


def test_free_surge_holds_cruise_at_the_self_propulsion_rpm_and_speeds_up_above() -> None:
    core = SimCore(SimConfig(surge="free", u_m_s=0.8, sensors=QUIET))
    assert core.command.prop_rpm == pytest.approx(rpm_for_speed(0.8))
    core.advance(30.0)
    assert core.truth().velocity_body_m_s[0] == pytest.approx(0.8, abs=1e-9)
    core.set_command(ActuatorCommand(prop_rpm=rpm_for_speed(1.2)))
    core.advance(60.0)
    u = core.truth().velocity_body_m_s[0]
    assert 0.95 < u < 1.2  # accelerating toward 1.2 m/s with a ~1 min time constant


def test_hold_surge_ignores_the_propeller() -> None:
    core = SimCore(SimConfig(sensors=QUIET))
    core.set_command(ActuatorCommand(prop_rpm=1500.0))
    core.advance(10.0)
    assert core.truth().velocity_body_m_s[0] == pytest.approx(0.8, abs=1e-12)
    assert core.truth().actuators.prop_rpm == pytest.approx(1500.0)


def test_current_moves_the_vehicle_over_ground() -> None:
    env = Environment(current_ned_m_s=(0.0, 0.3, 0.0))
    core = SimCore(SimConfig(sensors=QUIET, environment=env))
    core.advance(10.0)
    tr = core.truth()
    assert tr.position_ned_m[1] == pytest.approx(3.0, rel=1e-6)
    assert tr.position_ned_m[0] == pytest.approx(8.0, rel=1e-6)


@pytest.mark.parametrize(("moment_n_m", "match"), [(5e6, "pitch"), (1e300, "diverged")])
def test_leaving_the_envelope_raises_simulation_error(moment_n_m: float, match: str) -> None:
    # a huge pitch moment flips the vehicle to the Euler singularity within a second;
    # an absurd one overflows the state
    env = Environment(tau_ext_body=(0.0, 0.0, 0.0, 0.0, moment_n_m, 0.0))
    if moment_n_m < 1e10:
        with pytest.raises(SimulationError, match="trim"):
            SimCore(SimConfig(sensors=QUIET, environment=env))  # no level trim balances it
    core = SimCore(SimConfig(sensors=QUIET, environment=env, trim=False))
    with pytest.raises(SimulationError, match=match):
        for _ in range(1000):
            core.advance(0.01)
    assert core.t_s < 10.0


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"vehicle": "boat"}, "vehicle"),
        ({"surge": "fast"}, "surge"),
        ({"physics_dt_s": 0.5}, "physics_dt_s"),
        ({"physics_dt_s": 0.0100005}, "physics_dt_s"),
        ({"u_m_s": 0.0}, "u_m_s"),
        ({"u_m_s": 4.0}, "u_m_s"),
        ({"initial_depth_m": math.nan}, "initial_depth_m"),
        ({"ipdt_kp": 0.0}, "ipdt_kp"),
        ({"ipdt_dead_time_s": -1.0}, "ipdt_dead_time_s"),
        ({"seed": -1}, "seed"),
        ({"vehicle": "ipdt", "disturbance": LoadDisturbance(tau_body=(1.0, 0, 0, 0, 0, 0))},
         "tau_body"),
    ],
)
def test_bad_config_names_the_field(kwargs: dict[str, object], field: str) -> None:
    with pytest.raises(ConfigError, match=field):
        SimConfig(**kwargs)  # type: ignore[arg-type]


def test_bad_disturbance_names_the_field() -> None:
    with pytest.raises(ConfigError, match="start_s"):
        LoadDisturbance(start_s=-1.0)
    with pytest.raises(ConfigError, match="tau_body"):
        LoadDisturbance(tau_body=(0.0, 1.0))  # type: ignore[arg-type]


@pytest.mark.parametrize("surge", ["hold", "free"])
def test_heavy_vehicle_starts_in_its_level_trim_and_holds_depth(surge: str) -> None:
    from sim.vehicles.npsauv.params import NpsAuvParams

    heavy = NpsAuvParams(weight_n=53400.0 + 200.0)  # 200 N heavy: needs nose-up trim
    core = SimCore(SimConfig(params=heavy, surge=surge, sensors=QUIET,  # type: ignore[arg-type]
                             actuators=ActuatorConfig(surface_rate_limit_rad_s=None)))
    stern0 = core.command.stern_rad
    assert stern0 != 0.0 and core.truth().actuators.stern_rad == stern0
    assert core.truth().euler_rad[1] > 0.0  # nose up, to carry the weight
    core.advance(30.0)
    tr = core.truth()
    assert tr.depth_m == pytest.approx(20.0, abs=1e-6)
    assert tr.velocity_body_m_s[0] == pytest.approx(0.8, abs=1e-6)
    # without the trim it leaves level flight (the weight's heave starts a Munk pitch-up)
    plain = SimCore(SimConfig(params=heavy, surge=surge, sensors=QUIET,  # type: ignore[arg-type]
                              trim=False))
    assert plain.command.stern_rad == 0.0
    plain.advance(30.0)
    assert abs(plain.truth().euler_rad[1]) > math.radians(0.5)


def test_noiseless_sensors_read_the_truth_while_manoeuvring() -> None:
    """The sensor path (specific force written out in SimCore.sensors) and the truth path
    (SimCore.truth) compute the same IMU quantities."""
    core = SimCore(SimConfig(sensors=QUIET, surge="free"))
    for k in range(400):
        core.set_command(ActuatorCommand(rudder_rad=0.2, stern_rad=0.1 * math.sin(k / 40),
                                         prop_rpm=900.0))
        core.advance(0.01 if k % 3 else 0.02)
        s, tr = core.sensors(), core.truth()
        assert s.accel_body_m_s2 == tr.specific_force_body_m_s2
        assert s.gyro_body_rad_s == tr.rates_body_rad_s
        assert s.euler_rad == tr.euler_rad
    assert abs(tr.rates_body_rad_s[2]) > 0.01  # it was turning


def test_snapshot_and_restore_replay_bit_identically_across_a_noise_block() -> None:
    """Restoring a snapshot and stepping again gives the same samples and truth, also when
    the steps in between drew a new block of sensor noise (sim.sensors.Sensors)."""
    def step(core: SimCore, k: int) -> tuple[object, object]:
        out = (core.sensors(), core.truth())
        core.set_command(ActuatorCommand(stern_rad=0.05 * math.cos(k / 7), prop_rpm=700.0))
        core.advance(0.01)
        return out

    core = SimCore(SimConfig(seed=12))
    for k in range(60):
        step(core, k)
    snap = core.snapshot()
    ahead = [step(core, k) for k in range(60, 75)]
    core.restore(snap)
    assert [step(core, k) for k in range(60, 75)] == ahead
    plain = SimCore(SimConfig(seed=12))
    assert [step(plain, k) for k in range(75)][60:] == ahead


def test_advance_validates_every_new_interval_after_a_valid_one() -> None:
    """advance() remembers the last valid interval; anything else is still checked."""
    core = SimCore(SimConfig(vehicle="ipdt"))
    core.advance(0.01)
    for bad in (np.array([0.01]), "0.01", 0.015, math.nan):
        with pytest.raises(ConfigError, match="dt_s"):
            core.advance(bad)  # type: ignore[arg-type]
    core.advance(np.float64(0.01))
    core.advance(0.03)
    core.advance(0.01)
    assert core.physics_steps == 6 and core.time_usec == 60_000
