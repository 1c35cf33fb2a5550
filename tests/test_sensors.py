"""Sensors and the shared depth <-> pressure conversion: physics of the readings and the noise."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ipi_mav.errors import ConfigError
from ipi_mav.mavlink.pressure import depth_to_pressure_hpa, pressure_to_depth_m
from sim.sensors import (
    SensorConfig,
    Sensors,
    euler_to_quaternion,
    gravity_body_m_s2,
    ned_to_body,
    quaternion_to_euler,
)

G = 9.80665
LEVEL = (0.0, 0.0, 0.0)
AT_REST = (0.0, 0.0, -G)


# ---- ipi_mav.mavlink.pressure -------------------------------------------------------------------

def test_pressure_is_hydrostatic() -> None:
    assert depth_to_pressure_hpa(0.0) == pytest.approx(1013.25)
    # 10 m of sea water is about one atmosphere: rho g h = 1025 * 9.80665 * 10 Pa = 1005.2 hPa
    assert depth_to_pressure_hpa(10.0) - 1013.25 == pytest.approx(1005.18, abs=0.01)
    assert depth_to_pressure_hpa(10.0, density_kg_m3=1000.0) - 1013.25 == pytest.approx(
        980.665, abs=1e-9)


@pytest.mark.parametrize("depth_m", [-1.0, 0.0, 0.001, 20.0, 123.456, 3000.0])
def test_pressure_round_trip(depth_m: float) -> None:
    p = depth_to_pressure_hpa(depth_m, atmosphere_hpa=1000.0)
    assert pressure_to_depth_m(p, atmosphere_hpa=1000.0) == pytest.approx(depth_m, abs=1e-9)


def test_pressure_mismatched_density_gives_the_expected_depth_error() -> None:
    p = depth_to_pressure_hpa(50.0)  # sea water
    assert pressure_to_depth_m(p, density_kg_m3=1000.0) == pytest.approx(50.0 * 1.025)


@pytest.mark.parametrize(
    ("call", "field"),
    [
        (lambda: depth_to_pressure_hpa(math.nan), "depth_m"),
        (lambda: depth_to_pressure_hpa(-20.0), "depth_m"),
        (lambda: depth_to_pressure_hpa(1.0, density_kg_m3=0.0), "density_kg_m3"),
        (lambda: depth_to_pressure_hpa(1.0, gravity_m_s2=-9.8), "gravity_m_s2"),
        (lambda: depth_to_pressure_hpa(1.0, atmosphere_hpa=math.inf), "atmosphere_hpa"),
        (lambda: pressure_to_depth_m(-1.0), "abs_pressure_hpa"),
        (lambda: pressure_to_depth_m(math.nan), "abs_pressure_hpa"),
    ],
)
def test_pressure_bad_input_names_the_argument(call: object, field: str) -> None:
    assert callable(call)
    with pytest.raises(ConfigError, match=field):
        call()


# ---- attitude helpers -------------------------------------------------------------------

def test_quaternion_round_trip_and_unit_norm() -> None:
    rng = np.random.default_rng(1)
    for _ in range(50):
        phi, psi = rng.uniform(-3.0, 3.0, 2)
        theta = rng.uniform(-1.5, 1.5)
        q = euler_to_quaternion(phi, theta, psi)
        assert math.fsum(c * c for c in q) == pytest.approx(1.0, abs=1e-14)
        assert quaternion_to_euler(q) == pytest.approx((phi, theta, psi), abs=1e-9)


def test_quaternion_of_pure_yaw_and_pitch() -> None:
    h = math.sqrt(0.5)
    assert euler_to_quaternion(0.0, 0.0, math.pi / 2) == pytest.approx((h, 0.0, 0.0, h))
    assert euler_to_quaternion(0.0, math.pi / 2, 0.0) == pytest.approx((h, 0.0, h, 0.0))


def test_ned_to_body_matches_a_rotation_matrix() -> None:
    phi, theta, psi = 0.3, -0.2, 1.1
    # R_zyx built independently from elementary rotations
    def rx(a: float) -> np.ndarray:
        return np.array([[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]])

    def ry(a: float) -> np.ndarray:
        return np.array([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]])

    def rz(a: float) -> np.ndarray:
        return np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]])

    r = rz(psi) @ ry(theta) @ rx(phi)
    v = (0.2, -0.1, 0.45)
    assert ned_to_body(v, phi, theta, psi) == pytest.approx(tuple(r.T @ np.array(v)), abs=1e-12)
    assert gravity_body_m_s2(phi, theta, G) == pytest.approx(
        tuple(r.T @ np.array([0.0, 0.0, G])), abs=1e-12)


# ---- Sensors ----------------------------------------------------------------------------

def _sample(sensors: Sensors, depth_m: float, t_us: int = 0, euler: tuple[float, float, float]
            = LEVEL) -> object:
    return sensors.sample(time_usec=t_us, depth_m=depth_m, euler_rad=euler,
                          rates_body_rad_s=(0.01, -0.02, 0.03), specific_force_body_m_s2=AT_REST)


def test_noiseless_sensors_are_exact() -> None:
    s = Sensors(SensorConfig.noiseless(), seed=3)
    out = s.sample(time_usec=1_234_000, depth_m=20.0, euler_rad=(0.1, -0.05, 2.0),
                   rates_body_rad_s=(0.01, -0.02, 0.03), specific_force_body_m_s2=AT_REST)
    assert out.time_usec == 1_234_000
    assert pressure_to_depth_m(out.abs_pressure_hpa) == pytest.approx(20.0, abs=1e-12)
    assert out.gyro_body_rad_s == (0.01, -0.02, 0.03)
    assert out.accel_body_m_s2 == AT_REST
    assert out.euler_rad == (0.1, -0.05, 2.0)
    assert quaternion_to_euler(out.quaternion) == pytest.approx((0.1, -0.05, 2.0))
    assert out.mag_body_gauss is not None
    # field magnitude is preserved by the rotation
    assert math.hypot(*out.mag_body_gauss) == pytest.approx(math.hypot(0.2, 0.0, 0.45))
    assert out.temperature_c == 10.0


def test_out_of_water_reads_the_atmosphere() -> None:
    s = Sensors(SensorConfig.noiseless())
    assert s.sample(time_usec=0, depth_m=-0.5, euler_rad=LEVEL, rates_body_rad_s=LEVEL,
                    specific_force_body_m_s2=AT_REST).abs_pressure_hpa == pytest.approx(1013.25)


def test_pressure_quantization_and_bias() -> None:
    cfg = SensorConfig(pressure_noise_std_hpa=0.0, pressure_resolution_hpa=0.1,
                       pressure_bias_hpa=5.0)
    s = Sensors(cfg)
    for depth in np.linspace(10.0, 10.05, 37):
        p = s.sample(time_usec=0, depth_m=float(depth), euler_rad=LEVEL, rates_body_rad_s=LEVEL,
                     specific_force_body_m_s2=AT_REST).abs_pressure_hpa
        exact = depth_to_pressure_hpa(float(depth)) + 5.0
        assert abs(p - exact) <= 0.05 + 1e-9  # within half a quantum
        assert p / 0.1 == pytest.approx(round(p / 0.1), abs=1e-6)


def test_noise_statistics_match_the_config() -> None:
    cfg = SensorConfig(pressure_resolution_hpa=0.0)
    s = Sensors(cfg, seed=42)
    exact = depth_to_pressure_hpa(30.0)
    p, gx, az = [], [], []
    for k in range(4000):
        out = s.sample(time_usec=k, depth_m=30.0, euler_rad=LEVEL, rates_body_rad_s=LEVEL,
                       specific_force_body_m_s2=AT_REST)
        p.append(out.abs_pressure_hpa - exact)
        gx.append(out.gyro_body_rad_s[0])
        az.append(out.accel_body_m_s2[2] + G)
    # 4000 samples: the std estimate is within ~3 % (1 sigma 1.1 %)
    assert np.std(p) == pytest.approx(0.2, rel=0.05)
    assert abs(np.mean(p)) < 4 * 0.2 / math.sqrt(4000)
    assert np.std(gx) == pytest.approx(1e-3, rel=0.05)
    assert np.std(az) == pytest.approx(0.02, rel=0.05)
    # channels are independent
    assert abs(np.corrcoef(p, gx)[0, 1]) < 0.1


def test_same_seed_same_noise_other_seed_other_noise() -> None:
    a, b, c = Sensors(seed=7), Sensors(seed=7), Sensors(seed=8)
    ra = [_sample(a, 15.0, k) for k in range(20)]
    rb = [_sample(b, 15.0, k) for k in range(20)]
    rc = [_sample(c, 15.0, k) for k in range(20)]
    assert ra == rb
    assert ra != rc


def test_no_magnetometer_option() -> None:
    s = Sensors(SensorConfig(mag_field_ned_gauss=None))
    out = s.sample(time_usec=0, depth_m=1.0, euler_rad=LEVEL, rates_body_rad_s=LEVEL,
                   specific_force_body_m_s2=AT_REST)
    assert out.mag_body_gauss is None


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"pressure_noise_std_hpa": -0.1}, "pressure_noise_std_hpa"),
        ({"pressure_resolution_hpa": math.nan}, "pressure_resolution_hpa"),
        ({"gyro_bias_rad_s": (0.0, 0.0)}, "gyro_bias_rad_s"),
        ({"temperature_c": 80.0}, "temperature_c"),
        ({"water_density_kg_m3": -1.0}, "density_kg_m3"),
        ({"mag_field_ned_gauss": (0.0, math.inf, 0.0)}, "mag_field_ned_gauss"),
    ],
)
def test_bad_sensor_config_names_the_field(kwargs: dict[str, object], field: str) -> None:
    with pytest.raises(ConfigError, match=field):
        SensorConfig(**kwargs)  # type: ignore[arg-type]


def test_noise_is_the_generator_stream_in_sample_order() -> None:
    """Each sample takes the next 13 normals of default_rng(seed) (pressure, gyro, accel, mag,
    attitude): the block draws give exactly the numbers of one standard_normal(13) call per
    sample, across block boundaries (so no run's noise changed when blocks came in)."""
    n = 3 * Sensors.BLOCK_SAMPLES + 5
    ref = np.random.default_rng(11).standard_normal((n, 13))
    cfg = SensorConfig(gyro_noise_std_rad_s=0.5, accel_noise_std_m_s2=0.25,
                       attitude_noise_std_rad=0.125, mag_field_ned_gauss=None)
    s = Sensors(cfg, seed=11)
    for k in range(n):
        out = s.sample(time_usec=k, depth_m=5.0, euler_rad=LEVEL, rates_body_rad_s=LEVEL,
                       specific_force_body_m_s2=LEVEL)
        assert out.gyro_body_rad_s == tuple(0.5 * ref[k, 1:4])
        assert out.accel_body_m_s2 == tuple(0.25 * ref[k, 4:7])
        assert out.euler_rad == tuple(0.125 * ref[k, 10:13])
        exact = depth_to_pressure_hpa(5.0)
        assert out.abs_pressure_hpa == pytest.approx(exact + 0.2 * ref[k, 0], abs=0.05 + 1e-9)


def test_snapshot_restore_replays_the_same_noise_across_a_block_boundary() -> None:
    s = Sensors(seed=5)
    for k in range(Sensors.BLOCK_SAMPLES - 3):
        _sample(s, 12.0, k)
    snap = s.snapshot()
    first = [_sample(s, 12.0, k) for k in range(10)]  # draws the next block
    s.restore(snap)
    again = [_sample(s, 12.0, k) for k in range(10)]
    assert again == first
    fresh = Sensors(seed=5)
    for k in range(Sensors.BLOCK_SAMPLES - 3):
        _sample(fresh, 12.0, k)
    assert [_sample(fresh, 12.0, k) for k in range(10)] == first


def test_snapshots_restore_in_any_order_across_several_blocks() -> None:
    # the generator's state is kept per block drawn, not read per snapshot: restoring an
    # old snapshot (blocks drawn since), then a newer one, then the old one again, each
    # replays the noise that followed it
    s = Sensors(seed=8)
    n = Sensors.BLOCK_SAMPLES
    old = s.snapshot()
    after_old = [_sample(s, 3.0) for _ in range(2 * n + 7)]
    new = s.snapshot()
    after_new = [_sample(s, 3.0) for _ in range(n + 1)]
    s.restore(old)
    assert [_sample(s, 3.0) for _ in range(2 * n + 7)] == after_old
    s.restore(new)
    assert [_sample(s, 3.0) for _ in range(n + 1)] == after_new
    s.restore(old)
    s.restore(old)  # twice in a row: no block drawn in between
    assert [_sample(s, 3.0) for _ in range(3 * n + 8)] == after_old + after_new


def test_positional_read_is_the_keyword_sample() -> None:
    a, b = Sensors(seed=2), Sensors(seed=2)
    for k in range(5):
        kw = a.sample(time_usec=k * 10_000, depth_m=7.5, euler_rad=(0.1, -0.2, 1.3),
                      rates_body_rad_s=(0.01, 0.02, -0.03),
                      specific_force_body_m_s2=(0.1, 0.0, -G))
        pos = b.read(k * 10_000, 7.5, 0.1, -0.2, 1.3, 0.01, 0.02, -0.03, 0.1, 0.0, -G)
        assert pos == kw


def test_a_non_finite_depth_is_refused() -> None:
    with pytest.raises(ConfigError, match="depth_m=nan"):
        _sample(Sensors(), math.nan)
