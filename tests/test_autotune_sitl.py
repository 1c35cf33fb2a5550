"""Auto-tune on the whole vehicle (issue 18): through ``ipi-mav up`` and a pymavlink ground
station, and through a lockstep link with delay.

* ``ipi-mav up --speedup 20``, zero link delay (and, slow, ``--link-delay-ms 1000``: d
  then includes the 2 s round trip): MAV_CMD_DO_AUTOTUNE_ENABLE starts it, the
  ``Autotune:`` STATUSTEXTs and NAMED_VALUE_FLOATs come, the identified Kp and d are
  within 10 % and 15 % of ``ipi-mav identify``'s (the tangent method, the paper's: Kp
  0.5888 m/s/rad, d 11.47 s, the vehicle profile's constants, which
  ``tests/test_autopilot_core.py`` re-identifies), the parameter file holds them and the
  previous values in ATUN_OLD_*, all in under 100 s of wall time. Real time: if the
  machine did not keep time (measured from the vehicle's sim-time stamps against the wall
  clock) the test skips and says by how much.
* Lockstep, a 2 s loop delay (1 s each way): the identified d grows by the delay within
  10 % (``tools/autotune_delays.py`` makes the whole table of docs/autotune.md).
"""

from __future__ import annotations

import re
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
from gcs_emulator import MavClient, free_ports, interrupt

from ipi_mav.autopilot.core import NPSAUV_DEAD_TIME_S, NPSAUV_KP_M_S_PER_RAD
from ipi_mav.autopilot.params import load_param_file

ROOT = Path(__file__).resolve().parents[1]
SPEEDUP = 20.0


@pytest.mark.integration
@pytest.mark.parametrize("link_ms", [0, pytest.param(1000, marks=pytest.mark.slow)])
def test_autotune_through_up_and_a_pymavlink_ground_station(tmp_path: Path,
                                                            link_ms: int) -> None:
    (listen,) = free_ports(1)
    params = tmp_path / "vehicle.parm"
    argv = [sys.executable, "-m", "ipi_mav", "up", "--speedup", f"{SPEEDUP:g}",
            "--gcs", f"udpin:127.0.0.1:{listen}", "--params", str(params),
            "--out", str(tmp_path / "up")]
    if link_ms:  # the simulator link's emulator: 2 x link_ms of loop delay
        argv += ["--link-delay-ms", str(link_ms)]
    loop_delay_s = 2e-3 * link_ms
    with subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                          cwd=ROOT) as proc:
        client = None
        try:
            client = MavClient(f"udpout:127.0.0.1:{listen}")
            client.connect(timeout_s=60)
            client.wait_type("HEARTBEAT", 10.0, lambda m: m.custom_mode == 2
                             and m.base_mode & 128)  # ALT_HOLD, armed
            mark = client.mark()
            t0 = time.monotonic()
            ack = client.command(212, 1)  # MAV_CMD_DO_AUTOTUNE_ENABLE, start
            assert ack.result == 0  # ACCEPTED (ArduPlane answers so, then reports)
            try:
                end = client.wait_type("STATUSTEXT", 150.0, lambda m: m.text.startswith(
                    ("Autotune: done", "Autotune: failed")))
            except TimeoutError:
                _skip_if_slow(client.seen[mark:], time.monotonic() - t0)
                raise
            wall_s = time.monotonic() - t0
            if end.text.startswith("Autotune: done"):  # the values follow the text
                client.wait_type("NAMED_VALUE_FLOAT", 10.0, lambda m: m.name == "ATUN_TI")
            named = [m for m in client.seen[mark:] if m.get_type() == "NAMED_VALUE_FLOAT"
                     and m.name.startswith("ATUN_")]
            nvf = {m.name: m for m in named}
            texts = client.texts_since(mark)
        finally:
            if client is not None:
                client.close()
            interrupt(proc)
    starts = [m for m in texts if m.startswith("Autotune: started")]
    assert starts, texts
    phases = [m for m in texts if m.startswith("Autotune:")]
    print(f"\nauto-tune through up x{SPEEDUP:g}: {wall_s:.1f} s wall; {phases}")
    assert end.text.startswith("Autotune: done"), texts
    # sim time of the experiment (NAMED_VALUE_FLOAT time_boot_ms is sim time) over wall time
    sim_s = (nvf["ATUN_KP"].time_boot_ms - named[0].time_boot_ms) / 1e3
    done = re.match(r"Autotune: done Kp=([-\d.e]+) d=([\d.e]+) Kc=([-\d.e]+) Ti=([\d.e]+)",
                    end.text)
    assert done is not None, end.text
    saved = load_param_file(params)
    kp, d = saved["IPI_KP"], saved["IPI_DEAD_T"]
    assert float(done.group(1)) == pytest.approx(kp, rel=1e-3)
    assert saved["ATUN_OLD_KP"] == pytest.approx(NPSAUV_KP_M_S_PER_RAD, rel=1e-6)
    assert saved["ATUN_OLD_DEAD_T"] == pytest.approx(NPSAUV_DEAD_TIME_S, rel=1e-6)
    assert nvf["ATUN_KP"].value == pytest.approx(kp, rel=1e-6)
    assert nvf["ATUN_D"].value == pytest.approx(d, rel=1e-6)
    factor = sim_s / wall_s
    print(f"identified Kp {kp:.4f} (identify {NPSAUV_KP_M_S_PER_RAD}), d {d:.2f} s "
          f"(identify {NPSAUV_DEAD_TIME_S}); {sim_s:.0f} s of sim time, x{factor:.1f}")
    if factor < 0.8 * SPEEDUP and link_ms:  # the link holds wall time: d depends on it
        pytest.skip(f"the machine did not keep time: x{factor:.1f} instead of x{SPEEDUP:g}")
    assert kp == pytest.approx(NPSAUV_KP_M_S_PER_RAD, rel=0.10)
    assert d == pytest.approx(NPSAUV_DEAD_TIME_S + loop_delay_s, rel=0.15)
    if wall_s >= 100.0:
        if factor < 0.8 * SPEEDUP:
            pytest.skip(f"the machine did not keep time: about x{factor:.1f} instead of "
                        f"x{SPEEDUP:g} ({wall_s:.0f} s wall)")
        pytest.fail(f"auto-tune took {wall_s:.0f} s of wall time (>= 100 s)")


