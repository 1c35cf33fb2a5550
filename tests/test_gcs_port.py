"""GcsPort over real loopback UDP (no simulator): udpin and udpout, several clients at once."""

from __future__ import annotations

import time
from collections.abc import Iterator
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from ipi_mav.autopilot.core import AutopilotCore
from ipi_mav.autopilot.vehicle_state import Telemetry, VehicleState
from ipi_mav.errors import ConfigError
from ipi_mav.gcs.core import GcsCore
from ipi_mav.gcs.intake import IntakeBudget
from ipi_mav.gcs.port import GcsPort, build_gcs_ports, params_from_depth_loop
from ipi_mav.mavlink.codec import MavCodec
from ipi_mav.mavlink.endpoint import parse_endpoint
from ipi_mav.mavlink.transport import UdpTransport, free_udp_port

M = mavlink2


class Client:
    """A bare UDP ground station (its own codec), sys 255 comp 190."""

    def __init__(self, transport: UdpTransport, sysid: int = 255) -> None:
        self.t = transport
        self.codec = MavCodec(system_id=sysid, component_id=190)
        self.got: list[Any] = []

    def send(self, msg: Any) -> None:
        self.t.send(self.codec.encode(msg))

    def pump(self) -> list[Any]:
        for data, _ in self.t.recv_all():
            self.got.extend(self.codec.feed(data))
        return self.got

    def of(self, kind: str) -> list[Any]:
        return [m for m in self.pump() if m.get_type() == kind]


def serve_until(port: GcsPort, client: Client, kind: str, *, sim_time_s: float = 1.0,
                n: int = 1, max_iter: int = 200) -> list[Any]:
    """Service the port (sim time fixed) until ``client`` has ``n`` messages of ``kind``."""
    for _ in range(max_iter):  # bounded: 200 x 5 ms = 1 s
        port.service(sim_time_s=sim_time_s, wall_s=time.monotonic())
        found = client.of(kind)
        if len(found) >= n:
            return found
        time.sleep(0.005)
    raise AssertionError(f"no {kind} within {max_iter} iterations")


@pytest.fixture
def state() -> VehicleState:
    st = VehicleState()
    st.telemetry = Telemetry(valid=True, time_s=1.0, depth_m=3.0)
    return st


@pytest.fixture
def udpin_port(state: VehicleState) -> Iterator[GcsPort]:
    port = GcsPort(GcsCore(state), [parse_endpoint("udpin:127.0.0.1:0")])
    yield port
    port.close()


def test_udpin_answers_whoever_speaks_and_serves_two_clients(udpin_port: GcsPort,
                                                             state: VehicleState) -> None:
    addr = udpin_port.local_addresses[0]
    a = Client(UdpTransport(peer=addr))
    b = Client(UdpTransport(peer=addr), sysid=254)
    try:
        # Nobody has spoken: nothing can be sent yet (and nothing fails).
        udpin_port.service(sim_time_s=0.0, wall_s=time.monotonic())
        assert udpin_port.stats["send_errors"] == 0
        a.send(M.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))
        b.send(M.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))
        a.send(M.MAVLink_command_long_message(1, 1, 176, 0, 1, 2, 0, 0, 0, 0, 0))
        (ack, *_) = serve_until(udpin_port, a, "COMMAND_ACK")
        assert (ack.command, ack.result, ack.target_system) == (176, 0, 255)
        assert state.mode == 2
        # Both clients get the telemetry; the ACK went to a's address only (an answer goes
        # where its request came from: tests/test_gcs_reply_routing.py)
        serve_until(udpin_port, b, "HEARTBEAT", sim_time_s=2.0)
        hb = serve_until(udpin_port, a, "HEARTBEAT", sim_time_s=2.0)[-1]
        assert hb.custom_mode == 2 and hb.get_srcSystem() == 1 and hb.get_srcComponent() == 1
        assert b.of("COMMAND_ACK") == []
        assert set(state.gcs_heartbeat_s) == {254, 255}
    finally:
        a.t.close()
        b.t.close()


