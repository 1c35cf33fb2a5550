"""Mission transfers as ArduPilot does them (issue 15 item 2): what dronekit2 needs.

* During an upload the vehicle asks for each item with the legacy MISSION_REQUEST,
  whatever the client answers with or used itself: libraries/GCS_MAVLink/
  MissionItemProtocol.cpp (``queued_request_send`` sends ``mavlink_msg_mission_request_send``;
  the first request and the resends go through ``next_item_ap_message_id()`` to the same
  function). dronekit2 (``vehicle.py``) answers only MISSION_REQUEST, with MISSION_ITEM.
* Home is always item 0: AP_Mission keeps it at index 0 (libraries/AP_Mission/AP_Mission.cpp,
  ``num_commands()`` counts it, ``read_cmd_from_storage(0)`` returns home), so a mission
  never uploaded, or cleared, downloads as MISSION_COUNT 1 and seq 0 is home
  (MissionItemProtocol_Waypoints.cpp ``item_count`` / ``get_item``). Before, count 0
  and MISSION_ACK 13 (INVALID_SEQUENCE) for seq 0 made dronekit's ``clear()`` wait on
  a download that never completes.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from gcs_emulator import Emulator
from gcs_harness import M, of_type, ready_link

from ipi_mav.autopilot.mission import MissionProtocol
from ipi_mav.gcs.wire import GcsConfig


def test_empty_mission_downloads_as_home_at_seq_0() -> None:
    link = ready_link()
    cfg = GcsConfig()
    (count,) = of_type(link.send(M.MAVLink_mission_request_list_message(1, 1, 0)),
                       "MISSION_COUNT")
    assert count.count == 1
    (home,) = of_type(link.send(M.MAVLink_mission_request_message(1, 1, 0, 0)), "MISSION_ITEM")
    assert (home.seq, home.frame, home.command) == (0, M.MAV_FRAME_GLOBAL,
                                                    M.MAV_CMD_NAV_WAYPOINT)
    assert home.x == pytest.approx(cfg.home_lat_deg, abs=1e-5)  # float32 degrees
    assert home.y == pytest.approx(cfg.home_lon_deg, abs=1e-5)
    assert home.z == pytest.approx(cfg.home_alt_msl_m)
    past = link.send(M.MAVLink_mission_request_int_message(1, 1, 1, 0))
    # Past the end: MISSION_COUNT then MISSION_ACK ERROR (MissionItemProtocol_Waypoints.cpp).
    assert [m.get_type() for m in past] == ["MISSION_COUNT", "MISSION_ACK"]
    assert past[0].count == 1 and past[1].type == M.MAV_MISSION_ERROR


def test_a_protocol_without_home_keeps_count_0() -> None:
    proto = MissionProtocol()
    rep = proto.handle(M.MAVLink_mission_request_list_message(1, 1, 0), 0.0)
    assert rep.messages[0].count == 0


def test_dronekit_sequence_clear_count_and_legacy_items() -> None:
    """What dronekit2's ``commands.clear(); add(); add(); upload()`` sends, then its download."""
    link = ready_link()
    link.send(M.MAVLink_mission_clear_all_message(1, 1, 0))
    items = [M.MAVLink_mission_item_message(1, 1, seq, M.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                                            M.MAV_CMD_NAV_WAYPOINT, 0, 1, 0, 0, 0, 0,
                                            0.0, 0.0, -depth, 0)
             for seq, depth in enumerate((0.0, 2.0, 4.0))]
    r = link.send(M.MAVLink_mission_count_message(1, 1, len(items), 0))
    for seq, item in enumerate(items):
        assert not of_type(r, "MISSION_REQUEST_INT")
        (req,) = of_type(r, "MISSION_REQUEST")
        assert req.seq == seq
        r = link.send(item)
    (ack,) = of_type(r, "MISSION_ACK")
    assert ack.type == M.MAV_MISSION_ACCEPTED
    (count,) = of_type(link.send(M.MAVLink_mission_request_list_message(1, 1, 0)),
                       "MISSION_COUNT")
    assert count.count == 3
    zs = [of_type(link.send(M.MAVLink_mission_request_message(1, 1, seq, 0)),
                  "MISSION_ITEM")[0].z for seq in range(3)]
    assert zs == [0.0, -2.0, -4.0]
    link.send(M.MAVLink_mission_clear_all_message(1, 1, 0))
    (count,) = of_type(link.send(M.MAVLink_mission_request_list_message(1, 1, 0)),
                       "MISSION_COUNT")
    assert count.count == 1  # home stays


@pytest.fixture(scope="module")
def emu(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Emulator]:
    with Emulator(tmp_path_factory.mktemp("dronekit"), speedup=8.0,
                  initial_depth_m=5.0) as e:
        yield e


def _wait(pred: object, timeout_s: float = 20.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if callable(pred) and pred():
            return
        time.sleep(0.1)
    raise AssertionError("timed out")


@pytest.mark.clients
def test_dronekit_uploads_and_downloads_a_mission(emu: Emulator, tmp_path: Path) -> None:
    from dronekit import Command, connect
    from pymavlink import mavutil

    vehicle = connect(emu.client_url, wait_ready=True, timeout=30, heartbeat_timeout=30)
    try:
        cmds = vehicle.commands
        cmds.download()
        assert cmds.wait_ready(timeout=20)  # the empty mission: home alone
        assert cmds.count == 0
        cmds.clear()
        for depth in (2.0, 4.0):
            cmds.add(Command(0, 0, 0, mavutil.mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                             mavutil.mavlink.MAV_CMD_NAV_WAYPOINT, 0, 1, 0, 0, 0, 0,
                             0.0, 0.0, -depth))
        cmds.upload(timeout=20)
        cmds.download()
        assert cmds.wait_ready(timeout=20)
        assert cmds.count == 2
        assert [round(cmds[i].z, 3) for i in range(cmds.count)] == [-2.0, -4.0]
        cmds.clear()
        cmds.upload(timeout=20)
        cmds.download()
        assert cmds.wait_ready(timeout=20)
        assert cmds.count == 0
    finally:
        vehicle.close()
    assert emu.alive()
