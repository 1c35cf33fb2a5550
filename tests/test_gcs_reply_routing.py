"""Answers go back on the link (and to the address) that asked; broadcasts go to every link.

ArduPilot answers a request on the channel it came in on and sends its status to every
channel (read in ArduPilot/ardupilot; docs/ground-station.md, "Where answers go"):

* ``libraries/GCS_MAVLink/GCS_Common.cpp``: ``handle_command_long`` / ``handle_command_int``
  send the COMMAND_ACK with ``mavlink_msg_command_ack_send(chan, ...)``;
  ``handle_command_get_message_interval`` the MESSAGE_INTERVAL on ``chan``;
  ``handle_command_request_message`` and REQUEST_AUTOPILOT_CAPABILITIES queue the message on
  the asking link (``GCS_MAVLINK::send_message``); ``handle_timesync`` answers on ``chan``;
  ``GCS::send_textv`` queues STATUSTEXT for every channel;
* ``libraries/GCS_MAVLink/GCS_Param.cpp``: a PARAM_REQUEST_READ is answered on
  ``req.chan``, the PARAM_REQUEST_LIST transfer runs on the asking channel
  (``queued_param_send``), an accepted PARAM_SET is echoed to all active channels
  (``AP_Param::save`` -> ``GCS::send_parameter_value``, ``libraries/AP_Param/AP_Param.cpp``),
  a refused one on the asking channel only (``GCS_MAVLINK::send_parameter_value``);
* ``libraries/GCS_MAVLink/MissionItemProtocol.cpp``: the mission protocol answers on
  ``_link.get_chan()``, its re-sent requests go to the upload's ``link``.

Two links in memory (:class:`MemoryTransport` pairs, no socket), and two clients on one
real ``udpin`` port (loopback, port 0).
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from itertools import pairwise
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2
from test_gcs_port import Client

from ipi_mav.autopilot.vehicle_state import Telemetry, VehicleState
from ipi_mav.gcs.core import GcsCore
from ipi_mav.gcs.port import GcsPort
from ipi_mav.mavlink.codec import MavCodec
from ipi_mav.mavlink.datagram import MemoryTransport
from ipi_mav.mavlink.endpoint import parse_endpoint
from ipi_mav.mavlink.transport import UdpTransport

M = mavlink2
A, B = "link A", "link B"  # opaque reply-to tokens for the core alone


def _state() -> VehicleState:
    st = VehicleState()
    st.telemetry = Telemetry(valid=True, time_s=1.0, depth_m=3.0)
    return st


def _cmd(command: int, *p: float) -> Any:
    params = list(p) + [0.0] * (7 - len(p))
    return M.MAVLink_command_long_message(1, 1, command, 0, *params)


def _from(msg: Any, sysid: int = 255) -> Any:
    """``msg`` as decoded from a ground station with system id ``sysid``."""
    codec = MavCodec(system_id=sysid, component_id=190)
    (decoded,) = MavCodec(system_id=99, component_id=1).feed(codec.encode(msg))
    return decoded


def _split(routed: list[tuple[Any, Any]]) -> tuple[set[str], set[str]]:
    """The message types sent to A only, and those sent to every link."""
    direct = {m.get_type() for m, to in routed if to == A}
    assert all(to in (A, None) for _, to in routed)
    return direct, {m.get_type() for m, to in routed if to is None}


# ------------------------------------------------------------------ the core marks them
@pytest.mark.parametrize(("request_msg", "direct", "everyone"), [
    (_cmd(M.MAV_CMD_DO_SET_MODE, 1, 2), {"COMMAND_ACK"}, {"STATUSTEXT"}),
    (_cmd(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, -1), {"COMMAND_ACK"},
     set()),
    (_cmd(M.MAV_CMD_GET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE),
     {"MESSAGE_INTERVAL", "COMMAND_ACK"}, set()),
    (_cmd(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION),
     {"AUTOPILOT_VERSION", "COMMAND_ACK"}, set()),
    (_cmd(M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1), {"AUTOPILOT_VERSION", "COMMAND_ACK"},
     set()),
    (_cmd(M.MAV_CMD_GET_HOME_POSITION), {"HOME_POSITION", "COMMAND_ACK"}, set()),
    (M.MAVLink_set_mode_message(1, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 2), {"COMMAND_ACK"},
     {"STATUSTEXT"}),
    (M.MAVLink_param_request_read_message(1, 1, b"WP_DEPTH_TOL", -1), {"PARAM_VALUE"}, set()),
    (M.MAVLink_param_set_message(1, 1, b"WP_DEPTH_TOL", 1.0, M.MAV_PARAM_TYPE_REAL32), set(),
     {"PARAM_VALUE"}),
    (M.MAVLink_param_set_message(1, 1, b"WP_DEPTH_TOL", 50.0, M.MAV_PARAM_TYPE_REAL32),
     {"PARAM_VALUE", "PARAM_ERROR"}, {"STATUSTEXT"}),
    (M.MAVLink_param_request_list_message(1, 1), {"PARAM_VALUE"}, set()),
    (M.MAVLink_mission_count_message(1, 1, 2, 0), {"MISSION_REQUEST"}, set()),
    (M.MAVLink_mission_request_list_message(1, 1, 0), {"MISSION_COUNT"}, set()),
    (M.MAVLink_timesync_message(0, 123456), {"TIMESYNC"}, set()),
    (M.MAVLink_ping_message(5, 7, 0, 0), {"PING"}, set()),
])
def test_the_core_marks_each_answer_for_the_asker_or_for_every_link(
        request_msg: Any, direct: set[str], everyone: set[str]) -> None:
    core = GcsCore(_state())
    out = core.handle_routed(_from(request_msg), 1.0, A)
    assert _split(out.routed()) == (direct, everyone)
    # without a known asker everything is a broadcast, exactly the messages handle() gives
    again = GcsCore(_state()).handle_routed(_from(request_msg), 1.0, None)
    assert all(to is None for _, to in again.routed())


def test_deferred_answers_follow_their_request() -> None:
    """A parameter list's later batches go where PARAM_REQUEST_LIST came from, a mission
    upload's re-sent request and its timeout to where MISSION_COUNT came from; the telemetry
    and AUTO's progress to every link."""
    core = GcsCore(_state())
    core.handle_routed(_from(M.MAVLink_param_request_list_message(1, 1)), 1.0, A)
    core.handle_routed(_from(M.MAVLink_mission_count_message(1, 1, 2, 0), 254), 1.0, B)
    batches: list[tuple[Any, Any]] = []
    for k in range(1, 11):  # bounded: 10 ticks of 0.2 s sim time, the list is 50 / 10 a tick
        batches += core.tick_routed(1.0 + 0.2 * k).routed()
    values = [to for m, to in batches if m.get_type() == "PARAM_VALUE"]
    requests = [to for m, to in batches if m.get_type() == "MISSION_REQUEST"]
    assert len(values) == core.params.count - 10 and set(values) == {A}
    assert requests and set(requests) == {B}  # re-sent after 1 s without an item
    assert {to for m, to in batches if m.get_type() == "HEARTBEAT"} == {None}
    late = core.tick_routed(40.0).routed()  # the upload times out (30 s): ACK + STATUSTEXT
    assert [to for m, to in late if m.get_type() == "MISSION_ACK"] == [B]
    assert [to for m, to in late if m.get_type() == "STATUSTEXT"] == [None]


