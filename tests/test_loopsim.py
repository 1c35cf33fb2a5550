"""Exact-delay IPDT loop simulation: delay line, analytic d = 0 responses, step-size convergence."""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from numpy.typing import NDArray
from scipy import signal

from ipi_mav.control.ipdt import PAPER_BENCHMARK, IpdtModel
from ipi_mav.control.ipi import IpiConfig, IpiController
from ipi_mav.control.loopsim import LoopResult, simulate_ipdt_loop
from ipi_mav.control.tuning import tune_ipi
from ipi_mav.errors import ConfigError, SimulationError


@dataclass(frozen=True)
class _Out:
    u: float


class _OpenLoop:
    """A 'controller' that plays a fixed function of time (to test the plant and delay line)."""

    def __init__(self, dt_s: float, u_of_t: object) -> None:
        self.dt_s = dt_s
        self.u_of_t = u_of_t
        self.n = 0

    def step(self, measurement: float, setpoint: float, dt_s: float) -> _Out:
        t = self.n * self.dt_s
        self.n += 1
        return _Out(u=float(self.u_of_t(t)))  # type: ignore[operator]

    def reset(self, output: float = 0.0, measurement: float = 0.0) -> None:
        self.n = 0


# -- the plant and the delay line ---------------------------------------------
@pytest.mark.parametrize("d", [0.0, 0.5, 0.73, 2.0, 2.05])
def test_delayed_step_gives_exact_ramp(d: float) -> None:
    """Open loop: u = 1 from t = 0 -> y = Kp max(0, t - d) exactly, for any d (not only k dt)."""
    kp, dt = 0.3, 0.1
    res = simulate_ipdt_loop(
        IpdtModel(kp=kp, dead_time_s=d), _OpenLoop(dt, lambda t: 1.0), t_end_s=5.0, dt_s=dt
    )
    expected = kp * np.maximum(0.0, res.time_s - d)
    assert np.max(np.abs(res.y - expected)) < 1e-12
    assert np.all(res.u == 1.0)


def test_delay_line_with_a_varying_input() -> None:
    """Open loop with u(t) = sin(t) sampled and held: y(t_n) = Kp * integral of u_ZOH(t - d)."""
    kp, dt, d = 2.0, 0.05, 0.37
    res = simulate_ipdt_loop(
        IpdtModel(kp=kp, dead_time_s=d), _OpenLoop(dt, math.sin), t_end_s=6.0, dt_s=dt
    )
    # reference: integrate the held, delayed input on a fine grid (exact for ZOH pieces)
    fine = np.linspace(0.0, 6.0, 120_001)
    src = fine - d
    held = np.where(src >= 0.0, np.sin(np.floor(np.maximum(src, 0.0) / dt + 1e-9) * dt), 0.0)
    y_ref = kp * np.concatenate(([0.0], np.cumsum(0.5 * (held[1:] + held[:-1]) * np.diff(fine))))
    idx = np.round(res.time_s / 6.0 * 120_000).astype(int)
    assert np.max(np.abs(res.y - y_ref[idx])) < 2e-4  # the fine trapezoid's own error


def test_disturbance_enters_at_the_plant_input_behind_the_delay() -> None:
    """Paper Fig. 2: C = G (U + D); with r = y = 0 nothing moves until t_dist + d."""
    t = tune_ipi(PAPER_BENCHMARK, zeta=0.7, k=1.0)
    res = simulate_ipdt_loop(
        PAPER_BENCHMARK, IpiController(IpiConfig.from_tuning(t)), t_end_s=600.0, dt_s=0.1,
        setpoint=0.0, disturbance=0.1, disturbance_time_s=20.0,
    )
    quiet = res.time_s <= 20.0 + 6.0 + 1e-9
    assert np.all(res.y[quiet] == 0.0) and np.all(res.u[res.time_s < 20.0 - 1e-9] == 0.0)
    assert res.y[np.searchsorted(res.time_s, 26.2)] > 0.0
    assert np.all(res.disturbance[res.time_s >= 20.0 - 1e-9] == 0.1)
    # integral action rejects the load: y -> 0 and u -> -D
    assert abs(res.y[-1]) < 1e-3 and res.u[-1] == pytest.approx(-0.1, abs=1e-3)


