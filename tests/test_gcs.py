"""GcsCore (sans-IO): ArduSub identity, commands, setpoints, telemetry, FTP, TIMESYNC, missions.

Every exchange goes through real MAVLink 2 bytes (``gcs_harness.GcsLink``).
"""

from __future__ import annotations

import math

import pytest
from gcs_harness import GcsLink, M, acks, of_type, ready_link, texts
from pymavlink import mavutil

from ipi_mav.autopilot.modes import Mode
from ipi_mav.autopilot.vehicle_state import ControlKind, Telemetry
from ipi_mav.gcs.core import DEFAULT_RATES_HZ, GcsConfig
from ipi_mav.mavlink.codec import MavCodec

ACC, DEN, UNS, FAIL = (M.MAV_RESULT_ACCEPTED, M.MAV_RESULT_DENIED, M.MAV_RESULT_UNSUPPORTED,
                       M.MAV_RESULT_FAILED)


# ------------------------------------------------------------------------------ identity
def test_heartbeat_is_ardusub_from_component_1() -> None:
    link = GcsLink()
    (hb,) = of_type(link.tick(0.0), "HEARTBEAT")
    assert (hb.get_srcSystem(), hb.get_srcComponent()) == (1, 1)
    assert (hb.type, hb.autopilot) == (M.MAV_TYPE_SUBMARINE, M.MAV_AUTOPILOT_ARDUPILOTMEGA)
    assert hb.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.custom_mode == 19 and mavutil.mode_string_v10(hb) == "MANUAL"
    assert hb.system_status == M.MAV_STATE_BOOT  # no sensor data yet
    link.sensor(2.0)
    assert link.core.heartbeat().system_status == M.MAV_STATE_STANDBY


def test_heartbeat_tracks_arming_mode_and_failsafe() -> None:
    link = ready_link()
    link.set_mode(int(Mode.GUIDED))
    link.arm()
    hb = link.core.heartbeat()
    assert hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.base_mode & M.MAV_MODE_FLAG_GUIDED_ENABLED
    assert hb.custom_mode == 4 and hb.system_status == M.MAV_STATE_ACTIVE
    link.state.commander.latch_failsafe("gcs", "heartbeat lost", M.MAV_SEVERITY_CRITICAL)
    assert link.core.heartbeat().system_status == M.MAV_STATE_CRITICAL


def test_heartbeat_at_1_hz_and_streams_at_their_rates_in_sim_time() -> None:
    link = ready_link()
    sent = link.run(0.0, 10.0, dt_s=0.01)  # 10 s of sim time in 1000 ticks
    count = {name: len(of_type(sent, name)) for name in DEFAULT_RATES_HZ}
    assert count["HEARTBEAT"] == 10
    assert count["ATTITUDE"] == 100
    assert count["GLOBAL_POSITION_INT"] == 50
    assert count["SCALED_PRESSURE2"] == 20
    # six controller signals and five of the gain schedule (issue 17) per burst
    assert count["NAMED_VALUE_FLOAT"] == 20 * 11
    assert count["PID_TUNING"] == 0  # off unless GCS_PID_MASK has bit 8
    # A coarse tick (a slow sim) does not burst the missed messages.
    late = link.tick(20.0)
    assert len(of_type(late, "ATTITUDE")) == 1


def test_time_going_backwards_restarts_the_schedule() -> None:
    link = ready_link()
    link.run(0.0, 5.0, dt_s=0.1)
    assert of_type(link.tick(0.0), "HEARTBEAT")  # simulator restarted at t = 0


# ------------------------------------------------------------------------------ targeting
def test_wrong_target_system_is_ignored_component_zero_accepted() -> None:
    link = ready_link()
    assert link.command(M.MAV_CMD_DO_SET_MODE, 1, 2, target_system=7) == []
    assert link.state.mode == Mode.MANUAL
    assert link.command(M.MAV_CMD_DO_SET_MODE, 1, 2, target_component=5) == []
    r = link.command(M.MAV_CMD_DO_SET_MODE, 1, 2, target_component=0)
    assert acks(r) == [(M.MAV_CMD_DO_SET_MODE, ACC)] and link.state.mode == Mode.ALT_HOLD
    r = link.command(M.MAV_CMD_DO_SET_MODE, 1, 19, target_system=0)  # broadcast
    assert acks(r) == [(M.MAV_CMD_DO_SET_MODE, ACC)]
    assert link.core.counters["ignored"] == 2


def test_ack_is_addressed_to_the_sender() -> None:
    link = ready_link()
    other = MavCodec(system_id=245, component_id=190)  # MAVSDK's address
    (ack,) = of_type(link.send(M.MAVLink_command_long_message(
        1, 1, M.MAV_CMD_DO_SET_MODE, 0, 1, 2, 0, 0, 0, 0, 0), codec=other), "COMMAND_ACK")
    assert (ack.target_system, ack.target_component) == (245, 190)


