"""Peer methods of the paper's Table and the discrete PID they need."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ipi_mav.control.ipdt import PAPER_BENCHMARK
from ipi_mav.control.ipi import IpiConfig, IpiController
from ipi_mav.control.peers import (
    PEER_METHODS,
    PeerFormulaNotFound,
    PeerMethod,
    PidController,
    PidSettings,
    peer_method,
    peer_settings,
    series_to_ideal,
)
from ipi_mav.control.tuning import tune_ipi
from ipi_mav.errors import ConfigError


def test_table_peers_are_recorded_in_order_and_none_is_invented() -> None:
    assert [m.key for m in PEER_METHODS] == ["wang_cluett", "sree_chidambaram", "ali_majhi"]
    assert [m.tex_key for m in PEER_METHODS] == ["wang2", "sree", "ali"]
    for m in PEER_METHODS:
        assert m.formula_found is False and m.tune is None
        assert "formula not found" in m.source
        with pytest.raises(PeerFormulaNotFound, match="formula not found"):
            peer_settings(m.key, PAPER_BENCHMARK)
    assert "1997" in peer_method("wang_cluett").citation
    assert "ISA Trans. 49" in peer_method("ali_majhi").citation
    with pytest.raises(ConfigError, match="unknown peer"):
        peer_method("ziegler")


def test_peer_method_flag_must_match_formula() -> None:
    with pytest.raises(ConfigError, match="formula_found"):
        PeerMethod(
            key="x", name="x", tex_key="x", citation="x", controller_form="PID",
            formula_found=True, source="x",
        )


def test_series_to_ideal_hand_values_and_frequency_response() -> None:
    # Kc'=2, Ti'=10, Td'=2.5: Kc = 2 (1 + 0.25) = 2.5, Ti = 12.5, Td = 25/12.5 = 2.
    s = series_to_ideal(2.0, 10.0, 2.5)
    assert (s.kc, s.ti_s, s.td_s) == pytest.approx((2.5, 12.5, 2.0))
    for w in (0.01, 0.3, 4.0):
        jw = 1j * w
        series = 2.0 * (1 + 1 / (10.0 * jw)) * (1 + 2.5 * jw)
        ideal = s.kc * (1 + 1 / (s.ti_s * jw) + s.td_s * jw)
        assert ideal == pytest.approx(series)


def test_from_parallel_hand_values() -> None:
    s = PidSettings.from_parallel(3.0, 0.5, 1.5)
    assert (s.kc, s.ti_s, s.td_s) == pytest.approx((3.0, 6.0, 0.5))
    assert math.isinf(PidSettings.from_parallel(1.0, 0.0).ti_s)


def test_pid_step_hand_computed() -> None:
    # Kc=2, Ti=4, Td=1, N=10 (Tf=0.1), b=0.5, c=0, dt=0.1.
    pid = PidController(PidSettings(kc=2.0, ti_s=4.0, td_s=1.0, n_filter=10.0, b=0.5, c=0.0))
    s1 = pid.step(measurement=0.0, setpoint=1.0, dt_s=0.1)
    # p = 2 (0.5 - 0) = 1; i = 2/4 * 1 * 0.1 = 0.05; d = 0 (no kick on the first step).
    assert (s1.p, s1.i, s1.d, s1.u) == pytest.approx((1.0, 0.05, 0.0, 1.05))
    s2 = pid.step(measurement=0.2, setpoint=1.0, dt_s=0.1)
    # p = 2 (0.5 - 0.2) = 0.6; i = 0.05 + 0.5 * 0.8 * 0.1 = 0.09;
    # d = (0.1 * 0 + 2 * 1 * (-0.2 - 0)) / (0.1 + 0.1) = -2.0.
    assert (s2.p, s2.i, s2.d) == pytest.approx((0.6, 0.09, -2.0))
    assert s2.u == pytest.approx(0.6 + 0.09 - 2.0)
    s3 = pid.step(measurement=0.2, setpoint=1.0, dt_s=0.1)
    # d decays with the filter: (0.1 * -2 + 0) / 0.2 = -1.0.
    assert s3.d == pytest.approx(-1.0)


def test_pid_filtered_derivative_of_a_ramp_tends_to_kc_td_slope() -> None:
    pid = PidController(PidSettings(kc=1.5, ti_s=math.inf, td_s=2.0, n_filter=8.0, b=0.0, c=0.0))
    d = 0.0
    for k in range(400):
        d = pid.step(measurement=-0.3 * 0.05 * k, setpoint=0.0, dt_s=0.05).d
    assert d == pytest.approx(1.5 * 2.0 * 0.3, rel=1e-9)


def test_pid_with_b0_and_no_derivative_is_the_i_plus_pi_controller() -> None:
    tuning = tune_ipi(PAPER_BENCHMARK, zeta=0.7, k=2.0)
    ipi = IpiController(IpiConfig(kc=tuning.kc, ti_s=tuning.ti_s))
    pid = PidController(PidSettings(kc=tuning.kc, ti_s=tuning.ti_s, b=0.0, c=0.0))
    rng = np.random.default_rng(7)
    for _ in range(500):
        y, r = rng.normal(), rng.normal()
        assert pid.step(y, r, 0.1).u == pytest.approx(ipi.step(y, r, 0.1).u, rel=1e-12, abs=1e-12)


def test_pid_saturation_conditional_integration_and_reset() -> None:
    pid = PidController(PidSettings(kc=1.0, ti_s=1.0), u_min=-0.5, u_max=0.5)
    for _ in range(100):
        st = pid.step(measurement=0.0, setpoint=10.0, dt_s=0.1)
    assert st.u == 0.5 and st.saturated
    assert st.i == 0.0  # never integrated while pinned at the limit
    first = pid.step(measurement=9.9, setpoint=10.0, dt_s=0.1)
    assert not first.saturated  # recovers at once: no wound-up integral
    pid.reset(output=0.3, measurement=2.0)
    st = pid.step(measurement=2.0, setpoint=2.0, dt_s=0.1)
    assert st.u == pytest.approx(0.3)


@pytest.mark.parametrize(
    ("args", "fragment"),
    [
        ((math.nan, 1.0, 0.1), "measurement"),
        ((0.0, math.inf, 0.1), "setpoint"),
        ((0.0, 1.0, 0.0), "dt_s"),
    ],
)
def test_pid_rejects_bad_input_without_touching_state(
    args: tuple[float, float, float], fragment: str
) -> None:
    pid = PidController(PidSettings(kc=1.0, ti_s=2.0, td_s=0.5, n_filter=10.0))
    pid.step(0.1, 1.0, 0.1)
    before = (pid._i, pid._d, pid._v_prev, pid.output)
    with pytest.raises(ConfigError, match=fragment):
        pid.step(*args)
    assert (pid._i, pid._d, pid._v_prev, pid.output) == before


@pytest.mark.parametrize(
    ("kwargs", "fragment"),
    [
        ({"kc": 0.0, "ti_s": 1.0}, "kc"),
        ({"kc": 1.0, "ti_s": 0.0}, "ti_s"),
        ({"kc": 1.0, "ti_s": 1.0, "td_s": -1.0}, "td_s"),
        ({"kc": 1.0, "ti_s": 1.0, "n_filter": 0.0}, "n_filter"),
        ({"kc": 1.0, "ti_s": 1.0, "b": math.nan}, "b"),
    ],
)
def test_pid_settings_validation(kwargs: dict[str, float], fragment: str) -> None:
    with pytest.raises(ConfigError, match=fragment):
        PidSettings(**kwargs)


def test_pid_is_stable_on_the_paper_plant_as_i_plus_pi() -> None:
    """A PID in the I + PI configuration regulates the paper's plant (exact delay line)."""
    tuning = tune_ipi(PAPER_BENCHMARK, zeta=0.7, k=2.0)
    pid = PidController(PidSettings(kc=tuning.kc, ti_s=tuning.ti_s, b=0.0, c=0.0))
    dt = 0.05
    n_delay = round(PAPER_BENCHMARK.dead_time_s / dt)
    line = [0.0] * n_delay
    y = 0.0
    ys = []
    for _ in range(round(600 / dt)):
        u = pid.step(y, 1.0, dt).u
        line.append(u)
        y += PAPER_BENCHMARK.kp * line.pop(0) * dt
        ys.append(y)
    tail = np.asarray(ys[-round(100 / dt):])
    assert np.max(np.abs(tail - 1.0)) < 1e-3