# -- d = 0: the closed loop is the paper's second-order system -----------------
def _run(model: IpdtModel, zeta: float, dt: float, **kw: object) -> tuple[LoopResult, float]:
    t = tune_ipi(model, zeta=zeta, wn_rad_s=0.05)
    ctl = IpiController(IpiConfig.from_tuning(t))
    return simulate_ipdt_loop(model, ctl, t_end_s=300.0, dt_s=dt, **kw), t.wn_rad_s  # type: ignore[arg-type]


@pytest.mark.parametrize("zeta", [0.7, 1.5])
def test_d0_setpoint_response_is_second_order(zeta: float) -> None:
    """r -> y equals wn^2/(s^2 + 2 zeta wn s + wn^2) (eq. (8)); error is O(dt).

    Tolerance: max |y - y_analytic| <= 0.5 wn dt (measured 0.37 wn dt for zeta = 0.7,
    0.25 wn dt for zeta = 1.5: the sampled controller lags by about dt/2), and the error
    halves when dt halves (first-order convergence to the analytic response).
    """
    model = IpdtModel(kp=0.0506, dead_time_s=0.0)
    errs = []
    for dt in (0.2, 0.1):
        res, wn = _run(model, zeta, dt)
        _, y_a = signal.step(signal.lti([wn**2], [1.0, 2 * zeta * wn, wn**2]), T=res.time_s)
        err = float(np.max(np.abs(res.y - y_a)))
        assert err <= 0.5 * wn * dt
        errs.append(err)
    assert 1.8 < errs[0] / errs[1] < 2.2


def test_d0_disturbance_response_is_eq_6() -> None:
    """D -> y equals Kp s/(s^2 + Kp Kc s + Kp Kc/Ti) (eq. (6)) with r = 0."""
    model = IpdtModel(kp=0.0506, dead_time_s=0.0)
    zeta = 0.7
    errs = []
    for dt in (0.2, 0.1):
        res, wn = _run(model, zeta, dt, setpoint=0.0, disturbance=1.0)
        _, y_a = signal.step(signal.lti([model.kp, 0.0], [1.0, 2 * zeta * wn, wn**2]), T=res.time_s)
        err = float(np.max(np.abs(res.y - y_a)))
        assert err <= 0.5 * wn * dt * float(np.max(np.abs(y_a)))
        errs.append(err)
    assert 1.8 < errs[0] / errs[1] < 2.2


# -- step-size convergence with the dead time --------------------------------
def _metrics(res: LoopResult) -> dict[str, float]:
    y, t = res.y, res.time_s

    def cross(level: float) -> float:
        i = int(np.argmax(y >= level))
        return float(t[i - 1] + (level - y[i - 1]) / (y[i] - y[i - 1]) * (t[i] - t[i - 1]))

    outside = np.nonzero(np.abs(y - 1.0) > 0.02)[0]
    return {
        "rise_s": cross(0.9) - cross(0.1),
        "overshoot_pct": 100.0 * (float(y.max()) - 1.0),
        "settling_s": float(t[outside[-1] + 1]),
        "iae": float(np.trapezoid(np.abs(1.0 - y), t)),
    }


def test_halving_dt_changes_metrics_little() -> None:
    """Benchmark (Kp = 0.0506, d = 6 s), zeta = 0.7, k = 1: dt 0.1 s -> 0.05 s.

    Stated tolerances (measured in brackets): rise time and IAE change < 0.5 %
    [0.08 %, 0.17 %], overshoot < 0.1 percentage point [0.035], settling time
    (2 % band) < 1 s [0.25 s]. Also with a dead time that is not a multiple of dt.
    """
    t = tune_ipi(PAPER_BENCHMARK, zeta=0.7, k=1.0)
    for coarse in (0.1, 0.07):
        m = {}
        for dt in (coarse, coarse / 2):
            res = simulate_ipdt_loop(
                PAPER_BENCHMARK, IpiController(IpiConfig.from_tuning(t)), t_end_s=400.0, dt_s=dt
            )
            m[dt] = _metrics(res)
        a, b = m[coarse], m[coarse / 2]
        assert abs(a["rise_s"] - b["rise_s"]) < 0.005 * b["rise_s"]
        assert abs(a["iae"] - b["iae"]) < 0.005 * b["iae"]
        assert abs(a["overshoot_pct"] - b["overshoot_pct"]) < 0.1
        assert abs(a["settling_s"] - b["settling_s"]) < 1.0


