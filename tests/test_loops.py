"""Unit tests of the autopilot's small loops (ipi_mav.control.loops): analytic cases."""

from __future__ import annotations

import math

import pytest

from ipi_mav.control.ipi import IpiConfig, IpiController
from ipi_mav.control.loops import (
    BumplessController,
    DepthHold,
    HeadingHold,
    PitchHold,
    SurgeHold,
    clip,
    conditional_integration,
    step_terms,
    wrap_pi,
)


def test_conditional_integration_stops_only_into_the_limit() -> None:
    assert conditional_integration(1.0, 0.5, output_unsat=0.5, limit=1.0, error=1.0) == 1.5
    # beyond the limit and pushing further out: held
    assert conditional_integration(1.0, 0.5, output_unsat=2.0, limit=1.0, error=1.0) == 1.0
    assert conditional_integration(-1.0, -0.5, output_unsat=-2.0, limit=1.0, error=-1.0) == -1.0
    # beyond the limit but the error pulls back: integrates
    assert conditional_integration(1.0, -0.5, output_unsat=2.0, limit=1.0, error=-1.0) == 0.5


def test_wrap_and_clip() -> None:
    assert wrap_pi(math.pi) == pytest.approx(math.pi)
    assert wrap_pi(-math.pi) == pytest.approx(math.pi)
    assert wrap_pi(3 * math.pi / 2) == pytest.approx(-math.pi / 2)
    assert clip(3.0, 2.0) == 2.0 and clip(-3.0, 2.0) == -2.0 and clip(1.0, 2.0) == 1.0


def test_heading_hold_is_pd_with_its_sign_and_limit() -> None:
    loop = HeadingHold(k_psi=1.0, k_r_s=3.0, limit_rad=0.3, sign=1)
    assert loop.step(0.1, 0.0, 0.0) == pytest.approx(0.1)
    assert loop.step(0.0, 0.0, 0.01) == pytest.approx(0.03)
    assert loop.step(1.0, 0.0, 0.0) == 0.3  # clipped
    assert HeadingHold(k_psi=1.0, k_r_s=0.0, limit_rad=0.3, sign=-1).step(0.1, 0.0, 0.0) == (
        pytest.approx(-0.1))
    # the error is wrapped: 350° against 10° is -20°, not +340°
    assert loop.step(math.radians(350), math.radians(10), 0.0) == pytest.approx(-0.3)
    assert loop.step(0.1, None, 0.0) == 0.0
    assert loop.step(math.nan, 0.0, 0.0) == 0.0
    loop.enabled = False
    assert loop.step(0.1, 0.0, 0.0) == 0.0


def test_surge_hold_feedforward_and_integral() -> None:
    loop = SurgeHold(rpm_per_m_s=800.0, kp_rpm_s_m=3000.0, ki_rpm_per_m=100.0, limit_rpm=1500.0)
    assert loop.step(0.8, 0.8, 0.1) == pytest.approx(640.0)  # at speed: feedforward
    rpm = loop.step(0.7, 0.8, 0.1)  # 0.1 m/s slow
    assert rpm == pytest.approx(640.0 + 300.0 + 100.0 * 0.01)
    assert loop.integral_m == pytest.approx(0.01)
    assert loop.step(math.nan, 0.8, 0.1) == pytest.approx(640.0)  # no speed: feedforward only
    assert loop.integral_m == pytest.approx(0.01)
    # far too slow: saturated, and the integral does not wind up
    for _ in range(100):
        assert loop.step(0.0, 0.8, 0.1) == 1500.0
    assert loop.integral_m == pytest.approx(0.01)
    loop.reset()
    assert loop.integral_m == 0.0


def test_pitch_hold_signs_and_no_windup() -> None:
    loop = PitchHold(k_theta=3.0, k_q_s=8.0, k_i_per_s=0.1, limit_rad=math.radians(20.0))
    # Above the reference (θ − θref > 0): a positive stern plane (trailing edge down) pitches
    # the nose down; below it, a negative one (trailing edge up) pitches it up.
    assert loop.step(math.radians(11.0), math.radians(10.0), 0.0, 0.1) > 0.0
    assert loop.step(math.radians(9.0), math.radians(10.0), 0.0, 0.1) < 0.0
    loop2 = PitchHold(k_theta=3.0, k_q_s=8.0, k_i_per_s=0.1, limit_rad=math.radians(20.0))
    for _ in range(1000):  # 45° short of the reference: pinned at the limit, no windup
        assert loop2.step(0.0, math.radians(45.0), 0.0, 0.1) == -math.radians(20.0)
    assert loop2.integral_rad_s == 0.0


def test_depth_hold_drives_the_ipi_bumplessly() -> None:
    ctl = IpiController(IpiConfig(kc=0.1, ti_s=50.0, u_min=-0.35, u_max=0.35))
    assert isinstance(ctl, BumplessController)
    loop = DepthHold(ctl)
    assert not loop.engaged and not ctl.enabled
    step = loop.step(10.0, 10.0, 0.1, last_output=0.2)
    assert step is not None and step.u == pytest.approx(0.2)  # continues from the plane
    assert loop.engaged and ctl.enabled and loop.output == step.u
    assert loop.step(math.nan, 10.0, 0.1, last_output=0.0) is None  # refused: hold
    assert loop.output == step.u
    loop.disengage()
    assert not ctl.enabled
    # a plane beyond the controller's limit is clipped by it, and that is what is held
    loop.engage(measurement=10.0, last_output=0.5, setpoint=10.0)
    assert loop.output == 0.35


def test_step_terms_of_foreign_steps() -> None:
    class Bare:
        u = 0.1

    assert step_terms(None, 0.3) == (0.3, 0.0, 0.0, 0.0, False)
    assert step_terms(Bare(), 0.1) == (0.1, 0.0, 0.0, 0.0, False)
    ctl = IpiController(IpiConfig(kc=0.1, ti_s=50.0))
    s = ctl.step(1.0, 2.0, 0.1)
    assert step_terms(s, s.u) == (s.u_unsat, s.ff_i, s.fb_p, s.fb_i, s.saturated)