def test_own_echo_is_ignored() -> None:
    link = ready_link()
    me = MavCodec(system_id=1, component_id=1)
    assert link.send(M.MAVLink_command_long_message(1, 1, 176, 0, 1, 2, 0, 0, 0, 0, 0),
                     codec=me) == []


# ------------------------------------------------------------------------------ commands
def test_every_command_is_acked_unknown_ones_unsupported() -> None:
    link = ready_link()
    for cmd in (M.MAV_CMD_NAV_TAKEOFF, M.MAV_CMD_DO_SET_SERVO, 31000, M.MAV_CMD_DO_MOTOR_TEST):
        assert acks(link.command(cmd)) == [(cmd, UNS)]
    r = link.command_int(M.MAV_CMD_DO_SET_SERVO, 0)
    assert acks(r) == [(M.MAV_CMD_DO_SET_SERVO, UNS)]


def test_nan_in_unused_params_is_tolerated() -> None:
    link = ready_link()
    nan = math.nan
    r = link.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, nan, nan, nan, nan, nan, nan)
    assert acks(r) == [(400, ACC)] and link.state.armed
    r = link.command(M.MAV_CMD_DO_SET_MODE, 1, 2, nan, nan, nan, nan, nan)
    assert acks(r) == [(176, ACC)]
    r = link.command(M.MAV_CMD_REQUEST_MESSAGE, 148, nan, nan, nan, nan, nan, nan)
    assert acks(r) == [(512, ACC)]


def test_set_mode_message_is_acked_as_ardupilot_does() -> None:
    link = ready_link()
    r = link.send(M.MAVLink_set_mode_message(1, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 2))
    assert acks(r) == [(11, ACC)] and link.state.mode == Mode.ALT_HOLD
    assert "Mode ALT_HOLD" in texts(r)
    r = link.send(M.MAVLink_set_mode_message(1, 0, 2))
    assert acks(r) == [(11, DEN)]
    compat = ready_link(config=GcsConfig(ack_set_mode_as_176=True))
    r = compat.send(M.MAVLink_set_mode_message(1, 1, 0))
    assert acks(r) == [(11, ACC), (176, ACC)]


def test_pymavlink_set_mode_and_arm_helpers_work() -> None:
    """What BlueROV2 scripts call: mode_mapping(), set_mode(), arducopter_arm()."""
    link = ready_link()
    link.tick(0.0)
    sent: list[bytes] = []

    class Capture:
        def write(self, data: bytes) -> None:
            sent.append(bytes(data))

    mav = M.MAVLink(Capture(), srcSystem=255, srcComponent=190)
    alt_hold = {name: num for num, name in mavutil.mode_mapping_sub.items()}["ALT_HOLD"]
    mav.command_long_send(1, 0, M.MAV_CMD_DO_SET_MODE, 0, 1, alt_hold, 0, 0, 0, 0, 0)
    mav.command_long_send(1, 0, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
    codec = MavCodec(system_id=1, component_id=1)
    replies = []
    for data in sent:
        for msg in codec.feed(data):
            replies.extend(link.core.handle(msg, 0.0))
    assert [(r.command, r.result) for r in replies if r.get_type() == "COMMAND_ACK"] == [
        (176, ACC), (400, ACC)]
    assert link.state.armed and link.state.mode == Mode.ALT_HOLD


def test_arm_refused_then_accepted_and_disarm() -> None:
    link = GcsLink()  # no sensor data: depth sensor pre-arm check fails
    r = link.arm()
    assert acks(r) == [(400, FAIL)] and texts(r) == ["PreArm: Depth sensor not healthy"]
    assert not link.state.armed
    r = link.arm(force=True)
    assert acks(r) == [(400, ACC)] and link.state.armed and "forced" in texts(r)[0]
    r = link.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0)
    assert acks(r) == [(400, ACC)] and not link.state.armed
    r = link.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 3)
    assert acks(r) == [(400, DEN)]


def test_request_message_answers_version_home_and_streams() -> None:
    link = ready_link()
    r = link.command(M.MAV_CMD_REQUEST_MESSAGE, 148)
    (ver,) = of_type(r, "AUTOPILOT_VERSION")
    assert ver.capabilities & M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
    assert ver.capabilities & M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    assert ver.capabilities & M.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    assert not ver.capabilities & M.MAV_PROTOCOL_CAPABILITY_FTP
    assert ver.flight_sw_version >> 8 == (4 << 16) | (5 << 8)
    (home,) = of_type(link.command(M.MAV_CMD_REQUEST_MESSAGE, 242), "HOME_POSITION")
    assert home.latitude == round(36.8e7) and home.altitude == 0
    assert of_type(link.command(M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1),
                   "AUTOPILOT_VERSION")
    assert of_type(link.command(M.MAV_CMD_GET_HOME_POSITION), "HOME_POSITION")
    assert of_type(link.command(M.MAV_CMD_REQUEST_MESSAGE, 0), "HEARTBEAT")
    assert of_type(link.command(M.MAV_CMD_REQUEST_MESSAGE, 33), "GLOBAL_POSITION_INT")
    r = link.command(M.MAV_CMD_REQUEST_MESSAGE, 9999)
    assert acks(r) == [(512, FAIL)] and texts(r)


