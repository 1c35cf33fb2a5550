"""Step-response and disturbance metrics: hand-computed cases and a python-control cross-check."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ipi_mav.control.metrics import (
    DisturbanceMetrics,
    StepMetrics,
    disturbance_metrics,
    step_metrics,
)
from ipi_mav.errors import ConfigError


def test_ramp_rise_time_is_exact_by_interpolation() -> None:
    # y = t/10 on a coarse grid: 10 % at t=1, 90 % at t=9 regardless of sampling.
    t = np.linspace(0.0, 20.0, 7)
    y = np.minimum(t / 10.0, 1.0)
    m = step_metrics(t, y, setpoint=1.0)
    assert m.rise_time_s == pytest.approx(8.0, abs=1e-12)
    assert m.overshoot_pct == 0.0
    assert m.steady_state_error == pytest.approx(0.0)


def test_first_order_hand_values() -> None:
    # y = 1 - exp(-t/tau): rise = tau ln 9, 2 % settling = tau ln 50, IAE = tau, ISE = tau/2,
    # ITAE = tau^2 (integrals to infinity; record long enough that the tail is negligible).
    tau = 2.0
    t = np.linspace(0.0, 60.0, 60001)
    y = 1.0 - np.exp(-t / tau)
    m = step_metrics(t, y, setpoint=1.0)
    assert m.rise_time_s == pytest.approx(tau * math.log(9.0), abs=1e-6)
    assert m.settling_time_s == pytest.approx(tau * math.log(50.0), abs=2e-3)
    assert m.iae == pytest.approx(tau, rel=1e-6)
    assert m.ise == pytest.approx(tau / 2.0, rel=1e-6)
    assert m.itae == pytest.approx(tau**2, rel=1e-6)
    assert m.overshoot_pct == 0.0
    assert m.peak_value == pytest.approx(1.0)  # monotone: the peak is the final value


def test_second_order_overshoot_and_peak_match_formula() -> None:
    zeta, wn = 0.5, 1.0
    wd = wn * math.sqrt(1 - zeta**2)
    t = np.linspace(0.0, 40.0, 40001)
    phi = math.acos(zeta)
    y = 1 - np.exp(-zeta * wn * t) / math.sqrt(1 - zeta**2) * np.sin(wd * t + phi)
    m = step_metrics(t, y, setpoint=1.0)
    expected_pct = 100 * math.exp(-zeta * math.pi / math.sqrt(1 - zeta**2))
    assert m.overshoot_pct == pytest.approx(expected_pct, abs=1e-4)
    assert m.peak_time_s == pytest.approx(math.pi / wd, abs=1e-3)
    assert m.peak_value == pytest.approx(1 + m.overshoot_pct / 100)


def test_step_time_and_offset_and_negative_step() -> None:
    # A downward step from 5 to 3 at t=10 behaves like a unit response scaled by -2.
    tau = 1.0
    t = np.linspace(0.0, 40.0, 40001)
    y = np.where(t < 10.0, 5.0, 5.0 - 2.0 * (1.0 - np.exp(-(t - 10.0) / tau)))
    m = step_metrics(t, y, setpoint=3.0, step_time_s=10.0)
    assert m.initial_value == pytest.approx(5.0)
    assert m.rise_time_s == pytest.approx(math.log(9.0), abs=1e-6)
    assert m.settling_time_s == pytest.approx(math.log(50.0), abs=2e-3)
    assert m.iae == pytest.approx(2.0 * tau, rel=1e-5)


def test_never_rises_and_never_settles_give_nan() -> None:
    t = np.linspace(0.0, 10.0, 101)
    y = 0.5 * (1 - np.exp(-t))  # stalls at half the setpoint
    m = step_metrics(t, y, setpoint=1.0)
    assert math.isnan(m.rise_time_s)
    assert math.isnan(m.settling_time_s)
    assert m.steady_state_error == pytest.approx(0.5, abs=1e-4)
    # Against its own final value the same record does rise and settle.
    mf = step_metrics(t, y, setpoint=1.0, reference="final")
    assert math.isfinite(mf.rise_time_s)
    assert math.isfinite(mf.settling_time_s)


def test_settling_band_is_a_parameter() -> None:
    tau = 1.0
    t = np.linspace(0.0, 30.0, 30001)
    y = 1 - np.exp(-t / tau)
    m2 = step_metrics(t, y, band=0.02)
    m5 = step_metrics(t, y, band=0.05)
    assert m5.settling_time_s == pytest.approx(math.log(20.0), abs=2e-3)
    assert m5.settling_time_s < m2.settling_time_s


@pytest.mark.parametrize(
    ("zeta", "wn"), [(0.3, 1.0), (0.7, 0.2), (1.2, 0.5), (0.15, 2.0)]
)
def test_cross_check_with_python_control_step_info(zeta: float, wn: float) -> None:
    control = pytest.importorskip("control")
    sys = control.tf([wn**2], [1.0, 2 * zeta * wn, wn**2])
    t = np.linspace(0.0, 60.0 / (zeta * wn), 20001)
    resp = control.step_response(sys, t)
    y = np.asarray(resp.outputs, dtype=np.float64)
    dt = t[1] - t[0]
    info = control.step_info(y, t)
    m = step_metrics(t, y, setpoint=1.0, reference="final")
    # step_info picks samples, we interpolate: agree to within one sample.
    assert m.rise_time_s == pytest.approx(info["RiseTime"], abs=dt)
    assert m.settling_time_s == pytest.approx(info["SettlingTime"], abs=dt)
    assert m.overshoot_pct == pytest.approx(info["Overshoot"], abs=1e-9)
    assert m.peak_value == pytest.approx(info["Peak"], abs=1e-12)
    assert m.peak_time_s == pytest.approx(info["PeakTime"], abs=1e-12)
    # Against the setpoint (which the 2nd-order system reaches) the numbers agree too.
    mt = step_metrics(t, y, setpoint=1.0)
    assert mt.overshoot_pct == pytest.approx(info["Overshoot"], abs=1e-3)


def test_disturbance_hand_values() -> None:
    # Deviation a t exp(-t/T) after t_d = 5: peak a T / e at T, IAE = a T^2 (to infinity).
    a, T, t_d = 0.3, 4.0, 5.0
    t = np.linspace(0.0, 200.0, 200001)
    s = np.clip(t - t_d, 0.0, None)
    y = 2.0 + a * s * np.exp(-s / T)
    m = disturbance_metrics(t, y, setpoint=2.0, disturbance_time_s=t_d)
    assert isinstance(m, DisturbanceMetrics)
    assert m.peak_deviation == pytest.approx(a * T / math.e, rel=1e-6)
    assert m.peak_time_s == pytest.approx(T, abs=2e-3)
    assert m.iae == pytest.approx(a * T**2, rel=1e-5)
    assert m.ise == pytest.approx(a**2 * T**3 / 4.0, rel=1e-5)
    assert m.itae == pytest.approx(2 * a * T**3, rel=1e-5)
    # Recovery: s exp(-s/T) = 0.02 * T/e beyond the peak; check the definition holds.
    assert m.tolerance == pytest.approx(0.02 * abs(m.peak_deviation))
    after = t >= t_d + m.recovery_time_s
    assert np.all(np.abs(y[after] - 2.0) < m.tolerance)
    just_before = np.searchsorted(t, t_d + m.recovery_time_s) - 1
    assert abs(y[just_before] - 2.0) >= m.tolerance


def test_disturbance_not_recovered_is_nan() -> None:
    t = np.linspace(0.0, 10.0, 101)
    y = np.where(t >= 1.0, 0.1, 0.0)  # a permanent offset
    m = disturbance_metrics(t, y, setpoint=0.0, disturbance_time_s=1.0)
    assert math.isnan(m.recovery_time_s)
    assert m.residual_error == pytest.approx(0.1)


@pytest.mark.parametrize(
    ("kwargs", "fragment"),
    [
        ({"time_s": [0.0, 1.0], "y": [0.0]}, "same length"),
        ({"time_s": [0.0, 0.0, 1.0], "y": [0, 0, 0]}, "strictly increasing"),
        ({"time_s": [0.0, 1.0], "y": [0.0, math.nan]}, "finite"),
        ({"time_s": [0.0, 1.0], "y": [1.0, 1.0], "setpoint": 1.0}, "zero"),
        ({"time_s": [0.0, 1.0], "y": [0.0, 1.0], "band": 0.0}, "band"),
        ({"time_s": [0.0, 1.0], "y": [0.0, 1.0], "rise_limits": (0.9, 0.1)}, "rise_limits"),
        ({"time_s": [0.0, 1.0], "y": [0.0, 1.0], "step_time_s": 5.0}, "fewer than 2"),
    ],
)
def test_bad_input_raises_config_error(kwargs: dict[str, object], fragment: str) -> None:
    with pytest.raises(ConfigError, match=fragment):
        step_metrics(**kwargs)  # type: ignore[arg-type]


def test_results_are_frozen() -> None:
    m = step_metrics([0.0, 1.0, 2.0], [0.0, 1.0, 1.0])
    assert isinstance(m, StepMetrics)
    with pytest.raises(AttributeError):
        m.rise_time_s = 0.0  # type: ignore[misc]
    assert m.as_dict()["reference"] == "target"
