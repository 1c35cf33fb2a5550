"""Mission protocol (upload, download, clear, set current, types) and the AUTO runner."""

from __future__ import annotations

import math
from typing import Any

import pytest
from gcs_harness import M, of_type

from ipi_mav.autopilot.mission import (
    MissionItem,
    MissionProtocol,
    MissionRunner,
    check_item,
    item_depth_m,
)
from ipi_mav.mavlink.codec import MavCodec

GCS = MavCodec(system_id=255, component_id=190)
OTHER = MavCodec(system_id=254, component_id=1)
AP = MavCodec(system_id=1, component_id=1)
WP = M.MAV_CMD_NAV_WAYPOINT
REL = M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT


def wire(msg: Any, codec: MavCodec = GCS) -> Any:
    (out,) = AP.feed(codec.encode(msg))
    return out


def item_msg(seq: int, z: float, *, hold_s: float = 0.0, frame: int = REL, cmd: int = WP,
             mtype: int = 0) -> Any:
    return M.MAVLink_mission_item_int_message(1, 1, seq, frame, cmd, 0, 1, hold_s, 0, 0, 0,
                                              367_000_000, -1_219_000_000, z, mtype)


def upload(proto: MissionProtocol, items: list[Any], *, mtype: int = 0, now_s: float = 0.0
           ) -> list[Any]:
    """Run a whole upload; return every reply (requests and the final ACK)."""
    replies = proto.handle(wire(M.MAVLink_mission_count_message(1, 1, len(items), mtype)),
                           now_s).messages
    out = list(replies)
    for it in items:
        req = [r for r in replies if r.get_type() == "MISSION_REQUEST"]
        if not req:
            break
        assert req[-1].seq == it.seq and req[-1].mission_type == mtype
        replies = proto.handle(wire(it), now_s).messages
        out.extend(replies)
    return out


PROFILE = [item_msg(0, 0.0), item_msg(1, -5.0, hold_s=10.0), item_msg(2, -12.0, hold_s=5.0),
           item_msg(3, -2.0)]


def test_depth_from_frame() -> None:
    assert item_depth_m(M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, -5.0) == 5.0
    assert item_depth_m(M.MAV_FRAME_GLOBAL, -7.5) == 7.5
    assert item_depth_m(M.MAV_FRAME_GLOBAL_INT, 0.0) == 0.0
    assert item_depth_m(M.MAV_FRAME_LOCAL_NED, 4.0) == 4.0
    assert item_depth_m(M.MAV_FRAME_LOCAL_ENU, -4.0) == 4.0
    assert item_depth_m(M.MAV_FRAME_GLOBAL_TERRAIN_ALT, 3.0) is None
    assert item_depth_m(M.MAV_FRAME_MISSION, 3.0) is None


def test_upload_then_download_round_trips_every_field() -> None:
    proto = MissionProtocol()
    out = upload(proto, PROFILE)
    acks = of_type(out, "MISSION_ACK")
    assert [(a.type, a.target_system, a.target_component) for a in acks] == [(0, 255, 190)]
    assert [r.seq for r in of_type(out, "MISSION_REQUEST")] == [0, 1, 2, 3]
    stored = proto.items()
    assert [it.depth_m for it in stored] == [0.0, 5.0, 12.0, 2.0]
    assert [it.hold_s for it in stored] == [0.0, 10.0, 5.0, 0.0]
    (count,) = proto.handle(wire(M.MAVLink_mission_request_list_message(1, 1, 0)), 0).messages
    assert (count.get_type(), count.count) == ("MISSION_COUNT", 4)
    for seq, sent in enumerate(PROFILE):
        (got,) = proto.handle(wire(M.MAVLink_mission_request_int_message(1, 1, seq, 0)),
                              0).messages
        assert got.get_type() == "MISSION_ITEM_INT"
        for f in ("seq", "frame", "command", "param1", "x", "y", "z", "mission_type"):
            assert getattr(got, f) == getattr(sent, f), f
        assert got.current == int(seq == 0)
        (legacy,) = proto.handle(wire(M.MAVLink_mission_request_message(1, 1, seq, 0)),
                                 0).messages
        assert legacy.get_type() == "MISSION_ITEM"
        assert math.isclose(legacy.x, 36.7, abs_tol=1e-6) and legacy.z == sent.z
    # Past the end: MISSION_COUNT, then MISSION_ACK ERROR (ArduPilot's
    # MissionItemProtocol_Waypoints.cpp get_item).
    count, bad = proto.handle(wire(M.MAVLink_mission_request_int_message(1, 1, 9, 0)),
                              0).messages
    assert (count.get_type(), count.count) == ("MISSION_COUNT", len(PROFILE))
    assert (bad.get_type(), bad.type) == ("MISSION_ACK", M.MAV_MISSION_ERROR)


