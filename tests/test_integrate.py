"""RK4: exact on its Taylor polynomial, fourth-order on the AUV, list and array flavours agree."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ipi_mav.errors import ConfigError
from sim.environment import Environment
from sim.integrate import rk4_step, rk4_step_list
from sim.vehicles.npsauv.dynamics import rhs
from sim.vehicles.npsauv.dynamics_fast import FastNpsAuv
from sim.vehicles.npsauv.params import NpsAuvParams


def _linear(t_s: float, x: np.ndarray, u: np.ndarray, lam: float) -> np.ndarray:
    out: np.ndarray = lam * x + u
    return out


def test_rk4_reproduces_the_fourth_order_taylor_polynomial() -> None:
    """For x' = lam x one RK4 step multiplies x by 1 + z + z^2/2 + z^3/6 + z^4/24."""
    for lam, h in ((-0.7, 0.3), (2.0, 0.1), (-10.0, 0.05)):
        z = lam * h
        x1 = rk4_step(_linear, 0.0, np.array([1.5]), np.array([0.0]), h, lam)
        assert x1[0] == pytest.approx(1.5 * (1 + z + z**2 / 2 + z**3 / 6 + z**4 / 24), rel=1e-15)


def _excited_start() -> tuple[list[float], list[float]]:
    # a state far from equilibrium: turning, rolling, pitching, with all planes deflected
    x = [0.0, 0.0, 20.0, 0.15, -0.1, 0.3, 1.2, 0.1, 0.05, 0.05, -0.04, 0.06]
    u = [0.2, -0.15, 0.1, -0.05, 900.0]
    return x, u


def _integrate(model: FastNpsAuv, dt_s: float, t_end_s: float) -> np.ndarray:
    x, u = _excited_start()
    n = round(t_end_s / dt_s)
    for k in range(n):
        x = model.rk4_step(k * dt_s, x, u, dt_s)
    return np.array(x)


@pytest.mark.parametrize("hold_u", [False, True])
def test_rk4_converges_at_fourth_order_on_the_auv(hold_u: bool) -> None:
    """Halving dt divides the global error by ~2^4 = 16."""
    model = FastNpsAuv(NpsAuvParams(hold_u=hold_u, u_hold_m_s=1.2))
    t_end = 12.0
    ref = _integrate(model, 0.0125, t_end)
    errs = [float(np.max(np.abs(_integrate(model, dt, t_end) - ref))) for dt in (0.4, 0.2, 0.1)]
    ratios = [errs[0] / errs[1], errs[1] / errs[2]]
    for r in ratios:
        assert 14.0 < r < 19.0, (errs, ratios)
    # and the error is small in absolute terms at the recommended 0.01..0.05 s steps
    assert errs[2] < 1e-5


def test_list_and_array_rk4_agree_with_fast_and_reference_models() -> None:
    params = NpsAuvParams(hold_u=False)
    env = Environment(current_ned_m_s=(0.2, -0.1, 0.02), tau_ext_body=(5, -3, 40, 1, -20, 2))
    model = FastNpsAuv(params)
    x, u = _excited_start()
    a = rk4_step(rhs, 0.0, np.array(x), np.array(u), 0.05, params, env)
    b = rk4_step_list(model.rhs, 0.0, x, u, 0.05, env)
    c = model.rk4_step(0.0, x, u, 0.05, env)
    np.testing.assert_allclose(b, c, rtol=0, atol=0)
    np.testing.assert_allclose(a, c, rtol=1e-13, atol=1e-13)


@pytest.mark.parametrize("dt", [0.0, -0.01, math.nan, math.inf])
def test_rk4_rejects_a_bad_step(dt: float) -> None:
    with pytest.raises(ConfigError, match="dt_s"):
        rk4_step(_linear, 0.0, np.array([1.0]), np.array([0.0]), dt, -1.0)
