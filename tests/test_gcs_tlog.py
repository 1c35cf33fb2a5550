"""``gcs.tlog``: both directions of every ground-station link, MAVProxy-style (issue 15 item 8).

The format is pymavlink's ``mavutil.mavlogfile`` (what MAVProxy writes): per record an
8-byte big-endian timestamp, microseconds since the Unix epoch (wall clock), then one raw
MAVLink frame. The checks read it back with pymavlink's own reader and with
``mavlogdump.py`` (the tool users graph and replay with), not with our reader.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest
from gcs_emulator import MavClient, free_ports, interrupt
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from ipi_mav.gcs.tlog import GcsTlog
from ipi_mav.mavlink.codec import MavCodec

ROOT = Path(__file__).resolve().parents[1]


def _frames(n: int) -> list[bytes]:
    codec = MavCodec(system_id=1, component_id=1)
    return [codec.encode(mavlink2.MAVLink_heartbeat_message(12, 3, 0, i, 3, 3))
            for i in range(n)]


def _read(path: Path) -> list[tuple[float, object]]:
    log = mavutil.mavlink_connection(str(path), dialect="ardupilotmega")
    out = []
    try:
        for _ in range(100_000):
            msg = log.recv_match()
            if msg is None:
                break
            out.append((float(msg._timestamp), msg))
    finally:
        log.close()
    return out


def test_records_are_batched_and_read_by_pymavlink(tmp_path: Path) -> None:
    path = tmp_path / "gcs.tlog"
    tlog = GcsTlog(path, epoch_offset_s=1_700_000_000.0, flush_interval_s=1.0)
    frames = _frames(5)
    for i, f in enumerate(frames):
        tlog.record(f, 10.0 + 0.1 * i)
        tlog.tick(10.0 + 0.1 * i)
    assert path.stat().st_size == 0 and tlog.writes == 0  # batched: nothing written yet
    tlog.tick(11.0)  # one second after the first record: one write
    assert tlog.writes == 1 and tlog.records == 5
    assert path.stat().st_size == sum(8 + len(f) for f in frames)
    tlog.record(frames[0], 11.5)
    tlog.close()
    got = _read(path)
    assert [m.custom_mode for _, m in got] == [0, 1, 2, 3, 4, 0]  # type: ignore[attr-defined]
    assert got[0][0] == pytest.approx(1_700_000_010.0)  # wall-clock epoch seconds
    assert got[-1][0] == pytest.approx(1_700_000_011.5)


def test_a_full_buffer_is_written_at_once(tmp_path: Path) -> None:
    tlog = GcsTlog(tmp_path / "g.tlog", max_buffer_bytes=100)
    for f in _frames(10):
        tlog.record(f, 0.0)
    assert tlog.writes == 2  # 29 bytes a record (21 of frame, 8 of stamp): at 4 and 8
    tlog.close()
    assert len(_read(tmp_path / "g.tlog")) == 10


@pytest.mark.skipif(not os.path.exists("/dev/full"), reason="needs /dev/full (Linux)")
def test_a_failed_write_is_a_warning_and_recording_stops(
        caplog: pytest.LogCaptureFixture) -> None:
    tlog = GcsTlog("/dev/full", max_buffer_bytes=1)
    with caplog.at_level(logging.WARNING, logger="ipi_mav.gcs.tlog"):
        for f in _frames(3):
            tlog.record(f, 0.0)  # never raises
    assert not tlog.active and tlog.records == 0 and tlog.dropped == 3
    assert any("writing /dev/full failed" in r.getMessage() for r in caplog.records)
    tlog.close()


def test_an_unopenable_file_is_a_warning(tmp_path: Path,
                                         caplog: pytest.LogCaptureFixture) -> None:
    with caplog.at_level(logging.WARNING, logger="ipi_mav.gcs.tlog"):
        tlog = GcsTlog(tmp_path / "missing" / "gcs.tlog")
    assert not tlog.active
    tlog.record(_frames(1)[0], 0.0)
    assert tlog.dropped == 1
    tlog.close()
    assert any("cannot open" in r.getMessage() for r in caplog.records)


@pytest.mark.integration
def test_up_out_writes_gcs_tlog_both_directions_readable_by_mavlogdump(tmp_path: Path) -> None:
    (listen,) = free_ports(1)
    out = tmp_path / "up"
    argv = [sys.executable, "-m", "ipi_mav", "up", "--speedup", "4",
            "--gcs", f"udpin:127.0.0.1:{listen}", "--out", str(out)]
    t0 = time.time()
    with subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                          cwd=ROOT) as proc:
        client = None
        try:
            client = MavClient(f"udpout:127.0.0.1:{listen}", source_system=255)
            client.connect(timeout_s=60)
            assert client.command(176, 1, 2).result == 0  # ALT_HOLD
            client.m.mav.param_request_read_send(1, 1, b"IPI_ZETA", -1)
            client.wait_type("PARAM_VALUE", 10.0, lambda m: m.param_id == "IPI_ZETA")
        finally:
            if client is not None:
                client.close()
            interrupt(proc)
    assert proc.returncode == 0
    t1 = time.time()
    path = out / "gcs.tlog"
    assert path.is_file() and (out / "run.tlog").is_file()  # beside the simulator link's
    got = _read(path)
    by_src: dict[int, set[str]] = {}
    for stamp, msg in got:
        assert t0 - 1.0 <= stamp <= t1 + 1.0  # wall clock, not sim time
        by_src.setdefault(msg.get_srcSystem(), set()).add(msg.get_type())  # type: ignore[attr-defined]
    # the vehicle's side: heartbeats, the ACK and the PARAM_VALUE it sent
    assert {"HEARTBEAT", "COMMAND_ACK", "PARAM_VALUE"} <= by_src[1]
    # the ground station's side: its heartbeats and requests
    assert {"HEARTBEAT", "COMMAND_LONG", "PARAM_REQUEST_READ"} <= by_src[255]
    tool = shutil.which("mavlogdump.py", path=str(Path(sys.executable).parent))
    if tool is None:
        pytest.skip("mavlogdump.py is not installed beside the interpreter")
    dump = subprocess.run([sys.executable, tool, "--types", "COMMAND_LONG,COMMAND_ACK",
                           "--format", "json", str(path)],
                          capture_output=True, text=True, timeout=60, check=True)
    rows = [json.loads(line) for line in dump.stdout.splitlines() if line.startswith("{")]
    kinds = {r["meta"]["type"] for r in rows}
    assert kinds == {"COMMAND_LONG", "COMMAND_ACK"}
    assert any(r["meta"]["type"] == "COMMAND_ACK" and r["data"]["command"] == 176
               and r["data"]["result"] == 0 for r in rows)
