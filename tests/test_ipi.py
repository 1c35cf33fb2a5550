"""The discrete I + PI controller: structure, limits, anti-windup, bumpless transfer, bad input."""

from __future__ import annotations

import math
import pickle

import numpy as np
import pytest

from ipi_mav.control.ipdt import PAPER_BENCHMARK
from ipi_mav.control.ipi import IpiConfig, IpiController, IpiStep
from ipi_mav.control.loopsim import Controller, simulate_ipdt_loop
from ipi_mav.control.tuning import tune_ipi
from ipi_mav.errors import ConfigError

KC, TI = 1.5, 20.0
KI = KC / TI


def _ctl(**kw: object) -> IpiController:
    return IpiController(IpiConfig(kc=KC, ti_s=TI, **kw))  # type: ignore[arg-type]


def _snapshot(c: IpiController) -> bytes:
    return pickle.dumps(vars(c))


# -- structure -------------------------------------------------------------
def test_first_step_integrates_then_outputs() -> None:
    c = _ctl()
    s = c.step(measurement=0.0, setpoint=2.0, dt_s=0.5)
    assert s.u == pytest.approx(KI * 2.0 * 0.5)
    assert s.fb_p == 0.0 and s.ff_i == pytest.approx(KI * 2.0 * 0.5) and s.fb_i == 0.0
    assert not s.saturated and not s.rate_limited and s.enabled


def test_matches_the_papers_two_integrator_form() -> None:
    """u = Kc/(Ti s) r - Kc (1 + 1/(Ti s)) y (eqs. (2), (3)), for arbitrary r, y, dt."""
    rng = np.random.default_rng(7)
    c = _ctl()
    int_r = int_y = 0.0
    for _ in range(500):
        y, r, dt = rng.normal(0, 3), rng.normal(0, 3), rng.uniform(0.01, 0.5)
        int_r += r * dt
        int_y += y * dt
        s = c.step(y, r, dt)
        ff = KI * int_r
        fb = -KC * y - KI * int_y
        assert s.u == pytest.approx(ff + fb, abs=1e-9)
        assert s.ff_i == pytest.approx(ff, abs=1e-9)
        assert s.fb_i == pytest.approx(-KI * int_y, abs=1e-9)
        assert s.fb_p == -KC * y
        assert s.integral == pytest.approx(s.ff_i + s.fb_i, abs=1e-12)
        assert s.u == s.u_unsat


def test_setpoint_step_does_not_kick_the_output() -> None:
    c = _ctl()
    c.reset(output=0.1, measurement=1.0)
    before = c.step(1.0, 1.0, 0.1).u
    after = c.step(1.0, 11.0, 0.1).u  # 10-unit setpoint step
    assert after - before == pytest.approx(KI * 10.0 * 0.1)  # only the integral reacts


def test_satisfies_the_controller_protocol() -> None:
    c: Controller = _ctl()
    assert isinstance(c.step(0.0, 1.0, 0.1), IpiStep)


# -- saturation and anti-windup ---------------------------------------------
def test_output_stays_within_limits_and_flags_saturation() -> None:
    c = _ctl(u_min=-0.2, u_max=0.3)
    steps = [c.step(0.0, 5.0, 0.5) for _ in range(50)]
    assert all(-0.2 <= s.u <= 0.3 for s in steps)
    assert steps[-1].u == 0.3 and steps[-1].saturated and steps[-1].u_unsat > 0.3
    # anti-windup: the integral sits where the total output reaches the limit
    assert steps[-1].integral == pytest.approx(0.3)


def test_conditional_integration_leaves_saturation_at_once() -> None:
    aw, no_aw = _ctl(u_min=-0.3, u_max=0.3), _ctl(u_min=-0.3, u_max=0.3, anti_windup=False)
    for c in (aw, no_aw):
        for _ in range(200):
            c.step(0.0, 5.0, 0.5)  # deep in positive saturation
    assert no_aw.integral > 20 * aw.integral  # windup without it
    # the error reverses: with anti-windup the output leaves the limit on the first step
    assert aw.step(0.0, -1.0, 0.5).u < 0.3
    assert no_aw.step(0.0, -1.0, 0.5).u == 0.3


def test_integral_not_pulled_back_when_already_beyond() -> None:
    """A measurement jump can put the output beyond the limit; the integral is kept, not reset."""
    c = _ctl(u_min=-1.0, u_max=1.0)
    c.reset(output=0.5, measurement=0.0)
    i0 = c.integral
    s = c.step(measurement=-2.0, setpoint=0.0, dt_s=0.1)  # fb_p = +3 -> beyond u_max
    assert s.u == 1.0 and s.saturated
    assert c.integral == pytest.approx(i0)  # no integration further out, no unwinding


