"""Ground-station answers that used to differ from ArduPilot's, now as ArduPilot gives them.

Read in ArduPilot's source (ArduPilot/ardupilot master; docs/ground-station.md cites each):

* ``libraries/GCS_MAVLink/GCS_Common.cpp``: ``handle_command_set_message_interval`` and
  ``set_message_interval`` (DENIED for param3 != 0, for a message without an
  ``ap_message`` (``mavlink_id_to_ap_message_id`` gives MSG_LAST) and for a negative
  interval other than -1; -1 stops, 0 the default, else whole ms in 1 ms .. 60 s);
  ``handle_command_get_message_interval`` (MESSAGE_INTERVAL 0 and FAILED for such a
  message); ``handle_command_request_message`` (244 is GET_MESSAGE_INTERVAL of param2;
  FAILED for a message it cannot send);
* ``libraries/GCS_MAVLink/MissionItemProtocol.cpp``: ``handle_mission_count`` DENIES a
  MISSION_COUNT from another system or component while ``receiving`` (the upload goes
  on); ``handle_mission_item`` checks the sequence, then the sender (DENIED);
* ``libraries/GCS_MAVLink/GCS_Param.cpp`` (master): ``handle_param_set`` and
  ``param_io_timer`` answer with PARAM_ERROR (``send_param_error``, to the sender).

In memory: a GcsCore behind real MAVLink 2 bytes (tests/gcs_harness.py).
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any

import pytest
from gcs_harness import GcsLink, M, acks, of_type, ready_link, texts

from ipi_mav.autopilot.params import ParamStore
from ipi_mav.mavlink.codec import MavCodec

ACC, DEN, FAIL = M.MAV_RESULT_ACCEPTED, M.MAV_RESULT_DENIED, M.MAV_RESULT_FAILED
SMI, GMI = M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAV_CMD_GET_MESSAGE_INTERVAL
ATT = M.MAVLINK_MSG_ID_ATTITUDE
OTHER = MavCodec(system_id=254, component_id=1)  # a second ground station (a script)


# ------------------------------------------------------------------ SET_MESSAGE_INTERVAL
def test_set_message_interval_results_are_ardupilots() -> None:
    link = ready_link()
    before = link.core.rate_hz("ATTITUDE")
    # a message this vehicle does not stream (9999; RAW_IMU 27): DENIED, not FAILED
    for msg_id in (9999, M.MAVLINK_MSG_ID_RAW_IMU):
        r = link.command(SMI, msg_id, 100_000)
        assert acks(r) == [(SMI, DEN)] and texts(r)
    # a negative interval other than -1: DENIED, the rate unchanged (it used to stop it)
    r = link.command(SMI, ATT, -2)
    assert acks(r) == [(SMI, DEN)] and link.core.rate_hz("ATTITUDE") == before
    # param3 (the response target) other than 0: DENIED; NaN counts as 0
    assert acks(link.command(SMI, ATT, 50_000, 1)) == [(SMI, DEN)]
    assert link.core.rate_hz("ATTITUDE") == before
    assert acks(link.command(SMI, ATT, 50_000, math.nan)) == [(SMI, ACC)]
    assert link.core.rate_hz("ATTITUDE") == pytest.approx(20.0)
    # -1 stops, 0 restores the default (off for one that has none)
    assert acks(link.command(SMI, ATT, -1)) == [(SMI, ACC)]
    assert link.core.rate_hz("ATTITUDE") == 0.0
    assert acks(link.command(SMI, ATT, 0)) == [(SMI, ACC)]
    assert link.core.rate_hz("ATTITUDE") == before
    quat = M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION
    assert acks(link.command(SMI, quat, 100_000)) == [(SMI, ACC)]
    assert acks(link.command(SMI, quat, 0)) == [(SMI, ACC)]
    assert link.core.rate_hz("ATTITUDE_QUATERNION") == 0.0
    # -1.5 is (int32_t) -1: stop, as ArduPilot's cast
    assert acks(link.command(SMI, ATT, -1.5)) == [(SMI, ACC)]
    assert link.core.rate_hz("ATTITUDE") == 0.0


def test_set_message_interval_is_whole_ms_within_1_ms_and_60_s() -> None:
    link = ready_link()
    for interval_us, reported_us in ((33_333, 33_000), (500, 1_000), (120e6, 60_000_000),
                                     (2_500_000, 2_500_000)):
        assert acks(link.command(SMI, ATT, interval_us)) == [(SMI, ACC)]
        (iv,) = of_type(link.command(GMI, ATT), "MESSAGE_INTERVAL")
        assert iv.interval_us == reported_us, interval_us


def test_get_message_interval_of_a_message_not_streamed_is_0_and_failed() -> None:
    link = ready_link()
    for msg_id in (9999, 70_000):  # 70 000: beyond the uint16 field, it used to crash
        r = link.command(GMI, msg_id)
        (iv,) = of_type(r, "MESSAGE_INTERVAL")
        assert (iv.message_id, iv.interval_us) == (msg_id & 0xFFFF, 0)
        assert acks(r) == [(GMI, FAIL)]
    link.command(SMI, ATT, -1)
    r = link.command(GMI, ATT)
    assert [m.interval_us for m in of_type(r, "MESSAGE_INTERVAL")] == [-1]
    assert acks(r) == [(GMI, ACC)]


def test_request_message_244_is_get_message_interval_of_param2() -> None:
    link = ready_link()
    rm = M.MAV_CMD_REQUEST_MESSAGE
    r = link.command(rm, M.MAVLINK_MSG_ID_MESSAGE_INTERVAL, ATT)
    (iv,) = of_type(r, "MESSAGE_INTERVAL")
    assert (iv.message_id, iv.interval_us) == (ATT, 100_000) and acks(r) == [(rm, ACC)]
    r = link.command(rm, M.MAVLINK_MSG_ID_MESSAGE_INTERVAL, 9999)
    assert [m.interval_us for m in of_type(r, "MESSAGE_INTERVAL")] == [0]
    assert acks(r) == [(rm, FAIL)]
    assert acks(link.command(rm, 9999)) == [(rm, FAIL)]  # cannot be sent: FAILED


# ---------------------------------------------------------------- MISSION_COUNT, two clients
def _item(seq: int, z: float) -> Any:
    return M.MAVLink_mission_item_int_message(1, 1, seq, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                                              M.MAV_CMD_NAV_WAYPOINT, 0, 1, 0, 0, 0, 0,
                                              367_000_000, -1_219_000_000, z, 0)


def _mission(r: list[Any]) -> list[tuple[str, int, int]]:
    """(type, ACK result or requested seq, target system) of the mission answers in r."""
    return [(m.get_type(), m.type if m.get_type() == "MISSION_ACK" else m.seq,
             m.target_system) for m in r if m.get_type() in ("MISSION_ACK", "MISSION_REQUEST")]


def test_a_second_clients_mission_count_mid_upload_is_denied_and_the_upload_goes_on() -> None:
    link = ready_link()
    r = link.send(M.MAVLink_mission_count_message(1, 1, 3, 0))
    assert _mission(r) == [("MISSION_REQUEST", 0, 255)]
    link.send(_item(0, 0.0))
    # the script (254/1) starts its own upload: DENIED to it, ours is not restarted
    r = link.send(M.MAVLink_mission_count_message(1, 1, 2, 0), codec=OTHER)
    assert _mission(r) == [("MISSION_ACK", M.MAV_MISSION_DENIED, 254)]
    assert any("upload" in t for t in texts(r))
    # its items: the wrong sequence first, then the sender (as handle_mission_item)
    r = link.send(_item(0, -9.0), codec=OTHER)
    assert _mission(r) == [("MISSION_ACK", M.MAV_MISSION_INVALID_SEQUENCE, 254)]
    r = link.send(_item(1, -9.0), codec=OTHER)
    assert _mission(r) == [("MISSION_ACK", M.MAV_MISSION_DENIED, 254)]
    # the first client finishes its upload
    assert _mission(link.send(_item(1, -5.0))) == [("MISSION_REQUEST", 2, 255)]
    r = link.send(_item(2, -7.0))
    assert _mission(r) == [("MISSION_ACK", M.MAV_MISSION_ACCEPTED, 255)]
    assert [it.z for it in link.core.mission.items()] == [0.0, -5.0, -7.0]
    # once it is over, the second client may upload
    r = link.send(M.MAVLink_mission_count_message(1, 1, 2, 0), codec=OTHER)
    assert _mission(r) == [("MISSION_REQUEST", 0, 254)]


def test_the_denied_count_does_not_move_the_uploads_link() -> None:
    """The upload's re-sent request still goes where its MISSION_COUNT came from; the
    partner's own restart from another link moves it (init_send_requests: link = &_link)."""
    core = ready_link().core
    gcs, other = MavCodec(system_id=255, component_id=190), OTHER
    ap = MavCodec(system_id=1, component_id=1)

    def send(msg: Any, codec: MavCodec, link: str, now_s: float) -> list[tuple[Any, Any]]:
        (decoded,) = ap.feed(codec.encode(msg))
        return core.handle_routed(decoded, now_s, link).routed()

    send(M.MAVLink_mission_count_message(1, 1, 2, 0), gcs, "A", 1.0)
    denied = send(M.MAVLink_mission_count_message(1, 1, 2, 0), other, "B", 1.1)
    assert [(m.type, to) for m, to in denied if m.get_type() == "MISSION_ACK"] == [
        (M.MAV_MISSION_DENIED, "B")]
    resent = [to for m, to in core.tick_routed(2.5).routed()
              if m.get_type() == "MISSION_REQUEST"]
    assert resent == ["A"]
    send(M.MAVLink_mission_count_message(1, 1, 2, 0), gcs, "C", 3.0)  # same partner, link C
    resent = [to for m, to in core.tick_routed(4.5).routed()
              if m.get_type() == "MISSION_REQUEST"]
    assert resent == ["C"]


