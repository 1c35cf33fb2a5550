"""One test per refusal, against the running emulator over UDP (sim + autopilot processes).

Each refusal must come back with the right MAVLink result and a STATUSTEXT
saying why, change nothing, and leave the vehicle flying: heartbeats and depth
telemetry keep coming, the depth target is unchanged, and the next valid
request is accepted.
"""

from __future__ import annotations

import math
from collections.abc import Iterator

import pytest
from gcs_emulator import Emulator, MavClient
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

pytestmark = pytest.mark.integration
M = mavlink2

HOLD_DEPTH_M = 5.0


@pytest.fixture(scope="module")
def vehicle(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Emulator, MavClient]]:
    emu = Emulator(tmp_path_factory.mktemp("refusals"), speedup=2.0,
                   initial_depth_m=HOLD_DEPTH_M)
    with emu:
        client = MavClient(emu.client_url)
        try:
            client.connect()
            assert client.command(M.MAV_CMD_DO_SET_MODE, 1, 2).result == 0  # ALT_HOLD
            assert client.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == 0
            yield emu, client
        finally:
            client.close()


def depth_setpoint(client: MavClient) -> float:
    return float(client.wait_type("NAMED_VALUE_FLOAT", 5.0, lambda m: m.name == "DEP_SP").value)


def assert_flying_on(emu: Emulator, client: MavClient, setpoint_m: float) -> None:
    """Heartbeats (armed, ALT_HOLD), advancing depth telemetry, the same depth target."""
    assert emu.alive()
    hb = client.wait_type("HEARTBEAT", 5.0, lambda m: m.get_srcSystem() == 1)
    assert hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED and hb.custom_mode == 2
    a = client.wait_type("GLOBAL_POSITION_INT")
    b = client.wait_type("GLOBAL_POSITION_INT", 5.0, lambda m: m.time_boot_ms > a.time_boot_ms)
    assert abs(b.relative_alt / -1000.0 - setpoint_m) < 1.0  # still holding depth
    assert depth_setpoint(client) == pytest.approx(setpoint_m, abs=1e-3)


def test_bad_mode_number_is_failed(vehicle: tuple[Emulator, MavClient]) -> None:
    emu, client = vehicle
    sp = depth_setpoint(client)
    client.drain()
    mark = client.mark()
    ack = client.command(M.MAV_CMD_DO_SET_MODE, 1, 5)
    assert ack.result == M.MAV_RESULT_FAILED  # GCS_Common.cpp _set_mode_common
    client.wait_type("HEARTBEAT", 5.0, lambda m: m.get_srcSystem() == 1)
    texts = client.texts_since(mark)
    assert any(t.startswith("Unknown mode 5") for t in texts), texts
    assert_flying_on(emu, client, sp)
    assert client.command(M.MAV_CMD_DO_SET_MODE, 1, 2).result == M.MAV_RESULT_ACCEPTED


def test_out_of_range_depth_is_refused(vehicle: tuple[Emulator, MavClient]) -> None:
    emu, client = vehicle
    sp = depth_setpoint(client)
    client.drain()
    # Beyond FS_DEPTH_MAX (100 m): a message, so no ACK, but a STATUSTEXT.
    client.m.mav.set_position_target_global_int_send(0, 1, 1, 5, 3579, 0, 0, -500.0,
                                                     0, 0, 0, 0, 0, 0, 0, 0)
    msg = client.wait_type("STATUSTEXT", 5.0, lambda m: "refused" in m.text)
    assert msg.text == "Target refused: 500.0 m > FS_DEPTH_MAX 100"
    ack = client.command(M.MAV_CMD_DO_CHANGE_ALTITUDE, 3.0, M.MAV_FRAME_GLOBAL_RELATIVE_ALT)
    assert ack.result == M.MAV_RESULT_DENIED  # 3 m *above* the surface
    assert_flying_on(emu, client, sp)


