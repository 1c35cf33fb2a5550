"""STABILIZE's yaw and forward sticks on the real processes (issue 15 item 5).

``ipi-mav up --surge free`` (the propeller drives the speed) and a pymavlink script, as a
BlueROV2 pilot's: RC override channel 4 (yaw) and MANUAL_CONTROL ``r`` (ArduSub's
joystick path, ArduSub/joystick.cpp: ``r`` -> channel 4, ``x`` -> channel 5) in
STABILIZE: yaw right -> yaw rate positive (NED: clockwise seen from above), yaw left ->
negative; the forward stick -> the surge speed goes up (ArduSub/mode_stabilize.cpp:
yaw stick -> ``get_pilot_desired_yaw_rate``, forward stick -> ``motors.set_forward``).
"""

from __future__ import annotations

import math
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
from gcs_emulator import MavClient, free_ports, interrupt

pytestmark = pytest.mark.integration

ROOT = Path(__file__).resolve().parents[1]
SPEEDUP = 5.0
NO = 65535  # RC override: leave this channel alone


def _hold(client: MavClient, send: Any, sim_s: float) -> list[Any]:
    """Send ``send()`` every 0.2 s of wall time until ``sim_s`` of sim time has passed (by
    ATTITUDE.time_boot_ms); the ATTITUDE and VFR_HUD seen meanwhile. Skips (measured) when
    the loaded machine kept the simulator from advancing within four times the wall time
    the speed-up promises."""
    seen: list[Any] = []
    t0 = time.monotonic()
    wall_bound = 4.0 * sim_s / SPEEDUP + 2.0
    start_ms = end_ms = None
    nxt = 0.0
    while end_ms is None or start_ms is None or end_ms - start_ms < sim_s * 1000.0:
        now = time.monotonic()
        if now - t0 > wall_bound:
            done = 0.0 if start_ms is None or end_ms is None else (end_ms - start_ms) / 1e3
            pytest.skip(f"the machine did not keep time: {done:.1f} s of sim time in "
                        f"{now - t0:.1f} s of wall time at x{SPEEDUP:g} (wanted {sim_s} s)")
        if now >= nxt:
            send()
            client.heartbeat()
            nxt = now + 0.2
        msg = client.m.recv_match(type=["ATTITUDE", "VFR_HUD"], blocking=True, timeout=0.05)
        if msg is not None:
            seen.append(msg)
            if msg.get_type() == "ATTITUDE":
                end_ms = int(msg.time_boot_ms)
                start_ms = end_ms if start_ms is None else start_ms
    return seen


def _last(seen: list[Any], kind: str, n: int = 10) -> list[Any]:
    got = [m for m in seen if m.get_type() == kind][-n:]
    assert got, f"no {kind} received"
    return got


def test_stabilize_yaw_stick_is_a_rate_and_forward_raises_the_speed(tmp_path: Path) -> None:
    (port,) = free_ports(1)
    argv = [sys.executable, "-m", "ipi_mav", "up", "--speedup", repr(SPEEDUP), "--surge", "free",
            "--initial-depth", "10", "--gcs", f"udpin:127.0.0.1:{port}",
            "--out", str(tmp_path / "up")]
    with open(tmp_path / "up.err", "wb") as err:
        proc = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=err, cwd=ROOT)
    client = MavClient(f"udpout:127.0.0.1:{port}")
    mav = client.m.mav
    try:
        client.connect(timeout_s=90)
        assert client.command(176, 1, 0).result == 0  # STABILIZE
        assert client.command(400, 1).result == 0  # arm
        # the yaw stick right on RC channel 4 (1900 us): about 20 s of sim time
        seen = _hold(client, lambda: mav.rc_channels_override_send(
            1, 1, NO, NO, NO, 1900, NO, NO, NO, NO), 20.0)
        yaw0 = next(m.yaw for m in seen if m.get_type() == "ATTITUDE")
        rates = [m.yawspeed for m in _last(seen, "ATTITUDE")]
        assert min(rates) > math.radians(1.0), rates  # clockwise seen from above
        turned = math.remainder(_last(seen, "ATTITUDE")[-1].yaw - yaw0, 2 * math.pi)
        assert turned > math.radians(15.0)
        mav.rc_channels_override_send(1, 1, *([0] * 8))  # release every channel
        # the yaw stick left on MANUAL_CONTROL r (-1000), as QGC's joystick sends it
        seen = _hold(client, lambda: mav.manual_control_send(1, 0, 0, 500, -1000, 0), 25.0)
        rates = [m.yawspeed for m in _last(seen, "ATTITUDE")]
        assert max(rates) < -math.radians(1.0), rates  # anticlockwise
        # the forward stick full ahead on MANUAL_CONTROL x: the surge speed goes up
        before = _last(seen, "VFR_HUD", 3)[-1].groundspeed
        seen = _hold(client, lambda: mav.manual_control_send(1, 1000, 0, 500, 0, 0), 40.0)
        after = _last(seen, "VFR_HUD", 3)[-1].groundspeed
        assert before == pytest.approx(0.8, abs=0.15)
        assert after > before + 0.25, (before, after)
    finally:
        client.close()
        interrupt(proc)