# ---------------------------------------------------------------------------- PARAM_ERROR
def _errors(r: list[Any]) -> list[tuple[str, int, int, int, int]]:
    return [(m.param_id, m.param_index, m.error, m.target_system, m.target_component)
            for m in of_type(r, "PARAM_ERROR")]


def test_param_error_exists_in_the_installed_dialect() -> None:
    assert M.MAVLINK_MSG_ID_PARAM_ERROR == 345 and hasattr(M, "MAVLink_param_error_message")


def test_param_set_refused_also_gets_param_error() -> None:
    link = GcsLink()  # MAVProxy's 255/230
    out_of_range = M.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE
    r = link.send(M.MAVLink_param_set_message(1, 1, b"NO_SUCH", 1.0, 9))
    assert of_type(r, "PARAM_VALUE") == []
    assert _errors(r) == [("NO_SUCH", -1, M.MAV_PARAM_ERROR_DOES_NOT_EXIST, 255, 230)]
    assert texts(r) == ["Unknown parameter NO_SUCH"]
    for value in (7.0, math.nan, math.inf, 2.5):  # FS_GCS_ENABLE is INT8 0..4
        r = link.send(M.MAVLink_param_set_message(1, 1, b"FS_GCS_ENABLE", value, 9))
        assert [v.param_value for v in of_type(r, "PARAM_VALUE")] == [2.0]  # unchanged
        assert _errors(r) == [("FS_GCS_ENABLE", -1, out_of_range, 255, 230)], value
    # a tuning whose gains are refused is a value out of range too
    r = link.send(M.MAVLink_param_set_message(1, 1, b"IPI_KP", 1e-30, 9))
    assert [e[2] for e in _errors(r)] == [out_of_range] and link.state.params["IPI_KP"] != 1e-30
    r = link.send(M.MAVLink_param_set_message(1, 1, b"FS_GCS_ENABLE", 3.0, 9))
    assert _errors(r) == [] and of_type(r, "PARAM_VALUE")[0].param_value == 3.0