def test_set_message_interval_and_request_data_stream() -> None:
    link = ready_link()
    r = link.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, 30, 50_000)  # ATTITUDE at 20 Hz
    assert acks(r) == [(511, ACC)] and link.core.rate_hz("ATTITUDE") == pytest.approx(20.0)
    sent = link.run(0.0, 2.0, dt_s=0.01)
    assert len(of_type(sent, "ATTITUDE")) == 40
    link.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, 30, -1)
    assert link.core.rate_hz("ATTITUDE") == 0.0
    assert of_type(link.run(2.0, 3.0), "ATTITUDE") == []
    link.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, 30, 0)
    assert link.core.rate_hz("ATTITUDE") == DEFAULT_RATES_HZ["ATTITUDE"]
    assert acks(link.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, 0, -1)) == [(511, DEN)]
    assert acks(link.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, 9999, 1000)) == [(511, DEN)]
    (iv,) = of_type(link.command(M.MAV_CMD_GET_MESSAGE_INTERVAL, 30), "MESSAGE_INTERVAL")
    assert iv.interval_us == 100_000
    # MAVProxy: REQUEST_DATA_STREAM(ALL, 4 Hz) sets every group.
    assert link.send(M.MAVLink_request_data_stream_message(1, 1, 0, 4, 1)) == []
    assert link.core.rate_hz("ATTITUDE") == 4.0 and link.core.rate_hz("SYS_STATUS") == 4.0
    link.send(M.MAVLink_request_data_stream_message(1, 1, M.MAV_DATA_STREAM_POSITION, 0, 0))
    assert link.core.rate_hz("GLOBAL_POSITION_INT") == 0.0
    assert link.core.rate_hz("HEARTBEAT") == 1.0


