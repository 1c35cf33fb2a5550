"""Faults and load (issue 7): kill -9 and restart, 20 % loss and reordering (the ground-station
flood: tests/test_gcs_flood.py).

Already covered elsewhere and not repeated here:

* kill -9 of the **simulator** mid-run, a new one on the same port flown from its
  t = 0 by the same autopilot: ``tests/test_e2e.py::
  test_autopilot_speaks_first_again_to_a_restarted_simulator`` (this file adds
  the autopilot's side of it: its simulator-link failsafe fires and clears).
* SIGSTOP/SIGCONT of either process with a bit-identical lockstep CSV, tlog
  and truth: ``tests/test_e2e.py::test_lockstep_is_bit_identical_whatever_the_wall_clock``
  (the autopilot's simulator-link failsafe fires during the sim's pause and,
  as ``tests/test_failsafe.py`` shows in memory, resumes exactly).

Processes run on free loopback ports, bounded in wall time, and are ended by PID.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from ipi_mav.autopilot.core import AutopilotCore
from ipi_mav.autopilot.modes import Mode
from ipi_mav.autopilot.schedule import parse_depth_steps
from ipi_mav.autopilot.vehicle_state import VehicleState
from ipi_mav.link.core import Direction, DirectionConfig, LinkConfig, make_core
from ipi_mav.mavlink import hil
from ipi_mav.mavlink.codec import MavCodec
from ipi_mav.mavlink.transport import free_udp_port

_ROOT = Path(__file__).resolve().parents[1]
M = mavlink2


def _wait_for(pred: Callable[[], bool], timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(0.05)
    return False


def _start(args: list[str], *, stderr: Any = subprocess.DEVNULL) -> subprocess.Popen[bytes]:
    return subprocess.Popen([sys.executable, "-m", "ipi_mav", *args], stdout=subprocess.DEVNULL,
                            stderr=stderr, cwd=_ROOT)


def _end(procs: list[subprocess.Popen[bytes]]) -> None:
    for p in procs:
        if p.poll() is None:
            p.kill()
            p.wait(timeout=10)


# ====================================================================== kill -9 and restart
@pytest.mark.integration
def test_kill9_autopilot_sim_goes_neutral_and_a_restarted_autopilot_flies_on(
        tmp_path: Path) -> None:
    """Real time: the sim's watchdog neutralises the planes, a new autopilot is adopted."""
    port = free_udp_port()
    procs: list[subprocess.Popen[bytes]] = []
    err = (tmp_path / "sim.err").open("wb")
    try:
        sim = _start(["sim", "--port", str(port), "--realtime", "--duration-s", "9", "--verbose",
                      "--ready-file", str(tmp_path / "ready"),
                      "--summary-json", str(tmp_path / "sim.json")], stderr=err)
        procs.append(sim)
        assert _wait_for(lambda: (tmp_path / "ready").exists(), 30.0)
        ap_args = ["autopilot", "--sim", f"udpout:127.0.0.1:{port}", "--realtime",
                   "--depth-steps", "0:25"]
        first = _start([*ap_args, "--csv", str(tmp_path / "a.csv")])
        procs.append(first)
        assert _wait_for(lambda: (tmp_path / "a.csv").exists()
                         and (tmp_path / "a.csv").stat().st_size > 3000, 30.0)
        first.kill()  # kill -9 mid-run
        first.wait(timeout=10)
        time.sleep(2.0)  # > the sim's 1 s actuator watchdog
        second = _start([*ap_args, "--stats-json", str(tmp_path / "b.json")])
        procs.append(second)
        assert sim.wait(timeout=60) == 0  # the sim ran to its end with the new autopilot
        second.terminate()
        assert second.wait(timeout=30) == 0
    finally:
        _end(procs)
        err.close()
    log = (tmp_path / "sim.err").read_text()
    assert "actuators to neutral (silence_action)" in log
    b = json.loads((tmp_path / "b.json").read_text())
    assert b["sensor_messages"] > 100 and b["core"]["sim_resets"] == 0  # joined mid-run
    summary = json.loads((tmp_path / "sim.json").read_text())
    assert summary["steps"] == 900


@pytest.mark.integration
def test_kill9_sim_autopilot_failsafe_fires_and_clears_on_restart(tmp_path: Path) -> None:
    """The autopilot's side of a simulator crash: sim_link failsafe, then resume."""
    port = free_udp_port()
    procs: list[subprocess.Popen[bytes]] = []
    try:
        sim1 = _start(["sim", "--port", str(port), "--ready-file", str(tmp_path / "r1")])
        procs.append(sim1)
        assert _wait_for(lambda: (tmp_path / "r1").exists(), 30.0)
        ap = _start(["autopilot", "--sim", f"udpout:127.0.0.1:{port}", "--depth-steps", "0:20",
                     "--csv", str(tmp_path / "a.csv"), "--stats-json", str(tmp_path / "ap.json")])
        procs.append(ap)
        # flying (the CSV is flushed every second), not merely started: under load the
        # autopilot's imports can outlast any fixed sleep, and a sim killed before the first
        # exchange is no crash mid-run
        assert _wait_for(lambda: (tmp_path / "a.csv").exists()
                         and (tmp_path / "a.csv").stat().st_size > 3000, 30.0)
        sim1.kill()
        sim1.wait(timeout=10)
        time.sleep(1.5)  # > FS_SIM_TIMEOUT (1 s of wall time)
        sim2 = _start(["sim", "--port", str(port), "--duration-s", "3",
                       "--ready-file", str(tmp_path / "r2")])
        procs.append(sim2)
        assert sim2.wait(timeout=60) == 0
        ap.terminate()
        assert ap.wait(timeout=30) == 0
    finally:
        _end(procs)
    s = json.loads((tmp_path / "ap.json").read_text())
    assert s["failsafe"]["sim_link_losses"] >= 1
    assert s["core"]["sim_resets"] == 1