def test_param_read_of_an_unknown_name_or_index_gets_param_error() -> None:
    link = GcsLink()
    missing = M.MAV_PARAM_ERROR_DOES_NOT_EXIST
    r = link.send(M.MAVLink_param_request_read_message(1, 1, b"NO_SUCH", -1))
    assert of_type(r, "PARAM_VALUE") == [] and _errors(r) == [("NO_SUCH", -1, missing, 255, 230)]
    r = link.send(M.MAVLink_param_request_read_message(1, 1, b"", 999))
    assert of_type(r, "PARAM_VALUE") == [] and _errors(r) == [("", 999, missing, 255, 230)]
    r = link.send(M.MAVLink_param_request_read_message(1, 1, b"SYSID_MYGCS", -1))
    assert _errors(r) == [] and len(of_type(r, "PARAM_VALUE")) == 1


def test_a_set_that_cannot_be_stored_is_permission_denied(tmp_path: Path,
                                                          monkeypatch: pytest.MonkeyPatch
                                                          ) -> None:
    link = GcsLink(params=ParamStore(path=tmp_path / "v.parm"))

    def fail(*args: object) -> None:
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "replace", fail)
    r = link.send(M.MAVLink_param_set_message(1, 1, b"FS_GCS_ENABLE", 3.0, 9))
    assert [v.param_value for v in of_type(r, "PARAM_VALUE")] == [2.0]
    assert [e[2] for e in _errors(r)] == [M.MAV_PARAM_ERROR_PERMISSION_DENIED]


def test_param_error_goes_to_the_asker_only() -> None:
    core = GcsLink().core
    codec, ap = MavCodec(system_id=255, component_id=190), MavCodec(system_id=1, component_id=1)
    for msg in (M.MAVLink_param_set_message(1, 1, b"NO_SUCH", 1.0, 9),
                M.MAVLink_param_set_message(1, 1, b"WP_DEPTH_TOL", 50.0, 9),
                M.MAVLink_param_request_read_message(1, 1, b"NO_SUCH", -1)):
        (decoded,) = ap.feed(codec.encode(msg))
        routed = core.handle_routed(decoded, 1.0, "A").routed()
        assert [to for m, to in routed if m.get_type() == "PARAM_ERROR"] == ["A"]
