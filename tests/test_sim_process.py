"""``ipi-mav sim``: the shell in-process over a scripted transport, and as an OS process on a
free loopback port driven by a minimal codec driver.

The driver plays the autopilot: it speaks first (HEARTBEAT), answers every HIL_SENSOR
with one HIL_ACTUATOR_CONTROLS echoing its time_usec, and answers a repeated HIL_SENSOR
by repeating its answer (as a lockstep autopilot must).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from ipi_mav.cli import main
from ipi_mav.mavlink import hil
from ipi_mav.mavlink.codec import MavCodec, mavlink2
from ipi_mav.mavlink.pressure import pressure_to_depth_m
from ipi_mav.mavlink.transport import UdpTransport
from sim.core import SimConfig
from sim.sitl import TRUTH_CSV_COLUMNS, SimProcess, SimProcessConfig, SimSummary
from sim.sitl_core import SitlConfig

Msg = mavlink2.MAVLink_message


def _start_sim(tmp_path: Path, *extra: str) -> tuple[subprocess.Popen[str], int]:
    ready = tmp_path / "ready.json"
    proc = subprocess.Popen(
        [sys.executable, "-m", "ipi_mav", "sim", "--port", "0", "--ready-file", str(ready),
         *extra],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    deadline = time.monotonic() + 20.0
    while not ready.exists():
        if proc.poll() is not None or time.monotonic() > deadline:
            proc.kill()
            out, err = proc.communicate(timeout=10)
            pytest.fail(f"sim did not become ready: rc={proc.returncode} {out} {err}")
        time.sleep(0.01)
    info = json.loads(ready.read_text())
    assert info["pid"] == proc.pid and info["host"] == "127.0.0.1"
    assert info["endpoint"] == f"udpout:127.0.0.1:{info['port']}"
    return proc, int(info["port"])


def _finish(proc: subprocess.Popen[str], *, terminate: bool) -> tuple[str, str]:
    if terminate:
        proc.send_signal(signal.SIGTERM)
    try:
        out, err = proc.communicate(timeout=15)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, err = proc.communicate(timeout=10)
        pytest.fail(f"sim did not stop: {out} {err}")
    return out, err


class Driver:
    """A minimal lockstep autopilot over UDP: P depth control on the stern plane."""

    def __init__(self, port: int, *, setpoint_m: float = 21.0) -> None:
        self.codec = MavCodec(system_id=1, component_id=1)
        self.tr = UdpTransport(peer=("127.0.0.1", port))
        self.setpoint_m = setpoint_m
        self.answers: dict[int, bytes] = {}
        self.sensor_times: list[int] = []
        self.depths: list[float] = []
        self.types: list[str] = []
        self.duplicates = 0
        self.heartbeats: list[Msg] = []

    def close(self) -> None:
        self.tr.close()

    def hello(self) -> None:
        self.tr.send(self.codec.encode(self.codec.mav.heartbeat_encode(
            mavlink2.MAV_TYPE_SUBMARINE, mavlink2.MAV_AUTOPILOT_GENERIC, 0, 0, 4)))

    def exchange(self, cycles: int, *, pause_at: int | None = None, pause_s: float = 0.0,
                 timeout_s: float = 5.0) -> int:
        """Answer up to ``cycles`` new HIL_SENSOR messages; return how many were answered."""
        n = 0
        while n < cycles:
            got = self.tr.recv(timeout_s)
            if got is None:
                return n  # the sim ended (duration) or went silent
            for m in self.codec.feed(got[0]):
                self.types.append(m.get_type())
                if m.get_type() == "HEARTBEAT":
                    self.heartbeats.append(m)
                if m.get_type() != "HIL_SENSOR":
                    continue
                t = int(m.time_usec)
                if t in self.answers:  # a re-sent question: repeat the answer, do not step
                    self.duplicates += 1
                    self.tr.send(self.answers[t])
                    continue
                if pause_at is not None and n == pause_at:
                    time.sleep(pause_s)  # a stalled autopilot (the sim times out, re-sends)
                depth = pressure_to_depth_m(m.abs_pressure)
                self.sensor_times.append(t)
                self.depths.append(depth)
                stern = max(-0.3, min(0.3, 0.1 * (self.setpoint_m - depth)))
                data = self.codec.encode(hil.actuator_command_to_msg(
                    hil.HilCommand(stern_rad=stern, prop_rpm=636.6), time_usec=t))
                self.answers[t] = data
                self.tr.send(data)
                n += 1
        return n


@pytest.mark.integration
def test_lockstep_over_udp_then_sigterm(tmp_path: Path) -> None:
    # a generous timeout: on a crowded machine a 1 s stall would re-send (and be correct)
    proc, port = _start_sim(tmp_path, "--seed", "3", "--lockstep-timeout-s", "10")
    driver = Driver(port)
    try:
        driver.hello()
        t0 = time.perf_counter()
        assert driver.exchange(200) == 200
        wall = time.perf_counter() - t0
    finally:
        driver.close()
        out, err = _finish(proc, terminate=True)
    assert proc.returncode == 0, err
    # PX4's rule: one sensor message per answer, sim time advancing one period each
    assert driver.sensor_times == [10_000 * i for i in range(200)]
    assert driver.duplicates == 0
    assert driver.types.count("HIL_STATE_QUATERNION") >= 49  # 25 Hz of sim time
    hb = driver.heartbeats[0]
    assert hb.type == mavlink2.MAV_TYPE_ONBOARD_CONTROLLER
    assert hb.get_srcComponent() == hil.SIM_COMPONENT_ID
    assert abs(driver.depths[0] - 20.0) < 0.01  # the default initial depth, through pressure
    assert "listening on udpin:127.0.0.1:" in out
    assert "stopped on request" in out and "steps" in out and "RTT median" in out
    print(f"\nlockstep over UDP: {wall / 200 * 1e6:.0f} µs per cycle with this driver")


def _start_truth_sim(tmp_path: Path, name: str) -> tuple[subprocess.Popen[str], int, Path]:
    csv = tmp_path / f"{name}.csv"
    sub = tmp_path / name
    sub.mkdir()
    proc, port = _start_sim(sub, "--seed", "11", "--duration-s", "1.5", "--truth-rate-hz",
                            "50", "--truth-csv", str(csv), "--lockstep-timeout-s", "0.3")
    return proc, port, csv


def _drive_truth_sim(proc: subprocess.Popen[str], port: int, csv: Path, *,
                     pause_at: int | None = None,
                     stop_sim_at: int | None = None) -> tuple[str, Driver]:
    driver = Driver(port)
    try:
        driver.hello()
        done = 0
        if stop_sim_at is not None:
            done = driver.exchange(stop_sim_at)
            os.kill(proc.pid, signal.SIGSTOP)  # the sim is paused mid-run
            time.sleep(0.5)
            os.kill(proc.pid, signal.SIGCONT)
        # 1.5 s at 100 Hz: sensor messages t = 0 .. 1.49 s, then the sim ends by itself
        driver.exchange(150 - done, pause_at=pause_at, pause_s=0.7)
    finally:
        driver.close()
        out, err = _finish(proc, terminate=False)
    assert proc.returncode == 0, err
    assert "duration reached" in out
    return csv.read_text(), driver


@pytest.mark.integration
def test_lockstep_is_bit_identical_when_either_side_is_paused(tmp_path: Path) -> None:
    # start the three sims at once (start-up is the slow part), then fly them in turn
    sims = [_start_truth_sim(tmp_path, name) for name in ("plain", "stalled", "sigstop")]
    plain, d_plain = _drive_truth_sim(*sims[0])
    stalled, d_stalled = _drive_truth_sim(*sims[1], pause_at=60)
    stopped, _ = _drive_truth_sim(*sims[2], stop_sim_at=80)
    assert len(d_plain.sensor_times) == 150
    assert plain.count("\n") == 1 + 75  # header + 50 Hz over 1.5 s
    assert d_stalled.duplicates >= 1  # the sim timed out and re-sent while we stalled
    assert stalled == plain
    assert stopped == plain
    assert d_stalled.depths == d_plain.depths


def test_port_in_use_is_one_line_and_exit_3(capsys: pytest.CaptureFixture[str]) -> None:
    with UdpTransport() as busy:
        code = main(["sim", "--port", str(busy.port)])
    err = capsys.readouterr().err
    assert code == 3
    assert "port in use; choose another with --port" in err
    assert len(err.strip().splitlines()) == 1


def test_no_autopilot_is_a_bounded_wait(capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["sim", "--port", "0", "--connect-timeout-s", "0.3"])
    assert code == 3
    assert "no autopilot spoke" in capsys.readouterr().err


def test_bad_option_is_exit_2_naming_it(capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["sim", "--port", "0", "--rate-hz", "300"])
    assert code == 2
    assert "rate_hz=300" in capsys.readouterr().err


class ScriptedLink:
    """A transport whose far end is an in-process autopilot answering every HIL_SENSOR.

    ``stray`` datagrams from another address are delivered before each answer.
    """

    local_address = ("memory", 1)
    peer = ("memory", 2)

    def __init__(self, *, stray_every: int = 0) -> None:
        self.codec = MavCodec(system_id=1, component_id=1)
        self.inbox: list[tuple[bytes, tuple[str, int]]] = [
            (self.codec.encode(self.codec.mav.heartbeat_encode(12, 3, 0, 0, 4)), self.peer)]
        self.stray_every = stray_every
        self.sensors = 0
        self.sent_to: set[tuple[str, int] | None] = set()

    def send(self, data: bytes, addr: tuple[str, int] | None = None) -> None:
        self.sent_to.add(addr)
        for m in self.codec.feed(data):
            if m.get_type() != "HIL_SENSOR":
                continue
            self.sensors += 1
            if self.stray_every and self.sensors % self.stray_every == 0:
                stray = hil.actuator_command_to_msg(hil.HilCommand(stern_rad=0.3),
                                                    time_usec=m.time_usec)
                self.inbox.append((self.codec.encode(stray), ("127.0.0.1", 9)))
            depth = pressure_to_depth_m(m.abs_pressure)
            answer = hil.actuator_command_to_msg(
                hil.HilCommand(stern_rad=0.05 * (21.0 - depth), prop_rpm=636.6),
                time_usec=m.time_usec)
            self.inbox.append((self.codec.encode(answer), self.peer))

    def recv(self, timeout_s: float) -> tuple[bytes, tuple[str, int]] | None:
        return self.inbox.pop(0) if self.inbox else None

    def recv_all(self) -> list[tuple[bytes, tuple[str, int]]]:
        out, self.inbox = self.inbox, []
        return out

    def close(self) -> None:
        pass


def _in_process(tmp_path: Path, link: ScriptedLink) -> tuple[SimSummary, str]:
    tmp_path.mkdir(exist_ok=True)
    csv = tmp_path / "truth.csv"
    cfg = SimProcessConfig(port=0, sim=SimConfig(seed=5), truth_csv=csv,
                           sitl=SitlConfig(duration_s=1.0))
    proc = SimProcess(cfg, transport=link)
    summary = proc.run()
    text = csv.read_text()
    assert text.splitlines()[0] == ",".join(TRUTH_CSV_COLUMNS)
    return summary, text


def test_shell_runs_to_duration_and_writes_truth(tmp_path: Path) -> None:
    link = ScriptedLink()
    summary, text = _in_process(tmp_path, link)
    assert summary.steps == 100 and summary.sim_time_s == pytest.approx(1.0)
    assert not summary.failed and "duration reached" in summary.line()
    assert link.sensors == 100  # t = 0 .. 0.99 s
    assert link.sent_to == {link.peer}
    rows = [line.split(",") for line in text.splitlines()[1:]]
    assert len(rows) == 25  # 25 Hz, t = 0 .. 0.96 s
    assert float(rows[0][0]) == 0.0 and float(rows[1][0]) == pytest.approx(0.04)
    assert abs(float(rows[0][3]) - 20.0) < 1e-9  # depth_m starts at the initial depth


def test_shell_ignores_datagrams_from_other_addresses(tmp_path: Path) -> None:
    _, plain_text = _in_process(tmp_path / "a", ScriptedLink())
    noisy, noisy_text = _in_process(tmp_path / "b", ScriptedLink(stray_every=7))
    assert noisy.foreign_datagrams == 14
    assert noisy_text == plain_text  # a stray sender cannot steer the vehicle


@pytest.mark.parametrize(("argv", "needle"), [
    (["sim", "--port", "0", "--cpu", "4096"], "--cpu 4096 is not available"),
    (["autopilot", "--cpu", "4096"], "--cpu 4096 is not available"),
    (["sim", "--port", "0", "--realtime-spin-us", "soon"], "'soon' is not a number"),
    (["sim", "--port", "0", "--realtime-spin-us", "6000"], "out of range"),
    (["sim", "--port", "0", "--speculate", "maybe"], "--speculate"),
])
def test_performance_options_refuse_bad_values_in_one_line(
        argv: list[str], needle: str, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        code = main(argv)
        raise SystemExit(code)
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert needle in err
