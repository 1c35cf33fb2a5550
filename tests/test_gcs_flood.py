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
flooder could not send 80 % of its rate, or a control phase (the same sends to a socket
of the station's own: the flooder's work without the flood) already left less than 1 ms
of the margin, the test is skipped with the measured figures; a missed timing target is
flown once more before it fails (a burst of host noise), the safety half asserted on each
run (see ``_timing``).
ArduPilot's rules followed: ``libraries/GCS_MAVLink/GCS_Param.cpp`` (one queued
parameter transfer per channel, paced), ``GCS.h`` / ``GCS_Common.cpp`` (the 30-entry
STATUSTEXT queue, oldest overwritten, 5-s prune).
"""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path
from typing import Any

import pytest

from ipi_mav.autopilot.run_stats import AutopilotRunStats
from ipi_mav.fileio import json_text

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


def test_the_tool_reads_the_recent_intervals_of_the_stats_file() -> None:
    # (the stats file as the shell writes it: end_us, whole µs of the monotonic clock)
    flood = _tool()
    st = AutopilotRunStats()
    st.cycle_s.extend([0.010, 0.011, 0.012, 0.013, 0.014])
    st.last_sensor_wall_s = 100.0
    stats = json.loads(json_text(st.as_dict(), inline_lists=True))
    assert stats["sensor_interval_recent"]["end_us"][-2:] == [99_986_000, 100_000_000]
    assert flood._span_p99(stats, 99.98, 100.0) == (14.0, 2)  # the last two intervals
    assert flood._span_p99(stats, 0.0, 50.0)[1] == 0


@pytest.mark.integration
def test_a_flood_of_20000_valid_messages_per_s_keeps_the_vehicle_armed_and_on_time(
        tmp_path: Path) -> None:
    flood = _tool()
    missed: list[str] = []
    for attempt in (1, 2):  # the timing half gets one retry (a burst of host noise)
        work = tmp_path / f"attempt-{attempt}"
        work.mkdir()
        r = flood.run_flood("mix", rate_hz=RATE_HZ, flood_s=3.0, baseline_s=2.0, after_s=2.0,
                            params=True, work=work, control_s=2.0)
        print(f"\n{flood._line(r)}\nhost {r['cpu']}, load {r['load_avg']:.1f}")
        _check_safety(r)
        verdict, why = _timing(r)
        if verdict == "met":
            return
        if verdict == "skip":
            pytest.skip(why)
        missed.append(f"attempt {attempt}: {why}")
        print(f"timing target missed, {why}")
    pytest.fail("; ".join(missed))


def _check_safety(r: dict[str, Any]) -> None:
    """The safety half: asserted on every run, whatever the machine's timing."""
    f, a = r["flood"], r["after"]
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


def _timing(r: dict[str, Any]) -> tuple[str, str]:
    """The timing half: ``("met", "")``, ``("skip", why)`` or ``("missed", why)``.

    Judged only where the machine kept time without the flood, and with the flooder's own
    work alone. The control phase sends the same frames at the same rate from the same
    loop to a socket of the station's own (tools/flood.py, "sink"): the host's timing with
    a busy flooder and no flood. On a VM a busy vCPU delays the other vCPU's wake-ups
    (2-vCPU AMD EPYC: p99 0.36 -> 2.4 ms for an 8 ms sleep), and on 2 CPUs the vehicle's
    two processes share one while the flooder takes the other (CI at load 3 measured the
    flood's p99 at 32 ms): so the target is judged only if the control left 1 ms of the
    2 ms margin; otherwise the figures go into the skip reason.
    """
    b, c, f, a = r["baseline"], r["control"], r["flood"], r["after"]
    nominal = f["nominal_ms"]
    quiet = max(b["interval_p99_ms"], a["interval_p99_ms"])
    if not quiet < nominal + MARGIN_MS:
        return "skip", (f"the machine did not keep time without the flood: sensor interval "
                        f"p99 {quiet:.1f} ms against a nominal {nominal:.2f} ms (load "
                        f"{r['load_avg']:.1f}, {r['cpu']})")
    if not c["interval_p99_ms"] < nominal + MARGIN_MS - 1.0:
        return "skip", (f"the machine did not keep time with the flooder's work alone "
                        f"(control, same sends to a sink): p99 {c['interval_p99_ms']:.1f} ms "
                        f"against a nominal {nominal:.2f} ms; flood p99 "
                        f"{f['interval_p99_ms']:.1f} ms, telemetry {f['telemetry_hz']:.1f} Hz "
                        f"(before {b['telemetry_hz']:.1f}) ({r['cpu']}, load "
                        f"{r['load_avg']:.1f}); the safety half passed")
    # the control loop kept its period (the p99 of the flood's sensor intervals) and the
    # telemetry rate held (the streamed messages, not the replies)
    if (f["intervals"] >= 0.8 * f["seconds"] * 1e3 / nominal
            and f["interval_p99_ms"] < nominal + MARGIN_MS
            and f["telemetry_hz"] >= 0.9 * b["telemetry_hz"]):
        return "met", ""
    return "missed", (f"flood p99 {f['interval_p99_ms']:.2f} ms (control "
                      f"{c['interval_p99_ms']:.2f}, nominal {nominal:.2f}, target < "
                      f"{nominal + MARGIN_MS:.2f}), {f['intervals']} intervals in "
                      f"{f['seconds']:.1f} s, telemetry {f['telemetry_hz']:.1f} Hz (before "
                      f"{b['telemetry_hz']:.1f}) ({r['cpu']}, load {r['load_avg']:.1f})")


def _phase(p99_ms: float, telemetry_hz: float = 61.0, intervals: int = 300) -> dict[str, Any]:
    return {"interval_p99_ms": p99_ms, "nominal_ms": 10.0, "telemetry_hz": telemetry_hz,
            "intervals": intervals, "seconds": 3.0}


def test_the_timing_half_is_judged_only_when_the_control_left_margin() -> None:
    def run(base: float, control: float, flood: float, **kw: Any) -> dict[str, Any]:
        return {"baseline": _phase(base), "control": _phase(control),
                "flood": _phase(flood, **kw), "after": _phase(base), "cpu": "test",
                "load_avg": 0.0}

    assert _timing(run(10.5, 10.6, 11.4)) == ("met", "")
    verdict, why = _timing(run(10.5, 10.6, 12.3))
    assert verdict == "missed" and "flood p99 12.30 ms" in why
    assert _timing(run(10.5, 10.6, 11.4, telemetry_hz=40.0))[0] == "missed"
    assert _timing(run(10.5, 10.6, 11.4, intervals=100))[0] == "missed"
    # the host, not the port: a noisy control or a noisy baseline is a skip, not a verdict
    assert _timing(run(10.5, 11.2, 13.0))[0] == "skip"
    assert _timing(run(12.5, 10.6, 11.0))[0] == "skip"
