"""Real third-party ground stations against the running emulator (sim + autopilot over UDP).

* MAVProxy (lean install, driven through stdin as in ``gcs-clients.md`` section 1.3):
  parameters fetched and set (float and int), mode by name, arming, a depth
  target (``changealt``) that the vehicle then flies toward, GUIDED
  ``guided`` (DO_REPOSITION), a refused mode; its ``.tlog`` read back.
* MAVSDK 4.x (native library): telemetry (position, health, pressure,
  version), an int and a float parameter read and set, arming, a mission
  upload and download.
* dronekit2: parameters read and set, mode by name, arming, ``is_armable``.
* Two ground stations at once (MAVSDK and pymavlink on different endpoints).

All on 127.0.0.1 and free ports; every wait is bounded.
"""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest
from gcs_emulator import Emulator, MavClient, free_ports
from pymavlink import mavutil

from ipi_mav.autopilot.params import PARAM_SPECS

pytestmark = pytest.mark.clients

START_DEPTH_M = 5.0
# Sim seconds per wall second. Telemetry rates are in sim time, so the wall-clock
# message rate scales with it; a Python client on a loaded 2-core machine drops
# datagrams (observed in /proc/net/udp) above a few hundred messages per second.
SPEEDUP = 8.0


class MavProxy:
    """MAVProxy driven through its stdin; output lines collected by a reader thread."""

    def __init__(self, master: str, work: Path) -> None:
        exe = shutil.which("mavproxy.py", path=str(Path(sys.executable).parent))
        if exe is None:
            pytest.fail("mavproxy.py is not installed beside the interpreter (see gcs-clients.md)")
        self.proc = subprocess.Popen(
            # --streamrate 1: MAVProxy's REQUEST_DATA_STREAM(ALL, 1 Hz) at connect, so the
            # vehicle's telemetry (sim-time rates) stays a light load at the test's speed-up.
            [sys.executable, exe, f"--master={master}", "--streamrate=1",
             f"--state-basedir={work}",
             f"--logfile={work / 'mavproxy.tlog'}"],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
            text=True, bufsize=1, cwd=work)
        self.lines: list[str] = []
        self._lock = threading.Lock()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            with self._lock:
                self.lines.append(line.rstrip("\n"))

    def mark(self) -> int:
        with self._lock:
            return len(self.lines)

    def wait(self, pattern: str, *, since: int = 0, timeout_s: float = 20.0) -> re.Match[str]:
        """The first output line (after ``since``) matching ``pattern`` (searched, not anchored)."""
        rx = re.compile(pattern)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            with self._lock:
                lines = self.lines[since:]
            for line in lines:
                m = rx.search(line)
                if m:
                    return m
            if self.proc.poll() is not None:
                break
            time.sleep(0.05)
        tail = "\n".join(self.lines[-30:])
        raise AssertionError(f"MAVProxy never printed /{pattern}/ in {timeout_s} s; last:\n{tail}")

    def cmd(self, line: str) -> int:
        mark = self.mark()
        assert self.proc.stdin is not None
        self.proc.stdin.write(line + "\n")
        self.proc.stdin.flush()
        return mark

    def set_param(self, name: str, value: str, shown: str, *, attempts: int = 3) -> None:
        """``param set``, then ``param fetch`` (a PARAM_REQUEST_READ to the vehicle) until it
        prints ``shown``. MAVProxy itself re-sends a PARAM_SET whose echo it misses; a test on
        a loaded machine repeats the whole exchange as a user would (UDP may drop)."""
        for _ in range(attempts):
            self.cmd(f"param set {name} {value}")
            for _ in range(3):
                m = self.cmd(f"param fetch {name}")
                try:
                    self.wait(rf"{name} = {shown}", since=m, timeout_s=2.0)
                    return
                except AssertionError:
                    continue
        raise AssertionError(f"{name} never read back as {shown}")

    def close(self) -> None:
        if self.proc.stdin is not None and not self.proc.stdin.closed:
            self.proc.stdin.close()  # EOF ends MAVProxy (its exit code is always 1)
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(timeout=5)
        self._reader.join(timeout=5)
        if self.proc.stdout is not None:
            self.proc.stdout.close()