def test_a_bad_item_refuses_the_upload_and_keeps_the_old_mission() -> None:
    proto = MissionProtocol(validate=lambda it: check_item(it, max_depth_m=50.0))
    upload(proto, PROFILE)
    for bad, code in ((item_msg(1, -80.0), M.MAV_MISSION_INVALID_PARAM7),   # too deep
                      (item_msg(1, 3.0), M.MAV_MISSION_INVALID_PARAM7),     # above the surface
                      (item_msg(1, math.nan), M.MAV_MISSION_INVALID_PARAM7),
                      (item_msg(1, -3.0, hold_s=-1.0), M.MAV_MISSION_INVALID_PARAM1),
                      (item_msg(1, 3.0, frame=M.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT),
                       M.MAV_MISSION_UNSUPPORTED_FRAME)):
        proto.handle(wire(M.MAVLink_mission_count_message(1, 1, 2, 0)), 0)
        proto.handle(wire(item_msg(0, 0.0)), 0)
        reply = proto.handle(wire(bad), 0)
        (ack,) = reply.messages
        assert ack.type == code
        assert reply.statustexts and not reply.mission_changed
        assert len(proto.items()) == 4 and not proto.uploading


def test_hold_nan_counts_as_zero() -> None:
    it = MissionItem.from_msg(wire(item_msg(1, -3.0, hold_s=math.nan)))
    assert it.hold_s == 0.0 and check_item(it, max_depth_m=10.0)[0] == 0


def test_count_zero_and_clear_all_empty_the_mission() -> None:
    proto = MissionProtocol()
    upload(proto, PROFILE)
    rep = proto.handle(wire(M.MAVLink_mission_count_message(1, 1, 0, 0)), 0)
    assert rep.mission_changed and proto.items() == ()
    assert of_type(rep.messages, "MISSION_ACK")[0].type == 0
    upload(proto, PROFILE)
    rep = proto.handle(wire(M.MAVLink_mission_clear_all_message(1, 1, 0)), 0)
    assert rep.mission_changed and proto.items() == () and rep.messages[0].type == 0


def test_fence_and_rally_are_stored_separately_and_cleared_by_type_all() -> None:
    proto = MissionProtocol()
    for mtype in (M.MAV_MISSION_TYPE_FENCE, M.MAV_MISSION_TYPE_RALLY):
        (count,) = proto.handle(wire(M.MAVLink_mission_request_list_message(1, 1, mtype)),
                                0).messages
        assert (count.count, count.mission_type) == (0, mtype)  # MAVProxy `fence list`
    fence = [item_msg(i, 0.0, cmd=M.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION,
                      mtype=M.MAV_MISSION_TYPE_FENCE) for i in range(2)]
    out = upload(proto, fence, mtype=M.MAV_MISSION_TYPE_FENCE)
    assert of_type(out, "MISSION_ACK")[0].mission_type == M.MAV_MISSION_TYPE_FENCE
    assert len(proto.items(M.MAV_MISSION_TYPE_FENCE)) == 2 and proto.items() == ()
    upload(proto, PROFILE)
    rep = proto.handle(wire(M.MAVLink_mission_clear_all_message(1, 1, M.MAV_MISSION_TYPE_ALL)), 0)
    assert rep.mission_changed
    assert proto.items() == () and proto.items(M.MAV_MISSION_TYPE_FENCE) == ()
    rep = proto.handle(wire(M.MAVLink_mission_request_list_message(1, 1, 7)), 0)
    assert rep.messages[0].type == M.MAV_MISSION_UNSUPPORTED


def _ack_and_request(msgs: list[Any]) -> list[tuple[str, int]]:
    return [(r.get_type(), r.type if r.get_type() == "MISSION_ACK" else r.seq) for r in msgs]


