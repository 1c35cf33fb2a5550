"""The bench's ratio rows and issue 19's targets, from a made-up result (no timing)."""

from __future__ import annotations

import math
from typing import Any

import pytest

from ipi_mav.experiments.bench.ratios import issue19_rows, issue19_targets, ratio_figures


def _fig(median: float, p10: float, p90: float) -> dict[str, float]:
    return {"median": median, "p10": p10, "p90": p90}


def test_ratios_divide_figures_of_the_same_run() -> None:
    res: dict[str, Any] = {
        "lockstep_rtf": _fig(60.0, 50.0, 70.0),
        "lockstep_cycle_over_raw": _fig(3.5, 3.0, 4.0),
        "lockstep_cpu_in_flight_per_cycle_us": _fig(300.0, 290.0, 310.0),
        "lockstep_spin_per_cycle_us": _fig(60.0, 50.0, 70.0),
        "inprocess_logs_cpu_per_cycle_us": _fig(200.0, 190.0, 210.0),
        "inprocess_logs_rtf": _fig(50.0, 45.0, 55.0),
        "inprocess_rtf": _fig(160.0, 150.0, 170.0),
        "lockstep_placement": {"placement": "split", "source": "measured",
                               "cycle_us": {"shared": 250.0, "split": 50.0}},
        "lockstep_spin_window_us": {"sim": 40.0, "autopilot": 0.0},
        "realtime_period_error_us": {"p50": 100.0, "p99": 400.0},
    }
    r = ratio_figures(res)
    assert r["programs_cpu_over_inprocess_logs"] == pytest.approx(1.5)
    assert r["programs_cpu_without_spin_over_inprocess_logs"] == pytest.approx(1.2)
    assert r["lockstep_rtf_p90_over_p10"] == pytest.approx(1.4)
    res["ratios"] = r
    t = issue19_targets(res)
    assert t["lockstep_rtf >= 60 (default install)"] == (60.0, 60.0, True)
    assert t["realtime period error p99 < 500 us (issue 19)"][0] == 400.0
    labels = [a for a, _ in issue19_rows(res)]
    assert any("placement" in a for a in labels)


def test_missing_parts_give_nan_not_an_error() -> None:
    r = ratio_figures({})
    assert math.isnan(r["programs_cpu_over_inprocess_logs"])
    assert issue19_rows({}) == []
