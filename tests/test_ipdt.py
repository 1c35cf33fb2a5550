"""The IPDT model G(s) = Kp e^{-ds}/s (paper eq. (1)): validation and evaluation."""

from __future__ import annotations

import cmath
import math

import pytest

from ipi_mav.control.ipdt import PAPER_BENCHMARK, IpdtModel
from ipi_mav.errors import ConfigError


def test_paper_benchmark_is_eq_14() -> None:
    assert IpdtModel(kp=0.0506, dead_time_s=6.0) == PAPER_BENCHMARK


def test_fields_are_floats_and_frozen() -> None:
    m = IpdtModel(kp=1, dead_time_s=2)
    assert isinstance(m.kp, float) and isinstance(m.dead_time_s, float)
    with pytest.raises(AttributeError):
        m.kp = 2.0  # type: ignore[misc]


def test_negative_gain_is_allowed() -> None:
    assert IpdtModel(kp=-0.5, dead_time_s=0.0).kp == -0.5


@pytest.mark.parametrize(
    ("kp", "d", "field"),
    [
        (0.0, 1.0, "kp"),
        (math.nan, 1.0, "kp"),
        (math.inf, 1.0, "kp"),
        ("1", 1.0, "kp"),
        (True, 1.0, "kp"),
        (1.0, -0.1, "dead_time_s"),
        (1.0, math.nan, "dead_time_s"),
        (1.0, math.inf, "dead_time_s"),
    ],
)
def test_invalid_model_names_the_field(kp: object, d: object, field: str) -> None:
    with pytest.raises(ConfigError, match=field):
        IpdtModel(kp=kp, dead_time_s=d)  # type: ignore[arg-type]


def test_transfer_is_integrator_times_delay() -> None:
    m = IpdtModel(kp=0.7918, dead_time_s=2.5)
    for w in (0.01, 0.3, 4.0):
        g = m.transfer(1j * w)
        # magnitude Kp/w, phase -pi/2 - w d (mod 2 pi)
        assert abs(g) == pytest.approx(0.7918 / w, rel=1e-12)
        expected = cmath.exp(1j * (-math.pi / 2 - w * 2.5))
        assert g / abs(g) == pytest.approx(expected, abs=1e-12)
    with pytest.raises(ConfigError):
        m.transfer(0j)


def test_with_dead_time_keeps_gain() -> None:
    m = PAPER_BENCHMARK.with_dead_time(7.5)
    assert (m.kp, m.dead_time_s) == (0.0506, 7.5)
    with pytest.raises(ConfigError):
        PAPER_BENCHMARK.with_dead_time(-1.0)


def test_control_core_names_are_exported_lazily() -> None:
    import ipi_mav
    from ipi_mav.control import analysis, ipi, loopsim, tuning

    for name, module in [
        ("IpdtModel", IpdtModel.__module__),
        ("IpiTuning", tuning.__name__), ("tune_ipi", tuning.__name__),
        ("IpiConfig", ipi.__name__), ("IpiController", ipi.__name__),
        ("IpiStep", ipi.__name__), ("Controller", ipi.__name__),
        ("simulate_ipdt_loop", loopsim.__name__), ("LoopResult", loopsim.__name__),
        ("loop_margins", analysis.__name__), ("max_stable_k", analysis.__name__),
        ("delay_margin_s", analysis.__name__), ("phase_margin_deg", analysis.__name__),
        ("gain_crossover_rad_s", analysis.__name__),
        ("critical_dead_time_s", analysis.__name__),
    ]:
        assert name in ipi_mav.__all__
        obj = getattr(ipi_mav, name)
        assert obj is getattr(__import__(module, fromlist=[name]), name)
    assert loopsim.Controller is ipi.Controller