# ------------------------------------------------------------------------------ depth targets
def test_alt_hold_entry_holds_current_depth_and_takes_global_int_targets() -> None:
    link = ready_link(depth_m=3.0)
    link.set_mode(int(Mode.ALT_HOLD))
    assert link.state.depth_target_m == 3.0
    link.arm()
    assert link.state.control_kind() is ControlKind.DEPTH_HOLD
    assert link.target_global(-7.5) == []  # a message, not a command: no ACK (ArduSub)
    assert link.state.depth_target_m == 7.5
    link.target_global(-9.0, mask=3579 | M.POSITION_TARGET_TYPEMASK_Z_IGNORE)
    assert link.state.depth_target_m == 7.5  # Z ignored
    link.target_global(-2.0, mask=4088, frame=M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
    assert link.state.depth_target_m == 2.0


def test_global_int_target_outside_setpoint_modes_is_ignored_with_text() -> None:
    link = ready_link(depth_m=3.0)
    r = link.target_global(-7.5)
    assert link.state.depth_target_m is None and "ignored in MANUAL" in texts(r)[0]
    # Streamed at 10 Hz, the same complaint is not repeated every message.
    assert all(texts(link.target_global(-7.5)) == [] for _ in range(5))


def test_global_int_yaw_is_honoured_when_not_ignored() -> None:
    link = ready_link()
    link.set_mode(int(Mode.GUIDED))
    link.send(M.MAVLink_set_position_target_global_int_message(
        0, 1, 1, 6, 0b0000_1001_1111_1000, 0, 0, -4.0, 0, 0, 0, 0, 0, 0, -math.pi / 2, 0))
    assert link.state.depth_target_m == 4.0
    assert link.state.heading_target_rad == pytest.approx(1.5 * math.pi)


def test_local_ned_targets_in_guided_absolute_and_offsets() -> None:
    link = ready_link(depth_m=4.0)
    link.set_mode(int(Mode.GUIDED))
    pos_only = 0x0DF8

    def local(frame: int, z: float, mask: int = pos_only) -> None:
        link.send(M.MAVLink_set_position_target_local_ned_message(
            0, 1, 1, frame, mask, 0, 0, z, 0, 0, 0, 0, 0, 0, 0, 0))

    local(M.MAV_FRAME_LOCAL_NED, 6.0)
    assert link.state.depth_target_m == 6.0
    for frame in (M.MAV_FRAME_LOCAL_OFFSET_NED, M.MAV_FRAME_BODY_NED,
                  M.MAV_FRAME_BODY_OFFSET_NED, M.MAV_FRAME_BODY_FRD):
        local(frame, 1.0)  # one metre deeper than the measured 4 m
        assert link.state.depth_target_m == 5.0
    local(M.MAV_FRAME_LOCAL_NED, 9.0, mask=0x0FC7)  # velocity only (MAVProxy `velocity`)
    assert link.state.depth_target_m == 5.0
    link.set_mode(int(Mode.ALT_HOLD))
    local(M.MAV_FRAME_LOCAL_NED, 8.0)  # ArduSub: LOCAL_NED only in GUIDED
    assert link.state.depth_target_m == 4.0


def test_do_reposition_as_mavproxy_guided_sends_it() -> None:
    link = ready_link(depth_m=1.0)
    frame = M.MAV_FRAME_GLOBAL_RELATIVE_ALT
    r = link.command_int(M.MAV_CMD_DO_REPOSITION, frame, -1, 0, 0, 0, 368_100_000,
                         -1_219_000_000, -3.0)
    assert acks(r) == [(192, DEN)] and link.state.mode == Mode.MANUAL  # not GUIDED, no flag
    r = link.command_int(M.MAV_CMD_DO_REPOSITION, frame, -1,
                         M.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE, 0, 0, 368_100_000,
                         -1_219_000_000, -3.0)
    assert acks(r) == [(192, ACC)] and link.state.mode == Mode.GUIDED
    assert link.state.depth_target_m == 3.0
    r = link.command_int(M.MAV_CMD_DO_REPOSITION, frame, -1, 0, 0, math.nan, 0, 0, math.nan)
    assert acks(r) == [(192, ACC)] and link.state.depth_target_m == 3.0  # z NaN: keep depth
    r = link.command_int(M.MAV_CMD_DO_REPOSITION, M.MAV_FRAME_GLOBAL_TERRAIN_ALT, -1, 0, 0, 0,
                         0, 0, 2.0)
    assert acks(r) == [(192, DEN)]
    r = link.command(M.MAV_CMD_DO_REPOSITION, -1, 0, 0, 90.0, 36.81, -121.9, -6.0)  # LONG form
    assert acks(r) == [(192, ACC)] and link.state.depth_target_m == 6.0
    assert link.state.heading_target_rad == pytest.approx(math.pi / 2)


def test_do_change_altitude_and_mavproxy_legacy_item() -> None:
    link = ready_link(depth_m=1.0)
    r = link.command(M.MAV_CMD_DO_CHANGE_ALTITUDE, -5.0, M.MAV_FRAME_GLOBAL_RELATIVE_ALT)
    assert acks(r) == [(186, DEN)] and texts(r)  # MANUAL takes no depth targets
    link.set_mode(int(Mode.ALT_HOLD))
    r = link.command(M.MAV_CMD_DO_CHANGE_ALTITUDE, -5.0, M.MAV_FRAME_GLOBAL_RELATIVE_ALT)
    assert acks(r) == [(186, ACC)] and link.state.depth_target_m == 5.0
    r = link.send(M.MAVLink_mission_item_message(1, 1, 0, M.MAV_FRAME_GLOBAL_RELATIVE_ALT, 16,
                                                 3, 1, 0, 0, 0, 0, 0, 0, -6.5, 0))
    (ack,) = of_type(r, "MISSION_ACK")
    assert ack.type == M.MAV_MISSION_ACCEPTED and link.state.depth_target_m == 6.5


def test_guided_mission_item_current_2_as_dronekit_simple_goto() -> None:
    link = ready_link(depth_m=1.0)
    item = M.MAVLink_mission_item_message(1, 1, 0, M.MAV_FRAME_GLOBAL_RELATIVE_ALT, 16, 2, 0,
                                          0, 0, 0, 0, 36.81, -121.9, -4.0, 0)
    (ack,) = of_type(link.send(item), "MISSION_ACK")
    assert ack.type == M.MAV_MISSION_ERROR and link.state.depth_target_m is None
    link.set_mode(int(Mode.GUIDED))
    (ack,) = of_type(link.send(item), "MISSION_ACK")
    assert ack.type == M.MAV_MISSION_ACCEPTED and link.state.depth_target_m == 4.0
    assert link.core.mission.items() == ()  # a guided item is not stored


def test_surface_mode_targets_surface_depth_and_land_command() -> None:
    link = ready_link(depth_m=10.0)
    link.arm()
    r = link.command(M.MAV_CMD_NAV_LAND)
    assert acks(r) == [(21, ACC)] and link.state.mode == Mode.SURFACE
    assert link.state.depth_target_m == pytest.approx(0.1)  # SURFACE_DEPTH -10 cm
    r = link.command(M.MAV_CMD_NAV_LOITER_UNLIM)
    assert link.state.mode == Mode.POSHOLD and link.state.depth_target_m == 10.0


def test_arming_in_alt_hold_resets_target_to_current_depth() -> None:
    link = ready_link(depth_m=3.0)
    link.set_mode(int(Mode.ALT_HOLD))
    link.target_global(-8.0)
    link.sensor(3.5)
    link.arm()
    assert link.state.depth_target_m == 3.5  # ArduSub relaxes the target while disarmed


def test_condition_yaw_and_change_speed() -> None:
    link = ready_link()
    assert acks(link.command(M.MAV_CMD_CONDITION_YAW, 90, 10, 1, 0)) == [(115, ACC)]
    assert link.state.heading_target_rad == pytest.approx(math.pi / 2)
    assert acks(link.command(M.MAV_CMD_CONDITION_YAW, 400)) == [(115, DEN)]
    assert acks(link.command(M.MAV_CMD_CONDITION_YAW, 45, 10, 1, 2)) == [(115, DEN)]  # p4
    assert link.state.heading_target_rad == pytest.approx(math.pi / 2)  # unchanged
    assert acks(link.command(M.MAV_CMD_DO_CHANGE_SPEED, 0, 1.1, -1)) == [(178, ACC)]
    assert link.state.speed_target_m_s == pytest.approx(1.1)
    assert acks(link.command(M.MAV_CMD_DO_CHANGE_SPEED, 0, math.nan)) == [(178, DEN)]
    # ArduSub's handle_MAV_CMD_DO_CHANGE_SPEED (ArduSub/GCS_MAVLink_Sub.cpp): a speed that
    # is not > 0 is DENIED, and so are the climb/descent speed types (2, 3).
    assert acks(link.command(M.MAV_CMD_DO_CHANGE_SPEED, 0, 0.0)) == [(178, DEN)]
    assert acks(link.command(M.MAV_CMD_DO_CHANGE_SPEED, 1, -0.5)) == [(178, DEN)]
    assert acks(link.command(M.MAV_CMD_DO_CHANGE_SPEED, 2, 0.5)) == [(178, DEN)]
    assert link.state.speed_target_m_s == pytest.approx(1.1)  # unchanged by the refusals
    assert acks(link.command(M.MAV_CMD_DO_CHANGE_SPEED, 1, 0.9)) == [(178, ACC)]
    assert link.state.speed_target_m_s == pytest.approx(0.9)


def test_pilot_heave_moves_the_alt_hold_target_at_pilot_speed() -> None:
    link = ready_link(depth_m=5.0)
    link.set_mode(int(Mode.ALT_HOLD))
    link.arm()
    link.tick(0.0)
    # Full up stick (z = 1000) for 2 s at PILOT_SPEED_UP = 50 cm/s: 1 m shallower.
    for i in range(1, 21):
        t = i * 0.1
        link.send(M.MAVLink_manual_control_message(1, 0, 0, 1000, 0, 0), now_s=t)
        link.tick(t)
    assert link.state.depth_target_m == pytest.approx(4.0, abs=1e-9)


# ------------------------------------------------------------------------------ manual inputs
def test_manual_control_maps_to_normalised_axes() -> None:
    link = ready_link()
    link.send(M.MAVLink_manual_control_message(1, 500, -250, 750, 1000, 3, 0, 1, -400, 0),
              now_s=2.0)
    m = link.state.manual
    assert (m.forward, m.lateral, m.heave, m.yaw, m.pitch) == (0.5, -0.25, 0.5, 1.0, -0.4)
    assert (m.buttons, m.time_s, m.source) == (3, 2.0, "manual_control")
    assert m.stale_after_s == 3.0
    link.send(M.MAVLink_manual_control_message(2, 500, 0, 500, 0, 0))  # another vehicle
    assert link.state.manual.forward == 0.5


def test_pilot_timeout_parameter_applies_to_manual_inputs() -> None:
    link = ready_link()
    link.send(M.MAVLink_manual_control_message(1, 800, 0, 500, 0, 0), now_s=10.0)
    link.send(M.MAVLink_param_set_message(1, 1, b"FS_PILOT_TIMEOUT", 1.0, 9))
    m = link.state.manual
    assert m.stale_after_s == 1.0 and m.effective(10.9).forward == 0.8
    assert m.effective(11.1).forward == 0.0  # stale after 1 s now, not 3 s


def test_rc_override_from_mygcs_only_and_release() -> None:
    link = ready_link()
    ign = 65535
    chans = [1500, 1500, 1900, 1500, 1700, ign, ign, ign] + [0] * 10
    link.send(M.MAVLink_rc_channels_override_message(1, 1, *chans), now_s=1.0)
    m = link.state.manual
    assert (m.heave, m.forward, m.source) == (1.0, 0.5, "rc_override")
    link.send(M.MAVLink_rc_channels_override_message(1, 1, *([ign] * 4 + [0] + [ign] * 3
                                                            + [0] * 10)))
    assert link.state.manual.forward == 0.0 and link.state.manual.heave == 1.0  # ch5 released
    other = MavCodec(system_id=200, component_id=1)
    r = link.send(M.MAVLink_rc_channels_override_message(1, 1, *([1100] * 8 + [0] * 10)),
                  codec=other)
    assert "not SYSID_MYGCS" in texts(r)[0] and link.state.manual.heave == 1.0


# ------------------------------------------------------------------------------ FTP, TIMESYNC
def test_ftp_open_is_naked_file_not_found_for_mavproxy() -> None:
    link = ready_link()
    req = [0] * 251
    req[0:2] = [0x34, 0x12]  # seq 0x1234
    req[2], req[3] = 73, 4  # session 73, OpenFileRO
    name = b"@PARAM/param.pck?withdefaults=1"
    req[4] = len(name)
    req[12:12 + len(name)] = list(name)
    (nak,) = link.send(M.MAVLink_file_transfer_protocol_message(0, 1, 1, req))
    p = list(nak.payload)
    assert (nak.target_system, nak.target_component) == (255, 230)
    assert p[0] | p[1] << 8 == 0x1235 and p[2] == 73
    assert (p[3], p[4], p[5], p[12]) == (129, 1, 4, 10)  # NAK, size 1, req OpenFileRO, ENOENT
    req[3] = 1  # TerminateSession
    (ack,) = link.send(M.MAVLink_file_transfer_protocol_message(0, 1, 1, req))
    assert ack.payload[3] == 128


def test_timesync_responder() -> None:
    link = ready_link()
    (ts,) = link.send(M.MAVLink_timesync_message(0, 123456789), now_s=12.5)
    assert ts.ts1 == 123456789 and ts.tc1 == 12_500_000_000
    assert link.send(M.MAVLink_timesync_message(5, 1)) == []  # someone's reply: ignored
    (first,) = link.send(M.MAVLink_timesync_message(0, 7), now_s=0.0)
    assert first.tc1 != 0


# ------------------------------------------------------------------------------ telemetry
def test_telemetry_contents_follow_ardusub_conventions() -> None:
    link = GcsLink()
    link.state.telemetry = Telemetry(
        valid=True, time_s=3.0, depth_m=12.3, pressure_abs_pa=225_000.0, temperature_c=11.25,
        roll_rad=0.01, pitch_rad=-0.05, yaw_rad=-0.5 * math.pi, q_rad_s=0.002,
        north_m=100.0, east_m=-50.0, vn_m_s=0.8, vd_m_s=0.1, surge_m_s=0.8, propeller=0.4,
        controls=(0.2, -1.0, 0.0, 0.0, 0.4), setpoint_m=15.0, measurement_m=12.3, ff_i=0.1,
        fb_p=-0.05, fb_i=0.02, output=0.07)
    link.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, 194, 100_000)
    link.core.params.set("GCS_PID_MASK", 8)
    sent = link.run(0.0, 1.0, dt_s=0.05)
    (gpi, *_) = of_type(sent, "GLOBAL_POSITION_INT")
    assert gpi.relative_alt == -12300 and gpi.alt == -12300 and gpi.vz == 10 and gpi.vx == 80
    assert gpi.lat > 368_000_000 and gpi.lon < -1_219_000_000 and gpi.hdg == 27000
    (lpn, *_) = of_type(sent, "LOCAL_POSITION_NED")
    assert (lpn.x, lpn.y, lpn.z) == (100.0, -50.0, pytest.approx(12.3))
    (hud, *_) = of_type(sent, "VFR_HUD")
    assert hud.alt == pytest.approx(-12.3) and hud.heading == 270 and hud.throttle == 40
    assert hud.climb == pytest.approx(-0.1)
    (att, *_) = of_type(sent, "ATTITUDE")
    assert att.yaw == pytest.approx(-0.5 * math.pi) and att.pitchspeed == pytest.approx(0.002)
    (sp2, *_) = of_type(sent, "SCALED_PRESSURE2")
    assert sp2.press_abs == pytest.approx(2250.0) and sp2.temperature == 1125
    (srv, *_) = of_type(sent, "SERVO_OUTPUT_RAW")
    assert (srv.servo1_raw, srv.servo2_raw, srv.servo3_raw, srv.servo5_raw) == (
        1600, 1000, 1500, 1700)
    nvf = {m.name: m.value for m in of_type(sent, "NAMED_VALUE_FLOAT")
           if m.name.startswith("DEP_")}  # the SCH_* ones: tests/test_gain_schedule.py
    assert nvf == pytest.approx({"DEP_SP": 15.0, "DEP_Y": 12.3, "DEP_FFI": 0.1,
                                 "DEP_FBP": -0.05, "DEP_FBI": 0.02, "DEP_U": 0.07})
    (pid, *_) = of_type(sent, "PID_TUNING")
    assert pid.axis == M.PID_TUNING_ACCZ and pid.desired == 15.0
    ff = pid.FF
    assert pid.achieved == pytest.approx(12.3) and ff == pytest.approx(0.1)
    (gps, *_) = of_type(sent, "GPS_RAW_INT")
    assert gps.fix_type >= 3
    (ekf, *_) = of_type(sent, "EKF_STATUS_REPORT")
    assert ekf.flags & M.EKF_PRED_POS_HORIZ_ABS  # dronekit's is_armable needs it
    (st, *_) = of_type(sent, "SYSTEM_TIME")
    assert st.time_boot_ms == 0 and st.time_unix_usec == 0


