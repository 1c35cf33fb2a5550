"""Identification: the fits recover known processes; the NPS AUV II's Kp matches the steady
dive derived by hand from the equations; ``ipi-mav identify`` works."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from ipi_mav.cli import main
from ipi_mav.errors import ConfigError
from sim.identify import IdentifyConfig, IdentifyResult, fit_ipdt, identify_ipdt
from sim.vehicles.ipdt import IpdtPlant
from sim.vehicles.npsauv.params import NpsAuvParams


def hand_kp(u_m_s: float, params: NpsAuvParams | None = None) -> float:
    """Steady dive rate per radian of stern plane, from the linearised steady state.

    In a steady straight dive q = p = r = v = 0 and nu_dot = 0. Heave (hold-u, eps = 0):
    q2 (Zw u w + Zds u² δs) = 0  ->  w = -(Zds/Zw) u δs. Pitch: the control and Munk
    moments balance the BG righting moment, q3 (Muw u w + Mds u² δs) = zG W sin θ.
    Kinematics: depth rate = -u sin θ + w cos θ ≈ -u θ + w. (Cross-flow drag is quadratic
    in w and negligible for a 2° step; see docs/identify.md.)
    """
    p = params if params is not None else NpsAuvParams()
    c = p.hydro
    q3 = 0.5 * p.rho_kg_m3 * p.length_m ** 3
    w_per_rad = -(c.Zds / c.Zw) * u_m_s
    moment_per_rad = q3 * (c.Muw * u_m_s * w_per_rad + c.Mds * u_m_s ** 2)
    theta_per_rad = moment_per_rad / (p.r_g_m[2] * p.weight_n)
    return -u_m_s * theta_per_rad + w_per_rad


@pytest.fixture(scope="module")
def paper_case() -> IdentifyResult:
    return identify_ipdt(IdentifyConfig(speed_m_s=0.8, step_rad=0.03491))


# ---- the fitting, on processes with known answers ---------------------------------------

def test_fits_recover_an_exact_ipdt_process() -> None:
    plant = IpdtPlant(kp=0.79, dead_time_s=3.3, dt_s=0.1, initial_output=20.0)
    t = 0.1 * np.arange(0, 1601)
    y = [20.0]
    for k in range(1, len(t)):
        y.append(plant.step(0.05 if t[k - 1] >= 10.0 else 0.0))
    tangent, ls = fit_ipdt(t, np.array(y), step_time_s=10.0, step=0.05, steady_window_s=40.0)
    assert tangent.fit.kp == pytest.approx(0.79, rel=1e-9)
    assert tangent.fit.dead_time_s == pytest.approx(3.3, abs=1e-6)
    assert tangent.slope_change < 1e-9
    assert ls.kp == pytest.approx(0.79, rel=1e-6)
    assert ls.dead_time_s == pytest.approx(3.3, abs=1e-4)
    assert ls.r_squared == pytest.approx(1.0, abs=1e-9) and ls.rms_residual_m < 1e-6


def test_tangent_of_an_integrator_with_lag_gives_the_lag_as_dead_time() -> None:
    """Kp/(s (T s + 1)) e^{-L s}: the asymptote is Kp δ (t - L - T), so d = L + T exactly."""
    kp, lag, delay, step = 0.6, 8.0, 1.5, 0.035
    t = np.linspace(0.0, 300.0, 3001)
    tau = np.maximum(0.0, t - 5.0 - delay)
    y = 20.0 + kp * step * (tau - lag * (1.0 - np.exp(-tau / lag)))
    tangent, ls = fit_ipdt(t, y, step_time_s=5.0, step=step, steady_window_s=50.0)
    assert tangent.fit.kp == pytest.approx(kp, rel=1e-6)
    assert tangent.fit.dead_time_s == pytest.approx(delay + lag, abs=1e-3)
    # the LS compromise sits just below: it also fits the curved start
    assert 0.9 * (delay + lag) < ls.dead_time_s < delay + lag + 1e-6
    assert ls.r_squared > 0.999


def test_fit_rejects_short_or_bad_records() -> None:
    t = np.linspace(0.0, 50.0, 501)
    with pytest.raises(ConfigError, match="steady_window_s"):
        fit_ipdt(t, t * 0.01, step_time_s=10.0, step=0.03, steady_window_s=30.0)
    with pytest.raises(ConfigError, match="same length"):
        fit_ipdt(t, t[:-1], step_time_s=0.0, step=0.03, steady_window_s=10.0)
    with pytest.raises(ConfigError, match="step"):
        fit_ipdt(t, t, step_time_s=0.0, step=0.0, steady_window_s=10.0)


# ---- the NPS AUV II ---------------------------------------------------------------------

def test_paper_case_kp_matches_the_hand_derived_steady_dive(paper_case: IdentifyResult) -> None:
    r = paper_case
    assert r.steady and r.tangent.slope_change < 1e-3
    expected = hand_kp(0.8)
    assert expected == pytest.approx(0.589, abs=0.001)
    assert r.kp == pytest.approx(expected, rel=0.01)
    # positive stern plane (trailing edge down) dives: Kp > 0 and the vehicle pitches down
    assert r.kp > 0.0 and r.pitch_rad[-1] < 0.0
    # the effective dead time is the slow pitch-up of the hull (BG pendulum against Mq)
    assert 5.0 < r.dead_time_s < 20.0


def test_least_squares_cross_check_agrees(paper_case: IdentifyResult) -> None:
    ls = paper_case.least_squares
    assert ls.kp == pytest.approx(paper_case.kp, rel=0.02)
    assert abs(ls.dead_time_s - paper_case.dead_time_s) < 2.0
    assert ls.r_squared > 0.9995
    assert ls.rms_residual_m <= paper_case.tangent.fit.rms_residual_m + 1e-12
    d = paper_case.to_dict()
    assert d["speed_m_s"] == 0.8 and d["kp"] == paper_case.kp
    assert d["least_squares_fit"]["r_squared"] == ls.r_squared
    header = paper_case.to_csv().splitlines()[0]
    assert header == "time_s,depth_m,stern_rad,pitch_rad,heave_m_s,pitch_rate_rad_s"


@pytest.mark.parametrize("speed_m_s", [0.3, 0.5])
def test_stern_authority_falls_with_speed_and_reverses_below_0_4_m_s(speed_m_s: float) -> None:
    """Kp(u) = u (a u² - b): the BG righting moment does not scale with u², the plane's lift
    on the heave does, so at low speed the upward tail force wins and the vehicle climbs."""
    r = identify_ipdt(IdentifyConfig(speed_m_s=speed_m_s))
    expected = hand_kp(speed_m_s)
    assert r.kp == pytest.approx(expected, rel=0.03)
    assert (r.kp < 0.0) == (speed_m_s < 0.4)


def test_identify_config_validates() -> None:
    for kwargs, field in (({"speed_m_s": 0.0}, "speed_m_s"), ({"step_rad": 0.0}, "step_rad"),
                          ({"step_rad": 0.5}, "step_rad"), ({"duration_s": 80.0}, "duration_s"),
                          ({"record_dt_s": 0.015}, "record_dt_s"),
                          ({"pre_step_s": 0.05}, "pre_step_s")):
        with pytest.raises(ConfigError, match=field):
            IdentifyConfig(**kwargs)  # type: ignore[arg-type]


# ---- the command line -------------------------------------------------------------------

def test_cli_json_has_the_documented_keys(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["identify", "--json", "--duration", "120", "--steady-window", "30"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert isinstance(out, list) and len(out) == 1
    row = out[0]
    for key in ("speed_m_s", "kp", "dead_time_s", "least_squares_fit", "tangent_fit"):
        assert key in row
    assert row["speed_m_s"] == 0.8
    assert row["kp"] == pytest.approx(hand_kp(0.8), rel=0.01)
    assert set(row["least_squares_fit"]) == {"kp", "dead_time_s", "rms_residual_m", "r_squared"}


def test_cli_speeds_table_and_plot(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    fig = tmp_path / "ident.png"
    code = main(["identify", "--speeds", "0.8,1.0", "--step-deg", "2", "--duration", "120",
                 "--steady-window", "30", "--plot", str(fig)])
    assert code == 0
    out = capsys.readouterr().out
    rows = [ln.split() for ln in out.splitlines()]
    table = [r for r in rows if len(r) == 8 and r[-1] in ("yes", "NO")]
    kps = {float(r[0]): float(r[1]) for r in table}
    assert set(kps) == {0.8, 1.0} and all(r[-1] == "yes" for r in table)
    assert kps[0.8] == pytest.approx(hand_kp(0.8), rel=0.01)
    assert kps[1.0] == pytest.approx(hand_kp(1.0), rel=0.01)
    assert "0.7918" in out
    assert fig.stat().st_size > 10_000
    assert fig.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not list(tmp_path.glob(".identify-*"))  # no temp file left behind


def test_cli_bad_input_is_one_line_and_writes_nothing(capsys: pytest.CaptureFixture[str],
                                                       tmp_path: Path) -> None:
    assert main(["identify", "--speeds", "0.8,abc"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--speeds" in err[0]
    fig = tmp_path / "never.png"
    assert main(["identify", "--speed", "9", "--plot", str(fig)]) == 2
    assert "speed_m_s" in capsys.readouterr().err
    assert not fig.exists()
    # a path that cannot be written: a file-system error, exit 3 (issue 14 item 7)
    assert main(["identify", "--plot", str(tmp_path / "nodir" / "x.png")]) == 3
    assert "does not exist" in capsys.readouterr().err
    assert math.isfinite(hand_kp(1.0))


def test_a_heavy_vehicle_is_stepped_from_its_trim(paper_case: IdentifyResult) -> None:
    heavy = identify_ipdt(IdentifyConfig(params=NpsAuvParams(weight_n=53400.0 + 50.0)))
    stern0 = float(heavy.stern_rad[0])
    assert stern0 > 0.005  # trim deflection carries the weight
    assert np.ptp(heavy.depth_m[heavy.time_s <= heavy.step_time_s]) < 1e-6  # level before
    assert float(heavy.stern_rad[-1]) == pytest.approx(stern0 + 0.03491, rel=1e-9)
    # about the same local gain as the neutral vehicle
    assert heavy.kp == pytest.approx(paper_case.kp, rel=0.01)


@pytest.mark.parametrize("method", ["tangent", "ipdt-lsq", "ipdt-lag"])
def test_cli_method_json(capsys: pytest.CaptureFixture[str], method: str) -> None:
    assert main(["identify", "--method", method, "--json", "--duration", "120",
                 "--steady-window", "30"]) == 0
    (row,) = json.loads(capsys.readouterr().out)
    assert {"method", "kp", "dead_time_s", "lag_s", "fit_rmse", "record_s"} <= set(row)
    assert row["method"] == method and row["record_s"] == pytest.approx(120.0)
    # least squares over a short record leans on the curved start: Kp 1.7 % low at 120 s
    assert row["kp"] == pytest.approx(hand_kp(0.8), rel=0.03 if method == "ipdt-lsq" else 0.01)
    # the lag model fits the dive an order of magnitude better than either IPDT
    assert (row["lag_s"] is None) == (method != "ipdt-lag")
    assert row["fit_rmse"] < (2e-3 if method == "ipdt-lag" else 2e-2)