@pytest.mark.slow  # two 330 s lockstep flights; tools/autotune_delays.py flies them too
def test_autotune_through_a_delayed_lockstep_link_absorbs_the_delay() -> None:
    sys.path.insert(0, str(ROOT / "tools"))
    try:
        from autotune_delays import flight  # type: ignore[import-not-found]
    finally:
        sys.path.pop(0)
    base = flight(0.0, autotune=True, step=False)
    delayed = flight(2.0, autotune=True, step=False)
    grow = delayed["dead_time_s"] - base["dead_time_s"]
    assert grow == pytest.approx(2.0, rel=0.10), (base, delayed)


@pytest.mark.slow  # two 900 s lockstep flights (~35-70 s wall each); the tool flies them too
@pytest.mark.timeout(900)  # a loaded machine: up to a few minutes a flight
def test_at_5_s_of_loop_delay_the_auto_tuned_step_keeps_its_design_the_untuned_does_not() -> None:
    """Issue 18's must-show at 5 s (docs/autotune.md, delay table, k form IPI_K 0.16):
    the auto-tuned 10 m step within 5 points of the overshoot its own model predicts,
    the untuned loop's more than 5 points off its design. (At 2 s both are within 5
    points on this vehicle: its own 11.5 s dead time dominates; the docs give the figures.)"""
    sys.path.insert(0, str(ROOT / "tools"))
    try:
        from autotune_delays import flight  # type: ignore[import-not-found]
    finally:
        sys.path.pop(0)
    tuned = flight(5.0, autotune=True)
    assert tuned["autotune_text"].startswith("Autotune: done"), tuned
    assert tuned["settling_s"] is not None, tuned  # settled: stable
    assert abs(tuned["overshoot_pct"] - tuned["design_overshoot_pct"]) <= 5.0, tuned
    untuned = flight(5.0, autotune=False)
    assert untuned["settling_s"] is not None, untuned
    assert abs(untuned["overshoot_pct"] - untuned["design_overshoot_pct"]) > 5.0, untuned


def _skip_if_slow(seen: list[Any], wall_s: float) -> None:
    """Skip (with the measured factor) when the sim ran slower than 0.8 x SPEEDUP: the
    messages' ``time_boot_ms`` is sim time."""
    stamps = [int(m.time_boot_ms) for m in seen if hasattr(m, "time_boot_ms")]
    if len(stamps) < 2:
        return
    factor = (max(stamps) - min(stamps)) / 1e3 / wall_s
    if factor < 0.8 * SPEEDUP:
        pytest.skip(f"the machine did not keep time: the sim ran x{factor:.1f} instead of "
                    f"x{SPEEDUP:g} ({wall_s:.0f} s wall), the auto-tune's 280 s of sim time "
                    "did not fit the wait")