@dataclass
class Rig:
    """One emulator for the module: a udpin endpoint (MAVSDK, dronekit, pymavlink connect to
    it) and a udpout endpoint pushing to ``push_port`` (MAVProxy listens there)."""

    emu: Emulator
    push_port: int


@pytest.fixture(scope="module")
def rig(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Rig]:
    push_port, gcs_port = free_ports(2)
    # The paper's tuning (wn = 0.03 rad/s, zeta = 0.7; phase margin 35 deg against the
    # identified model with its 11.5 s dead time). Faster tunings are unstable there.
    emu = Emulator(tmp_path_factory.mktemp("clients"), speedup=SPEEDUP,
                   initial_depth_m=START_DEPTH_M, gcs_port=gcs_port)
    emu.gcs.append(f"udpout:127.0.0.1:{push_port}")
    with emu:
        yield Rig(emu, push_port)


def reset(rig: Rig) -> float:
    """Disarmed, MANUAL, default FS_GCS_ENABLE and IPI_ZETA; return the depth [m] now."""
    client = MavClient(rig.emu.client_url, source_system=253)
    try:
        client.connect()
        assert client.command(400, 0).result == 0
        assert client.command(176, 1, 19).result == 0
        for name, value in ((b"FS_GCS_ENABLE", 2.0), (b"IPI_ZETA", 0.7)):
            client.m.mav.param_set_send(1, 1, name, value, 9)
            client.wait_type("PARAM_VALUE", 5.0, lambda m, n=name: m.param_id == n.decode())
        gpi = client.wait_type("GLOBAL_POSITION_INT")
        return float(-gpi.relative_alt / 1000.0)
    finally:
        client.close()