def test_anti_windup_cuts_overshoot_of_a_saturating_step() -> None:
    """Paper benchmark, k = 1, zeta = 0.7: unlimited u peaks at ~0.55; limit it to +-0.2."""
    t = tune_ipi(PAPER_BENCHMARK, zeta=0.7, k=1.0)
    os_pct = {}
    for aw in (True, False):
        ctl = IpiController(IpiConfig.from_tuning(t, u_limit=0.2, anti_windup=aw))
        res = simulate_ipdt_loop(PAPER_BENCHMARK, ctl, t_end_s=1000.0, dt_s=0.1)
        assert res.terms["saturated"].any()
        assert np.all(np.abs(res.u) <= 0.2)
        os_pct[aw] = 100.0 * (res.y.max() - 1.0)
        assert res.y[-1] == pytest.approx(1.0, abs=1e-3)
    # measured: ~1.8 % with anti-windup, ~53 % without
    assert os_pct[True] < 5.0
    assert os_pct[False] > 40.0
    assert os_pct[False] > 10 * os_pct[True]


# -- rate limit --------------------------------------------------------------
def test_rate_limit_bounds_the_slew_and_keeps_the_integral_consistent() -> None:
    rate, dt = 0.05, 0.1
    c = _ctl(u_min=-1.0, u_max=1.0, rate_limit_per_s=rate)
    us = [c.output]
    flags = []
    for _ in range(100):
        s = c.step(0.0, 10.0, dt)
        us.append(s.u)
        flags.append(s.rate_limited)
        # integral never runs ahead of what the actuator can do
        assert c.integral == pytest.approx(s.u)
    du = np.diff(us)
    assert np.all(np.abs(du) <= rate * dt * (1 + 1e-12))
    assert all(flags[:-1])
    assert us[-1] == pytest.approx(min(1.0, 100 * rate * dt))
    # reverse: output turns around immediately (no stored windup), at the rate limit
    s = c.step(0.0, -10.0, dt)
    assert s.u == pytest.approx(us[-1] - rate * dt)


def test_rate_limit_without_anti_windup_winds_up() -> None:
    c = _ctl(rate_limit_per_s=0.05, anti_windup=False)
    for _ in range(100):
        s = c.step(0.0, 10.0, 0.1)
    assert s.rate_limited and c.integral > 5 * s.u


# -- bumpless transfer, reset -----------------------------------------------
def test_bumpless_enable() -> None:
    c = _ctl(u_min=-1.0, u_max=1.0)
    for _ in range(30):
        c.step(0.5, 2.0, 0.1)
    c.disable()
    held = c.output
    s = c.step(3.0, 2.0, 0.1)
    assert not s.enabled and s.u == held and not c.enabled
    # the actuator was moved by hand to 0.25 while disabled; engage there
    c.enable(measurement=3.0, last_output=0.25, setpoint=2.0)
    s = c.step(3.0, 2.0, 0.1)
    assert c.enabled
    assert abs(s.u - 0.25) <= abs(KI * (2.0 - 3.0) * 0.1) * (1 + 1e-12)


def test_bumpless_gain_change() -> None:
    c = _ctl()
    y, r = 4.0, 4.2
    for _ in range(20):
        u_before = c.step(y, r, 0.1).u
    kc_new, ti_new = 3.0 * KC, 0.5 * TI
    c.set_gains(kc_new, ti_new, measurement=y)
    u_after = c.step(y, r, 0.1).u
    naive_jump = (kc_new - KC) * y  # what a plain gain swap would do
    assert abs(naive_jump) > 10.0
    assert abs(u_after - u_before) <= abs(kc_new / ti_new * (r - y) * 0.1) * (1 + 1e-9)
    assert (c.kc, c.ti_s) == (kc_new, ti_new)


def test_reset_to_a_given_output() -> None:
    c = _ctl(u_min=-1.0, u_max=1.0)
    for _ in range(10):
        c.step(0.0, 3.0, 0.2)
    c.reset(output=-0.4, measurement=2.0)
    assert c.output == -0.4 and c.state().ff_i == 0.0
    s = c.step(2.0, 2.5, 0.2)
    assert s.u == pytest.approx(-0.4 + KI * 0.5 * 0.2)
    c.reset(output=5.0)  # beyond the limits: clipped
    assert c.output == 1.0


# -- bad input ---------------------------------------------------------------
@pytest.mark.parametrize(
    ("y", "r", "dt", "match"),
    [
        (math.nan, 1.0, 0.1, "measurement"),
        (math.inf, 1.0, 0.1, "measurement"),
        (0.0, math.nan, 0.1, "setpoint"),
        (0.0, -math.inf, 0.1, "setpoint"),
        (0.0, 1.0, 0.0, "dt_s"),
        (0.0, 1.0, -0.1, "dt_s"),
        (0.0, 1.0, math.nan, "dt_s"),
        (0.0, 1.0, math.inf, "dt_s"),
    ],
)
def test_bad_step_input_leaves_state_unchanged(y: float, r: float, dt: float, match: str) -> None:
    c = _ctl(u_min=-1.0, u_max=1.0, rate_limit_per_s=1.0)
    for _ in range(5):
        c.step(0.2, 1.0, 0.1)
    before = _snapshot(c)
    with pytest.raises(ConfigError, match=match):
        c.step(y, r, dt)
    assert _snapshot(c) == before
    c.disable()
    before = _snapshot(c)
    with pytest.raises(ConfigError, match=match):
        c.step(y, r, dt)
    assert _snapshot(c) == before