# -- signals, the result object, bad input ------------------------------------
def test_setpoint_as_function_and_terms_recorded(tmp_path: Path) -> None:
    t = tune_ipi(PAPER_BENCHMARK, zeta=0.7, k=1.0)
    ctl = IpiController(IpiConfig.from_tuning(t, u_limit=0.3))
    res = simulate_ipdt_loop(
        PAPER_BENCHMARK, ctl, t_end_s=50.0, dt_s=0.5,
        setpoint=lambda time_s: 0.0 if time_s < 10.0 else 2.0, y0=0.0,
    )
    assert res.setpoint[res.time_s < 10.0].max() == 0.0 and res.setpoint[-1] == 2.0
    assert set(res.terms) >= {"ff_i", "fb_p", "fb_i", "integral", "u_unsat", "saturated"}
    assert np.allclose(res.terms["integral"], res.terms["ff_i"] + res.terms["fb_i"])
    assert len(res.time_s) == 101 and res.time_s[-1] == pytest.approx(50.0)
    with pytest.raises(ValueError):
        res.y[0] = 1.0  # read-only signals

    path = res.to_csv(tmp_path / "run.csv")
    with path.open() as fh:
        rows = list(csv.DictReader(fh))
    assert list(rows[0])[:6] == [
        "time_s", "setpoint_m", "y_m", "u_rad", "disturbance_rad", "u_applied_rad",
    ]
    assert "fb_p_rad" in rows[0] and "saturated" in rows[0]
    assert len(rows) == 101
    col: NDArray[np.float64] = np.array([float(r["y_m"]) for r in rows])
    assert np.array_equal(col, res.y)
    assert [p.name for p in tmp_path.iterdir()] == ["run.csv"]  # no temp file left


def test_mismatched_real_dead_time_is_simulated() -> None:
    t = tune_ipi(PAPER_BENCHMARK, zeta=0.7, k=1.0)
    res = simulate_ipdt_loop(
        PAPER_BENCHMARK, IpiController(IpiConfig.from_tuning(t)), t_end_s=40.0, dt_s=0.1,
        real_dead_time_s=9.0,
    )
    assert res.plant.dead_time_s == 9.0
    assert np.all(res.y[res.time_s <= 9.0 + 1e-9] == 0.0)


class _PlainStep:
    def __init__(self, u: float) -> None:
        self.u = u


class _Hold:
    """A controller whose step is not a dataclass: it holds its reset output."""

    def __init__(self) -> None:
        self.out = math.nan

    def step(self, measurement: float, setpoint: float, dt_s: float) -> _PlainStep:
        return _PlainStep(self.out)

    def reset(self, output: float = 0.0, measurement: float = 0.0) -> None:
        self.out = output


def test_any_controller_with_step_and_reset_works() -> None:
    res = simulate_ipdt_loop(
        IpdtModel(kp=0.5, dead_time_s=2.0), _Hold(), t_end_s=10.0, dt_s=1.0, y0=3.0, u0=0.2
    )
    assert res.terms == {}  # nothing but u to record
    assert np.all(res.u == 0.2)
    # u0 was also the input before t = 0, so the ramp starts at once
    assert res.y == pytest.approx(3.0 + 0.5 * 0.2 * res.time_s)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"t_end_s": 10.0, "dt_s": 0.0}, "dt_s"),
        ({"t_end_s": -1.0, "dt_s": 0.1}, "t_end_s"),
        ({"t_end_s": 1e9, "dt_s": 1e-3}, "steps"),
        ({"t_end_s": 10.0, "dt_s": 0.1, "y0": math.nan}, "y0"),
        ({"t_end_s": 10.0, "dt_s": 0.1, "setpoint": math.inf}, "setpoint"),
        ({"t_end_s": 10.0, "dt_s": 0.1, "real_dead_time_s": -2.0}, "dead_time_s"),
    ],
)
def test_bad_arguments(kwargs: dict[str, Any], match: str) -> None:
    ctl = IpiController(IpiConfig(kc=1.0, ti_s=10.0))
    with pytest.raises(ConfigError, match=match):
        simulate_ipdt_loop(PAPER_BENCHMARK, ctl, **kwargs)


def test_divergence_raises_simulation_error() -> None:
    ctl = _OpenLoop(1.0, lambda t: 1e300)
    with pytest.raises(SimulationError, match="non-finite"):
        simulate_ipdt_loop(IpdtModel(kp=1e10, dead_time_s=0.0), ctl, t_end_s=10.0, dt_s=1.0)
