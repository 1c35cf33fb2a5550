"""Kadam's tuning rule (paper eqs. (9)-(12)): formulas, design property, bad inputs."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ipi_mav.control.ipdt import PAPER_BENCHMARK, IpdtModel
from ipi_mav.control.tuning import IpiTuning, gains_error, settling_time_spec_s, tune_ipi
from ipi_mav.errors import ConfigError


def test_auv_settings_of_section_iii() -> None:
    # Kp = 0.7918 m/s per rad, wn = 0.03 rad/s, zeta = 0.7 (paper Section III)
    t = tune_ipi(IpdtModel(kp=0.7918, dead_time_s=2.0), zeta=0.7, wn_rad_s=0.03)
    assert t.kc == pytest.approx(2 * 0.7 * 0.03 / 0.7918, rel=1e-15)
    assert t.ti_s == pytest.approx(2 * 0.7 / 0.03, rel=1e-15)
    assert (t.wn_rad_s, t.zeta, t.k, t.ts_s) == (0.03, 0.7, None, None)
    assert t.ki_per_s == pytest.approx(t.kc / t.ti_s)


def test_k_form_on_the_benchmark() -> None:
    t = tune_ipi(PAPER_BENCHMARK, zeta=0.7, k=1.0)
    ts = 6.0 / 0.0506  # eq. (12), as written
    assert t.ts_s == pytest.approx(ts, rel=1e-15) == settling_time_spec_s(PAPER_BENCHMARK)
    assert t.wn_rad_s == pytest.approx(4.0 / (0.7 * (ts + 6.0)), rel=1e-15)
    assert t.k == 1.0
    assert t.kc == pytest.approx(1.26912, rel=1e-5)
    assert t.ti_s == pytest.approx(30.5214, rel=1e-5)
    # k scales wn linearly, and so Kc (Ti inversely)
    t2 = tune_ipi(PAPER_BENCHMARK, zeta=0.7, k=2.0)
    assert t2.wn_rad_s == pytest.approx(2 * t.wn_rad_s, rel=1e-14)
    assert t2.kc == pytest.approx(2 * t.kc, rel=1e-14)
    assert t2.ti_s == pytest.approx(t.ti_s / 2, rel=1e-14)


def test_design_matches_the_second_order_polynomial() -> None:
    """eq. (9): Kp Kc = 2 zeta wn and Kp Kc / Ti = wn^2, for any valid input.

    (Inputs whose gains fall outside the bound of ``gains_error`` are refused.)"""
    rng = np.random.default_rng(2)
    flown = 0
    for _ in range(200):
        kp = float(rng.choice([-1, 1]) * 10 ** rng.uniform(-3, 2))
        zeta = float(10 ** rng.uniform(-1.5, 1))
        wn = float(10 ** rng.uniform(-3, 1))
        if gains_error(2 * zeta * wn / kp, 2 * zeta / wn):
            with pytest.raises(ConfigError, match="tuning refused"):
                tune_ipi(IpdtModel(kp=kp, dead_time_s=1.0), zeta=zeta, wn_rad_s=wn)
            continue
        flown += 1
        t = tune_ipi(IpdtModel(kp=kp, dead_time_s=1.0), zeta=zeta, wn_rad_s=wn)
        assert kp * t.kc == pytest.approx(2 * zeta * wn, rel=1e-12)
        assert kp * t.kc / t.ti_s == pytest.approx(wn**2, rel=1e-12)
        assert math.copysign(1.0, t.kc) == math.copysign(1.0, kp)
    assert flown > 150


def test_result_is_frozen() -> None:
    t = tune_ipi(PAPER_BENCHMARK, zeta=0.7, k=1.0)
    assert isinstance(t, IpiTuning)
    with pytest.raises(AttributeError):
        t.kc = 1.0  # type: ignore[misc]


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"zeta": 0.0, "k": 1.0}, "zeta"),
        ({"zeta": -0.7, "k": 1.0}, "zeta"),
        ({"zeta": math.nan, "k": 1.0}, "zeta"),
        ({"zeta": math.inf, "k": 1.0}, "zeta"),
        ({"zeta": 0.7, "k": 0.0}, "k"),
        ({"zeta": 0.7, "k": -1.0}, "k"),
        ({"zeta": 0.7, "k": math.nan}, "k"),
        ({"zeta": 0.7, "wn_rad_s": 0.0}, "wn_rad_s"),
        ({"zeta": 0.7, "wn_rad_s": -0.03}, "wn_rad_s"),
        ({"zeta": 0.7, "wn_rad_s": math.nan}, "wn_rad_s"),
        ({"zeta": 0.7, "wn_rad_s": 0.03, "k": 1.0}, "exactly one"),
        ({"zeta": 0.7}, "exactly one"),
    ],
)
def test_bad_tuning_inputs(kwargs: dict[str, float], match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        tune_ipi(PAPER_BENCHMARK, **kwargs)


def test_k_form_needs_positive_horizon() -> None:
    with pytest.raises(ConfigError, match="Ts \\+ d"):
        tune_ipi(IpdtModel(kp=1.0, dead_time_s=0.0), zeta=0.7, k=1.0)
    with pytest.raises(ConfigError, match="Ts \\+ d"):
        tune_ipi(IpdtModel(kp=-0.5, dead_time_s=2.0), zeta=0.7, k=1.0)
    # Kp < -1 keeps Ts + d > 0: allowed, with a negative Kc
    assert tune_ipi(IpdtModel(kp=-2.0, dead_time_s=2.0), zeta=0.7, k=1.0).kc < 0


def test_model_type_checked() -> None:
    with pytest.raises(ConfigError, match="IpdtModel"):
        tune_ipi((0.05, 6.0), zeta=0.7, k=1.0)  # type: ignore[arg-type]


def test_docstring_says_ts_is_dimensionally_odd() -> None:
    assert tune_ipi.__doc__ is not None and "dimensionally odd" in tune_ipi.__doc__