# ------------------------------------------------------------- two links of one port
class MemGcs:
    """A ground station on its own in-memory link (system ``sysid``, component 190)."""

    def __init__(self, sysid: int) -> None:
        self.end, self.vehicle_end = MemoryTransport.pair()
        self.codec = MavCodec(system_id=sysid, component_id=190)
        self.got: list[Any] = []

    def send(self, msg: Any) -> None:
        self.end.send(self.codec.encode(msg))

    def pump(self) -> list[Any]:
        for data, _ in self.end.recv_all():
            self.got.extend(self.codec.feed(data))
        return self.got

    def of(self, kind: str) -> list[Any]:
        return [m for m in self.pump() if m.get_type() == kind]


@pytest.fixture
def two_links() -> Iterator[tuple[GcsPort, MemGcs, MemGcs]]:
    a, b = MemGcs(255), MemGcs(254)
    port = GcsPort(GcsCore(_state()), [parse_endpoint("udpin:127.0.0.1:0"),
                                       parse_endpoint("udpin:127.0.0.1:0")],
                   transports=[a.vehicle_end, b.vehicle_end])
    yield port, a, b
    port.close()
    for g in (a, b):
        g.end.close()


class Clock:
    """Sim time and a made-up wall time moving together (no real clock in these tests)."""

    def __init__(self) -> None:
        self.t = 0.0

    def run(self, port: GcsPort, seconds: float, step_s: float = 0.05) -> None:
        for _ in range(round(seconds / step_s)):  # bounded by seconds / step_s
            self.t += step_s
            port.service(sim_time_s=self.t, wall_s=1000.0 + self.t)


