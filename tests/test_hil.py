"""The sim-link mapping: normalisation, NaN rejection, echo, truth, non-vehicle heartbeat."""

from __future__ import annotations

import math
from dataclasses import dataclass

import pytest
from pymavlink import mavutil

from ipi_mav.errors import ConfigError, LocalProtocolError
from ipi_mav.mavlink import hil
from ipi_mav.mavlink.codec import MavCodec
from ipi_mav.mavlink.pressure import depth_to_pressure_hpa, pressure_to_depth_m


def _wire(msg: object) -> object:
    tx = MavCodec(system_id=1, component_id=1)
    rx = MavCodec(system_id=1, component_id=25)
    (out,) = rx.feed(tx.encode(msg))  # type: ignore[arg-type]
    return out


def test_plus_one_stern_control_is_plus_20_degrees_trailing_edge_down() -> None:
    cmd, rejected, clipped = hil.command_from_controls([1.0, 0, 0, 0, 0.5])
    assert cmd.stern_rad == pytest.approx(math.radians(20.0))
    assert cmd.prop_rpm == pytest.approx(750.0)
    assert (rejected, clipped) == (0, 0)


def test_channel_order_round_trips_through_the_wire() -> None:
    cmd = hil.HilCommand(rudder_rad=-0.1, stern_rad=0.2, bow_port_rad=0.05, bow_stbd_rad=-0.05,
                         prop_rpm=1200.0)
    msg = hil.actuator_command_to_msg(cmd, time_usec=123_000)
    assert msg.controls[hil.CONTROL_STERN] == pytest.approx(0.2 / math.radians(20.0))
    assert msg.controls[hil.CONTROL_PROP] == pytest.approx(0.8)
    assert msg.controls[5:] == [0.0] * 11
    dec = hil.msg_to_actuator_command(_wire(msg))  # type: ignore[arg-type]
    assert dec.time_usec == 123_000 and dec.lockstep and dec.armed
    for name, value in cmd.as_dict().items():
        assert getattr(dec.command, name) == pytest.approx(value, rel=1e-6), name


def test_out_of_range_is_clipped_and_counted_on_both_sides() -> None:
    cmd = hil.HilCommand(stern_rad=math.radians(45.0), prop_rpm=-3000.0)
    controls = hil.controls_from_command(cmd)
    assert controls[0] == 1.0 and controls[4] == -1.0
    dec, rejected, clipped = hil.command_from_controls([1.5, -2.0, 0.0, 0.0, 0.0])
    assert clipped == 2 and rejected == 0
    assert dec.stern_rad == pytest.approx(math.radians(20.0))
    assert dec.rudder_rad == pytest.approx(-math.radians(20.0))


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_control_keeps_previous_value_and_is_counted(bad: float) -> None:
    prev = hil.HilCommand(stern_rad=0.1, prop_rpm=900.0)
    cmd, rejected, _ = hil.command_from_controls([bad, 0.0, 0.0, 0.0, bad], previous=prev)
    assert rejected == 2
    assert cmd.stern_rad == 0.1 and cmd.prop_rpm == 900.0


def test_we_never_send_nan() -> None:
    with pytest.raises(LocalProtocolError, match="stern_rad"):
        hil.controls_from_command(hil.HilCommand(stern_rad=math.nan))


def test_lockstep_flag_and_disarmed_mode() -> None:
    msg = hil.actuator_command_to_msg(hil.HilCommand(), time_usec=0, lockstep=False, armed=False)
    assert msg.flags == 0 and msg.mode == 0
    assert hil.actuator_command_to_msg(hil.HilCommand(), time_usec=0).flags & hil.LOCKSTEP_FLAG


@dataclass(frozen=True)
class _Sample:
    time_usec: int
    abs_pressure_hpa: float
    temperature_c: float
    gyro_body_rad_s: tuple[float, float, float]
    accel_body_m_s2: tuple[float, float, float]
    mag_body_gauss: tuple[float, float, float] | None


