"""The linearised NPS AUV II and the exact delay margins of the sampled loops (issue 16).

Checks: the heave-pitch and sway-yaw eigenvalues against a second finite-difference
Jacobian (another step size); the linear heave-pitch plant's steady dive rate against the
hand-derived Kp and its step response against the 6-DOF simulator's; the IPDT plant's
closed-form margin (ipi_mav.control.analysis) reproduced through the same sampled path.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from ipi_mav.control.analysis import loop_margins
from ipi_mav.control.ipdt import IpdtModel
from ipi_mav.control.sampled_loop import (
    discretise_zoh,
    ipdt_plant,
    ipi_feedback,
    sampled_loop_margin,
)
from ipi_mav.control.tuning import tune_ipi
from ipi_mav.errors import ConfigError
from sim.linearise import (
    HEAVE_PITCH_STATES,
    SWAY_YAW_STATES,
    VehicleLinear,
    depth_loop_margin,
    linearise_vehicle,
)
from sim.vehicles.npsauv.trim import dive_rate_gain, linearize


@pytest.fixture(scope="module")
def vehicle() -> VehicleLinear:
    return linearise_vehicle(0.8)


def _eig(a: np.ndarray) -> np.ndarray:
    return np.sort_complex(np.linalg.eigvals(a))


def test_subsystem_eigenvalues_against_a_second_finite_difference(vehicle: VehicleLinear
                                                                  ) -> None:
    other = linearize(vehicle.params, vehicle.trim.x, vehicle.trim.u, rel_step=1e-4)
    for idx in (HEAVE_PITCH_STATES, SWAY_YAW_STATES):
        ix = np.ix_(list(idx), list(idx))
        e1, e2 = _eig(vehicle.full.a[ix]), _eig(other.a[ix])
        # the cross-flow drag (w|w|, non-smooth at zero) limits the agreement to ~2e-5
        assert np.max(np.abs(e1 - e2)) < 1e-4 * float(np.max(np.abs(e1)))
    hp = _eig(vehicle.full.a[np.ix_(list(HEAVE_PITCH_STATES), list(HEAVE_PITCH_STATES))])
    # the depth integrator, the dominant real pole of docs/npsauv.md section 5, a pitch pair
    assert np.min(np.abs(hp)) < 1e-9
    assert np.any(np.abs(hp - (-0.0895)) < 5e-4)
    assert np.all(hp.real < 1e-9)
    assert vehicle.coupling < 2e-3


def test_heave_pitch_dc_gain_is_the_hand_derived_kp(vehicle: VehicleLinear) -> None:
    # steady dive rate per rad of stern plane: for the integrating plant, lim s->0 s P(s)
    a, b, c = vehicle.heave_pitch.a, vehicle.heave_pitch.b, vehicle.heave_pitch.c
    s = 1e-9
    gain = float((c @ np.linalg.solve(s * np.eye(a.shape[0]) - a, b))[0, 0]) * s
    assert gain == pytest.approx(dive_rate_gain(vehicle.params, 0.8), rel=1e-4)


def test_linear_step_response_matches_the_simulator(vehicle: VehicleLinear) -> None:
    from sim.identify import IdentifyConfig, identify_ipdt

    rec = identify_ipdt(IdentifyConfig(duration_s=120.0, steady_window_s=30.0))
    ad, bd = discretise_zoh(vehicle.heave_pitch, 0.1)
    x = np.zeros((ad.shape[0], 1))
    depth = []
    for t in rec.time_s:
        depth.append(float((vehicle.heave_pitch.c @ x)[0, 0]))
        x = ad @ x + bd * (rec.config.step_rad if t >= rec.step_time_s - 1e-9 else 0.0)
    lin = np.array(depth)
    meas = rec.depth_m - rec.depth_m[0]
    # the rate limit (2 deg in 0.2 s) and the non-linear terms: within 1 % of the dive
    assert np.max(np.abs(lin - meas)) < 0.01 * float(np.max(np.abs(meas)))


@pytest.mark.parametrize("dt_s", [0.001, 0.1])
def test_ipdt_margin_through_the_sampled_path(dt_s: float) -> None:
    model = IpdtModel(kp=0.0506, dead_time_s=6.0)
    tuning = tune_ipi(model, zeta=0.7, k=1.0)
    closed = loop_margins(model, kc=tuning.kc, ti_s=tuning.ti_s)
    m = sampled_loop_margin(ipdt_plant(0.0506, 6.0), ipi_feedback(tuning.kc, tuning.ti_s, dt_s),
                            dt_s)
    assert m.nominal_stable and len(m.crossovers_rad_s) == 1
    # the hold is half a period of delay at low frequency: closed form - h/2 to 1e-3 relative
    assert m.delay_margin_s == pytest.approx(closed.delay_margin_s - dt_s / 2, rel=1e-3)
    assert m.gain_crossover_rad_s == pytest.approx(closed.gain_crossover_rad_s, rel=2e-3)
    # the margin is the boundary: the loop with that extra delay has no margin left
    edge = sampled_loop_margin(ipdt_plant(0.0506, 6.0 + m.delay_margin_s),
                               ipi_feedback(tuning.kc, tuning.ti_s, dt_s), dt_s)
    assert abs(edge.delay_margin_s) < 1e-6


def test_unstable_loop_and_bad_plant() -> None:
    tuning = tune_ipi(IpdtModel(kp=0.0506, dead_time_s=6.0), zeta=0.7, k=1.0)
    m = sampled_loop_margin(ipdt_plant(0.0506, 30.0), ipi_feedback(tuning.kc, tuning.ti_s, 0.1),
                            0.1)
    assert m.delay_margin_s < 0 and not m.nominal_stable
    wrong_sign = sampled_loop_margin(ipdt_plant(-0.0506, 6.0),
                                     ipi_feedback(tuning.kc, tuning.ti_s, 0.1), 0.1)
    assert math.isnan(wrong_sign.delay_margin_s) and not wrong_sign.nominal_stable
    with pytest.raises(ConfigError):
        ipdt_plant(0.05, -1.0)


def test_depth_margin_of_the_vehicle_beats_the_tangent_model(vehicle: VehicleLinear) -> None:
    tuning = tune_ipi(IpdtModel(kp=0.5888, dead_time_s=11.47), zeta=0.7, wn_rad_s=0.03)
    lin = depth_loop_margin(vehicle, kc=tuning.kc, ti_s=tuning.ti_s, rate_hz=10.0)
    tan = sampled_loop_margin(ipdt_plant(0.5888, 11.47), ipi_feedback(tuning.kc, tuning.ti_s,
                                                                      0.1), 0.1)
    lag = sampled_loop_margin(ipdt_plant(0.5885, 1.858, 9.539),
                              ipi_feedback(tuning.kc, tuning.ti_s, 0.1), 0.1)
    assert lin.nominal_stable
    assert tan.delay_margin_s < lag.delay_margin_s < lin.delay_margin_s
    assert lag.delay_margin_s == pytest.approx(lin.delay_margin_s, rel=0.02)