def test_pid_runs_in_the_loop_simulator_like_the_i_plus_pi() -> None:
    """PidController satisfies the loop simulator's Controller protocol; b = 0 gives the I + PI."""
    from ipi_mav.control.loopsim import simulate_ipdt_loop

    tuning = tune_ipi(PAPER_BENCHMARK, zeta=0.7, k=1.5)
    common = {"t_end_s": 200.0, "dt_s": 0.05, "disturbance": 0.2, "disturbance_time_s": 120.0}
    ref = simulate_ipdt_loop(
        PAPER_BENCHMARK, IpiController(IpiConfig(kc=tuning.kc, ti_s=tuning.ti_s)), **common
    )
    pid = PidController(PidSettings(kc=tuning.kc, ti_s=tuning.ti_s, b=0.0, c=0.0))
    res = simulate_ipdt_loop(PAPER_BENCHMARK, pid, **common)
    np.testing.assert_allclose(res.y, ref.y, rtol=0, atol=1e-9)
    assert set(res.terms) >= {"p", "i", "d", "u_unsat", "saturated"}
    # Error feedback (b = 1) changes the setpoint response but not the disturbance rejection.
    pe = PidController(PidSettings(kc=tuning.kc, ti_s=tuning.ti_s, b=1.0))
    res_b1 = simulate_ipdt_loop(PAPER_BENCHMARK, pe, **{**common, "setpoint": 0.0})
    ref_0 = simulate_ipdt_loop(
        PAPER_BENCHMARK,
        IpiController(IpiConfig(kc=tuning.kc, ti_s=tuning.ti_s)),
        **{**common, "setpoint": 0.0},
    )
    np.testing.assert_allclose(res_b1.y, ref_0.y, rtol=0, atol=1e-9)
    assert np.max(res_b1.y) > 0.05  # the disturbance did move the output
