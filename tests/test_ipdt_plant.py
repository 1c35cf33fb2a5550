"""The pure IPDT plant: exact ZOH integration of y' = Kp u(t - d), integer and fractional delays."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ipi_mav.errors import ConfigError
from sim.vehicles.ipdt import IpdtPlant


def _exact_integral(u: np.ndarray, h: float, d: float, t_end: float, u_before: float) -> float:
    """∫_0^t_end u(t - d) dt for ZOH samples u (u = u_before for t < 0), by exact areas."""
    # ∫_{-d}^{t_end - d} u(s) ds
    lo, hi = -d, t_end - d
    total = 0.0
    if lo < 0.0:
        total += u_before * (min(hi, 0.0) - lo)
    for k, uk in enumerate(u):
        a, b = max(lo, k * h), min(hi, (k + 1) * h)
        if b > a:
            total += uk * (b - a)
    return total


def test_step_response_is_a_delayed_ramp() -> None:
    plant = IpdtPlant(kp=0.0506, dead_time_s=6.0, dt_s=0.01, initial_output=20.0)
    ys = [plant.step(1.0) for _ in range(1200)]
    t = 0.01 * np.arange(1, 1201)
    expected = 20.0 + 0.0506 * np.maximum(0.0, t - 6.0)
    assert np.max(np.abs(np.array(ys) - expected)) < 1e-12
    assert plant.rate == pytest.approx(0.0506)
    assert plant.dead_time_s == pytest.approx(6.0)


def test_fractional_dead_time_is_exact_not_rounded() -> None:
    plant = IpdtPlant(kp=2.0, dead_time_s=0.35, dt_s=0.1)
    ys = [plant.step(1.0) for _ in range(10)]
    t = 0.1 * np.arange(1, 11)
    assert ys == pytest.approx(list(2.0 * np.maximum(0.0, t - 0.35)), abs=1e-12)
    # a rounded delay (0.3 or 0.4) would be 0.1 off at t = 1
    assert ys[-1] == pytest.approx(1.3)


@pytest.mark.parametrize("dead_time_s", [0.0, 0.02, 0.037, 1.0, 2.345])
def test_arbitrary_zoh_input_matches_the_exact_integral(dead_time_s: float) -> None:
    rng = np.random.default_rng(5)
    h = 0.01
    u = rng.uniform(-0.3, 0.3, 500)
    plant = IpdtPlant(kp=0.79, dead_time_s=dead_time_s, dt_s=h, initial_output=3.0,
                      initial_input=0.1)
    for uk in u:
        y = plant.step(float(uk))
    exact = 3.0 + 0.79 * _exact_integral(u, h, dead_time_s, 500 * h, 0.1)
    assert y == pytest.approx(exact, abs=1e-12)


def test_negative_gain_reverses_and_zero_delay_responds_at_once() -> None:
    plant = IpdtPlant(kp=-0.5, dead_time_s=0.0, dt_s=0.1)
    assert plant.step(0.2) == pytest.approx(-0.01)
    assert plant.steps_taken == 1


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"kp": 0.0, "dead_time_s": 1.0, "dt_s": 0.01}, "kp"),
        ({"kp": math.nan, "dead_time_s": 1.0, "dt_s": 0.01}, "kp"),
        ({"kp": 1.0, "dead_time_s": -1.0, "dt_s": 0.01}, "dead_time_s"),
        ({"kp": 1.0, "dead_time_s": 1.0, "dt_s": 0.0}, "dt_s"),
        ({"kp": 1.0, "dead_time_s": 1.0, "dt_s": 0.01, "initial_output": math.inf},
         "initial_output"),
    ],
)
def test_bad_parameters_raise(kwargs: dict[str, float], field: str) -> None:
    with pytest.raises(ConfigError, match=field):
        IpdtPlant(**kwargs)


def test_non_finite_input_raises_and_leaves_state() -> None:
    plant = IpdtPlant(kp=1.0, dead_time_s=0.05, dt_s=0.01)
    plant.step(1.0)
    y = plant.output
    with pytest.raises(ConfigError, match="finite"):
        plant.step(math.nan)
    assert plant.output == y and plant.steps_taken == 1
