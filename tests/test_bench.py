"""The benchmark itself runs and reports every figure (issue 8); no timed assertions.

``ipi-mav bench --quick --json`` is run as a user would run it; the test checks
the report's structure and that every figure is a finite positive number, and
a few relations that hold whatever the load (a lockstep cycle cannot be shorter
than the raw round trip it contains; percentiles are ordered; the cycle is the
inverse of the real-time factor at 100 Hz).
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from typing import Any

import pytest

from ipi_mav.errors import ConfigError
from ipi_mav.experiments.bench import REQUIRED_KEYS, BenchConfig

pytestmark = pytest.mark.bench


def _positive(x: Any) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) and x > 0


@pytest.fixture(scope="module")
def report() -> dict[str, Any]:
    proc = subprocess.run(
        [sys.executable, "-m", "ipi_mav", "bench", "--quick", "--json", "--no-progress"],
        capture_output=True, text=True, timeout=280, check=False)
    assert proc.returncode == 0, proc.stderr[-2000:]
    data: dict[str, Any] = json.loads(proc.stdout)
    return data


def test_required_keys_have_finite_positive_medians_and_spread(report: dict[str, Any]) -> None:
    for key in REQUIRED_KEYS:
        fig = report[key]
        for stat in ("median", "p10", "p90"):
            assert _positive(fig[stat]), (key, stat, fig)
        assert fig["p10"] <= fig["median"] <= fig["p90"], (key, fig)
        assert len(fig["trials"]) == report["config"]["trials"]
        assert all(_positive(v) for v in fig["trials"]), (key, fig)


def test_every_other_figure_is_reported(report: dict[str, Any]) -> None:
    for name, d in report["codec_us"].items():
        assert _positive(d["median"]), name
    assert set(report["codec_us"]) == {
        "encode_hil_sensor", "decode_hil_sensor",
        "encode_hil_actuator_controls", "decode_hil_actuator_controls"}
    for key in ("autopilot_latency_us", "autopilot_latency_inprocess_us",
                "realtime_period_error_us", "realtime_lateness_us",
                "realtime_period_error_spin5ms_us"):
        d = report[key]
        assert _positive(d["p50"]) and _positive(d["p99"]), (key, d)
        assert d["p50"] <= d["p99"], (key, d)
    rt = report["realtime_period_error_us"]
    # one trial per --quick run; on Linux the kernel stamps each arrival (no spinning receiver)
    assert len(rt["trial_p99"]) == report["config"]["realtime_trials"]
    assert rt["receiver"] == ("kernel timestamps" if sys.platform.startswith("linux") else "spin")
    links = report["link_delay_error_us"]
    assert set(links) == {"1ms", "10ms", "100ms"}
    for d in links.values():
        assert math.isfinite(d["p50"]) and math.isfinite(d["p99"]) and d["p50"] <= d["p99"]
        assert d["n"] > 0
    for key in ("sweep_per_min", "sweep_programs_per_min"):
        sw = report[key]
        assert _positive(sw["workers_1"]) and _positive(sw["workers_2"]), key
    for role in ("sim", "autopilot", "echo", "realtime_sim", "bench"):
        assert _positive(report["rss_mb"][role]), role
    for t in report["targets"].values():
        assert isinstance(t["met"], bool) and math.isfinite(t["value"])
    m = report["machine"]
    assert m["nproc"] >= 1 and m["python"].count(".") == 2


def test_figures_are_physically_consistent(report: dict[str, Any]) -> None:
    # each lockstep cycle contains one UDP round trip between two processes
    for cycle, raw in zip(report["lockstep_cycle_us"]["trials"], report["raw_rtt_us"]["trials"],
                          strict=True):
        assert cycle > raw
    # 100 Hz exchange: cycle [us] = 1e6 / (100 * RTF)
    for cycle, rtf in zip(report["lockstep_cycle_us"]["trials"],
                          report["lockstep_rtf"]["trials"], strict=True):
        assert cycle == pytest.approx(1e4 / rtf, rel=1e-9)
    # the sim-measured round trip includes the autopilot's processing
    assert report["lockstep_sim_rtt_us"]["median"] > report["raw_rtt_us"]["p10"] * 0.5
    # the numpy reference model is slower than the fast scalar one
    assert report["model_step_reference_us"]["median"] > report["model_step_us"]["median"]
    # the in-process loop without the codec does less work than the one through bytes
    assert report["inprocess_direct_cpu_rtf"]["median"] > report["inprocess_cpu_rtf"]["median"]
    assert isinstance(report["lockstep_timeouts"], int)
    # the per-process split adds up to the in-flight CPU of both shells
    for total, sim, ap in zip(report["lockstep_cpu_in_flight_per_cycle_us"]["trials"],
                              report["lockstep_sim_cpu_per_cycle_us"]["trials"],
                              report["lockstep_ap_cpu_per_cycle_us"]["trials"], strict=True):
        assert _positive(sim) and _positive(ap)
        assert total == pytest.approx(sim + ap, rel=1e-9)


def test_the_sim_on_the_numba_step_is_measured_beside_the_default(
        report: dict[str, Any]) -> None:
    pytest.importorskip("numba")
    for key in ("lockstep_numba_rtf", "lockstep_numba_cycle_over_raw",
                "lockstep_numba_sim_cpu_per_cycle_us", "lockstep_numba_ap_cpu_per_cycle_us"):
        fig = report[key]
        assert _positive(fig["median"]) and len(fig["trials"]) == report["config"]["trials"]
    assert _positive(report["rss_mb"]["sim_numba"])
    assert "lockstep_rtf >= 100, sim on the numba model" in report["targets"]


def test_the_lockstep_trials_are_flown_again_with_the_receive_spin_off(
        report: dict[str, Any]) -> None:
    for key in ("lockstep_nospin_rtf", "lockstep_nospin_sim_cpu_per_cycle_us",
                "lockstep_nospin_ap_cpu_per_cycle_us"):
        fig = report[key]
        assert _positive(fig["median"]) and len(fig["trials"]) == report["config"]["trials"]
    # the command-line options reached both programs over their setup files: neither spun
    assert report["lockstep_nospin_spin_off"] is True


def test_the_full_bench_flies_the_lockstep_trial_a_demo_flies() -> None:
    """60 s trials: the sim's default is then numba (when installed), as for ``ipi-mav
    run`` flights of 60 s or more and the demo; the other step is flown beside it."""
    from sim.vehicles.npsauv.model_backend import NUMBA_DEFAULT_MIN_S

    assert BenchConfig().lockstep_sim_s == NUMBA_DEFAULT_MIN_S
    assert BenchConfig.quick_config().lockstep_sim_s < NUMBA_DEFAULT_MIN_S


def test_bad_settings_are_refused() -> None:
    with pytest.raises(ConfigError, match="trials"):
        BenchConfig(trials=1)
    with pytest.raises(ConfigError, match="lockstep_sim_s"):
        BenchConfig(lockstep_sim_s=math.nan)


def test_issue19_figures_and_ratios(report: dict[str, Any]) -> None:
    for key in ("inprocess_logs_rtf", "inprocess_logs_cpu_per_cycle_us"):
        assert _positive(report[key]["median"]), key
    assert report["lockstep_placement"]["placement"] in ("free", "shared", "split", "none")
    r = report["ratios"]
    for key in ("lockstep_cycle_over_raw", "lockstep_rtf_p90_over_p10",
                "programs_cpu_over_inprocess_logs", "inprocess_rtf"):
        assert _positive(r[key]), key
    assert report["machine"]["cpu_model"]