def test_system_time_uses_the_epoch_when_given() -> None:
    link = ready_link(config=GcsConfig(unix_epoch_s=1.7e9))
    (st,) = of_type(link.tick(2.5), "SYSTEM_TIME")
    assert st.time_unix_usec == 1_700_000_002_500_000 and st.time_boot_ms == 2500


def test_sys_status_health_bits_clients_test() -> None:
    link = GcsLink()
    (bad,) = of_type(link.tick(0.0), "SYS_STATUS")
    assert bad.onboard_control_sensors_health & M.MAV_SYS_STATUS_GEOFENCE  # MAVProxy
    assert bad.onboard_control_sensors_present & M.MAV_SYS_STATUS_SENSOR_GPS
    assert not bad.onboard_control_sensors_health & M.MAV_SYS_STATUS_PREARM_CHECK
    assert not bad.onboard_control_sensors_health & M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    link.sensor(2.0)
    (good,) = of_type(link.tick(1.0), "SYS_STATUS")
    for bit in (M.MAV_SYS_STATUS_SENSOR_GPS, M.MAV_SYS_STATUS_PREARM_CHECK,
                M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE, M.MAV_SYS_STATUS_GEOFENCE):
        assert good.onboard_control_sensors_health & bit


def test_no_position_streams_before_the_first_sensor_message() -> None:
    link = GcsLink()
    sent = link.run(0.0, 2.0, dt_s=0.1)
    assert of_type(sent, "HEARTBEAT") and of_type(sent, "SYS_STATUS")
    assert of_type(sent, "GLOBAL_POSITION_INT") == [] and of_type(sent, "ATTITUDE") == []