def test_udpout_pushes_to_a_listening_client(state: VehicleState) -> None:
    listen = UdpTransport(port=0)  # the client binds, as BlueROV2 scripts do (udpin)
    client = Client(listen)
    port = GcsPort(GcsCore(state), [parse_endpoint(f"udpout:127.0.0.1:{listen.port}")])
    try:
        (hb,) = serve_until(port, client, "HEARTBEAT", sim_time_s=0.0)
        assert hb.type == M.MAV_TYPE_SUBMARINE
        # The client replies to where the heartbeat came from; the port hears it.
        client.send(M.MAVLink_param_request_read_message(1, 1, b"IPI_ZETA", -1))
        (value,) = serve_until(port, client, "PARAM_VALUE", sim_time_s=0.5)
        assert value.param_id == "IPI_ZETA" and value.param_count == port.core.params.count
    finally:
        port.close()
        listen.close()


def test_garbage_and_a_failing_core_do_not_stop_the_port(udpin_port: GcsPort) -> None:
    addr = udpin_port.local_addresses[0]
    c = Client(UdpTransport(peer=addr))
    try:
        c.t.send(b"\xfd\x09garbage" * 10)
        c.t.send(b"")
        c.send(M.MAVLink_command_long_message(1, 1, 31000, 0, 0, 0, 0, 0, 0, 0, 0))
        (ack,) = serve_until(udpin_port, c, "COMMAND_ACK")
        assert ack.result == M.MAV_RESULT_UNSUPPORTED
        assert udpin_port.stats["datagrams_in"] == 3 and udpin_port.stats["errors"] == 0
    finally:
        c.t.close()


def test_build_gcs_ports_seeds_the_tuning_from_the_core(tmp_path: Any) -> None:
    core = AutopilotCore()
    rev = core.state.params_revision
    (port,) = build_gcs_ports([f"udpin:127.0.0.1:{free_udp_port()}"], core=core,
                              params_path=tmp_path / "p.parm")
    try:
        assert isinstance(port, GcsPort)
        values = port.core.params.values
        want = params_from_depth_loop(core.depth_config)
        assert values["IPI_KP"] == pytest.approx(want["IPI_KP"])
        assert values["IPI_DEAD_T"] == pytest.approx(core.depth_config.dead_time_s)
        assert values["IPI_LIM_DEG"] == pytest.approx(20.0)
        assert core.state.params is values and core.state.params_revision == rev + 1
    finally:
        port.close()
    assert build_gcs_ports([], core=core) == []
    with pytest.raises(ConfigError):
        build_gcs_ports(["tcp:1.2.3.4:5"], core=core)


def test_signed_ground_station_link(state: VehicleState) -> None:
    """With a signing hook, a correctly signed client is served and an unsigned one refused."""
    from ipi_mav.mavlink.signing import MavSigning, SigningConfig

    now = time.time()
    key = SigningConfig.from_passphrase("correct horse battery staple")
    port = GcsPort(GcsCore(state), [parse_endpoint("udpin:127.0.0.1:0")],
                   signing=MavSigning(key, now_unix_s=now))
    addr = port.local_addresses[0]
    good = Client(UdpTransport(peer=addr))
    good.codec = MavCodec(system_id=255, component_id=190, signing=MavSigning(
        SigningConfig.from_passphrase("correct horse battery staple", link_id=1),
        now_unix_s=now))
    bad = Client(UdpTransport(peer=addr), sysid=254)
    try:
        bad.send(M.MAVLink_command_long_message(1, 1, 176, 0, 1, 2, 0, 0, 0, 0, 0))
        good.send(M.MAVLink_command_long_message(1, 1, 176, 0, 1, 16, 0, 0, 0, 0, 0))
        (ack, *_) = serve_until(port, good, "COMMAND_ACK")
        assert (ack.command, ack.result) == (176, 0)
        assert state.mode == 16  # only the signed request was obeyed
        assert port.stats["messages_in"] == 1
    finally:
        port.close()
        good.t.close()
        bad.t.close()


