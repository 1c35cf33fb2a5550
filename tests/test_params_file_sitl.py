"""Issue 14, item 1, on real processes: ``ipi-mav up --params FILE`` with a bad entry
(a tuning whose gains cannot be flown) starts, warns, refuses the entry and flies; the
command line refuses such a tuning with one line on stderr, exit 2."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from gcs_emulator import MavClient, free_ports, interrupt

from ipi_mav.autopilot.params import ParamStore

pytestmark = pytest.mark.integration

ROOT = Path(__file__).resolve().parents[1]


def test_up_with_a_bad_params_entry_starts_warns_and_flies(tmp_path: Path) -> None:
    params = tmp_path / "vehicle.parm"
    params.write_text("IPI_KP 1e-45\nIPI_ZETA 0.85\nFS_GCS_ENABLE 4\n")
    (listen,) = free_ports(1)
    argv = [sys.executable, "-m", "ipi_mav", "up", "--speedup", "4",
            "--gcs", f"udpin:127.0.0.1:{listen}", "--params", str(params),
            "--out", str(tmp_path / "up")]
    with subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                          cwd=ROOT) as proc:
        client = None
        try:
            client = MavClient(f"udpout:127.0.0.1:{listen}")
            # Its first heartbeat gets the refusal as STATUSTEXT (chunked: the first part).
            text = client.wait_type("STATUSTEXT", 60.0, lambda m: "IPI_KP" in m.text)
            assert "refused" in text.text
            default_kp = ParamStore().get("IPI_KP")
            for name, want in ((b"IPI_KP", default_kp), (b"FS_GCS_ENABLE", 4.0)):
                client.m.mav.param_request_read_send(1, 1, name, -1)
                got = client.wait_type("PARAM_VALUE", 10.0,
                                       lambda m, n=name: m.param_id == n.decode())
                assert got.param_value == pytest.approx(want)
            # It flies: the depth loop's telemetry keeps coming (and packs).
            for _ in range(3):
                client.wait_type("NAMED_VALUE_FLOAT", 10.0)
            assert proc.poll() is None
        finally:
            if client is not None:
                client.close()
            interrupt(proc)
        assert proc.stderr is not None
        err = proc.stderr.read()
    assert proc.returncode == 0, err
    assert "warning: parameter file vehicle.parm: IPI_" in err and "Kc" in err
    ap_err = (tmp_path / "up" / "autopilot.err").read_text()
    assert "IPI_" in ap_err and "refused" in ap_err  # the autopilot's own warning
    assert params.read_text().startswith("IPI_KP 1e-45")  # the user's file is not rewritten


@pytest.mark.parametrize("argv", [
    ["run", "--kp", "1e-45", "--depth-steps", "0:10", "--duration-s", "5"],
    ["run", "--kp", "-0.0", "--depth-steps", "0:10", "--duration-s", "5"],
    ["up", "--kp", "1e-30"],
    ["up", "--wn", "-0.0"],
    ["autopilot", "--wn", "1e-45"],
    ["autopilot", "--kp", "0"],
    ["tune", "--kp", "1e-45", "--dead-time", "2", "--zeta", "0.7", "--wn", "0.03"],
    ["tune", "--kp", "0.79", "--dead-time", "2", "--zeta", "0.7", "--k", "1e-40"],
    ["tune", "--kp", "0.79", "--dead-time", "2", "--zeta", "1e-30", "--wn", "0.03"],
])
def test_cli_refuses_a_tuning_that_cannot_be_flown(tmp_path: Path, argv: list[str]) -> None:
    out = tmp_path / "out"
    if argv[0] in ("run", "up"):
        argv = [*argv, "--out", str(out)]
    proc = subprocess.run([sys.executable, "-m", "ipi_mav", *argv], capture_output=True,
                          text=True, timeout=60, cwd=ROOT)
    assert proc.returncode == 2, proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    assert not out.exists()
