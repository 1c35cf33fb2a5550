"""Telemetry stream rates are per ground-station link, as ArduPilot keeps them (issue 15 item 7).

ArduPilot: every ``GCS_MAVLINK`` channel has its own ``streamRates`` and message intervals
(``handle_request_data_stream`` and ``set_ap_message_interval``,
``libraries/GCS_MAVLink/GCS_Common.cpp``), so a ground station on one link that turns a
message off or up does not change what another link gets. Real UDP on 127.0.0.1, port 0.
"""

from __future__ import annotations

import time
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2
from test_gcs_port import Client

from ipi_mav.autopilot.vehicle_state import Telemetry, VehicleState
from ipi_mav.gcs.core import GcsCore
from ipi_mav.gcs.port import GcsPort
from ipi_mav.mavlink.endpoint import parse_endpoint
from ipi_mav.mavlink.transport import UdpTransport

M = mavlink2


def _count(client: Client, kind: str) -> int:
    return len([m for m in client.pump() if m.get_type() == kind])


def _fly(port: GcsPort, t0: float, t1: float, clients: list[Client]) -> float:
    """Service the port at 50 ms steps of sim time from t0 to t1; return t1."""
    t = t0
    while t < t1 - 1e-9:  # bounded: (t1 - t0) / 0.05 steps
        t += 0.05
        port.service(sim_time_s=t, wall_s=time.monotonic())
        for c in clients:
            c.pump()
    time.sleep(0.05)
    for c in clients:
        c.pump()
    return t1


def _reply(port: GcsPort, client: Client, kind: str, t: float, pred: Any = None) -> Any:
    for _ in range(100):  # bounded: 100 x 5 ms
        port.service(sim_time_s=t, wall_s=time.monotonic())
        for m in client.pump():
            if m.get_type() == kind and (pred is None or pred(m)):
                return m
        time.sleep(0.005)
    raise AssertionError(f"no {kind}")


def test_a_rate_set_on_one_link_leaves_the_other_link_at_its_own() -> None:
    st = VehicleState()
    st.telemetry = Telemetry(valid=True, time_s=1.0, depth_m=3.0)
    port = GcsPort(GcsCore(st), [parse_endpoint("udpin:127.0.0.1:0"),
                                 parse_endpoint("udpin:127.0.0.1:0")])
    a = Client(UdpTransport(peer=port.local_addresses[0]))
    b = Client(UdpTransport(peer=port.local_addresses[1]), sysid=254)
    try:
        for c in (a, b):
            c.send(M.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))
        t = _fly(port, 0.0, 1.0, [a, b])
        # a turns ATTITUDE off on its link, b asks its link for ATTITUDE at 2 Hz
        a.send(M.MAVLink_command_long_message(1, 1, M.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                              M.MAVLINK_MSG_ID_ATTITUDE, -1, 0, 0, 0, 0, 0))
        b.send(M.MAVLink_command_long_message(1, 1, M.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                              M.MAVLINK_MSG_ID_ATTITUDE, 500_000, 0, 0, 0, 0,
                                              0))
        _reply(port, a, "COMMAND_ACK", t)
        _reply(port, b, "COMMAND_ACK", t)
        a.got.clear()
        b.got.clear()
        t = _fly(port, t, t + 4.0, [a, b])
        att_a = len([m for m in a.got if m.get_type() == "ATTITUDE"])
        att_b = len([m for m in b.got if m.get_type() == "ATTITUDE"])
        hb_a = len([m for m in a.got if m.get_type() == "HEARTBEAT"])
        assert att_a == 0 and hb_a >= 3  # a's link: ATTITUDE off, the rest flows
        assert 6 <= att_b <= 10  # b's link: 2 Hz for 4 s of sim time (UDP on loopback)
        # Each link reports its own interval (GET_MESSAGE_INTERVAL).
        # (replies go to every link, as all replies here do; so one client at a time)
        for client, expected in ((a, -1), (b, 500_000)):
            _fly(port, t, t, [a, b])
            a.got.clear()
            b.got.clear()
            client.send(M.MAVLink_command_long_message(
                1, 1, M.MAV_CMD_GET_MESSAGE_INTERVAL, 0, M.MAVLINK_MSG_ID_ATTITUDE,
                0, 0, 0, 0, 0, 0))
            iv = _reply(port, client, "MESSAGE_INTERVAL", t,
                        lambda m: m.message_id == M.MAVLINK_MSG_ID_ATTITUDE)
            assert iv.interval_us == expected
        # REQUEST_DATA_STREAM (MAVProxy's at connect) on b's link only
        b.send(M.MAVLink_request_data_stream_message(1, 1, M.MAV_DATA_STREAM_ALL, 1, 0))
        _fly(port, t, t + 0.2, [a, b])
        assert port.core.rate_hz("ATTITUDE") == 0.0  # the core's selected link: the last (b)
        port.core.use_link(0)
        assert port.core.rate_hz("ATTITUDE") == 0.0  # a's own setting (off), not b's
        assert port.core.rate_hz("GLOBAL_POSITION_INT") == 5.0  # a's link: still the default
        port.core.use_link(2)  # a link not seen yet starts at the defaults
        assert port.core.rate_hz("ATTITUDE") == 10.0
    finally:
        a.t.close()
        b.t.close()
        port.close()