def _acks(g: MemGcs, command: int) -> list[Any]:
    return [m for m in g.of("COMMAND_ACK") if m.command == command]


def _contiguous(msgs: list[Any]) -> bool:
    seqs = [m.get_seq() for m in msgs]
    return all((s1 - s0) % 256 == 1 for s0, s1 in pairwise(seqs))


def test_a_command_on_link_a_is_acked_on_a_only_its_text_on_both(
        two_links: tuple[GcsPort, MemGcs, MemGcs]) -> None:
    port, a, b = two_links
    clock = Clock()
    for g in (a, b):
        g.send(M.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))
    clock.run(port, 0.5)
    a.send(_cmd(M.MAV_CMD_DO_SET_MODE, 1, 2))  # ALT_HOLD
    clock.run(port, 0.5)
    (ack,) = _acks(a, M.MAV_CMD_DO_SET_MODE)
    assert (ack.result, ack.target_system) == (M.MAV_RESULT_ACCEPTED, 255)
    assert b.of("COMMAND_ACK") == []  # link B never sees A's ACK ...
    for g in (a, b):  # ... but both see the mode change announced
        assert [t.text for t in g.of("STATUSTEXT")] == ["Mode ALT_HOLD"]
        assert len(g.of("HEARTBEAT")) >= 1
        # each link numbers only what it sends: no gap where A's answers went out
        assert _contiguous(g.pump())
    assert port.stats["send_errors"] == 0


def test_a_message_interval_on_link_a_changes_a_only_and_is_acked_on_a(
        two_links: tuple[GcsPort, MemGcs, MemGcs]) -> None:
    port, a, b = two_links
    clock = Clock()
    for g in (a, b):
        g.send(M.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))
    clock.run(port, 0.5)
    a.send(_cmd(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, -1))
    a.send(_cmd(M.MAV_CMD_GET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE))
    clock.run(port, 0.2)
    assert [m.result for m in _acks(a, M.MAV_CMD_SET_MESSAGE_INTERVAL)] == [0]
    assert [m.interval_us for m in a.of("MESSAGE_INTERVAL")] == [-1]
    assert b.of("COMMAND_ACK") == [] and b.of("MESSAGE_INTERVAL") == []
    core = port.core
    core.use_link(0)
    assert core.rate_hz("ATTITUDE") == 0.0  # link A's own stream table
    core.use_link(1)
    assert core.rate_hz("ATTITUDE") == 10.0  # link B's untouched
    for g in (a, b):
        g.got.clear()
    clock.run(port, 2.0)
    assert a.of("ATTITUDE") == [] and len(a.of("HEARTBEAT")) >= 1
    assert len(b.of("ATTITUDE")) >= 15  # 10 Hz for 2 s of sim time, in memory: no loss
    assert _contiguous(a.pump()) and _contiguous(b.pump())


