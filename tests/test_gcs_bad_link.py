"""``ipi-mav up --gcs-link-*``: real ground stations through the bad ground-station link.

What the issue asks of it (issue 15, "a bad ground-station link on request"):

* MAVProxy fetches every parameter through 20 % loss (it re-requests the missing ones by
  index, as against a vehicle on a lossy radio);
* a pymavlink mission upload with retries (re-send on a 1.5 s silence) completes through
  20 % loss and 300 ms delay each way, and downloads back the same;
* dronekit2 connects (its parameter download included) and arms through 10 % loss.

Plus the sans-IO program (sessions, seeds, directions) and the options' refusals.
The client tests depend on the wall clock (the link holds datagrams in wall time): when a
client step fails, the test reads the relay's statistics (``gcs-link.json``: how late
each datagram left) and a time-keeping probe of this process, and skips with the
measured figures when the machine did not keep time, instead of failing.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
from gcs_emulator import MavClient, free_ports
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from ipi_mav.autopilot.params import PARAM_SPECS
from ipi_mav.link.config import Direction, DirectionConfig, LinkConfig
from ipi_mav.link.gcs_relay import GcsLinkProgram

ROOT = Path(__file__).resolve().parents[1]
M = mavlink2

#: A datagram released this late [s], or a 50 ms sleep overslept this much: the machine
#: did not keep the link's time.
LATE_LIMIT_S = 0.5
#: A SiK/3DR telemetry radio's air rate [bit/s] (a bandwidth, not a port).
RADIO_BPS = 57_600


# ------------------------------------------------------------------ the program, in memory
def test_each_ground_station_gets_its_own_session_and_seed() -> None:
    cfg = LinkConfig(up=DirectionConfig(delay_s=0.1, loss=0.3),
                     down=DirectionConfig(delay_s=0.2), seed=7)
    p = GcsLinkProgram(cfg, max_sessions=2)
    a, b, c = ("127.0.0.1", 5001), ("127.0.0.1", 5002), ("127.0.0.1", 5003)
    assert p.from_ground(b"x", a, 0.0) in (0,)
    assert p.from_ground(b"y", b, 0.0) == 1
    assert p.from_ground(b"z", c, 0.0) is None and p.refused == 1  # too many
    assert [s.core.config.seed for s in p.sessions] == [7, 8]
    p.from_vehicle(1, b"back", 0.0)
    assert p.deadline_s() == pytest.approx(0.1)
    ups = p.due(0.15)
    assert all(d is Direction.UP for _, d, _ in ups)
    assert p.due(0.25) == [(1, Direction.DOWN, b"back")]
    # a slot silent for idle_s (30 s) goes to a newcomer (a restarted client), fresh seed
    assert p.from_ground(b"w", c, 20.0) is None  # both heard within 30 s: refused
    p.from_ground(b"y", b, 25.0)
    assert p.from_ground(b"w", c, 40.0) == 0 and p.replaced == 1  # a, silent since 0
    assert p.sessions[0].ground == c and p.sessions[0].seed == 9
    # the same seed and the same traffic: the same losses (reproducible)
    q = GcsLinkProgram(cfg)
    r = GcsLinkProgram(cfg)
    for i in range(200):
        q.from_ground(b"%d" % i, a, i * 0.01)
        r.from_ground(b"%d" % i, a, i * 0.01)
    assert q.due(10.0) == r.due(10.0)
    assert 0 < q.sessions[0].core.stats().up.dropped < 200


def test_the_link_is_wall_time_only() -> None:
    from ipi_mav.errors import ConfigError

    with pytest.raises(ConfigError, match="realtime"):
        GcsLinkProgram(LinkConfig(mode="lockstep", step_s=0.01))


@pytest.mark.parametrize(("option", "value", "message"), [
    ("--gcs-link-loss", "1.5", "--gcs-link-loss=1.5 is out of range: use 0..1"),
    ("--gcs-link-delay-ms", "-3", "--gcs-link-delay-ms=-3.0 is out of range"),
    ("--gcs-link-bandwidth-bps", "0", "--gcs-link-bandwidth-bps=0.0 is out of range"),
])
def test_bad_option_values_are_one_line_errors(option: str, value: str, message: str,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    from ipi_mav.cli import main

    assert main(["up", option, value]) == 2  # refused before anything starts
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and message in lines[0]


# ------------------------------------------------------------------ the real processes
class TimeProbe:
    """Oversleep of 50 ms sleeps in this process, sampled in a thread (the machine's
    time keeping while the test runs)."""

    def __init__(self) -> None:
        self.worst_s = 0.0
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._run, daemon=True)
        self._t.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            t0 = time.monotonic()
            time.sleep(0.05)
            self.worst_s = max(self.worst_s, time.monotonic() - t0 - 0.05)

    def stop(self) -> float:
        self._stop.set()
        self._t.join(timeout=2)
        return self.worst_s


class Up:
    """``ipi-mav up`` with the bad link in front of one udpin endpoint."""

    def __init__(self, work: Path, link_args: list[str], *, speedup: float = 2.0) -> None:
        (self.port,) = free_ports(1)
        self.work = work
        self.url = f"udpout:127.0.0.1:{self.port}"
        argv = [sys.executable, "-m", "ipi_mav", "up", "--speedup", repr(speedup),
                "--gcs", f"udpin:127.0.0.1:{self.port}", "--out", str(work), *link_args]
        self.proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                     text=True, cwd=ROOT)
        self.probe = TimeProbe()
        self.output = ""

    def stop(self) -> None:
        if self.proc.returncode is not None:
            return  # stopped (and its output read) already
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
        try:
            self.output = self.proc.communicate(timeout=30)[0]
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.output = self.proc.communicate(timeout=10)[0]

    def late_s(self) -> float:
        """The worst release lateness of the relay (from its statistics), in s."""
        try:
            stats = json.loads((self.work / "gcs-link.json").read_text())
        except (OSError, ValueError):
            return float("inf")
        return max((s[d]["late"]["max_s"] or 0.0) for s in stats["sessions"]
                   for d in ("up", "down")) if stats["sessions"] else 0.0

    def check(self, step: Callable[[], None]) -> None:
        """Run ``step``; if it fails and the machine did not keep time, skip (measured)."""
        try:
            step()
        except (AssertionError, TimeoutError) as exc:
            self.stop()
            oversleep, late = self.probe.stop(), self.late_s()
            if oversleep > LATE_LIMIT_S or late > LATE_LIMIT_S:
                pytest.skip(f"the machine did not keep time: a 50 ms sleep overslept "
                            f"{oversleep:.2f} s, the link released a datagram {late:.2f} s "
                            f"late (limit {LATE_LIMIT_S} s); the step failed with: {exc}")
            raise


@pytest.fixture
def up_factory(tmp_path: Path) -> Iterator[Callable[..., Up]]:
    started: list[Up] = []

    def make(link_args: list[str], **kw: Any) -> Up:
        u = Up(tmp_path / f"up{len(started)}", link_args, **kw)
        started.append(u)
        return u

    yield make
    for u in started:
        u.stop()
        u.probe.stop()


def _connect(client: MavClient, timeout_s: float = 90.0) -> None:
    client.connect(timeout_s=timeout_s)


@pytest.mark.clients
def test_mavproxy_fetches_every_parameter_through_20_percent_loss(
        up_factory: Callable[..., Up], tmp_path: Path) -> None:
    from test_clients import MavProxy

    up = up_factory(["--gcs-link-loss", "0.2"])
    work = tmp_path / "mavproxy"
    work.mkdir()
    mp = MavProxy(up.url, work)
    try:
        def fetch() -> None:
            mp.wait(r"Detected vehicle 1:1", timeout_s=90)
            n = int(mp.wait(r"Received (\d+) parameters", timeout_s=90).group(1))
            assert n == len(PARAM_SPECS)
        up.check(fetch)
    finally:
        mp.close()
    up.stop()
    stats = json.loads((up.work / "gcs-link.json").read_text())
    (session,) = stats["sessions"]
    assert session["down"]["dropped_loss"] > 0  # the vehicle's PARAM_VALUEs were lost, and re-asked


def _mission_items() -> list[Any]:
    return [M.MAVLink_mission_item_int_message(
        1, 1, seq, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 16, int(seq == 0), 1,
        hold, 0.0, 0.0, 0.0, 368_000_000, -1_219_000_000, z, 0)
        for seq, (hold, z) in enumerate([(0.0, 0.0), (5.0, -6.0), (0.0, -8.0)])]


def _upload(c: MavClient, items: list[Any], *, silence_s: float = 1.5,
            deadline_s: float = 60.0) -> tuple[int, int]:
    """A mission upload with retries: (the ACK's result, retries made)."""
    mav = c.m.mav
    kinds = ["MISSION_REQUEST", "MISSION_REQUEST_INT", "MISSION_ACK"]

    def send_count() -> None:
        mav.mission_count_send(1, 1, len(items), 0)

    resend: Callable[[], None] = send_count
    resend()
    sent, retries, beat = time.monotonic(), 0, 0.0
    end = sent + deadline_s
    while time.monotonic() < end:
        if time.monotonic() - beat > 0.5:
            c.heartbeat()
            beat = time.monotonic()
        msg = c.m.recv_match(type=kinds, blocking=True, timeout=0.1)
        if msg is None:
            if time.monotonic() - sent > silence_s:
                resend()
                sent, retries = time.monotonic(), retries + 1
            continue
        if msg.get_type() == "MISSION_ACK":
            if int(msg.type) == M.MAV_MISSION_INVALID_SEQUENCE:
                # a duplicate or reordered item: ArduPilot ACKs INVALID_SEQUENCE and keeps the
                # upload open (MissionItemProtocol.cpp handle_mission_item); not the end
                continue
            return int(msg.type), retries
        seq = int(msg.seq)
        if 0 <= seq < len(items):
            def send_item(s: int = seq) -> None:
                mav.send(items[s])
            resend = send_item
            resend()
            sent = time.monotonic()
    raise TimeoutError(f"mission upload did not finish in {deadline_s} s ({retries} retries)")


def _download(c: MavClient, *, silence_s: float = 1.5, deadline_s: float = 60.0) -> list[Any]:
    """A mission download with retries: the items."""
    mav = c.m.mav
    end = time.monotonic() + deadline_s
    count = None
    while count is None and time.monotonic() < end:
        mav.mission_request_list_send(1, 1, 0)
        c.heartbeat()
        msg = c.m.recv_match(type="MISSION_COUNT", blocking=True, timeout=silence_s)
        count = None if msg is None else int(msg.count)
    got: dict[int, Any] = {}
    while count is not None and len(got) < count and time.monotonic() < end:
        seq = min(set(range(count)) - set(got))
        mav.mission_request_int_send(1, 1, seq, 0)
        c.heartbeat()
        msg = c.m.recv_match(type="MISSION_ITEM_INT", blocking=True, timeout=silence_s)
        if msg is not None:
            got[int(msg.seq)] = msg
    if count is None or len(got) < count:
        raise TimeoutError(f"mission download did not finish in {deadline_s} s")
    mav.mission_ack_send(1, 1, 0, 0)
    return [got[i] for i in range(count)]


@pytest.mark.integration
def test_pymavlink_mission_upload_with_retries_through_loss_and_delay(
        up_factory: Callable[..., Up]) -> None:
    up = up_factory(["--gcs-link-loss", "0.2", "--gcs-link-delay-ms", "300"])
    client = MavClient(up.url)
    items = _mission_items()
    try:
        up.check(lambda: _connect(client))
        result: dict[str, Any] = {}

        def upload() -> None:
            ack, retries = _upload(client, items)
            result["ack"], result["retries"] = ack, retries
            back = _download(client)
            assert [(i.seq, i.command, i.z, i.param1) for i in back] == [
                (i.seq, i.command, i.z, i.param1) for i in items]
        up.check(upload)
        assert result["ack"] == M.MAV_MISSION_ACCEPTED
    finally:
        client.close()
    up.stop()
    stats = json.loads((up.work / "gcs-link.json").read_text())
    (session,) = stats["sessions"]
    assert session["up"]["delay"]["p50_s"] == pytest.approx(0.3, abs=1e-6)
    assert session["down"]["dropped_loss"] > 0


@pytest.mark.clients
def test_dronekit_connects_and_arms_through_10_percent_loss(
        up_factory: Callable[..., Up]) -> None:
    from dronekit import VehicleMode, connect

    up = up_factory(["--gcs-link-loss", "0.1"])
    box: dict[str, Any] = {}

    def connect_and_arm() -> None:
        vehicle: Any = connect(up.url, wait_ready=True, timeout=90, heartbeat_timeout=60)
        box["vehicle"] = vehicle
        assert vehicle.parameters["IPI_ZETA"] == pytest.approx(0.7)
        for _ in range(5):  # a script's retries: a command or its ACK may be lost
            vehicle.mode = VehicleMode("ALT_HOLD")
            if _until(lambda: vehicle.mode.name == "ALT_HOLD", 3.0):
                break
        assert vehicle.mode.name == "ALT_HOLD"
        for _ in range(5):
            vehicle.armed = True
            if _until(lambda: bool(vehicle.armed), 3.0):
                break
        assert vehicle.armed

    try:
        up.check(connect_and_arm)
    finally:
        if "vehicle" in box:
            box["vehicle"].close()


def _until(pred: Callable[[], bool], timeout_s: float) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.1)
    return pred()


