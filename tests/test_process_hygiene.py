"""Process hygiene (issue 14 item 6), on real processes: children end with their parent, a
failed run keeps what it wrote and says why, SIGTERM is Ctrl-C, no temp files are left.

Every run is real time at x1 for a few seconds on loopback, every port chosen by the kernel
(``up --gcs udpin:127.0.0.1:0``), every wait bounded; what a test starts it ends by PID.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from ipi_mav.fileio import pid_alive

ROOT = Path(__file__).resolve().parents[1]
_ENV = {**os.environ, "PYTHONPATH": str(ROOT)}


def _start(argv: list[str], cwd: Path) -> subprocess.Popen[str]:
    return subprocess.Popen([sys.executable, "-m", "ipi_mav", *argv], cwd=cwd, env=_ENV,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _wait_for(cond: object, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if callable(cond) and cond():
            return
        time.sleep(0.05)
    raise AssertionError(f"{what} within {timeout_s:g} s")


def _child_pids(out: Path) -> dict[str, int]:
    """The children's PIDs from the ready files in the run's work directory."""
    pids: dict[str, int] = {}
    for ready in out.glob(".ipi-mav-run-*/*.ready"):
        with contextlib.suppress(OSError, ValueError, KeyError):  # not written yet
            pids[ready.stem] = int(json.loads(ready.read_text())["pid"])
    return pids


@pytest.fixture
def procs() -> Iterator[list[int]]:
    """PIDs to end (SIGKILL) if a test fails half-way."""
    pids: list[int] = []
    yield pids
    for pid in pids:
        if pid_alive(pid):
            os.kill(pid, signal.SIGKILL)


def _dead_pid() -> int:
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait(timeout=30)
    return p.pid


def _run_argv(out: Path) -> list[str]:
    return ["run", "--realtime", "--vehicle", "ipdt", "--kp", "0.0506", "--dead-time", "6",
            "--sim-rate-hz", "20", "--depth-steps", "0:20,1:22", "--duration-s", "600",
            "--no-plot", "--out", str(out)]


def _start_run(tmp_path: Path, procs: list[int]) -> tuple[subprocess.Popen[str], Path,
                                                          dict[str, int]]:
    out = tmp_path / "out"
    run = _start(_run_argv(out), tmp_path)
    procs.append(run.pid)
    _wait_for(lambda: {"sim", "autopilot"} <= set(_child_pids(out)) or run.poll() is not None,
              60.0, "the children were not ready")
    assert run.poll() is None, run.communicate(timeout=10)
    pids = _child_pids(out)
    procs.extend(pids.values())
    _wait_for(lambda: any(out.glob(".ipi-mav-run-*/run.csv")), 20.0, "no run.csv")

    def truth_rows() -> int:  # the sim's streamed temp file (flushed every 25 rows)
        return max((len(p.read_text().splitlines())
                    for p in out.glob(".ipi-mav-run-*/.truth.*.tmp.csv")), default=0)

    _wait_for(lambda: truth_rows() > 2, 60.0, "no truth rows flushed")  # some flight
    return run, out, pids


def test_kill_9_of_run_ends_sim_and_autopilot(tmp_path: Path, procs: list[int]) -> None:
    run, _out, pids = _start_run(tmp_path, procs)
    os.kill(run.pid, signal.SIGKILL)
    run.communicate(timeout=30)
    t0 = time.monotonic()
    _wait_for(lambda: not any(pid_alive(p) for p in pids.values()), 10.0,
              f"children {pids} outlived their parent")
    # SIGTERM from the kernel when the parent died: they stop as on a clean stop
    assert time.monotonic() - t0 < 10.0


def test_sigterm_to_run_is_ctrl_c_and_keeps_the_flight(tmp_path: Path, procs: list[int]) -> None:
    run, out, pids = _start_run(tmp_path, procs)
    run.send_signal(signal.SIGTERM)
    _stdout, stderr = run.communicate(timeout=30)
    assert run.returncode == 143, stderr
    assert not any(pid_alive(p) for p in pids.values())
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "failed" and "interrupted" in summary["reason"]
    for name in ("run.csv", "run.tlog", "truth.csv", "sim.err", "autopilot.err"):
        assert (out / name).is_file(), name
    assert len((out / "run.csv").read_text().splitlines()) > 2
    assert not list(out.glob(".*")), list(out.glob(".*"))  # no work dir, no temp file


def test_a_dead_child_keeps_the_run_and_summary_says_why(tmp_path: Path,
                                                         procs: list[int]) -> None:
    run, out, pids = _start_run(tmp_path, procs)
    os.kill(pids["sim"], signal.SIGKILL)
    _stdout, stderr = run.communicate(timeout=30)
    assert run.returncode == 3
    lines = stderr.strip().splitlines()
    assert len(lines) == 1 and "sim" in lines[0] and "SIGKILL" in lines[0], stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "failed"
    failed = summary["failed_child"]
    assert failed["child"] == "sim" and failed["pid"] == pids["sim"]
    assert failed["signal"] == "SIGKILL" and failed["exit_code"] == -9
    assert "stderr_last_line" in failed
    # the evidence is kept: the log, the tlog, the truth rows the killed sim had written
    for name in ("run.csv", "run.tlog", "truth.csv", "sim.err", "autopilot.err"):
        assert (out / name).is_file(), name
    truth = (out / "truth.csv").read_text().splitlines()
    assert truth[0].startswith("time_s,") and len(truth) > 2
    assert not list(out.glob(".*")), list(out.glob(".*"))
    assert not pid_alive(pids["autopilot"])


def _start_up(tmp_path: Path, procs: list[int], *extra: str) -> tuple[subprocess.Popen[str],
                                                                      dict[str, int]]:
    up = _start(["up", "--gcs", "udpin:127.0.0.1:0", "--out", str(tmp_path / "up"), *extra],
                tmp_path)
    procs.append(up.pid)
    assert up.stdout is not None
    line = ""
    deadline = time.monotonic() + 60.0
    while "autopilot pid" not in line and time.monotonic() < deadline and up.poll() is None:
        line = up.stdout.readline()
    words = line.split()
    assert "autopilot" in words, (line, up.poll())
    pids = {"sim": int(words[words.index("sim") + 2]),
            "autopilot": int(words[words.index("autopilot") + 2].rstrip(","))}
    procs.extend(pids.values())
    time.sleep(1.0)
    return up, pids


def test_kill_9_of_up_ends_both_and_stale_temps_go_on_the_next_start(
        tmp_path: Path, procs: list[int]) -> None:
    params = tmp_path / "vehicle.parm"
    dead = _dead_pid()
    stale = [tmp_path / f".vehicle.{dead}-0.tmp.parm", tmp_path / "up" / f".truth.{dead}-1.tmp.csv"]
    (tmp_path / "up").mkdir()
    for p in stale:
        p.write_text("left by a kill -9\n")
    mine = tmp_path / f".vehicle.{os.getpid()}-7.tmp.parm"  # a live writer's: kept
    mine.write_text("in use\n")
    up, pids = _start_up(tmp_path, procs, "--params", str(params))
    assert not any(p.exists() for p in stale)
    assert mine.exists()
    os.kill(up.pid, signal.SIGKILL)
    up.communicate(timeout=30)
    _wait_for(lambda: not any(pid_alive(p) for p in pids.values()), 10.0,
              f"children {pids} outlived up")
    out = tmp_path / "up"
    # they stopped as on SIGTERM: the truth moved into place, the logs closed
    assert (out / "truth.csv").is_file() and (out / "run.csv").is_file()
    assert not list(out.glob(".*.tmp*"))


def test_a_sim_killed_under_up_leaves_truth_csv_not_a_temp_file(tmp_path: Path,
                                                               procs: list[int]) -> None:
    up, pids = _start_up(tmp_path, procs)
    out = tmp_path / "up"

    def truth_rows() -> int:  # the streamed (flushed every 25 rows) temp file of the sim
        return max((len(p.read_text().splitlines()) for p in out.glob(".truth.*.tmp.csv")),
                   default=0)

    _wait_for(lambda: truth_rows() > 2, 60.0, "no truth rows flushed")
    os.kill(pids["sim"], signal.SIGKILL)
    _stdout, stderr = up.communicate(timeout=30)
    assert up.returncode == 3 and "sim" in stderr and "SIGKILL" in stderr, stderr
    truth = (out / "truth.csv").read_text().splitlines()
    assert truth[0].startswith("time_s,") and len(truth) > 2
    assert not list(out.glob(".*.tmp*"))
    assert not pid_alive(pids["autopilot"])