def test_sensor_message_carries_depth_as_absolute_pressure() -> None:
    p = depth_to_pressure_hpa(12.345)
    s = _Sample(1_230_000, p, 11.0, (0.01, 0.02, 0.03), (0.1, 0.2, -9.8), None)
    msg = hil.sensor_to_msg(s)
    assert msg.id == 0
    assert msg.fields_updated & 512 and msg.fields_updated & 4096
    assert msg.fields_updated & hil.SENSOR_FIELDS_IMU == hil.SENSOR_FIELDS_IMU
    assert not msg.fields_updated & hil.SENSOR_FIELDS_MAG
    r = hil.msg_to_sensor(_wire(msg))  # type: ignore[arg-type]
    assert r.time_usec == 1_230_000 and r.mag_body_gauss is None
    # float32 on the wire: depth survives to well under a millimetre
    assert pressure_to_depth_m(r.abs_pressure_hpa) == pytest.approx(12.345, abs=1e-4)
    assert r.accel_body_m_s2[2] == pytest.approx(-9.8, rel=1e-6)


def test_sensor_time_override_and_magnetometer_bits() -> None:
    s = _Sample(5, 1013.25, 10.0, (0, 0, 0), (0, 0, -9.8), (0.2, 0.0, 0.45))
    msg = hil.sensor_to_msg(s, time_usec=10_000)
    assert msg.time_usec == 10_000
    assert msg.fields_updated & hil.SENSOR_FIELDS_MAG == hil.SENSOR_FIELDS_MAG
    assert hil.msg_to_sensor(msg).mag_body_gauss == pytest.approx((0.2, 0.0, 0.45))


def test_truth_round_trips_position_depth_and_velocity() -> None:
    msg = hil.truth_to_msg(
        time_usec=2_000_000, quaternion=(1.0, 0.0, 0.0, 0.0), rates_body_rad_s=(0.0, 0.01, 0.0),
        position_ned_m=(100.0, -50.0, 10.0), velocity_ned_m_s=(0.8, 0.0, 0.05), speed_m_s=0.8,
        specific_force_body_m_s2=(0.0, 0.0, -9.80665),
    )
    assert msg.alt == -10_000  # mm, up: 10 m below the surface
    assert msg.zacc == -1000  # mG
    t = hil.msg_to_truth(_wire(msg))  # type: ignore[arg-type]
    assert t.depth_m == pytest.approx(10.0, abs=1e-3)
    assert t.north_m == pytest.approx(100.0, abs=0.02)  # degE7 ≈ 1.1 cm
    assert t.east_m == pytest.approx(-50.0, abs=0.02)
    assert t.velocity_ned_m_s == pytest.approx((0.8, 0.0, 0.05))
    assert t.speed_m_s == pytest.approx(0.8)


def test_sim_heartbeat_is_not_a_vehicle_to_pymavlink() -> None:
    msg = _wire(hil.sim_heartbeat_msg())
    conn = mavutil.mavlink_connection("udpin:127.0.0.1:0")
    try:
        assert not conn.probably_vehicle_heartbeat(msg)
    finally:
        conn.close()


def test_bad_scaling_and_origin() -> None:
    with pytest.raises(ConfigError, match="deflection_max_rad"):
        hil.HilScaling(deflection_max_rad=0.0)
    with pytest.raises(ConfigError, match="lat_deg"):
        hil.HilOrigin(lat_deg=95.0)


def test_controls_to_msg_equals_the_full_path() -> None:
    cmd = hil.HilCommand(stern_rad=0.1, rudder_rad=-0.05, prop_rpm=700.0)
    a = hil.actuator_command_to_msg(cmd, time_usec=42, armed=False)
    b = hil.controls_to_msg(hil.controls_from_command(cmd), time_usec=42, armed=False)
    tx = MavCodec(system_id=1, component_id=1)
    assert a.pack(tx.mav) == b.pack(tx.mav)