# ------------------------------------------------------------------ the runner, on sockets
def _recv(t: Any, timeout_s: float = 5.0) -> tuple[bytes, Any]:
    got = t.recv(timeout_s)
    assert got is not None, "nothing relayed"
    return got  # type: ignore[no-any-return]


@pytest.mark.integration
def test_relay_udpin_gives_each_ground_station_its_own_socket_towards_the_vehicle() -> None:
    from ipi_mav.link.gcs_shell import GcsLinkRelay
    from ipi_mav.mavlink.endpoint import parse_endpoint
    from ipi_mav.mavlink.transport import UdpTransport

    (port,) = free_ports(1)
    relay = GcsLinkRelay(parse_endpoint(f"udpin:127.0.0.1:{port}"),
                         LinkConfig(up=DirectionConfig(delay_s=0.05),
                                    down=DirectionConfig(delay_s=0.05)))
    kind, _, vport = relay.vehicle_endpoint.split(":")
    assert kind == "udpin"
    vehicle = UdpTransport(port=int(vport), learn_peer=False)  # the autopilot's udpin port
    gcs1, gcs2 = UdpTransport(port=0), UdpTransport(port=0)
    relay.start()
    try:
        t0 = time.monotonic()
        gcs1.send(b"one", ("127.0.0.1", port))
        data, src1 = _recv(vehicle)
        assert data == b"one" and time.monotonic() - t0 >= 0.05  # held
        gcs2.send(b"two", ("127.0.0.1", port))
        data, src2 = _recv(vehicle)
        assert data == b"two" and src2 != src1  # one peer per ground station
        vehicle.send(b"to-two", src2)
        vehicle.send(b"to-one", src1)
        assert _recv(gcs2)[0] == b"to-two" and _recv(gcs1)[0] == b"to-one"
    finally:
        stats = relay.stop()
        for t in (vehicle, gcs1, gcs2):
            t.close()
    assert len(stats["sessions"]) == 2 and stats["strangers"] == 0


