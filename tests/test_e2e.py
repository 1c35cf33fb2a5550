"""End-to-end: the sim and the autopilot as two OS processes over real UDP on loopback.

Every process is started on free ports by :mod:`ipi_mav.experiments.runner`, bounded in wall time,
and stopped by its PID. Marked ``integration``.
"""

from __future__ import annotations

import hashlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from ipi_mav.autopilot.core import DepthLoopConfig
from ipi_mav.autopilot.runlog import RUNLOG_COLUMNS, RunLog
from ipi_mav.autopilot.schedule import parse_depth_steps
from ipi_mav.errors import ConfigError
from ipi_mav.experiments.runner import RunSpec, SitlProcesses, run_sitl
from ipi_mav.mavlink.tlog import read_tlog

pytestmark = pytest.mark.integration

_ROOT = Path(__file__).resolve().parents[1]
_MAVLOGDUMP = Path(sys.executable).parent / "mavlogdump.py"


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_depth_step_over_udp_reaches_target_and_writes_outputs(tmp_path: Path) -> None:
    """The paper's tuning on the NPS AUV II, a 5 m step, lockstep over UDP."""
    spec = RunSpec(schedule=parse_depth_steps("0:20,5:25"), duration_s=170.0, seed=3)
    res = run_sitl(spec, tmp_path / "out")
    names = sorted(p.name for p in (tmp_path / "out").iterdir())
    assert names == ["run.csv", "run.png", "run.tlog", "summary.json", "truth.csv"]
    s = json.loads(res.summary_path.read_text())
    assert s["steps"][0]["to_m"] == 25.0
    assert abs(s["steady_state_error_m"]) < 0.1  # inside the 2 % band of the 5 m step
    assert s["settling_s"] is not None and s["settling_s"] < 165.0
    assert 0.0 < s["overshoot_pct"] < 15.0
    assert 0.0 < s["peak_stern_deg"] <= 20.0
    # Lockstep: every sensor answered once, nothing lost, re-sent or stale.
    assert s["sim_steps"] == 170 * 100 + 1
    assert s["sim_timeouts"] == s["sim_stale_actuators"] == 0
    assert s["link_latency_us"]["median"] > 0.0 and s["realtime_factor"] > 1.0
    log = RunLog.from_csv(res.csv_path)
    assert len(log) == 170 * 10 + 1 and log.time_s[-1] == pytest.approx(170.0)
    assert (tmp_path / "out" / "run.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def _mavlogdump(tlog: Path, msg_type: str) -> list[str]:
    out = subprocess.run(
        [sys.executable, str(_MAVLOGDUMP), "--types", msg_type, str(tlog)],
        capture_output=True, text=True, timeout=60, check=True)
    return [line for line in out.stdout.splitlines() if msg_type in line]


def _run(tmp: Path, name: str, *, pause: str | None = None, hog: bool = False,
         duration_s: float = 45.0) -> tuple[Path, dict[str, object]]:
    """One lockstep run with optional SIGSTOP/SIGCONT of a process or a CPU hog beside it."""
    spec = RunSpec(schedule=parse_depth_steps("0:20,5:23"), duration_s=duration_s, seed=11)
    work = tmp / name
    hog_proc = (subprocess.Popen([sys.executable, "-c", "while True: pass"])
                if hog else None)
    try:
        with SitlProcesses(spec, work, duration_s=duration_s) as procs:
            if pause is not None:
                pid = procs.pids()[pause]
                time.sleep(0.15)  # into the run (45 s of sim last about 0.5 s of wall time or more)
                os.kill(pid, signal.SIGSTOP)
                time.sleep(1.5)  # longer than the sim's 1 s lockstep timeout: it re-sends
                os.kill(pid, signal.SIGCONT)
            procs.wait_autopilot(120.0)
            procs.wait_sim(10.0)
    finally:
        if hog_proc is not None:
            hog_proc.kill()
            hog_proc.wait(timeout=10)
    sim = json.loads((work / "sim.json").read_text())
    ap = json.loads((work / "autopilot.json").read_text())
    return work, {"sim": sim, "ap": ap}


def test_lockstep_is_bit_identical_whatever_the_wall_clock(tmp_path: Path) -> None:
    """Same seed: identical CSV, tlog and truth, with a CPU hog, or either process paused."""
    runs = {name: _run(tmp_path, name, pause=pause, hog=hog)
            for name, pause, hog in (("plain", None, False), ("hog", None, True),
                                     ("ap_paused", "autopilot", False),
                                     ("sim_paused", "sim", False))}
    # The pauses really happened mid-run and cost wall time only.
    ap_paused = runs["ap_paused"][1]
    assert ap_paused["sim"]["resends"] >= 1  # type: ignore[index]
    assert ap_paused["ap"]["duplicate_sensors"] >= 1  # type: ignore[index]
    sim_paused = runs["sim_paused"][1]
    assert sim_paused["ap"]["sensor_interval_us"]["max"] > 1.0e6  # type: ignore[index]
    for name in ("run.csv", "run.tlog", "truth.csv"):
        digests = {run: _sha(work / name) for run, (work, _stats) in runs.items()}
        assert len(set(digests.values())) == 1, (name, digests)
    # ... and the run is a real one: the dive toward the 23 m target has begun.
    log = RunLog.from_csv(runs["plain"][0] / "run.csv")
    assert len(log) == 45 * 10 + 1
    assert log.true_depth_m[-1] > 20.2 and max(log.stern_rad) > 0.05
    # A different seed gives different sensor noise, hence a different log.
    other, _ = _run(tmp_path, "seed12", duration_s=10.0)
    assert _sha(other / "run.csv") != _sha(runs["plain"][0] / "run.csv")


def test_the_sim_model_backend_changes_speed_not_bytes(tmp_path: Path) -> None:
    """``RunSpec.model_backend`` reaches the sim process (its summary names the backend it
    ran) and the python and numba steps fly byte-identical runs."""
    pytest.importorskip("numba")
    works = {}
    for backend in ("python", "numba"):
        spec = RunSpec(schedule=parse_depth_steps("0:20,2:22"), duration_s=10.0, seed=5,
                       model_backend=backend)
        res = run_sitl(spec, tmp_path / backend, plot=False)
        assert res.summary["sim_model_backend"] == backend
        works[backend] = tmp_path / backend
    for name in ("run.csv", "run.tlog", "truth.csv"):
        assert _sha(works["python"] / name) == _sha(works["numba"] / name), name
    with pytest.raises(ConfigError, match="model_backend='jit' is invalid"):
        RunSpec(schedule=parse_depth_steps("0:20"), duration_s=5.0, model_backend="jit")


def test_mavlogdump_reads_the_tlog_with_sim_time_stamps(tmp_path: Path) -> None:
    spec = RunSpec(schedule=parse_depth_steps("0:20"), duration_s=5.0, vehicle="ipdt")
    res = run_sitl(spec, tmp_path / "out", plot=False)
    records = list(read_tlog(res.tlog_path))
    sensors = [m for _t, m in records if m.get_type() == "HIL_SENSOR"]
    actuators = [(t, m) for t, m in records if m.get_type() == "HIL_ACTUATOR_CONTROLS"]
    assert len(sensors) == len(actuators) == 501
    # Stamps are sim time; each answer echoes the time_usec of its sensor message.
    assert [t for t, _m in actuators] == [m.time_usec for _t, m in actuators]
    assert actuators[-1][0] == 5_000_000
    dumped = _mavlogdump(res.tlog_path, "HIL_ACTUATOR_CONTROLS")
    assert len(dumped) == 501
    assert dumped[0].startswith("1970-01-01")  # sim time from the epoch, not the wall clock
    assert len(_mavlogdump(res.tlog_path, "HIL_SENSOR")) == 501


def test_run_cli_refuses_bad_input_with_one_line_and_no_output(tmp_path: Path) -> None:
    out = tmp_path / "out"
    proc = subprocess.run(
        [sys.executable, "-m", "ipi_mav", "run", "--depth-steps", "0:20,10:nan",
         "--out", str(out)], capture_output=True, text=True, timeout=60, cwd=_ROOT)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "depth_m=nan" in lines[0]
    assert not out.exists() or not any(out.iterdir())
    with pytest.raises(ConfigError, match="duration_s"):
        RunSpec(schedule=parse_depth_steps("0:20"), duration_s=-1.0)


def test_api_context_manager_and_stop_by_pid(tmp_path: Path) -> None:
    from ipi_mav.api import sitl

    with sitl(speedup=20.0, gcs=False, work_dir=tmp_path / "api",
              depth_loop=DepthLoopConfig()) as s:
        assert s.gcs_url is None and 0 < s.sim_port < 65536
        log = s.wait_for_sim_time(2.0, timeout_s=60.0)
        assert tuple(log.names) == RUNLOG_COLUMNS
        assert abs(log.depth_m[-1] - 20.0) < 0.5  # holding the start depth
        pids = s.pids
        assert s.alive()
    for pid in pids.values():
        with pytest.raises(ProcessLookupError):
            os.kill(pid, 0)


@pytest.mark.ipi_mav_sitl(speedup=20.0)
def test_pytest_fixture_serves_a_ground_station(ipi_mav_sitl: object) -> None:
    """The plugin's fixture; with the ground-station side, a pymavlink client sees ArduSub."""
    from ipi_mav.api import Sitl, gcs_available

    assert isinstance(ipi_mav_sitl, Sitl)
    ipi_mav_sitl.wait_for_sim_time(1.0, timeout_s=60.0)
    if not gcs_available():
        assert ipi_mav_sitl.gcs_url is None
        return
    from pymavlink import mavutil

    assert ipi_mav_sitl.gcs_url is not None
    master = mavutil.mavlink_connection(ipi_mav_sitl.gcs_url, source_system=255)
    try:
        hb = master.recv_match(type="HEARTBEAT", blocking=True, timeout=20)
        assert hb is not None
        assert hb.type == mavutil.mavlink.MAV_TYPE_SUBMARINE
        assert hb.autopilot == mavutil.mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
    finally:
        master.close()


def test_up_runs_until_sigint_and_stops_both_processes(tmp_path: Path) -> None:
    from ipi_mav.mavlink.transport import free_udp_port

    gcs = f"udpout:127.0.0.1:{free_udp_port()}"
    with subprocess.Popen(
            [sys.executable, "-m", "ipi_mav", "up", "--speedup", "10", "--gcs", gcs,
             "--out", str(tmp_path / "up")], stdout=subprocess.PIPE,
            stderr=subprocess.DEVNULL, text=True, cwd=_ROOT) as proc:
        try:
            assert proc.stdout is not None
            lines = []
            deadline = time.monotonic() + 60.0
            while time.monotonic() < deadline:
                line = proc.stdout.readline()
                if not line:
                    break
                lines.append(line)
                if "Ctrl-C stops both" in line:
                    break
            assert any("ground station" in ln for ln in lines), lines
            head = lines[0].split()
            pids = [int(head[head.index("pid") + 1]), int(head[head.index("pid", 4) + 1])]
            # It flies: the autopilot's log advances in sim time.
            csv = tmp_path / "up" / "run.csv"
            for _ in range(200):
                if csv.exists() and len(RunLog.from_csv(csv)) > 20:
                    break
                time.sleep(0.1)
            assert len(RunLog.from_csv(csv)) > 20
            proc.send_signal(signal.SIGINT)
            assert proc.wait(timeout=30) == 0
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait(timeout=10)
    for pid in pids:
        with pytest.raises(ProcessLookupError):
            os.kill(pid, 0)


def test_autopilot_speaks_first_again_to_a_restarted_simulator(tmp_path: Path) -> None:
    """kill -9 of the sim mid-run; a new sim on the same port is flown from its t = 0."""
    from ipi_mav.mavlink.transport import free_udp_port

    port = free_udp_port()
    started: list[subprocess.Popen[bytes]] = []

    def sim(name: str, *extra: str) -> subprocess.Popen[bytes]:
        ready = tmp_path / f"{name}.ready"
        p = subprocess.Popen([sys.executable, "-m", "ipi_mav", "sim", "--port", str(port),
                              "--ready-file", str(ready), *extra],
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=_ROOT)
        started.append(p)
        for _ in range(300):
            if ready.exists() or p.poll() is not None:
                break
            time.sleep(0.05)
        assert ready.exists()
        return p

    first = sim("a")
    stats = tmp_path / "ap.json"
    csv = tmp_path / "ap.csv"
    with subprocess.Popen([sys.executable, "-m", "ipi_mav", "autopilot", "--sim",
                           f"udpout:127.0.0.1:{port}", "--depth-steps", "0:20",
                           "--stats-json", str(stats), "--csv", str(csv)],
                          stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=_ROOT) as ap:
        try:
            # flying the first sim (control updates logged), however slow the machine is to
            # start the autopilot: not a fixed sleep (issue 14 item 9)
            deadline = time.monotonic() + 60.0
            while time.monotonic() < deadline and ap.poll() is None:
                if csv.exists() and len(RunLog.from_csv(csv)) > 5:
                    break
                time.sleep(0.05)
            assert len(RunLog.from_csv(csv)) > 5
            first.kill()
            first.wait(timeout=10)
            second = sim("b", "--duration-s", "3", "--summary-json", str(tmp_path / "b.json"))
            assert second.wait(timeout=60) == 0  # flown to its end by the same autopilot
            ap.send_signal(signal.SIGTERM)
            assert ap.wait(timeout=30) == 0
        finally:
            for p in (*started, ap):
                if p.poll() is None:
                    p.kill()
                    p.wait(timeout=10)
    s = json.loads(stats.read_text())
    assert s["core"]["sim_resets"] == 1
    assert json.loads((tmp_path / "b.json").read_text())["steps"] == 300
