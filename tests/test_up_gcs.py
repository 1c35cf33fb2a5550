"""``ipi-mav up --gcs udpout:... --gcs udpin:... --params FILE``: several ground stations at once.

The user-facing command, as a user runs it: both endpoint kinds are served by
one vehicle (a mode change made on one is seen on the other), a parameter set
from a ground station lands in the parameter file, Ctrl-C stops everything.
"""

from __future__ import annotations

import signal
import subprocess
import sys
from pathlib import Path

import pytest
from gcs_emulator import MavClient, free_ports, interrupt

from ipi_mav.autopilot.params import load_param_file

pytestmark = pytest.mark.integration

ROOT = Path(__file__).resolve().parents[1]


def test_up_serves_udpout_and_udpin_ground_stations_and_persists_params(tmp_path: Path) -> None:
    push, listen = free_ports(2)
    params = tmp_path / "vehicle.parm"
    listener = MavClient(f"udpin:127.0.0.1:{push}", source_system=250)  # waits for the push
    argv = [sys.executable, "-m", "ipi_mav", "up", "--speedup", "4",
            "--gcs", f"udpout:127.0.0.1:{push}", "--gcs", f"udpin:127.0.0.1:{listen}",
            "--params", str(params), "--out", str(tmp_path / "up")]
    with subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                          cwd=ROOT) as proc:
        talker = None
        try:
            hb = None
            for _ in range(60):  # up to 60 s, but fail at once if `up` died
                hb = listener.m.wait_heartbeat(timeout=1.0)
                if hb is not None or proc.poll() is not None:
                    break
            assert hb is not None, f"no heartbeat; up exited {proc.poll()}"
            assert (hb.type, hb.autopilot) == (12, 3)
            talker = MavClient(f"udpout:127.0.0.1:{listen}")  # speaks first
            talker.connect(timeout_s=20)
            # A mode change on the udpin link shows on the udpout link's heartbeats.
            assert talker.command(176, 1, 16).result == 0  # POSHOLD
            listener.wait_type("HEARTBEAT", 10.0, lambda m: m.custom_mode == 16)
            # A parameter set lands in the file (atomically written).
            talker.m.mav.param_set_send(1, 1, b"IPI_ZETA", 0.9, 9)
            echo = talker.wait_type("PARAM_VALUE", 10.0, lambda m: m.param_id == "IPI_ZETA")
            assert echo.param_value == pytest.approx(0.9)
            assert load_param_file(params)["IPI_ZETA"] == pytest.approx(0.9)
            assert [p.name for p in tmp_path.iterdir() if p.name.startswith("vehicle")] == [
                "vehicle.parm"]
            proc.send_signal(signal.SIGINT)
            assert proc.wait(timeout=30) == 0
            assert proc.stdout is not None
            out = proc.stdout.read()
        finally:
            if talker is not None:
                talker.close()
            listener.close()
            if proc.poll() is None:
                proc.kill()
                proc.wait(timeout=10)
    assert f"serves udpout:127.0.0.1:{push}" in out and f"serves udpin:127.0.0.1:{listen}" in out


def test_up_keeps_saved_params_across_restarts(tmp_path: Path) -> None:
    params = tmp_path / "vehicle.parm"
    params.write_text("IPI_ZETA 0.85\nFS_GCS_ENABLE 4\n")
    (listen,) = free_ports(1)
    argv = [sys.executable, "-m", "ipi_mav", "up", "--speedup", "4",
            "--gcs", f"udpin:127.0.0.1:{listen}", "--params", str(params),
            "--out", str(tmp_path / "up")]
    with subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                          cwd=ROOT) as proc:
        client = None
        try:
            client = MavClient(f"udpout:127.0.0.1:{listen}")
            client.connect(timeout_s=60)
            for name, want in ((b"IPI_ZETA", 0.85), (b"FS_GCS_ENABLE", 4.0)):
                client.m.mav.param_request_read_send(1, 1, name, -1)
                got = client.wait_type("PARAM_VALUE", 10.0,
                                       lambda m, n=name: m.param_id == n.decode())
                assert got.param_value == pytest.approx(want)
        finally:
            if client is not None:
                client.close()
            interrupt(proc)
    assert proc.returncode == 0
