"""Every delayed loop watched (issue 16): the verdicts of ipi_mav.experiments.sweep.loops
on synthetic records, and the predicted columns per model."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ipi_mav.experiments.sweep import SweepPoint
from ipi_mav.experiments.sweep.loops import predicted_loop_columns, watched_columns

T = np.arange(0.0, 1500.0, 0.1)
POINT = SweepPoint(vehicle="npsauv", link_delay_s=12.0, sim_rate_hz=10.0).resolved()


def _depth_error(growth: float) -> np.ndarray:
    """A step at t = 10 s answered by an oscillation decaying (< 0) or growing (> 0)."""
    tau = np.maximum(T - 10.0, 0.0)
    return -2.0 * np.exp(growth * tau) * np.cos(0.045 * tau)


def _channels(yaw_amp_deg: float, yaw_growth: float = 0.0) -> dict[str, np.ndarray]:
    yaw = math.radians(yaw_amp_deg) * np.exp(yaw_growth * (T - 1500.0)) * np.sin(0.126 * T)
    rudder = np.clip(40.0 * yaw, -math.radians(20.0), math.radians(20.0))
    return {"stern_rad": np.zeros_like(T), "rudder_rad": rudder, "heading_error_rad": yaw,
            "surge_error_m_s": np.zeros_like(T)}


def test_all_stable_is_none() -> None:
    cols = watched_columns(POINT, T, _depth_error(-0.005), True, _channels(0.05))
    assert cols["unstable_loop"] == "none" and cols["heading_stable"] is True
    assert cols["rudder_sat_frac"] == 0.0


def test_heading_limit_cycle_with_a_stable_depth_loop_is_the_heading() -> None:
    cols = watched_columns(POINT, T, _depth_error(-0.005), True, _channels(30.0))
    assert cols["unstable_loop"] == "heading" and cols["heading_stable"] is False
    assert cols["yaw_envelope_deg"] == pytest.approx(30.0, rel=0.01)
    assert cols["rudder_sat_frac"] > 0.5


def test_both_unstable_names_the_earlier_onset() -> None:
    # the yaw error leaves its 2 deg band only near the end; the depth oscillation stops
    # decaying from its first swings
    late_yaw = _channels(10.0, yaw_growth=0.01)
    cols = watched_columns(POINT, T, _depth_error(0.001), False, late_yaw)
    assert cols["heading_stable"] is False and cols["unstable_loop"] == "depth"
    cols = watched_columns(POINT, T, _depth_error(0.001), False, _channels(30.0))
    assert cols["unstable_loop"] == "heading"


def test_heading_off_is_not_judged() -> None:
    off = SweepPoint(vehicle="npsauv", heading_loop="off", sim_rate_hz=10.0).resolved()
    cols = watched_columns(off, T, _depth_error(0.001), False, _channels(30.0))
    assert cols["heading_stable"] is None and cols["unstable_loop"] == "depth"


def test_predicted_columns_per_model_ipdt() -> None:
    p = SweepPoint(vehicle="ipdt", link_delay_s=10.5, sim_rate_hz=10.0).resolved()
    cols = predicted_loop_columns(p, 10.5)
    assert p.model == "linear"
    assert cols["critical_link_delay_s"] == pytest.approx(9.9166, abs=1e-3)
    assert cols["pred_stable"] is False and cols["pred_unstable_loop"] == "depth"
    assert cols["heading_critical_link_delay_s"] is None
    assert cols["delay_margin_s"] == pytest.approx(9.9166 - 10.5, abs=1e-3)


def test_model_axis_keeps_old_keys_and_validates() -> None:
    from ipi_mav.errors import ConfigError
    from ipi_mav.experiments.sweep import parse_set

    assert SweepPoint(model="linear").key() == SweepPoint().key() == "33e67e3ab3d4658c"
    assert SweepPoint(vehicle="npsauv", model="tangent").key() != SweepPoint(
        vehicle="npsauv").key()
    with pytest.raises(ConfigError, match="axis model"):
        parse_set(["model=pade"])
    with pytest.raises(ConfigError, match="axis heading_loop"):
        parse_set(["heading_loop=maybe"])