def test_mavproxy_params_modes_arm_and_a_depth_target_flown(rig: Rig, tmp_path: Path) -> None:
    # The vehicle pushes to MAVProxy's udpin port (ArduSub SITL / BlueOS style).
    start_m = reset(rig)
    work = tmp_path / "mavproxy"
    work.mkdir()
    emu = rig.emu
    mp = MavProxy(f"udpin:127.0.0.1:{rig.push_port}", work)
    try:
        mp.wait(r"Detected vehicle 1:1", timeout_s=30)
        n = int(mp.wait(r"Received (\d+) parameters", timeout_s=30).group(1))
        assert n == len(PARAM_SPECS)  # every index arrived: count and index are right
        m = mp.cmd("param show IPI_ZETA")
        mp.wait(r"IPI_ZETA\s+0\.69999", since=m)
        mp.set_param("IPI_ZETA", "0.8", r"0\.8000")
        mp.set_param("FS_GCS_ENABLE", "3", r"3\b")
        m = mp.cmd("param show IPI_ZETA")
        mp.wait(r"IPI_ZETA\s+0\.80000", since=m)
        m = mp.cmd("param show FS_GCS_ENABLE")
        mp.wait(r"FS_GCS_ENABLE\s+3(\.0)?\b", since=m)
        m = mp.cmd("mode ALT_HOLD")
        mp.wait(r"DO_SET_MODE: ACCEPTED", since=m)
        mp.wait(r"ALT_HOLD>", since=m)
        m = mp.cmd("arm throttle")
        mp.wait(r"COMPONENT_ARM_DISARM: ACCEPTED", since=m)
        mp.wait(r"\bARMED\b", since=m)
        target_m = round(start_m + 1.0, 1)
        m = mp.cmd(f"changealt {-target_m:g}")
        mp.wait(r"DO_CHANGE_ALTITUDE: ACCEPTED", since=m)
        # The vehicle flies to the new depth (ALT_HOLD, I + PI).
        deadline = time.monotonic() + 60.0
        depth = start_m
        while time.monotonic() < deadline and abs(depth - target_m) > 0.3:
            m = mp.cmd("status GLOBAL_POSITION_INT")
            got = mp.wait(r"GLOBAL_POSITION_INT \{.*relative_alt : (-?\d+)", since=m,
                          timeout_s=5)
            depth = -int(got.group(1)) / 1000.0
            time.sleep(0.5)
        assert abs(depth - target_m) <= 0.3, f"depth {depth} m never reached {target_m} m"
        m = mp.cmd("mode GUIDED")
        mp.wait(r"GUIDED>", since=m)
        m = mp.cmd("guided 36.8 -121.9 -6")
        mp.wait(r"DO_REPOSITION: ACCEPTED", since=m)
        m = mp.cmd("mode 99")
        mp.wait(r"DO_SET_MODE: FAILED", since=m)  # as ArduPilot's _set_mode_common
        # A depth profile as a QGC WPL 110 file: upload, download, TIMESYNC ping.
        wpl = work / "profile.txt"
        wpl.write_text("QGC WPL 110\n"
                       "0\t1\t0\t16\t0\t0\t0\t0\t36.8\t-121.9\t0.0\t1\n"
                       "1\t0\t3\t16\t5\t0\t0\t0\t36.8\t-121.9\t-6.0\t1\n"
                       "2\t0\t3\t16\t0\t0\t0\t0\t36.8\t-121.9\t-8.0\t1\n")
        m = mp.cmd(f"wp load {wpl}")
        mp.wait(r"MISSION_ACK: TYPE_MISSION: ACCEPTED", since=m)
        m = mp.cmd("wp list")
        mp.wait(r"\b16 3 36\.8\d* -121\.9\d* -8\.0+ p1=0\.0", since=m)
        m = mp.cmd("ping")
        mp.wait(r"ping response: [\d.]+ms from=1/1", since=m)
        assert emu.alive()
    finally:
        mp.close()
    # MAVProxy's own .tlog holds both directions; pymavlink reads it.
    log = mavutil.mavlink_connection(str(work / "mavproxy.tlog"), dialect="ardupilotmega")
    kinds: dict[str, int] = {}
    modes = set()
    try:
        for _ in range(200_000):  # bounded read
            msg = log.recv_match()
            if msg is None:
                break
            kinds[msg.get_type()] = kinds.get(msg.get_type(), 0) + 1
            if msg.get_type() == "HEARTBEAT" and msg.get_srcSystem() == 1:
                assert (msg.type, msg.autopilot) == (12, 3)
                modes.add(msg.custom_mode)
    finally:
        log.close()
    assert {19, 2} <= modes  # (MAVProxy may not flush the last second of its log at EOF)
    assert kinds.get("PARAM_VALUE", 0) >= len(PARAM_SPECS)
    assert kinds.get("COMMAND_ACK", 0) >= 2  # DO_SET_MODE and ARM_DISARM, both ACCEPTED