# ------------------------------------------------------------------------------ seam events
def test_mode_requests_and_status_events_from_the_control_side() -> None:
    link = ready_link(depth_m=20.0)
    link.arm()
    link.state.commander.request_mode(Mode.SURFACE, "depth limit", depth_m=20.0,
                                      depth_sensor_ok=True)
    link.state.post_status(M.MAV_SEVERITY_CRITICAL, "Depth limit exceeded")
    sent = link.tick(1.0)
    assert texts(sent).index("Mode SURFACE (depth limit)") < texts(sent).index(
        "Depth limit exceeded")  # the mode change first, as the failsafes rely on
    assert link.state.mode == Mode.SURFACE and link.state.depth_target_m == pytest.approx(0.1)
    assert not link.core.has_pending() and "Depth limit" not in texts(link.tick(1.5))
    link.state.commander.force_mode(Mode.MANUAL)  # by someone else: still announced
    assert "Mode MANUAL" in texts(link.tick(2.0))
    link.state.commander.force_armed(False)
    assert "Disarmed" in texts(link.tick(3.0))


def test_long_statustext_is_chunked() -> None:
    link = ready_link()
    link.state.post_status(6, "x" * 120)
    chunks = of_type(link.tick(0.0), "STATUSTEXT")
    assert [len(c.text) for c in chunks] == [50, 50, 20]
    assert len({c.id for c in chunks}) == 1 and chunks[0].id != 0
    assert [c.chunk_seq for c in chunks] == [0, 1, 2]