def test_nan_target_is_refused(vehicle: tuple[Emulator, MavClient]) -> None:
    emu, client = vehicle
    sp = depth_setpoint(client)
    client.drain()
    client.m.mav.set_position_target_global_int_send(0, 1, 1, 5, 3579, 0, 0, math.nan,
                                                     0, 0, 0, 0, 0, 0, 0, 0)
    msg = client.wait_type("STATUSTEXT", 5.0, lambda m: "refused" in m.text)
    assert msg.text == "Target refused: depth not finite"
    ack = client.command(M.MAV_CMD_DO_CHANGE_ALTITUDE, math.nan, M.MAV_FRAME_GLOBAL_RELATIVE_ALT)
    assert ack.result == M.MAV_RESULT_DENIED
    assert_flying_on(emu, client, sp)


def test_unknown_parameter_is_refused(vehicle: tuple[Emulator, MavClient]) -> None:
    emu, client = vehicle
    sp = depth_setpoint(client)
    client.drain()
    client.m.mav.param_set_send(1, 1, b"NO_SUCH_PARAM", 1.0, M.MAV_PARAM_TYPE_REAL32)
    msg = client.wait_type("STATUSTEXT", 5.0, lambda m: "NO_SUCH_PARAM" in m.text)
    assert msg.text == "Unknown parameter NO_SUCH_PARAM"
    assert not any(m.get_type() == "PARAM_VALUE" and m.param_id == "NO_SUCH_PARAM"
                   for m in client.seen)
    client.m.mav.param_request_read_send(1, 1, b"NO_SUCH_PARAM", -1)
    client.wait_type("STATUSTEXT", 5.0, lambda m: "NO_SUCH_PARAM" in m.text)
    assert_flying_on(emu, client, sp)


def test_out_of_range_parameter_value_is_refused(vehicle: tuple[Emulator, MavClient]) -> None:
    emu, client = vehicle
    sp = depth_setpoint(client)
    client.drain()
    client.m.mav.param_set_send(1, 1, b"IPI_ZETA", 99.0, M.MAV_PARAM_TYPE_REAL32)
    echo = client.wait_type("PARAM_VALUE", 5.0, lambda m: m.param_id == "IPI_ZETA")
    assert echo.param_value == pytest.approx(0.7)  # unchanged, still echoed
    msg = client.wait_type("STATUSTEXT", 5.0, lambda m: "IPI_ZETA" in m.text)
    assert msg.text == "IPI_ZETA refused: 99 out of range [0.05, 5]"
    assert_flying_on(emu, client, sp)
    client.m.mav.param_set_send(1, 1, b"IPI_ZETA", 0.8, M.MAV_PARAM_TYPE_REAL32)
    ok = client.wait_type("PARAM_VALUE", 5.0, lambda m: m.param_id == "IPI_ZETA")
    assert ok.param_value == pytest.approx(0.8)  # live retune accepted, vehicle flies on
    assert_flying_on(emu, client, sp)


def test_arm_refused_by_a_prearm_check(vehicle: tuple[Emulator, MavClient]) -> None:
    _, client = vehicle
    sp = depth_setpoint(client)
    assert client.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0).result == 0
    client.drain()
    # Full ahead on the pilot's stick: ArduPilot-style "throttle not neutral" check.
    client.m.mav.manual_control_send(1, 1000, 0, 500, 0, 0)
    mark = client.mark()
    ack = client.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert ack.result == M.MAV_RESULT_FAILED
    assert "PreArm: Pilot throttle/heave not neutral" in client.texts_since(mark)
    hb = client.wait_type("HEARTBEAT", 5.0, lambda m: m.get_srcSystem() == 1)
    assert not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    client.m.mav.manual_control_send(1, 0, 0, 500, 0, 0)  # sticks centred
    assert client.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED
    client.drain()
    # Re-arming in ALT_HOLD holds the depth found then (ArduSub), still about 5 m.
    hb = client.wait_type("HEARTBEAT", 5.0, lambda m: m.get_srcSystem() == 1)
    assert hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    assert abs(depth_setpoint(client) - sp) < 1.0
