"""Margins of L(s) = Kc (1 + 1/(Ti s)) Kp e^{-ds}/s: closed forms vs numerics and simulation."""

from __future__ import annotations

import cmath
import math

import control
import numpy as np
import pytest
from scipy.optimize import brentq

from ipi_mav.control.analysis import (
    critical_dead_time_s,
    delay_margin_s,
    gain_crossover_rad_s,
    ipi_margins,
    loop_margins,
    max_stable_k,
    phase_margin_deg,
)
from ipi_mav.control.ipdt import PAPER_BENCHMARK, IpdtModel
from ipi_mav.control.ipi import IpiConfig, IpiController
from ipi_mav.control.loopsim import simulate_ipdt_loop
from ipi_mav.control.tuning import IpiTuning, tune_ipi
from ipi_mav.errors import ConfigError


def _loop(model: IpdtModel, kc: float, ti_s: float, w: float) -> complex:
    s = 1j * w
    return kc * (1.0 + 1.0 / (ti_s * s)) * model.transfer(s)


CASES = [
    (PAPER_BENCHMARK, 1.2691, 30.52),
    (IpdtModel(kp=0.7918, dead_time_s=2.0), 0.053, 46.7),
    (IpdtModel(kp=-3.0, dead_time_s=0.1), -0.4, 2.0),
    (IpdtModel(kp=1.0, dead_time_s=0.0), 10.0, 0.05),
]


@pytest.mark.parametrize(("model", "kc", "ti"), CASES)
def test_crossover_closed_form_matches_root_finding(model: IpdtModel, kc: float, ti: float) -> None:
    wgc = gain_crossover_rad_s(model, kc=kc, ti_s=ti)
    assert abs(_loop(model, kc, ti, wgc)) == pytest.approx(1.0, rel=1e-12)
    numeric = brentq(lambda w: abs(_loop(model, kc, ti, w)) - 1.0, 1e-6, 1e6, xtol=1e-14)
    assert wgc == pytest.approx(numeric, rel=1e-9)


@pytest.mark.parametrize(("model", "kc", "ti"), CASES)
def test_phase_margin_matches_the_frequency_response(
    model: IpdtModel, kc: float, ti: float
) -> None:
    m = loop_margins(model, kc=kc, ti_s=ti)
    arg = cmath.phase(_loop(model, kc, ti, m.gain_crossover_rad_s))
    # PM = pi + arg L(j wgc), modulo 2 pi
    diff = (m.phase_margin_rad - (math.pi + arg)) % (2 * math.pi)
    assert min(diff, 2 * math.pi - diff) < 1e-10
    assert m.phase_margin_deg == pytest.approx(math.degrees(m.phase_margin_rad))
    assert m.delay_margin_s == pytest.approx(m.phase_margin_rad / m.gain_crossover_rad_s)


def test_delay_free_margins_agree_with_python_control() -> None:
    model = IpdtModel(kp=0.0506, dead_time_s=0.0)
    kc, ti = 1.2691, 30.52
    lsys = control.tf([kc * model.kp * ti, kc * model.kp], [ti, 0.0, 0.0])
    _, pm_deg, _, wgc = control.margin(lsys)  # gm, pm (deg), wcg, wcp (gain crossover)
    m = loop_margins(model, kc=kc, ti_s=ti)
    assert m.gain_crossover_rad_s == pytest.approx(wgc, rel=1e-6)
    assert m.phase_margin_deg == pytest.approx(pm_deg, rel=1e-6)


def test_kadam_tuning_crossover_formula() -> None:
    for zeta in (0.3, 0.7, 1.0, 2.0):
        t = tune_ipi(PAPER_BENCHMARK, zeta=zeta, wn_rad_s=0.04)
        wgc = gain_crossover_rad_s(PAPER_BENCHMARK, t)
        assert wgc == pytest.approx(0.04 * math.sqrt(2 * zeta**2 + math.sqrt(4 * zeta**4 + 1)))
        assert wgc == gain_crossover_rad_s(PAPER_BENCHMARK, kc=t.kc, ti_s=t.ti_s)


def test_critical_dead_time_puts_poles_on_the_imaginary_axis() -> None:
    """At d = d_crit, s = j wgc solves s^2 + Kp Kc (s + 1/Ti) e^{-ds} = 0."""
    t = tune_ipi(PAPER_BENCHMARK, zeta=0.7, k=1.0)
    m = ipi_margins(PAPER_BENCHMARK, t)
    s = 1j * m.gain_crossover_rad_s
    k = PAPER_BENCHMARK.kp * t.kc
    char = s * s + k * (s + 1.0 / t.ti_s) * cmath.exp(-m.critical_dead_time_s * s)
    assert abs(char) < 1e-12
    assert m.critical_dead_time_s == pytest.approx(6.0 + m.delay_margin_s)
    assert critical_dead_time_s(PAPER_BENCHMARK, t) == m.critical_dead_time_s
    assert critical_dead_time_s(PAPER_BENCHMARK.with_dead_time(1.0), t) == pytest.approx(
        m.critical_dead_time_s
    )
    assert delay_margin_s(PAPER_BENCHMARK, t) == m.delay_margin_s
    assert phase_margin_deg(PAPER_BENCHMARK, kc=t.kc, ti_s=t.ti_s) == m.phase_margin_deg
    assert m.stable