def test_duplicates_other_partners_and_out_of_order_items() -> None:
    # MissionItemProtocol::handle_mission_item (libraries/GCS_MAVLink/MissionItemProtocol.cpp):
    # an item whose seq is not the one requested gets MISSION_ACK INVALID_SEQUENCE and the
    # upload stays open; here the expected item is requested again at once.
    proto = MissionProtocol()
    proto.handle(wire(M.MAVLink_mission_count_message(1, 1, 3, 0)), 0)
    proto.handle(wire(PROFILE[0]), 0)
    again = proto.handle(wire(PROFILE[0]), 0).messages  # duplicate: ask for 1 again
    bad_seq = ("MISSION_ACK", M.MAV_MISSION_INVALID_SEQUENCE)
    assert _ack_and_request(again) == [bad_seq, ("MISSION_REQUEST", 1)]
    ahead = proto.handle(wire(PROFILE[2]), 0).messages  # skipped ahead: 1 is asked for
    assert _ack_and_request(ahead) == [bad_seq, ("MISSION_REQUEST", 1)]
    assert proto.uploading
    denied = proto.handle(wire(PROFILE[1], OTHER), 0).messages  # not our partner: DENIED
    assert _ack_and_request(denied) == [("MISSION_ACK", M.MAV_MISSION_DENIED)]
    proto.handle(wire(PROFILE[1]), 0)
    done = proto.handle(wire(PROFILE[2]), 0).messages
    assert [r.get_type() for r in done] == ["MISSION_ACK"] and len(proto.items()) == 3


def test_the_last_item_re_sent_after_the_upload_gets_its_ack_again() -> None:
    """Its final ACK lost (a lossy link), the client re-sends the last item: the ACK is
    repeated (ArduPilot ignores it, MissionItemProtocol.cpp: no link after
    transfer_is_complete, and the client retries until it gives up); another item, another
    partner or a new upload get nothing of the kind."""
    proto = MissionProtocol()
    done = upload(proto, PROFILE[:3])
    assert _ack_and_request(done[-1:]) == [("MISSION_ACK", M.MAV_MISSION_ACCEPTED)]
    again = proto.handle(wire(PROFILE[2]), 1.0).messages
    assert _ack_and_request(again) == [("MISSION_ACK", M.MAV_MISSION_ACCEPTED)]
    assert len(proto.items()) == 3 and not proto.uploading
    assert proto.handle(wire(PROFILE[1]), 1.0).messages == []  # not the last one
    assert proto.handle(wire(PROFILE[2], OTHER), 1.0).messages == []  # not the partner
    upload(proto, PROFILE[:1])  # a new upload replaces what "the last" means
    assert proto.handle(wire(PROFILE[2]), 2.0).messages == []


def test_a_new_count_restarts_and_an_idle_upload_times_out() -> None:
    proto = MissionProtocol(upload_timeout_s=5.0)
    proto.handle(wire(M.MAVLink_mission_count_message(1, 1, 4, 0)), 0.0)
    proto.handle(wire(PROFILE[0]), 1.0)
    restart = proto.handle(wire(M.MAVLink_mission_count_message(1, 1, 2, 0)), 2.0).messages
    assert restart[0].seq == 0
    assert proto.tick(2.9).messages == []
    # MissionItemProtocol::update(): no item 1 s after the request, it is sent again
    (resent,) = proto.tick(3.1).messages
    assert (resent.get_type(), resent.seq) == ("MISSION_REQUEST", 0)
    assert proto.tick(3.5).messages == []
    assert [m.seq for m in proto.tick(4.2).messages] == [0]
    rep = proto.tick(7.1)
    assert rep.messages[0].type == M.MAV_MISSION_OPERATION_CANCELLED and rep.statustexts
    assert not proto.uploading


def test_too_many_items_is_no_space() -> None:
    proto = MissionProtocol(max_items=10)
    rep = proto.handle(wire(M.MAVLink_mission_count_message(1, 1, 11, 0)), 0)
    assert rep.messages[0].type == M.MAV_MISSION_NO_SPACE


def test_set_current_is_validated() -> None:
    proto = MissionProtocol()
    upload(proto, PROFILE)
    assert proto.handle(wire(M.MAVLink_mission_set_current_message(1, 1, 2)), 0).set_current == 2
    rep = proto.handle(wire(M.MAVLink_mission_set_current_message(1, 1, 9)), 0)
    assert rep.set_current is None and rep.statustexts


