"""Theory beside measurement: the stability rule on known signals, and predictions that agree
with the control core's margins (the envelope of the simulated loop crosses 1 where the
closed-form critical dead time says it should)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ipi_mav.control.analysis import critical_dead_time_s
from ipi_mav.control.ipdt import PAPER_BENCHMARK, IpdtModel
from ipi_mav.control.predict import classify_stability, predict_point
from ipi_mav.control.tuning import tune_ipi
from ipi_mav.errors import ConfigError

T = np.arange(0.0, 900.0, 0.1)
R = np.ones_like(T)


def _osc(sigma_per_s: float, amp: float = 0.5) -> np.ndarray:
    """1 + amp e^{sigma t} cos(0.07 t): a step response with one oscillatory mode."""
    return 1.0 + amp * np.exp(sigma_per_s * T) * np.cos(0.07 * T)


@pytest.mark.parametrize(("sigma", "stable", "reason"), [
    (-0.02, True, "settled"),       # decays below the 2 % band well before the last third
    (-0.0015, True, "decaying"),    # rho = e^{-0.45} = 0.64
    (0.0, False, "sustained"),      # constant amplitude: a limit cycle / marginal loop
    (0.0008, False, "growing"),     # rho = e^{0.24} = 1.27
    (0.006, False, "diverged"),     # leaves 10 |A| within the record
])
def test_rule_on_known_envelopes(sigma: float, stable: bool, reason: str) -> None:
    v = classify_stability(T, _osc(sigma), R, step_time_s=0.0, step=1.0)
    assert (v.stable, v.reason) == (stable, reason)
    if reason in ("decaying", "growing"):
        # the envelope ratio of one mode is e^{sigma * 300 s} (thirds of 900 s), to a sample
        assert v.envelope_ratio == pytest.approx(math.exp(sigma * 300.0), rel=0.03)


def test_rule_ignores_the_record_before_the_step() -> None:
    y = np.where(T < 100.0, 0.0, 1.0)  # sat at 0 before a step to 1 at 100 s: settled at once
    r = np.where(T < 100.0, 0.0, 1.0)
    assert classify_stability(T, y, r, step_time_s=100.0, step=1.0).reason == "settled"
    y_bad = y + np.where(T > 600.0, 1.0, 0.0) * np.sin(T)  # oscillation late: not settled
    assert not classify_stability(T, y_bad, r, step_time_s=100.0, step=1.0).stable


def test_rule_rejects_bad_input() -> None:
    with pytest.raises(ConfigError, match="step must be non-zero"):
        classify_stability(T, R, R, step_time_s=0.0, step=0.0)
    with pytest.raises(ConfigError, match="one length"):
        classify_stability(T, R[:-1], R, step_time_s=0.0, step=1.0)
    with pytest.raises(ConfigError, match="at least 6 samples"):
        classify_stability(T, R, R, step_time_s=899.8, step=1.0)
    nan = R.copy()
    nan[-1] = math.nan
    assert classify_stability(T, nan, R, step_time_s=0.0, step=1.0).reason == "diverged"


def test_benchmark_prediction_matches_the_margins() -> None:
    t = tune_ipi(PAPER_BENCHMARK, zeta=0.7, k=1.0)
    d_crit = critical_dead_time_s(PAPER_BENCHMARK, t)
    assert d_crit == pytest.approx(16.0697, abs=1e-3)
    p = predict_point(PAPER_BENCHMARK, t, dead_time_s=6.0, step=0.5, duration_s=890.0)
    assert p.critical_link_delay_s == pytest.approx(d_crit - 6.0 - 0.05)
    assert p.delay_margin_s == pytest.approx(d_crit - 6.05)
    assert p.stable and p.sim_stable and p.sim_reason == "settled"
    assert 4.0 < p.overshoot_pct < 6.0 and p.peak_u_rad < math.radians(20.0)
    # the simulated (sampled, saturating) loop and the continuous margin theory agree on
    # the boundary: the envelope ratio crosses 1 within 1 % of d_crit - T/2
    ratios = {}
    for d in (15.0, 15.6, 16.4, 17.0):
        q = predict_point(PAPER_BENCHMARK, t, dead_time_s=d, step=0.5, duration_s=890.0,
                          u_limit=None)
        ratios[d] = q.envelope_ratio
        assert q.stable is (d < d_crit - 0.05)
        assert q.sim_stable is (d < d_crit - 0.05)
    lo, hi = 15.6, 16.4
    x = lo + (hi - lo) * (0 - math.log(ratios[lo])) / (math.log(ratios[hi]) - math.log(ratios[lo]))
    assert x == pytest.approx(d_crit - 0.05, rel=0.01)


def test_saturation_turns_instability_into_a_limit_cycle() -> None:
    t = tune_ipi(PAPER_BENCHMARK, zeta=0.7, k=1.0)
    lin = predict_point(PAPER_BENCHMARK, t, dead_time_s=17.0, step=0.5, duration_s=890.0,
                        u_limit=None)
    sat = predict_point(PAPER_BENCHMARK, t, dead_time_s=17.0, step=0.5, duration_s=890.0)
    assert not lin.sim_stable and not sat.sim_stable
    assert sat.peak_u_rad == pytest.approx(math.radians(20.0))
    assert sat.overshoot_pct < lin.overshoot_pct  # bounded by the stern-plane limit


def test_prediction_scales_with_the_step_while_linear() -> None:
    m = IpdtModel(kp=0.5888, dead_time_s=11.47)  # the NPS AUV II's identified model
    t = tune_ipi(m, zeta=0.7, wn_rad_s=0.03)
    a = predict_point(m, t, dead_time_s=11.47, step=1.0, duration_s=1000.0)
    b = predict_point(m, t, dead_time_s=11.47, step=2.0, duration_s=1000.0)
    assert a.peak_u_rad < math.radians(20.0) and b.peak_u_rad < math.radians(20.0)
    assert b.overshoot_pct == pytest.approx(a.overshoot_pct, rel=1e-9)
    assert b.iae == pytest.approx(2.0 * a.iae, rel=1e-9)
    assert a.critical_link_delay_s == pytest.approx(24.5704 - 11.47 - 0.05, abs=1e-3)
    with pytest.raises(ConfigError, match="dead_time_s"):
        predict_point(m, t, dead_time_s=-1.0, step=1.0, duration_s=10.0)
