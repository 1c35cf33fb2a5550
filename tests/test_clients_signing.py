"""MAVLink 2 signing with real clients against real processes (issue 15 item 4).

* MAVProxy's ``signing setup PHRASE`` (headless, stdin) against ``ipi-mav autopilot --gcs``:
  the vehicle stores SHA-256(PHRASE) (beside ``--params``) and signs its links; an unsigned
  pymavlink client is then refused, a pymavlink client with the key is answered, MAVProxy
  itself goes on working (signed); the restarted autopilot requires the stored key at once.
* ``ipi-mav up --signing-passphrase PHRASE``: signed from the start.

ArduPilot's behaviour copied: ``libraries/GCS_MAVLink/GCS_Signing.cpp``. All on 127.0.0.1 and
free ports; every wait is bounded; processes are ended by PID.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import signal
import stat
import subprocess
import tempfile
import threading
import time
from pathlib import Path

import pytest
from gcs_emulator import CLI, Emulator, MavClient, free_ports
from test_clients import MavProxy

pytestmark = pytest.mark.clients

PHRASE = "sub-marine-42"
KEY = hashlib.sha256(PHRASE.encode("ascii")).digest()  # as MAVProxy's passphrase_to_key
SPEEDUP = 2.0  # a light telemetry load (rates are in sim time)


def _client(url: str, *, key: bytes | None, sysid: int) -> MavClient:
    # MAVLink 2 explicitly: pymavlink otherwise starts on MAVLink 1 (which cannot be signed)
    # until it hears a MAVLink 2 frame, and a signed udpin vehicle answers no one it has not
    # heard a signed frame from.
    old = os.environ.get("MAVLINK20")
    os.environ["MAVLINK20"] = "1"
    try:
        c = MavClient(url, source_system=sysid)
    finally:
        if old is None:
            del os.environ["MAVLINK20"]
        else:
            os.environ["MAVLINK20"] = old
    if key is not None:
        c.m.setup_signing(key, sign_outgoing=True)
    return c


def _answered(c: MavClient, timeout_s: float, attempts: int = 3) -> bool:
    """True if the vehicle ACKs a REQUEST_MESSAGE(AUTOPILOT_VERSION) from ``c`` in time.

    The client's socket is drained first (telemetry piled up while it was not read would
    make the kernel drop the ACK on a loaded machine) and the command is sent up to
    ``attempts`` times, as a ground station retries over UDP.
    """
    for _ in range(attempts):
        c.drain()
        try:
            c.command(512, 148, timeout_s=timeout_s / attempts)
        except TimeoutError:
            continue
        return True
    return False


def _check_signed_only(url: str) -> None:
    unsigned = _client(url, key=None, sysid=251)
    signed = _client(url, key=KEY, sysid=252)
    try:
        assert _answered(signed, 10.0), "a client with the key got no answer"
        assert not _answered(unsigned, 3.0), "an unsigned command was obeyed"
        assert _answered(signed, 5.0)
    finally:
        unsigned.close()
        signed.close()


def test_mavproxy_signing_setup_then_only_signed_commands(tmp_path: Path) -> None:
    params = tmp_path / "vehicle.parm"
    port = free_ports(1)[0]
    emu = Emulator(tmp_path / "emu", speedup=SPEEDUP, initial_depth_m=5.0, gcs_port=port,
                   autopilot_args=["--params", str(params)])
    with emu:
        before = _client(emu.client_url, key=None, sysid=250)
        try:
            assert _answered(before, 10.0)  # unsigned is fine before SETUP_SIGNING
        finally:
            before.close()
        work = tmp_path / "mavproxy"
        work.mkdir()
        mp = MavProxy(f"udpout:127.0.0.1:{port}", work)
        try:
            mp.wait(r"Detected vehicle 1:1", timeout_s=30)
            m = mp.cmd(f"signing setup {PHRASE}")
            mp.wait(r"Sent secret_key", since=m)
            mp.wait(r"Setup signing key", since=m)
            key_file = Path(f"{params}.signing")
            deadline = time.monotonic() + 10.0
            while not key_file.exists() and time.monotonic() < deadline:
                time.sleep(0.1)
            assert key_file.read_text() == KEY.hex() + "\n"
            assert stat.S_IMODE(os.stat(key_file).st_mode) == 0o600
            _check_signed_only(emu.client_url)
            m = mp.cmd("mode ALT_HOLD")  # MAVProxy (signing now) is still answered
            mp.wait(r"DO_SET_MODE: ACCEPTED", since=m, timeout_s=15)
            assert emu.alive()
        finally:
            mp.close()
    # The next start loads the stored key (ArduPilot loads it at boot).
    with Emulator(tmp_path / "emu2", speedup=SPEEDUP, initial_depth_m=5.0, gcs_port=port,
                  autopilot_args=["--params", str(params)]) as emu2:
        _check_signed_only(emu2.client_url)


def test_up_signing_passphrase_signs_from_the_start(tmp_path: Path) -> None:
    started = time.time() - 1.0
    port = free_ports(1)[0]
    out = tmp_path / "out"
    proc = subprocess.Popen(
        [*CLI, "up", "--gcs", f"udpin:127.0.0.1:{port}", "--speedup", repr(SPEEDUP),
         "--initial-depth", "5", "--signing-passphrase", PHRASE, "--out", str(out)],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=tmp_path)
    lines: list[str] = []
    stdout = proc.stdout
    assert stdout is not None
    reader = threading.Thread(target=lambda: lines.extend(iter(stdout.readline, "")),
                              daemon=True)
    reader.start()
    try:
        deadline = time.monotonic() + 60.0
        while time.monotonic() < deadline and proc.poll() is None:
            if any("Ctrl-C stops both" in x for x in list(lines)):
                break
            time.sleep(0.1)
        assert any("Ctrl-C stops both" in x for x in lines), "".join(lines)
        assert PHRASE not in " ".join(lines)  # the passphrase is not echoed
        _check_signed_only(f"udpout:127.0.0.1:{port}")
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.kill(proc.pid, signal.SIGINT)
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=10)
        reader.join(timeout=10)
        if proc.stdout is not None:
            proc.stdout.close()
    assert proc.returncode == 0
    # the passphrase's key file (mode 0600, in the temporary directory) is removed at the end
    leftovers = [p for p in Path(tempfile.gettempdir()).glob(".ipi-mav-signing-*.key")
                 if p.stat().st_mtime >= started]
    assert leftovers == []


def test_bad_signing_options_are_one_line_errors(tmp_path: Path) -> None:
    bad = tmp_path / "short.key"
    bad.write_text("abcd\n")
    bad.chmod(0o600)  # (else a permission warning comes first)
    r = subprocess.run([*CLI, "up", "--signing-key-file", str(bad)], capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert "signing key file" in r.stderr
    r = subprocess.run([*CLI, "autopilot", "--signing-passphrase", "a", "--signing-key-file",
                        str(bad)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "not allowed with" in r.stderr