def test_legacy_mission_item_converts_degrees() -> None:
    msg = M.MAVLink_mission_item_message(1, 1, 1, M.MAV_FRAME_GLOBAL_RELATIVE_ALT, WP, 0, 1,
                                         0, 0, 0, 0, 36.7, -121.9, -3.0, 0)
    it = MissionItem.from_msg(wire(msg))
    # float32 degrees carry ~1e-6 deg: the reason MISSION_ITEM_INT exists.
    assert abs(it.x - 367_000_000) < 50 and abs(it.y + 1_219_000_000) < 50
    assert it.depth_m == 3.0


def runner_items(*specs: tuple[int, float, float]) -> tuple[MissionItem, ...]:
    home = MissionItem(seq=0, frame=REL, command=WP)
    rest = [MissionItem(seq=i + 1, frame=REL, command=cmd, z=z, param1=p1, param2=p1)
            for i, (cmd, z, p1) in enumerate(specs)]
    return (home, *rest)


def fly(runner: MissionRunner, depth_of: Any, t_end: float, dt: float = 0.5) -> list[Any]:
    """Step the runner with depth = depth_of(target); return (t, update) of every step."""
    out = []
    depth = 0.0
    for i in range(round(t_end / dt)):
        t = i * dt
        upd = runner.step(t, depth)
        out.append((t, upd))
        if upd.depth_target_m is not None:
            depth = depth_of(depth, upd.depth_target_m)
    return out


def approach(depth: float, target: float) -> float:
    """A vehicle that moves 1 m per step toward the target."""
    return depth + max(-1.0, min(1.0, target - depth))


def test_runner_flies_the_profile_with_holds_and_completes() -> None:
    items = runner_items((WP, -3.0, 4.0), (WP, -6.0, 0.0), (M.MAV_CMD_NAV_RETURN_TO_LAUNCH, 0, 0))
    runner = MissionRunner(items, tolerance_m=0.25, surface_depth_m=0.1)
    steps = fly(runner, approach, 30.0)
    reached = [(t, s) for t, u in steps for s in u.reached]
    assert [s for _, s in reached] == [1, 2, 3]
    t1, t2 = reached[0][0], reached[1][0]
    # Item 1 is reached at 3 m (3 steps of 1 m), held 4 s, then item 2 (3 more steps).
    assert t1 == 1.5 and t2 >= t1 + 4.0 + 1.5
    targets = [u.depth_target_m for _, u in steps]
    assert targets[0] == 3.0 and 6.0 in targets and targets[-1] == 0.1
    assert steps[-1][1].complete and runner.complete
    assert sum(1 for _, u in steps for text in u.statustexts if "complete" in text[1]) == 1


def test_runner_change_speed_skip_unsupported_and_loiter_forever() -> None:
    items = runner_items((M.MAV_CMD_DO_CHANGE_SPEED, 0.0, 1.2), (M.MAV_CMD_DO_SET_SERVO, 0, 0),
                         (M.MAV_CMD_NAV_LOITER_UNLIM, -2.0, 0.0), (WP, -9.0, 0.0))
    runner = MissionRunner(items, tolerance_m=0.25)
    first = runner.step(0.0, 0.0)
    assert first.speed_m_s == 1.2 and first.depth_target_m == 2.0
    assert any("not supported" in text for _, text in first.statustexts)
    steps = fly(runner, approach, 100.0)
    assert all(u.depth_target_m == 2.0 for _, u in steps) and not runner.complete


def test_runner_set_current_restarts_the_approach() -> None:
    items = runner_items((WP, -3.0, 0.0), (WP, -8.0, 0.0))
    runner = MissionRunner(items, tolerance_m=0.25)
    runner.set_current(2)
    assert runner.step(0.0, 0.0).depth_target_m == 8.0
    runner.set_current(0)  # home is never flown
    assert runner.seq == 1


@pytest.mark.parametrize("hold", [0.0, 2.0])
def test_nav_delay_holds_the_previous_target(hold: float) -> None:
    items = runner_items((WP, -3.0, 0.0), (M.MAV_CMD_NAV_DELAY, 0.0, hold), (WP, -5.0, 0.0))
    runner = MissionRunner(items, tolerance_m=0.25)
    steps = fly(runner, approach, 20.0)
    seen = [u.depth_target_m for _, u in steps]
    assert seen[0] == 3.0 and seen[-1] == 5.0 and runner.complete