def test_param_set_is_echoed_on_both_links_a_refused_one_and_reads_on_the_asker_only(
        two_links: tuple[GcsPort, MemGcs, MemGcs]) -> None:
    port, a, b = two_links
    clock = Clock()
    for g in (a, b):
        g.send(M.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))
    clock.run(port, 0.5)
    a.send(M.MAVLink_param_set_message(1, 1, b"WP_DEPTH_TOL", 1.5, M.MAV_PARAM_TYPE_REAL32))
    clock.run(port, 0.2)
    for g in (a, b):  # accepted: to all active channels, as AP_Param::save
        (value,) = g.of("PARAM_VALUE")
        assert (value.param_id, value.param_value) == ("WP_DEPTH_TOL", 1.5)
        g.got.clear()
    a.send(M.MAVLink_param_set_message(1, 1, b"WP_DEPTH_TOL", 50.0, M.MAV_PARAM_TYPE_REAL32))
    b.send(M.MAVLink_param_request_read_message(1, 1, b"SYSID_MYGCS", -1))
    clock.run(port, 0.2)
    assert [(v.param_id, v.param_value) for v in a.of("PARAM_VALUE")] == [("WP_DEPTH_TOL", 1.5)]
    assert [v.param_id for v in b.of("PARAM_VALUE")] == ["SYSID_MYGCS"]
    for g in (a, b):  # the refusal's STATUSTEXT goes to every link (GCS_SEND_TEXT)
        assert any("WP_DEPTH_TOL" in t.text for t in g.of("STATUSTEXT"))


def test_a_parameter_list_and_a_mission_upload_stay_on_the_link_that_asked(
        two_links: tuple[GcsPort, MemGcs, MemGcs]) -> None:
    port, a, b = two_links
    clock = Clock()
    for g in (a, b):
        g.send(M.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))
    clock.run(port, 0.5)
    b.send(M.MAVLink_param_request_list_message(1, 1))
    a.send(M.MAVLink_mission_count_message(1, 1, 2, 0))
    clock.run(port, 1.5)  # the list is paced over the ticks; the request is re-sent at 1 s
    names = {v.param_id for v in b.of("PARAM_VALUE")}
    assert len(names) == port.core.params.count and a.of("PARAM_VALUE") == []
    assert len(a.of("MISSION_REQUEST")) >= 2 and b.of("MISSION_REQUEST") == []


# ------------------------------------------------------- two clients on one udpin port
def test_two_clients_on_one_udpin_port_get_their_own_answers_and_both_the_broadcasts() -> None:
    st = _state()
    port = GcsPort(GcsCore(st), [parse_endpoint("udpin:127.0.0.1:0")])
    addr = port.local_addresses[0]
    a = Client(UdpTransport(peer=addr))
    b = Client(UdpTransport(peer=addr), sysid=254)
    try:
        for c in (a, b):
            c.send(M.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))
        a.send(_cmd(M.MAV_CMD_DO_SET_MODE, 1, 2))
        a.send(M.MAVLink_timesync_message(0, 42))
        b.send(M.MAVLink_param_set_message(1, 1, b"WP_DEPTH_TOL", 2.0, M.MAV_PARAM_TYPE_REAL32))
        for _ in range(200):  # bounded: 200 x 5 ms of wall time
            port.service(sim_time_s=1.0, wall_s=time.monotonic())
            if (a.of("COMMAND_ACK") and a.of("TIMESYNC") and a.of("PARAM_VALUE")
                    and b.of("PARAM_VALUE") and b.of("STATUSTEXT")):
                break
            time.sleep(0.005)
        time.sleep(0.05)  # what is still on its way (loopback) arrives
        assert [m.command for m in a.of("COMMAND_ACK")] == [M.MAV_CMD_DO_SET_MODE]
        assert [m.ts1 for m in a.of("TIMESYNC")] == [42]
        assert b.of("COMMAND_ACK") == [] and b.of("TIMESYNC") == []
        for c in (a, b):  # the accepted PARAM_SET and the mode text reach both clients
            assert [v.param_value for v in c.of("PARAM_VALUE")] == [2.0]
            assert [t.text for t in c.of("STATUSTEXT")] == ["Mode ALT_HOLD"]
            assert c.of("HEARTBEAT")
        assert st.mode == 2
    finally:
        port.close()
        a.t.close()
        b.t.close()
