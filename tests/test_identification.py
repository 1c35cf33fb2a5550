"""The identification methods on synthetic records with known parameters (issue 16).

Each model's own step response is fitted back by its method; the parameters must come
back within 1 % (they come back to ~1e-6). On the lag model the tangent sees d = L + T.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from ipi_mav.control.identification import (
    METHODS,
    fit_all_methods,
    fit_ipdt_lag,
    fit_step_model,
    ipdt_lag_step_response,
)
from ipi_mav.control.ipdt_fit import ipdt_step_response
from ipi_mav.errors import ConfigError

STEP = 0.03491
T_STEP = 10.0


def _record(kp: float, d: float, lag: float | None, *, span: float = 400.0,
            noise: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    t = np.arange(0.0, T_STEP + span + 1e-9, 0.1)
    if lag is None:
        y = ipdt_step_response(t, y0=20.0, kp=kp, dead_time_s=d, step=STEP, step_time_s=T_STEP)
    else:
        y = ipdt_lag_step_response(t, y0=20.0, kp=kp, dead_time_s=d, lag_s=lag, step=STEP,
                                   step_time_s=T_STEP)
    if noise:
        y = y + np.random.default_rng(1).normal(0.0, noise, size=y.shape)
    return t, y


@pytest.mark.parametrize(("kp", "d", "lag"), [(0.5885, 1.86, 9.54), (1.2, 4.0, 3.0),
                                             (-0.03, 0.5, 20.0)])
def test_lag_fit_recovers_known_parameters(kp: float, d: float, lag: float) -> None:
    t, y = _record(kp, d, lag)
    fit = fit_ipdt_lag(t, y, step_time_s=T_STEP, step=STEP)
    assert fit.method == "ipdt-lag"
    assert fit.kp == pytest.approx(kp, rel=1e-2)
    assert fit.dead_time_s == pytest.approx(d, rel=1e-2)
    assert fit.lag_s == pytest.approx(lag, rel=1e-2)
    assert fit.fit_rmse < 1e-6 * abs(kp * STEP) * 400
    assert fit.record_s == pytest.approx(400.0)


def test_lag_fit_with_noise_within_one_percent() -> None:
    t, y = _record(0.5885, 1.86, 9.54, noise=1e-3)
    fit = fit_ipdt_lag(t, y, step_time_s=T_STEP, step=STEP)
    assert fit.kp == pytest.approx(0.5885, rel=1e-2)
    assert fit.lag_s == pytest.approx(9.54, rel=1e-2)
    assert fit.dead_time_s + (fit.lag_s or 0.0) == pytest.approx(1.86 + 9.54, rel=1e-2)
    assert fit.fit_rmse == pytest.approx(1e-3, rel=0.1)  # the noise, nothing else


def test_ipdt_methods_recover_an_ipdt_record() -> None:
    t, y = _record(0.0506, 6.0, None)
    fits = fit_all_methods(t, y, step_time_s=T_STEP, step=STEP)
    assert tuple(fits) == METHODS
    for name in ("tangent", "ipdt-lsq"):
        assert fits[name].kp == pytest.approx(0.0506, rel=1e-6)
        assert fits[name].dead_time_s == pytest.approx(6.0, rel=1e-6)
        assert fits[name].lag_s is None
    # the lag model contains the IPDT as T -> 0: its fit has T tiny and L + T = d
    lag = fits["ipdt-lag"]
    assert lag.kp == pytest.approx(0.0506, rel=1e-3)
    assert lag.dead_time_s + (lag.lag_s or 0.0) == pytest.approx(6.0, rel=1e-3)


def test_tangent_sees_dead_time_plus_lag_and_lsq_depends_on_the_record() -> None:
    short = fit_all_methods(*_record(0.5885, 1.86, 9.54, span=150.0), step_time_s=T_STEP,
                            step=STEP)
    long = fit_all_methods(*_record(0.5885, 1.86, 9.54, span=600.0), step_time_s=T_STEP,
                           step=STEP)
    assert long["tangent"].dead_time_s == pytest.approx(1.86 + 9.54, rel=1e-3)
    assert long["tangent"].kp == pytest.approx(0.5885, rel=1e-4)
    # least squares on the curved start: lower d and Kp, closer to the tangent when longer
    assert short["ipdt-lsq"].dead_time_s < long["ipdt-lsq"].dead_time_s < 1.86 + 9.54
    assert short["ipdt-lsq"].kp < long["ipdt-lsq"].kp < 0.5885
    assert short["ipdt-lsq"].record_s == pytest.approx(150.0)


def test_method_dict_keys_and_unknown_method() -> None:
    t, y = _record(0.5885, 1.86, 9.54)
    d = fit_step_model(t, y, step_time_s=T_STEP, step=STEP, method="ipdt-lag").to_dict()
    assert set(d) == {"method", "kp", "dead_time_s", "lag_s", "fit_rmse", "r_squared",
                      "record_s"}
    assert all(v is None or isinstance(v, str) or math.isfinite(v) for v in d.values())
    with pytest.raises(ConfigError, match="method"):
        fit_step_model(t, y, step_time_s=T_STEP, step=STEP, method="pade")