def test_a_flood_is_taken_in_bounded_bites_fairly_and_the_heartbeat_behind_it_counts(
        state: VehicleState) -> None:
    """One service call handles at most max_datagrams per endpoint, shared round-robin by
    sender; the rest is read, dropped and counted, except the heartbeat of the ground
    station the GCS failsafe watches (SYSID_MYGCS 255), wherever it is in the queue."""
    # the counts decide here, not the time budget (which a loaded machine cuts short)
    port = GcsPort(GcsCore(state), [parse_endpoint("udpin:127.0.0.1:0")], max_datagrams=10,
                   budget=IntakeBudget(backlog=0, handle_s=1.0, drain_s=1.0))
    addr = port.local_addresses[0]
    flood = Client(UdpTransport(peer=addr), sysid=200)
    gcs = Client(UdpTransport(peer=addr))
    try:
        for _ in range(30):
            flood.send(M.MAVLink_param_request_read_message(1, 1, b"IPI_ZETA", -1))
        for _ in range(5):
            gcs.send(M.MAVLink_param_request_read_message(1, 1, b"IPI_KP", -1))
        gcs.send(M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, 8, 0, 0, 0, 3))
        for _ in range(30):
            flood.send(M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, 8, 0, 0, 0, 3))
        time.sleep(0.05)  # (loopback delivers at once; a margin for a loaded machine)
        port.service(sim_time_s=1.0, wall_s=time.monotonic())
        intake = port.report()["intake"]
        assert intake["drained"] == 66
        # 10 handled: 5 of each sender (round-robin), whatever the flood's head start
        kp = [m for m in gcs.of("PARAM_VALUE") if m.param_id == "IPI_KP"]
        assert len(kp) == 5
        # the GCS's heartbeat, over budget, was still decoded and noted
        assert 255 in state.gcs_heartbeat_s
        assert intake["late_heartbeats"] == 1  # (the stranger 200 is not watched)
        assert intake["dropped"] == 66 - 10 - 1
        port.service(sim_time_s=1.0, wall_s=time.monotonic())  # nothing left: nothing more
        assert port.report()["intake"]["drained"] == 66
    finally:
        port.close()
        flood.t.close()
        gcs.t.close()
    with pytest.raises(ConfigError, match="max_datagrams"):
        GcsPort(GcsCore(state), [parse_endpoint("udpin:127.0.0.1:0")], max_datagrams=0)


def test_a_burst_is_handled_over_the_next_calls_not_dropped(state: VehicleState) -> None:
    """A client's burst (QGroundControl connecting) beyond one call's budget waits in the
    backlog (256) and is handled by the next calls: late, never lost."""
    # the counts decide here, not the time budget (which a loaded machine cuts short)
    port = GcsPort(GcsCore(state), [parse_endpoint("udpin:127.0.0.1:0")], max_datagrams=10,
                   budget=IntakeBudget(handle_s=1.0, drain_s=1.0))
    c = Client(UdpTransport(peer=port.local_addresses[0]))
    try:
        for _ in range(35):
            c.send(M.MAVLink_param_request_read_message(1, 1, b"IPI_ZETA", -1))
        time.sleep(0.05)
        port.service(sim_time_s=0.0, wall_s=time.monotonic())
        assert port.stats["datagrams_in"] == 10
        for _ in range(5):
            port.service(sim_time_s=0.0, wall_s=time.monotonic())
        assert port.stats["datagrams_in"] == 35
        assert port.report()["intake"]["dropped"] == 0
        assert len(serve_until(port, c, "PARAM_VALUE", n=35)) == 35
    finally:
        port.close()
        c.t.close()


def test_headless_gcs_applies_failsafe_mode_requests_without_a_ground_station(
        caplog: pytest.LogCaptureFixture) -> None:
    """With no --gcs, a failsafe's mode change is still announced (and its mission side done)."""
    import logging

    from ipi_mav.autopilot.modes import Mode
    from ipi_mav.gcs.port import HeadlessGcs, headless_gcs
    from ipi_mav.mavlink.codec import MavCodec
    from ipi_mav.mavlink.pressure import depth_to_pressure_hpa

    core = AutopilotCore()
    port = headless_gcs(core=core)
    assert isinstance(port, HeadlessGcs)
    state = core.state
    sim = MavCodec(system_id=1, component_id=25)
    for i in range(3):  # a few sensor messages at 20 m: the depth sensor is ready
        sensor = sim.mav.hil_sensor_encode(i * 10_000, 0, 0, -9.81, 0, 0, 0, 0, 0, 0,
                                           depth_to_pressure_hpa(20.0), 0, 0, 10.0,
                                           512 | 4096 | 0x3F, 0)
        core.handle(sensor)
    mode_before = state.mode
    port.service(sim_time_s=1.0, wall_s=0.0)  # nothing pending: nothing changes
    assert state.mode == mode_before
    state.commander.request_mode(Mode.SURFACE, "depth limit", depth_m=20.0, depth_sensor_ok=True)
    with caplog.at_level(logging.WARNING, logger="ipi_mav.gcs.port"):
        port.service(sim_time_s=2.0, wall_s=0.0)
    assert state.mode == Mode.SURFACE
    assert not port.core.has_pending()
    assert any("SURFACE" in r.getMessage().upper() for r in caplog.records)
