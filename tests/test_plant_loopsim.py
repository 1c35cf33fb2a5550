"""The linear-plant loop simulation; the sweep's predicted metrics follow the chosen model."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from ipi_mav.control.identification import ipdt_lag_step_response
from ipi_mav.control.ipdt import IpdtModel
from ipi_mav.control.ipi import IpiConfig, IpiController
from ipi_mav.control.loopsim import simulate_ipdt_loop
from ipi_mav.control.plant_loopsim import simulate_plant_loop
from ipi_mav.control.sampled_loop import ipdt_plant
from ipi_mav.control.tuning import tune_ipi
from ipi_mav.errors import SimulationError
from ipi_mav.experiments.sweep import SweepPoint, evaluate_point
from ipi_mav.experiments.sweep.executors import Measurement


@dataclass
class _Hold:
    """A 'controller' that outputs a constant (the open-loop step through the hold)."""

    value: float

    def reset(self, *, output: float = 0.0, measurement: float = 0.0) -> None:
        pass

    def step(self, measurement: float, setpoint: float, dt_s: float) -> _Hold:
        return self

    @property
    def u(self) -> float:
        return self.value


def test_ipdt_plant_reproduces_the_exact_ipdt_loop_with_a_fractional_delay() -> None:
    model = IpdtModel(kp=0.0506, dead_time_s=6.0)
    t = tune_ipi(model, zeta=0.7, k=1.0)
    ref = simulate_ipdt_loop(model, IpiController(IpiConfig(kc=t.kc, ti_s=t.ti_s)),
                             t_end_s=200.0, dt_s=0.1, setpoint=1.0, real_dead_time_s=8.37)
    run = simulate_plant_loop(ipdt_plant(0.0506, 6.0), IpiController(IpiConfig(kc=t.kc,
                              ti_s=t.ti_s)), t_end_s=200.0, dt_s=0.1, setpoint=1.0,
                              extra_delay_s=2.37)
    np.testing.assert_allclose(run.y, ref.y, rtol=0, atol=1e-9)
    np.testing.assert_allclose(run.u, ref.u, rtol=0, atol=1e-9)


def test_lag_plant_open_loop_step_is_the_closed_form() -> None:
    """Kp e^{-Ls}/(s (Ts+1)) behind the hold, L = 2.35 s (a fraction of a period), T = 4 s."""
    run = simulate_plant_loop(ipdt_plant(0.6, 1.5, 4.0), _Hold(0.035), t_end_s=60.0,
                              dt_s=0.1, extra_delay_s=0.85)
    exact = ipdt_lag_step_response(run.time_s, y0=0.0, kp=0.6, dead_time_s=2.35, lag_s=4.0,
                                   step=0.035, step_time_s=0.0)
    np.testing.assert_allclose(run.y, exact, rtol=0, atol=1e-12)


def test_a_diverging_loop_raises() -> None:
    with pytest.raises(SimulationError, match="diverged"):
        simulate_plant_loop(ipdt_plant(5.0, 0.0), IpiController(IpiConfig(kc=-50.0, ti_s=1.0)),
                            t_end_s=1e4, dt_s=0.1)


def _no_run(point: SweepPoint, work: Path) -> Measurement:
    raise SimulationError("not flown: the prediction needs no run")


def test_sweep_predicted_metrics_follow_the_chosen_model(tmp_path: Path) -> None:
    """The predicted step metrics are simulated on the model the point names, consistent
    with that model's margin (issue 16): tangent ~ the tuned-on IPDT, ipdt-lag and linear
    their own plants; the stability flags agree with the margins."""
    from ipi_mav.control.predict import predict_plant_point
    from sim.loop_models import depth_plant, identified_fits

    rows = {}
    for model in ("tangent", "ipdt-lag", "linear"):
        point = SweepPoint(vehicle="npsauv", model=model, link_delay_s=12.0, duration_s=1000.0)
        rows[model] = evaluate_point(point, tmp_path / model, _no_run)
        assert rows[model]["status"] == "failed"  # not flown; the prediction is still there
    for model, row in rows.items():
        assert row["pred_stable"] is True and row["pred_sim_stable"] is True
        assert row["critical_link_delay_s"] == pytest.approx(
            row[f"critical_link_delay_{model.replace('-', '_')}_s"], rel=1e-9)
    # ipdt-lag: exactly the integrator + lag + dead-time plant identified at 0.8 m/s
    t = SweepPoint(vehicle="npsauv").resolved()
    from ipi_mav.autopilot.core import DepthLoopConfig

    tuning = DepthLoopConfig(kp_m_s_per_rad=t.model_kp or 0.0,
                             dead_time_s=t.model_dead_time_s or 0.0, zeta=0.7,
                             wn_rad_s=0.03).tuning()
    lag = predict_plant_point(depth_plant("ipdt-lag", 0.8), tuning, extra_delay_s=12.0, step=2.0,
                              duration_s=990.0)
    assert rows["ipdt-lag"]["pred_overshoot_pct"] == pytest.approx(lag.overshoot_pct, rel=1e-12)
    assert rows["ipdt-lag"]["pred_iae"] == pytest.approx(lag.iae, rel=1e-12)
    assert identified_fits(0.8)["ipdt-lag"].lag_s is not None
    # the models differ near the boundary: the tangent (13.0 s margin) predicts about 50 %
    # overshoot at 12 s of link delay, ipdt-lag and linear (14.7, 14.9 s) about 41 %
    over = {m: r["pred_overshoot_pct"] for m, r in rows.items()}
    assert over["tangent"] > over["ipdt-lag"] + 5.0 and over["tangent"] > over["linear"] + 5.0
    assert math.isclose(over["linear"], over["ipdt-lag"], abs_tol=2.0)
