"""STABILIZE's yaw and forward sticks (issue 15 item 5), in memory: ControlLaw <-> SimCore.

ArduSub/mode_stabilize.cpp (``ModeStabilize::run``): the yaw stick (RC channel 4,
MANUAL_CONTROL ``r`` via ArduSub/joystick.cpp) is a target yaw *rate*
(``get_pilot_desired_yaw_rate`` in ArduSub/Attitude.cpp); released, the rate is held at 0
for 250 ms and then the heading of that moment is held; the forward stick (channel 5,
``x``) is forward thrust (``motors.set_forward``). On the NPS AUV II (rudder + propeller)
the rate is flown on the rudder and the forward stick moves the surge loop's speed target
(ipi_mav/autopilot/pilot.py, module docstring). ArduSub/mode_manual.cpp passes the
sticks straight through: MANUAL's rudder and propeller follow them open loop.

Signs: NED, yaw rate r > 0 = clockwise seen from above = a right turn.
"""

from __future__ import annotations

import math

import pytest
from pilot_harness import DT_S, Loop

from ipi_mav.autopilot.intent import Intent
from ipi_mav.autopilot.modes import Mode
from ipi_mav.autopilot.pilot import PILOT_YAW_DECEL_S, PILOT_YAW_RATE_MAX_RAD_S
from ipi_mav.autopilot.vehicle_state import ControlKind
from ipi_mav.control.loops import wrap_pi


def test_stabilize_is_the_control_kind_of_the_mode() -> None:
    assert Intent(mode=Mode.STABILIZE, armed=True).control_kind() is ControlKind.STABILIZE


@pytest.mark.parametrize("yaw", [1.0, -1.0])
def test_yaw_stick_is_a_yaw_rate_right_is_clockwise(yaw: float) -> None:
    loop = Loop()
    loop.fly(5.0)
    psi0 = loop.yaw_rad
    loop.stick(yaw=yaw)
    loop.fly(40.0)
    # a right stick turns clockwise seen from above: r > 0 (NED), heading grows
    assert math.copysign(1.0, loop.r_rad_s) == yaw
    assert abs(loop.r_rad_s) > 0.5 * PILOT_YAW_RATE_MAX_RAD_S
    assert yaw * wrap_pi(loop.yaw_rad - psi0) > math.radians(30.0)


def test_half_a_yaw_stick_tracks_half_the_rate() -> None:
    loop = Loop()
    loop.stick(yaw=0.5)
    loop.fly(60.0)
    want = 0.5 * PILOT_YAW_RATE_MAX_RAD_S
    assert loop.r_rad_s == pytest.approx(want, rel=0.3)
    assert abs(loop.cmd.rudder_rad) < loop.cfg.heading.rudder_limit_rad  # not saturated


def test_released_yaw_stick_stops_the_turn_and_holds_the_new_heading() -> None:
    loop = Loop()
    loop.stick(yaw=1.0)
    loop.fly(30.0)
    loop.stick()  # released
    loop.fly(PILOT_YAW_DECEL_S + DT_S)
    held = loop.law.pilot_heading_rad
    assert held is not None
    loop.fly(80.0)
    assert abs(loop.r_rad_s) < math.radians(0.2)
    assert abs(wrap_pi(loop.yaw_rad - held)) < math.radians(3.0)
    assert loop.law.pilot_heading_rad == held  # captured once, after the 250 ms


def test_forward_stick_raises_the_speed_and_back_lowers_it() -> None:
    loop = Loop()
    loop.fly(30.0)
    cruise = loop.u_m_s
    assert cruise == pytest.approx(loop.cfg.surge.speed_m_s, abs=0.05)
    loop.stick(forward=1.0)
    loop.fly(60.0)
    fast = loop.u_m_s
    assert fast > cruise + 0.3  # surge up
    loop.stick(forward=-0.5)
    loop.fly(60.0)
    assert loop.u_m_s < cruise - 0.2


def test_no_stick_flies_as_before() -> None:
    # neutral sticks: heading hold on the engage heading, cruise speed (no behaviour change)
    loop = Loop()
    loop.fly(20.0)
    assert abs(loop.cmd.rudder_rad) < 1e-3
    assert loop.u_m_s == pytest.approx(loop.cfg.surge.speed_m_s, abs=0.05)


def test_manual_passes_the_yaw_and_forward_sticks_through() -> None:
    loop = Loop(Mode.MANUAL)
    loop.stick(yaw=0.5, forward=1.0)
    loop.fly(1.0)
    lim = loop.cfg.profile.plane_limit_rad
    assert loop.cmd.rudder_rad == pytest.approx(-0.5 * lim)  # the NPS rudder: + turns to port
    assert loop.cmd.prop_rpm == pytest.approx(loop.cfg.surge.rpm_limit)
    loop.fly(20.0)
    assert loop.r_rad_s > 0.0