def test_bad_transfer_arguments_leave_state_unchanged() -> None:
    c = _ctl()
    c.step(0.2, 1.0, 0.1)
    before = _snapshot(c)
    with pytest.raises(ConfigError):
        c.reset(output=math.nan, measurement=0.0)
    with pytest.raises(ConfigError):
        c.reset(output=0.0, measurement=math.inf)
    with pytest.raises(ConfigError):
        c.enable(measurement=0.0, last_output=0.0, setpoint=math.nan)
    with pytest.raises(ConfigError):
        c.set_gains(0.0, 10.0)
    with pytest.raises(ConfigError):
        c.set_gains(1.0, -10.0)
    with pytest.raises(ConfigError):
        c.set_gains(1.0, 10.0, measurement=math.nan)
    assert _snapshot(c) == before


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"kc": 0.0, "ti_s": 1.0}, "kc"),
        ({"kc": math.nan, "ti_s": 1.0}, "kc"),
        ({"kc": 1.0, "ti_s": 0.0}, "ti_s"),
        ({"kc": 1.0, "ti_s": math.inf}, "ti_s"),
        ({"kc": 1.0, "ti_s": 1.0, "u_min": 1.0, "u_max": 1.0}, "u_min < u_max"),
        ({"kc": 1.0, "ti_s": 1.0, "u_min": math.nan}, "u_min"),
        ({"kc": 1.0, "ti_s": 1.0, "rate_limit_per_s": 0.0}, "rate_limit_per_s"),
        ({"kc": 1.0, "ti_s": 1.0, "anti_windup": 1}, "anti_windup"),
    ],
)
def test_bad_config(kwargs: dict[str, object], match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        IpiConfig(**kwargs)  # type: ignore[arg-type]


def test_from_tuning() -> None:
    t = tune_ipi(PAPER_BENCHMARK, zeta=0.7, k=1.0)
    cfg = IpiConfig.from_tuning(t, u_limit=0.349, rate_limit_per_s=0.1)
    assert (cfg.kc, cfg.ti_s, cfg.u_min, cfg.u_max) == (t.kc, t.ti_s, -0.349, 0.349)
    assert cfg.rate_limit_per_s == 0.1 and cfg.anti_windup
    with pytest.raises(ConfigError, match="u_limit"):
        IpiConfig.from_tuning(t, u_limit=-1.0)
    with pytest.raises(ConfigError, match="IpiConfig"):
        IpiController(t)  # type: ignore[arg-type]


def test_numpy_scalars_are_accepted() -> None:
    c, ref = _ctl(), _ctl()
    s = c.step(np.float32(0.5), np.int64(2), np.float64(0.1))  # type: ignore[arg-type]
    assert s.u == ref.step(0.5, 2.0, 0.1).u
    with pytest.raises(ConfigError, match="measurement"):
        c.step(True, 1.0, 0.1)


def test_limit_invariants_on_random_sequences() -> None:
    """Any inputs: u within limits, slew <= rate dt, u = u_unsat clipped to the window."""
    rng = np.random.default_rng(11)
    rate = 0.4
    c = _ctl(u_min=-0.5, u_max=0.35, rate_limit_per_s=rate)
    prev = c.output
    n_sat = n_rate = 0
    for _ in range(3000):
        y, r, dt = rng.normal(0, 1), rng.normal(0, 2), rng.uniform(0.01, 0.3)
        s = c.step(y, r, dt)
        assert -0.5 <= s.u <= 0.35
        assert abs(s.u - prev) <= rate * dt * (1 + 1e-12)
        if not (s.saturated or s.rate_limited):
            assert s.u == s.u_unsat
        # the applied output is the unlimited one clipped to this step's window
        lo, hi = max(-0.5, prev - rate * dt), min(0.35, prev + rate * dt)
        assert s.u == min(max(s.u_unsat, lo), hi)
        n_sat += s.saturated
        n_rate += s.rate_limited
        prev = s.u
    assert n_sat > 100 and n_rate > 100  # both limits were exercised


def test_anti_windup_is_inert_when_no_limit_acts() -> None:
    rng = np.random.default_rng(5)
    a, b = _ctl(u_min=-50.0, u_max=50.0), _ctl(u_min=-50.0, u_max=50.0, anti_windup=False)
    for _ in range(500):
        y, r, dt = rng.normal(0, 1), rng.normal(0, 1), 0.1
        sa, sb = a.step(y, r, dt), b.step(y, r, dt)
        assert not sa.saturated
        assert sa == sb