def test_gcs_heartbeats_are_recorded_for_the_failsafe() -> None:
    link = ready_link()
    link.send(M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3),
              now_s=4.0)
    link.send(M.MAVLink_heartbeat_message(M.MAV_TYPE_SUBMARINE, 3, 0, 0, 0, 3), now_s=5.0,
              codec=MavCodec(system_id=2, component_id=1))
    assert link.state.gcs_heartbeat_s == {255: 4.0}


# ------------------------------------------------------------------------------ AUTO mission
def upload(link: GcsLink, depths: list[float], hold_s: float = 0.0) -> None:
    n = len(depths) + 1
    r = link.send(M.MAVLink_mission_count_message(1, 1, n, 0))
    for seq in range(n):
        (req,) = of_type(r, "MISSION_REQUEST")
        assert req.seq == seq
        z = 0.0 if seq == 0 else -depths[seq - 1]
        r = link.send(M.MAVLink_mission_item_int_message(
            1, 1, seq, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 16, 0, 1, hold_s, 0, 0, 0,
            368_000_000, -1_219_000_000, z, 0))
    assert of_type(r, "MISSION_ACK")[0].type == 0


def test_auto_flies_the_uploaded_depth_profile() -> None:
    link = ready_link(depth_m=0.0)
    r = link.set_mode(int(Mode.AUTO))
    assert acks(r) == [(176, FAIL)] and "no mission" in texts(r)[0]
    upload(link, [2.0, 4.0], hold_s=1.0)
    assert acks(link.set_mode(int(Mode.AUTO))) == [(176, ACC)]
    link.arm()
    depth, sent = 0.0, []
    for i in range(200):  # a vehicle that closes 0.1 m per 0.1 s toward the target
        t = i * 0.1
        tgt = link.state.depth_target_m if link.state.depth_target_m is not None else depth
        depth += max(-0.1, min(0.1, tgt - depth))
        link.sensor(depth)
        sent.extend(link.tick(t))
    reached = [m.seq for m in of_type(sent, "MISSION_ITEM_REACHED")]
    assert reached == [1, 2]
    assert "Mission complete" in texts(sent)
    currents = [m.seq for m in of_type(sent, "MISSION_CURRENT")]
    assert currents[0] == 1 and currents[-1] == 2
    assert of_type(sent, "MISSION_CURRENT")[-1].mission_state == M.MISSION_STATE_COMPLETE
    assert depth == pytest.approx(4.0, abs=0.3)