def _late_envelopes(tuning: IpiTuning, real_d: float, period_s: float) -> tuple[float, float]:
    ctl = IpiController(IpiConfig.from_tuning(tuning))
    res = simulate_ipdt_loop(
        PAPER_BENCHMARK, ctl, t_end_s=20 * period_s, dt_s=0.1, real_dead_time_s=real_d
    )
    err = np.abs(res.y - 1.0)
    t = res.time_s
    early = float(err[(t >= 10 * period_s) & (t < 15 * period_s)].max())
    late = float(err[t >= 15 * period_s].max())
    return early, late


def test_delay_margin_confirmed_by_simulation() -> None:
    """Real dead time 0.95 d_crit: the late oscillation decays; 1.05 d_crit: it grows.

    Measured on the benchmark (zeta = 0.7, k = 1, d_crit = 16.07 s): the error envelope
    over periods 15-20 is 0.33x that of periods 10-15 at 0.95 d_crit, 3.0x at 1.05 d_crit.
    """
    t = tune_ipi(PAPER_BENCHMARK, zeta=0.7, k=1.0)
    m = ipi_margins(PAPER_BENCHMARK, t)
    period = 2 * math.pi / m.gain_crossover_rad_s
    early, late = _late_envelopes(t, 0.95 * m.critical_dead_time_s, period)
    assert late < 0.6 * early
    early, late = _late_envelopes(t, 1.05 * m.critical_dead_time_s, period)
    assert late > 1.6 * early


def test_max_stable_k_closed_form_equals_bisection() -> None:
    for model in (PAPER_BENCHMARK, IpdtModel(kp=0.7918, dead_time_s=2.0)):
        for zeta in (0.5, 0.7, 1.2):
            lo, hi = 1e-3, 1e3
            for _ in range(80):
                mid = math.sqrt(lo * hi)
                if delay_margin_s(model, tune_ipi(model, zeta=zeta, k=mid)) > 0.0:
                    lo = mid
                else:
                    hi = mid
            assert max_stable_k(model, zeta=zeta) == pytest.approx(lo, rel=1e-9)


def test_max_stable_k_confirmed_by_simulation() -> None:
    k_max = max_stable_k(PAPER_BENCHMARK, zeta=0.7)
    assert k_max == pytest.approx(2.678, rel=1e-3)
    ratios = {}
    for factor in (0.95, 1.05):
        t = tune_ipi(PAPER_BENCHMARK, zeta=0.7, k=factor * k_max)
        m = ipi_margins(PAPER_BENCHMARK, t)
        early, late = _late_envelopes(t, 6.0, 2 * math.pi / m.gain_crossover_rad_s)
        ratios[factor] = late / early
    # measured: 0.38 (decays) and 3.4 (grows)
    assert ratios[0.95] < 0.6 and ratios[1.05] > 1.6


def test_max_stable_k_edge_cases() -> None:
    assert max_stable_k(IpdtModel(kp=1.0, dead_time_s=0.0), zeta=0.7) == math.inf
    with pytest.raises(ConfigError, match="zeta"):
        max_stable_k(PAPER_BENCHMARK, zeta=0.0)
    with pytest.raises(ConfigError, match="Ts \\+ d"):
        max_stable_k(IpdtModel(kp=-0.5, dead_time_s=1.0), zeta=0.7)


def test_bad_loop_inputs() -> None:
    with pytest.raises(ConfigError, match="Kc\\*Kp"):
        loop_margins(PAPER_BENCHMARK, kc=-1.0, ti_s=10.0)
    with pytest.raises(ConfigError, match="ti_s"):
        loop_margins(PAPER_BENCHMARK, kc=1.0, ti_s=0.0)
    with pytest.raises(ConfigError, match="kc"):
        loop_margins(PAPER_BENCHMARK, kc=math.nan, ti_s=1.0)
    t = tune_ipi(PAPER_BENCHMARK, zeta=0.7, k=1.0)
    with pytest.raises(ConfigError, match="not both"):
        delay_margin_s(PAPER_BENCHMARK, t, kc=1.0)
    with pytest.raises(ConfigError, match="both kc and ti_s"):
        phase_margin_deg(PAPER_BENCHMARK, kc=1.0)
    with pytest.raises(ConfigError, match="IpdtModel"):
        loop_margins((1.0, 2.0), kc=1.0, ti_s=1.0)  # type: ignore[arg-type]


def test_unstable_loop_reports_negative_margin() -> None:
    t = tune_ipi(PAPER_BENCHMARK, zeta=0.7, k=3.0)
    m = ipi_margins(PAPER_BENCHMARK, t)
    assert not m.stable and m.delay_margin_s < 0 and m.phase_margin_deg < 0