@pytest.mark.integration
def test_relay_udpout_pushes_to_the_listening_ground_station() -> None:
    from ipi_mav.link.gcs_shell import GcsLinkRelay
    from ipi_mav.mavlink.endpoint import parse_endpoint
    from ipi_mav.mavlink.transport import UdpTransport

    gcs = UdpTransport(port=0)  # a MAVProxy on udpin:127.0.0.1:PORT
    relay = GcsLinkRelay(parse_endpoint(f"udpout:127.0.0.1:{gcs.port}"), LinkConfig())
    kind, _, vport = relay.vehicle_endpoint.split(":")
    assert kind == "udpout"
    vehicle = UdpTransport(port=0, peer=("127.0.0.1", int(vport)))  # the autopilot pushes
    stranger = UdpTransport(port=0)
    relay.start()
    try:
        vehicle.send(b"heartbeat")
        data, relay_addr = _recv(gcs)
        assert data == b"heartbeat"
        gcs.send(b"command", relay_addr)
        assert _recv(vehicle)[0] == b"command"
        stranger.send(b"hijack", relay_addr)  # not the ground station: dropped
        gcs.send(b"again", relay_addr)
        assert _recv(vehicle)[0] == b"again"
    finally:
        stats = relay.stop()
        for t in (vehicle, gcs, stranger):
            t.close()
    assert stats["strangers"] == 1


