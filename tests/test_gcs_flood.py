"""A flood of valid messages on the ground-station port of ``ipi-mav up`` (issue 14 item 5).

The issue: 20 000 PARAM_REQUEST_LIST/s (or PARAM_SET/s with ``--params``) for 10 s made
the kernel drop the real ground station's heartbeats, the GCS failsafe disarmed and the
sensor interval p99 reached 216-459 ms; 20 000 REQUEST_MESSAGE/s let 7 heartbeats
through in 10 s; 1 000 mode changes/s gave 4 434 STATUSTEXT.

Here ``ipi-mav up`` runs in real time with ``--params``; a ground station (system 255,
the GCS failsafe's SYSID_MYGCS) sends its heartbeat every second and reads the
telemetry; a stranger (system 200, its own socket) sends 20 000 valid messages/s of
every kind in turn (PARAM_REQUEST_LIST, PARAM_SET, REQUEST_MESSAGE, SET_MODE, its own
HEARTBEAT) for 3 s, with 2 s without flood before and after (``tools/flood.py``, which
also runs the 10-s figures of ``docs/reliability.md``).

Must hold: armed throughout, no GCS failsafe, the vehicle's heartbeat and telemetry
rate held, the p99 of the sensor intervals during the flood under the nominal period
+ 2 ms, the port's budget at work (datagrams dropped and counted, the ground
station's heartbeats noted all the same), the parameter file written at most once a
second. The machine must keep time for this to mean anything: if the sensor interval
p99 without the flood (before or after it) is already over nominal + 2 ms, or the
flooder could not send 80 % of its rate, the test is skipped with the measured figures;
on fewer than 3 CPUs the timing half is reported, not judged (see the test).
ArduPilot's rules followed: ``libraries/GCS_MAVLink/GCS_Param.cpp`` (one queued
parameter transfer per channel, paced), ``GCS.h`` / ``GCS_Common.cpp`` (the 30-entry
STATUSTEXT queue, oldest overwritten, 5-s prune).
"""

from __future__ import annotations

import importlib.util
import os
import sys
from pathlib import Path
from typing import Any

import pytest

_ROOT = Path(__file__).resolve().parents[1]
RATE_HZ = 20_000.0
MARGIN_MS = 2.0


def _tool() -> Any:
    path = _ROOT / "tools" / "flood.py"
    spec = importlib.util.spec_from_file_location("ipi_mav_flood_tool", path)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.integration
def test_a_flood_of_20000_valid_messages_per_s_keeps_the_vehicle_armed_and_on_time(
        tmp_path: Path) -> None:
    flood = _tool()
    r = flood.run_flood("mix", rate_hz=RATE_HZ, flood_s=3.0, baseline_s=2.0, after_s=2.0,
                        params=True, work=tmp_path)
    b, f, a = r["baseline"], r["flood"], r["after"]
    nominal = f["nominal_ms"]
    print(f"\n{flood._line(r)}\nhost {r['cpu']}, load {r['load_avg']:.1f}")
    if f["flood_rate_hz"] < 0.8 * RATE_HZ:
        pytest.skip(f"the flooder sent only {f['flood_rate_hz']}/s of {RATE_HZ:g}/s "
                    f"(load {r['load_avg']:.1f}, {r['cpu']})")
    assert r["up_exit"] == 0, r["up_stderr_tail"]
    # still armed, never a GCS failsafe, the vehicle's heartbeat held
    assert f["armed_throughout"] and a["armed_throughout"]
    assert r["gcs_losses"] == 0 and r["sim_link_losses"] == 0
    assert f["heartbeats"] >= int(f["seconds"]) - 1
    port = r["port"]
    intake = port["intake"]
    # the budget at work: most of the flood read and dropped, counted; the ground
    # station's heartbeats found behind it and noted
    assert intake["dropped"] > 0.5 * f["flood_sent"]
    assert intake["late_heartbeats"] >= 1
    # one parameter-list transfer at a time; STATUSTEXT limited; the file debounced
    lists = port["param_lists"]  # (the flooder is the only client asking)
    assert lists["started"] - lists["completed"] <= 1 and lists["merged"] > 10 * lists["started"]
    assert f["statustext"] <= 20 + 10 * f["seconds"] + 5
    assert port["statustext"]["suppressed"] > 0
    assert port["param_held_saves"] <= f["seconds"] + a["seconds"] + 3
    # The timing half: only on a machine that can run the flooder, the sim and the
    # autopilot at once (each keeps a CPU busy or wakes 100 times a second) and kept time
    # without the flood. On 2 CPUs the flooder takes one and the vehicle's two processes
    # share the other (measured in CI at load 3: p99 32 ms): reported, not asserted.
    quiet = max(b["interval_p99_ms"], a["interval_p99_ms"])
    cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    if cpus is None or cpus < 3:
        pytest.skip(f"timing not judged on {cpus} CPUs for 3 busy processes: flood p99 "
                    f"{f['interval_p99_ms']:.1f} ms, telemetry {f['telemetry_hz']:.1f} Hz "
                    f"(before {b['telemetry_hz']:.1f}), nominal {nominal:.2f} ms ({r['cpu']}, "
                    f"load {r['load_avg']:.1f}); the safety half above passed")
    if not quiet < nominal + MARGIN_MS:
        pytest.skip(f"the machine did not keep time without the flood: sensor interval p99 "
                    f"{quiet:.1f} ms against a nominal {nominal:.2f} ms (load "
                    f"{r['load_avg']:.1f}, {r['cpu']})")
    # the control loop kept its period: the p99 of the flood's sensor intervals
    assert f["intervals"] >= 0.8 * f["seconds"] * 1e3 / nominal
    assert f["interval_p99_ms"] < nominal + MARGIN_MS
    # the telemetry rate held (the streamed messages, not the replies)
    assert f["telemetry_hz"] >= 0.9 * b["telemetry_hz"]
