"""The paper's case flown in-process (no MAVLink): I + PI depth control of the NPS AUV II.

Kp comes from this project's own identification at 0.8 m/s (``sim.identify``); the
controller is tuned by Kadam's rule with ωn = 0.03 rad/s and ζ = 0.7 (paper eq. (10));
control runs at 10 Hz on depth computed from the simulated pressure sensor (noise on),
physics at the model's 100 Hz. A 10 m step must fly without touching the ±20° stern-plane
limit; a 50 m step saturates, and anti-windup must keep its overshoot far below that of
the same controller without anti-windup.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest

from ipi_mav.control.ipdt import IpdtModel
from ipi_mav.control.ipi import IpiConfig, IpiController
from ipi_mav.control.tuning import IpiTuning, tune_ipi
from ipi_mav.mavlink.pressure import pressure_to_depth_m
from sim.core import ActuatorCommand, SimConfig, SimCore
from sim.identify import IdentifyConfig, identify_ipdt

STERN_LIMIT_RAD = math.radians(20.0)
CONTROL_DT_S = 0.1  # 10 Hz
START_DEPTH_M = 20.0


@dataclass
class Flight:
    time_s: np.ndarray
    depth_m: np.ndarray
    stern_rad: np.ndarray
    saturated: np.ndarray
    setpoint_m: float
    step_m: float

    @property
    def overshoot(self) -> float:
        """Peak beyond the setpoint, as a fraction of the step."""
        return float((self.depth_m.max() - self.setpoint_m) / self.step_m)


@pytest.fixture(scope="module")
def tuning() -> IpiTuning:
    ident = identify_ipdt(IdentifyConfig(speed_m_s=0.8))
    assert ident.steady
    model = IpdtModel(kp=ident.kp, dead_time_s=ident.dead_time_s)
    return tune_ipi(model, zeta=0.7, wn_rad_s=0.03)


def _fly(tuning: IpiTuning, *, step_m: float, anti_windup: bool, duration_s: float) -> Flight:
    core = SimCore(SimConfig(initial_depth_m=START_DEPTH_M, u_m_s=0.8, seed=11))
    ctl = IpiController(IpiConfig.from_tuning(tuning, u_limit=STERN_LIMIT_RAD,
                                              anti_windup=anti_windup))
    ctl.reset(output=0.0, measurement=pressure_to_depth_m(core.sensors().abs_pressure_hpa))
    setpoint = START_DEPTH_M + step_m
    prop = core.command.prop_rpm
    n = round(duration_s / CONTROL_DT_S)
    t, y, u, sat = (np.empty(n) for _ in range(4))
    for k in range(n):
        depth = pressure_to_depth_m(core.sensors().abs_pressure_hpa)
        out = ctl.step(depth, setpoint, CONTROL_DT_S)
        core.set_command(ActuatorCommand(stern_rad=out.u, prop_rpm=prop))
        core.advance(CONTROL_DT_S)
        truth = core.truth()
        t[k], y[k], u[k], sat[k] = core.t_s, truth.depth_m, truth.actuators.stern_rad, out.saturated
    return Flight(time_s=t, depth_m=y, stern_rad=u, saturated=sat.astype(bool),
                  setpoint_m=setpoint, step_m=step_m)


def test_tuning_follows_the_identified_gain(tuning: IpiTuning) -> None:
    # Kc = 2 zeta wn / Kp with Kp ≈ 0.589 m/s per rad (docs/identify.md), Ti = 2 zeta / wn
    assert tuning.ti_s == pytest.approx(2 * 0.7 / 0.03)
    assert tuning.kc == pytest.approx(2 * 0.7 * 0.03 / 0.589, rel=0.01)


def test_10_m_step_tracks_without_saturating(tuning: IpiTuning) -> None:
    f = _fly(tuning, step_m=10.0, anti_windup=True, duration_s=300.0)
    assert not f.saturated.any()
    assert np.max(np.abs(f.stern_rad)) < STERN_LIMIT_RAD
    # a well-damped second-order-like response: the I + PI design overshoot is ~5-8 %
    assert 0.0 < f.overshoot < 0.15
    # settled: the last 60 s within 2 % of the step
    tail = f.time_s >= f.time_s[-1] - 60.0
    assert np.max(np.abs(f.depth_m[tail] - f.setpoint_m)) < 0.02 * f.step_m
    # it dived (positive stern plane = trailing edge down) on the way down
    assert f.stern_rad.max() > math.radians(5.0)


def test_50_m_step_saturates_and_anti_windup_keeps_it_tame(tuning: IpiTuning) -> None:
    aw = _fly(tuning, step_m=50.0, anti_windup=True, duration_s=400.0)
    raw = _fly(tuning, step_m=50.0, anti_windup=False, duration_s=450.0)
    # both runs hit the stern-plane limit for a long stretch
    assert aw.saturated.mean() > 0.2 and raw.saturated.mean() > 0.2
    assert np.max(aw.stern_rad) == pytest.approx(STERN_LIMIT_RAD, rel=1e-6)
    # anti-windup: small overshoot and settled at the end
    assert aw.overshoot < 0.05
    tail = aw.time_s >= aw.time_s[-1] - 60.0
    assert np.max(np.abs(aw.depth_m[tail] - aw.setpoint_m)) < 0.02 * aw.step_m
    # without it the wound-up integral drives a large overshoot
    assert raw.overshoot > 0.3
    assert raw.overshoot > 10.0 * max(aw.overshoot, 0.01)