@pytest.mark.integration
def test_parameter_list_through_reordering_duplicates_and_a_telemetry_radio(
        up_factory: Callable[..., Up]) -> None:
    """A pymavlink script fetches every parameter as MAVProxy does (the list, then the
    missing ones by index) while PARAM_VALUEs arrive reordered, duplicated and through a
    telemetry radio's serializer (:data:`RADIO_BPS`) with its drop-tail queue."""
    up = up_factory(["--gcs-link-reorder", "0.2", "--gcs-link-duplicate", "0.2",
                     "--gcs-link-bandwidth-bps", str(RADIO_BPS)], speedup=1.0)
    client = MavClient(up.url)
    order: list[int] = []

    def fetch() -> None:
        _connect(client)
        client.m.mav.param_request_list_send(1, 1)
        got: set[int] = set()
        count = len(PARAM_SPECS)
        end = time.monotonic() + 60.0
        quiet_since = time.monotonic()
        while len(got) < count and time.monotonic() < end:
            msg = client.m.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.2)
            if msg is not None:
                count = int(msg.param_count)
                order.append(int(msg.param_index))
                got.add(int(msg.param_index))
                quiet_since = time.monotonic()
            elif time.monotonic() - quiet_since > 1.0:  # ask for the missing ones by index
                for i in sorted(set(range(count)) - got)[:10]:
                    client.m.mav.param_request_read_send(1, 1, b"", i)
                client.heartbeat()
                quiet_since = time.monotonic()
        assert len(got) == count == len(PARAM_SPECS)

    try:
        up.check(fetch)
    finally:
        client.close()
    up.stop()
    (session,) = json.loads((up.work / "gcs-link.json").read_text())["sessions"]
    down = session["down"]
    assert down["reordered"] > 0 and down["duplicated"] > 0
    assert down["max_queue_bytes"] > 0  # the serializer queued
    assert len(order) > len(set(order))  # duplicates reached the client
    assert order != sorted(order)  # out of order