def test_mission_start_and_set_current_commands() -> None:
    link = ready_link()
    upload(link, [2.0, 4.0, 6.0])
    # ArduSub's handle_MAV_CMD_MISSION_START (ArduSub/GCS_MAVLink_Sub.cpp): FAILED unless armed
    r = link.command(M.MAV_CMD_MISSION_START, 2, 0)
    assert acks(r) == [(300, FAIL)] and link.state.mode != Mode.AUTO
    link.arm()
    r = link.command(M.MAV_CMD_MISSION_START, 2, 0)
    assert acks(r) == [(300, ACC)] and link.state.mode == Mode.AUTO
    assert link.state.mission_seq == 2
    r = link.command(M.MAV_CMD_DO_SET_MISSION_CURRENT, 3)
    assert acks(r) == [(224, ACC)] and of_type(r, "MISSION_CURRENT")[0].seq == 3
    assert acks(link.command(M.MAV_CMD_DO_SET_MISSION_CURRENT, 9)) == [(224, DEN)]
    r = link.send(M.MAVLink_mission_set_current_message(1, 1, 1))
    assert of_type(r, "MISSION_CURRENT")[0].seq == 1
    # Clearing the mission AUTO is running is refused with MAV_MISSION_ERROR, as
    # AP_Mission::clear (libraries/AP_Mission/AP_Mission.cpp) refuses a running mission in
    # MissionItemProtocol::handle_mission_clear_all; the mission and the mode stay.
    r = link.send(M.MAVLink_mission_clear_all_message(1, 1, 0))
    assert [a.type for a in of_type(r, "MISSION_ACK")] == [M.MAV_MISSION_ERROR]
    assert link.state.mode == Mode.AUTO and len(link.core.mission.items()) == 4
    # Out of AUTO (the mission stops, Sub::exit_mode) it is cleared.
    assert acks(link.command(M.MAV_CMD_DO_SET_MODE, 1, 2)) == [(176, ACC)]
    r = link.send(M.MAVLink_mission_clear_all_message(1, 1, 0))
    assert [a.type for a in of_type(r, "MISSION_ACK")] == [M.MAV_MISSION_ACCEPTED]
    assert link.core.mission.items() == ()


def test_attitude_quaternion_on_request() -> None:
    link = GcsLink()
    link.sensor(3.0, roll_rad=0.1, pitch_rad=-0.2, yaw_rad=2.0)
    assert of_type(link.run(0.0, 1.0, dt_s=0.1), "ATTITUDE_QUATERNION") == []  # off by default
    assert acks(link.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, 31, 100_000)) == [(511, ACC)]
    (q, *_) = of_type(link.run(1.0, 2.0, dt_s=0.1), "ATTITUDE_QUATERNION")
    # Back to Euler angles with pymavlink's own conversion.
    from pymavlink.quaternion import Quaternion

    roll, pitch, yaw = Quaternion([q.q1, q.q2, q.q3, q.q4]).euler
    assert (roll, pitch, yaw) == pytest.approx((0.1, -0.2, 2.0), abs=1e-6)
