"""Data safety (issue 7): flushed at least every second, readable after kill -9, atomic writes.

* A real-time run (``ipi-mav sim --realtime`` + ``ipi-mav autopilot``) killed
  with SIGKILL mid-run: its CSV and ``.tlog`` grew while it ran (flushed, not
  just buffered) and read back cleanly up to the last flush -- every complete
  row, every complete tlog record, times in order.
* Parameter files and results are replaced atomically: a write that fails
  half-way leaves the previous file intact and no temporary file behind.
"""

from __future__ import annotations

import itertools
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from ipi_mav.autopilot.params import ParamStore, load_param_file
from ipi_mav.autopilot.runlog import RunLog
from ipi_mav.errors import ConfigError
from ipi_mav.fileio import atomic_write_text
from ipi_mav.mavlink.tlog import read_tlog
from ipi_mav.mavlink.transport import free_udp_port

_ROOT = Path(__file__).resolve().parents[1]


def _wait_for(pred: object, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if pred():  # type: ignore[operator]
            return True
        time.sleep(0.05)
    return False


@pytest.mark.integration
def test_csv_and_tlog_flushed_while_running_and_readable_after_kill9(tmp_path: Path) -> None:
    port = free_udp_port()
    csv, tlog = tmp_path / "run.csv", tmp_path / "run.tlog"
    started: list[subprocess.Popen[bytes]] = []
    try:
        sim = subprocess.Popen([sys.executable, "-m", "ipi_mav", "sim", "--port", str(port),
                                "--realtime", "--duration-s", "60",
                                "--ready-file", str(tmp_path / "sim.ready")],
                               stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=_ROOT)
        started.append(sim)
        assert _wait_for(lambda: (tmp_path / "sim.ready").exists(), 30.0)
        ap = subprocess.Popen([sys.executable, "-m", "ipi_mav", "autopilot", "--sim",
                               f"udpout:127.0.0.1:{port}", "--realtime", "--depth-steps", "0:20",
                               "--duration-s", "60", "--csv", str(csv), "--tlog", str(tlog)],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=_ROOT)
        started.append(ap)
        assert _wait_for(lambda: csv.exists() and csv.stat().st_size > 2000, 30.0)
        sizes = [(csv.stat().st_size, tlog.stat().st_size)]
        for _ in range(2):  # the files keep growing on disk while the run goes on
            time.sleep(1.5)
            sizes.append((csv.stat().st_size, tlog.stat().st_size))
        assert all(b[0] > a[0] and b[1] > a[1] for a, b in itertools.pairwise(sizes))
        ap.kill()  # SIGKILL: no handler, no close, no final flush
        ap.wait(timeout=10)
        at_kill = (csv.stat().st_size, tlog.stat().st_size)
    finally:
        for p in started:
            if p.poll() is None:
                p.kill()
                p.wait(timeout=10)
    assert at_kill[0] >= sizes[-1][0] and at_kill[1] >= sizes[-1][1]
    log = RunLog.from_csv(csv)  # a cut-short last row is dropped, every other row parses
    assert len(log) >= 30  # 10 Hz control rows for >= 3 s of real time
    t = log.time_s
    assert all(b > a for a, b in itertools.pairwise(t))
    records = list(read_tlog(tlog))
    kinds = {m.get_type() for _t, m in records}
    assert {"HIL_SENSOR", "HIL_ACTUATOR_CONTROLS"} <= kinds
    stamps = [ts for ts, _m in records]
    assert all(b >= a for a, b in itertools.pairwise(stamps))
    assert stamps[-1] / 1e6 >= t[-1] - 1.0  # the tlog reaches as far as the CSV


def test_parameter_file_written_atomically(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = tmp_path / "vehicle.parm"
    store = ParamStore(path=path)
    store.set("IPI_ZETA", 0.9)
    good = path.read_text()
    assert load_param_file(path)["IPI_ZETA"] == pytest.approx(0.9)

    def fail(*_a: object) -> None:
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "replace", fail)
    with pytest.raises(ConfigError, match="cannot write parameter file"):
        store.save()
    assert path.read_text() == good
    assert sorted(p.name for p in tmp_path.iterdir()) == ["vehicle.parm"]


def test_results_written_atomically(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import numpy as np

    from ipi_mav.autopilot.runlog import RUNLOG_COLUMNS

    res = tmp_path / "summary.json"
    atomic_write_text(res, '{"ok": 1}\n')
    runlog = RunLog(**{c: np.zeros(3) for c in RUNLOG_COLUMNS})  # type: ignore[arg-type]
    runlog.to_csv(tmp_path / "run.csv")
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir()}

    def fail(*_a: object) -> None:
        raise OSError(5, "I/O error")

    monkeypatch.setattr(os, "replace", fail)
    with pytest.raises(OSError):
        atomic_write_text(res, '{"ok": 2}\n')
    with pytest.raises(OSError):
        runlog.to_csv(tmp_path / "run.csv")
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir()} == before