def test_mavsdk_telemetry_params_arm_and_mission(rig: Rig) -> None:
    from mavsdk import ComponentType, Configuration, Mavsdk
    from mavsdk.plugins.action import Action
    from mavsdk.plugins.info import Info
    from mavsdk.plugins.mission_raw import MissionItem, MissionRaw
    from mavsdk.plugins.param import Param
    from mavsdk.plugins.telemetry import Telemetry

    depth_m = reset(rig)
    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    try:
        sdk.add_any_connection(f"udpout://127.0.0.1:{rig.emu.gcs_port}")
        system = sdk.first_autopilot(20.0)
        assert system is not None, "MAVSDK found no autopilot"
        tel, par, act = Telemetry(system), Param(system), Action(system)
        info, mission = Info(system), MissionRaw(system)
        pos = None
        for _ in range(100):  # up to 10 s for the first position
            pos = tel.position()
            if pos.relative_altitude_m == pos.relative_altitude_m and pos.latitude_deg != 0.0:
                break
            time.sleep(0.1)
        assert pos is not None
        assert pos.relative_altitude_m == pytest.approx(-depth_m, abs=0.3)
        assert pos.latitude_deg == pytest.approx(36.8, abs=1e-3)
        for _ in range(50):
            if tel.health_all_ok():
                break
            time.sleep(0.1)
        assert tel.health_all_ok() and tel.health().is_armable
        assert tel.scaled_pressure().absolute_pressure_hpa > 1000.0
        version = info.get_version()
        assert (version.flight_sw_major, version.flight_sw_minor) == (4, 5)
        # An int parameter (C-cast, INT8) and a float one.
        assert par.get_param_int("FS_GCS_ENABLE") == 2
        par.set_param_int("FS_GCS_ENABLE", 3)
        assert par.get_param_int("FS_GCS_ENABLE") == 3
        assert par.get_param_float("IPI_ZETA") == pytest.approx(0.7)
        par.set_param_float("IPI_ZETA", 0.75)
        assert par.get_param_float("IPI_ZETA") == pytest.approx(0.75)
        act.arm()
        for _ in range(50):
            if tel.armed():
                break
            time.sleep(0.1)
        assert tel.armed()
        # A depth profile: home, 6 m (hold 5 s), 8 m, in GLOBAL_RELATIVE_ALT_INT.
        items = [MissionItem(seq, 6, 16, int(seq == 0), 1, hold, 0.0, 0.0, 0.0,
                             368_000_000, -1_219_000_000, z, 0)
                 for seq, (hold, z) in enumerate([(0.0, 0.0), (5.0, -6.0), (0.0, -8.0)])]
        mission.upload_mission(items)
        back = mission.download_mission()
        assert [(i.seq, i.command, i.z, i.param1) for i in back] == [
            (i.seq, i.command, i.z, i.param1) for i in items]
        act.disarm()
    finally:
        sdk.destroy()
    assert rig.emu.alive()


def test_dronekit_params_mode_and_arm(rig: Rig) -> None:
    from dronekit import VehicleMode, connect

    depth_m = reset(rig)
    vehicle = connect(rig.emu.client_url, wait_ready=True, timeout=30, heartbeat_timeout=30)
    try:
        assert vehicle.mode.name == "MANUAL" and not vehicle.armed
        assert vehicle.is_armable
        assert vehicle.parameters["IPI_ZETA"] == pytest.approx(0.7)
        assert vehicle.parameters["FS_GCS_ENABLE"] == 2
        vehicle.parameters["FS_GCS_ENABLE"] = 3
        assert vehicle.parameters["FS_GCS_ENABLE"] == 3
        vehicle.mode = VehicleMode("ALT_HOLD")
        for _ in range(100):
            if vehicle.mode.name == "ALT_HOLD":
                break
            time.sleep(0.1)
        assert vehicle.mode.name == "ALT_HOLD"
        vehicle.armed = True
        for _ in range(100):
            if vehicle.armed:
                break
            time.sleep(0.1)
        assert vehicle.armed
        rel = vehicle.location.global_relative_frame
        assert rel.alt == pytest.approx(-depth_m, abs=0.3)
    finally:
        vehicle.close()
    assert rig.emu.alive()


def test_two_ground_stations_at_once(rig: Rig) -> None:
    """MAVSDK on the udpin endpoint and pymavlink on the udpout one, served together."""
    from mavsdk import ComponentType, Configuration, Mavsdk
    from mavsdk.plugins.telemetry import Telemetry

    reset(rig)
    pymav = MavClient(f"udpin:127.0.0.1:{rig.push_port}", source_system=250)
    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    try:
        hb = pymav.m.wait_heartbeat(timeout=20)
        assert hb is not None and hb.get_srcSystem() == 1
        sdk.add_any_connection(f"udpout://127.0.0.1:{rig.emu.gcs_port}")
        system = sdk.first_autopilot(20.0)
        assert system is not None
        tel = Telemetry(system)
        # pymavlink (on the udpout side) changes the mode; MAVSDK sees it on its own link.
        assert pymav.command(176, 1, 16).result == 0  # POSHOLD
        mode_name = ""
        for _ in range(100):
            mode_name = tel.flight_mode().name
            if mode_name == "POSCTL":  # MAVSDK's name for ArduSub's POSHOLD (16)
                break
            time.sleep(0.1)
        assert mode_name == "POSCTL"
    finally:
        sdk.destroy()
        pymav.close()