# ====================================================================== 20 % loss and reordering
def _fly_through_link(loss: float, reorder: float, *, seed: int = 3,
                      sim_s: float = 200.0) -> dict[str, float]:
    """NPS AUV II SITL (real time, speed-up 10) <-> link emulator core <-> AutopilotCore.

    All three are sans-IO cores driven by one virtual wall clock (1 ms ticks),
    so the run is exact and fast: the real-time semantics (the sim keeps
    stepping, a lost answer means the last command is held, a late one is
    dropped as stale) without sockets or sleeps.
    """
    from sim.core import SimConfig, SimCore
    from sim.sitl_core import SitlConfig, SitlCore

    sitl = SitlCore(SimCore(SimConfig(seed=seed)),
                    SitlConfig(mode="realtime", speedup=10.0, duration_s=sim_s))
    state = VehicleState(mode=Mode.ALT_HOLD, armed=True)
    ap = AutopilotCore(state=state, schedule=parse_depth_steps("0:25"))
    direction = DirectionConfig(delay_s=0.002, loss=loss, reorder=reorder,
                                reorder_delay_s=0.004 if reorder else 0.0)
    link = make_core(LinkConfig(up=direction, down=direction, seed=seed))
    sim_codec = MavCodec(system_id=hil.SIM_SYSTEM_ID, component_id=hil.SIM_COMPONENT_ID)
    ap_codec = MavCodec(system_id=1, component_id=1)
    up, down = Direction.UP, Direction.DOWN
    now = 0.0
    last_hello = -1.0
    for _ in range(round(sim_s / 10.0 * 1000) + 20_000):
        if sitl.finished:
            break
        now += 0.001
        if ap.stats.sensor_messages == 0 and now - last_hello > 0.2:
            link.push(up, ap_codec.encode(ap.heartbeat()), now)
            last_hello = now
        for d, data in link.pop_due(now):
            if d is up:
                for m in sim_codec.feed(data):
                    for out in sitl.handle(m, now_s=now):
                        link.push(down, sim_codec.encode(out), now)
            else:
                for m in ap_codec.feed(data):
                    for reply in ap.handle(m):
                        link.push(up, ap_codec.encode(reply), now)
        for out in sitl.poll(now_s=now):
            link.push(down, sim_codec.encode(out), now)
    recs = ap.drain_records()
    t = np.array([r.time_s for r in recs])
    z = np.array([r.true_depth_m for r in recs])
    z0, target = 20.0, 25.0
    step = target - z0
    outside = np.nonzero(np.abs(z - target) > 0.05 * step)[0]
    tail = z[t > t[-1] - 40.0]
    stats = link.stats().to_dict()
    return {
        "overshoot_pct": float((np.max(z) - target) / step * 100.0),
        "settling_s": float(t[outside[-1]]) if len(outside) else 0.0,
        "final_error_m": float(abs(tail.mean() - target)),
        "tail_std_m": float(tail.std()),
        "stale": float(sitl.stats.stale_actuators),
        "applied": float(sitl.stats.actuators_applied),
        "steps": float(sitl.stats.steps),
        "dropped_up": float(stats["up"]["dropped_loss"]) if "up" in stats
        and "dropped_loss" in stats["up"] else math.nan,
    }


def test_20pct_loss_and_reordering_on_the_sim_link_loop_stays_stable() -> None:
    clean = _fly_through_link(0.0, 0.0)
    lossy = _fly_through_link(0.2, 0.2)
    print(f"\nno loss: {clean}")
    print(f"20 % loss + 20 % reorder: {lossy}")
    # the loss was real: about 36 % of the round trips fail (1 - 0.8^2), plus stale answers
    assert lossy["applied"] < 0.75 * clean["applied"]
    assert lossy["stale"] > 0
    for run in (clean, lossy):
        assert run["final_error_m"] < 0.25  # converged to the 25 m target
        assert run["tail_std_m"] < 0.1  # and steady there: no limit cycle
        assert run["overshoot_pct"] < 30.0
        assert 0.0 < run["settling_s"] < 190.0
    # the degradation is small: held commands for a lost 10 ms step are a tiny extra delay
    assert abs(lossy["overshoot_pct"] - clean["overshoot_pct"]) < 5.0
    assert abs(lossy["settling_s"] - clean["settling_s"]) < 50.0


# ====================================================================== ground-station flood
# The flood (20 000 valid messages/s of every kind, with a baseline that says whether the
# machine kept time) is tests/test_gcs_flood.py (issue 14 item 5); it replaces the
# 10 000/s test that stood here.
