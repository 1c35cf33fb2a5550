"""CIRCLE (mode 7) turns at CIRCLE_RATE on the rudder while the I + PI holds the depth.

ArduSub (ArduSub/mode_circle.cpp, libraries/AC_WPNav/AC_Circle.cpp): the circle controller
turns the vehicle at ``CIRCLE_RATE`` [deg/s, + = clockwise], limited to ``v_max /
CIRCLE_RADIUS``; the pilot's yaw stick overrides from its first move until the mode is
entered again (``circle_pilot_yaw_override``); the throttle stick is a climb rate; the
forward effort is the circle controller's. ArduSub's parameter table has them as
``CIRCLE_RADIUS`` (cm, default 1000) and ``CIRCLE_RATE`` (deg/s, default 20), AP_Float
(``GOBJECT(circle_nav, "CIRCLE_", AC_Circle)``, ArduSub/Parameters.cpp). Here (no position
estimate, a fin vehicle: ipi_mav/autopilot/circle.py) a constant yaw rate
``sign · min(|CIRCLE_RATE|, u / CIRCLE_RADIUS, 3 °/s)`` flown through the pilot's yaw-rate
flight (ipi_mav/autopilot/pilot.py).

In memory: ControlLaw <-> SimCore (NPS AUV II, free surge, lockstep; tests/pilot_harness.py)
and the MAVLink path through GcsCore and AutopilotCore (tests/gcs_harness.py). Signs: NED,
yaw rate r > 0 = clockwise seen from above.
"""

from __future__ import annotations

import math

import pytest
from gcs_harness import IpdtRig, M, of_type, ready_link
from pilot_harness import DT_S, START_DEPTH_M, Loop

from ipi_mav.autopilot.circle import CirclePlan, circle_rate_rad_s
from ipi_mav.autopilot.config import AutopilotConfig
from ipi_mav.autopilot.intent import Intent, StatusText
from ipi_mav.autopilot.modes import Mode
from ipi_mav.autopilot.param_table import PARAM_SPECS
from ipi_mav.autopilot.pilot import PILOT_YAW_DECEL_S, PILOT_YAW_RATE_MAX_RAD_S
from ipi_mav.control.loops import wrap_pi

#: CIRCLE_RATE [deg/s] of the rate tests: half the rudder's 3 deg/s, so neither the rudder
#: limit nor CIRCLE_RADIUS (10 m: 0.8 m/s / 10 m = 4.6 deg/s) lowers it.
RATE_DEG_S = 1.5
#: Allowed |mean rate - CIRCLE_RATE| [deg/s] once settled. The rudder law is a feedforward
#: scaled for 3 deg/s at full rudder plus the rate gain kr (ipi_mav/autopilot/pilot.py);
#: in free surge the NPS AUV II turns at 2.7 deg/s with full rudder and slows in the turn,
#: so the error grows with the rate: measured 1.51 deg/s for 1.5, 1.04 for 1.0, 2.38 for
#: 2.5 (docs/ground-station.md, CIRCLE). 0.3 deg/s (20 % of 1.5) passes the turn CIRCLE
#: flies and fails a plain depth hold (0 deg/s, what CIRCLE flew before) and a full-rudder
#: turn (2.7 deg/s) alike.
RATE_TOL_DEG_S = 0.3
#: Depth error [m] allowed while circling: as tests/test_althold_pilot.py's DEPTH_TOL_M (a
#: full-rudder turn sags the vehicle 0.38 m under the I + PI; a half-rudder turn less).
DEPTH_TOL_M = 0.6
#: Time [s] in ALT_HOLD before CIRCLE is entered, and in CIRCLE before the rate is measured.
SETTLE_S = 10.0
TURN_IN_S = 20.0


def circling(params: dict[str, float] | None = None) -> Loop:
    """A vehicle holding START_DEPTH_M in ALT_HOLD for SETTLE_S, then in CIRCLE (entered
    with ``params``) for TURN_IN_S."""
    loop = Loop(Mode.ALT_HOLD, depth_target_m=START_DEPTH_M)
    loop.state.params = dict(params or {})
    loop.fly(SETTLE_S)
    enter(loop, Mode.CIRCLE)
    loop.fly(TURN_IN_S)
    return loop


def enter(loop: Loop, mode: Mode) -> None:
    loop.intent = Intent(mode=mode, armed=True, depth_target_m=START_DEPTH_M)


def mean_rate_deg_s(loop: Loop, duration_s: float) -> float:
    """The heading's mean rate [deg/s] over ``duration_s`` flown (unwrapped second by second)."""
    total, prev = 0.0, loop.yaw_rad
    for _ in range(round(duration_s)):
        loop.fly(1.0)
        total += wrap_pi(loop.yaw_rad - prev)
        prev = loop.yaw_rad
    return math.degrees(total) / round(duration_s)


def circumradius_m(loop: Loop, spacing_s: float) -> float:
    """The radius [m] of the circle through three track points ``spacing_s`` apart."""
    pts = []
    for _ in range(3):
        n, e, _d = loop.sim.truth().position_ned_m
        pts.append((float(n), float(e)))
        loop.fly(spacing_s)
    (ax, ay), (bx, by), (cx, cy) = pts
    a, b, c = math.dist(pts[1], pts[2]), math.dist(pts[0], pts[2]), math.dist(pts[0], pts[1])
    area2 = abs((bx - ax) * (cy - ay) - (cx - ax) * (by - ay))
    return a * b * c / (2.0 * area2)


@pytest.mark.parametrize("rate_deg_s", [RATE_DEG_S, -RATE_DEG_S])
def test_circle_turns_at_circle_rate_while_the_depth_is_held(rate_deg_s: float) -> None:
    loop = circling({"CIRCLE_RATE": rate_deg_s})
    n = len(loop.depths)
    rate = mean_rate_deg_s(loop, 20.0)
    assert rate == pytest.approx(rate_deg_s, abs=RATE_TOL_DEG_S)  # sign and size
    assert loop.law.depth.engaged
    assert loop.max_depth_error_m(n) < DEPTH_TOL_M


def test_circle_radius_lowers_the_rate_to_speed_over_radius() -> None:
    # CIRCLE_RATE 20 deg/s, CIRCLE_RADIUS 30 m: at 0.8 m/s the rate is 0.8 / 30 rad/s,
    # 1.53 deg/s (AC_Circle::calc_velocities limits the rate to v_max / radius)
    loop = circling({"CIRCLE_RATE": 20.0, "CIRCLE_RADIUS": 3000.0})
    want = math.degrees(AutopilotConfig().surge.speed_m_s / 30.0)
    assert mean_rate_deg_s(loop, 10.0) == pytest.approx(want, abs=RATE_TOL_DEG_S)
    assert circumradius_m(loop, 15.0) == pytest.approx(30.0, rel=0.2)


def test_the_default_circle_rate_is_a_full_rudder_turn_and_is_reported() -> None:
    texts: list[str] = []
    loop = Loop(Mode.ALT_HOLD, depth_target_m=START_DEPTH_M)
    loop.state.commander.subscribe(
        lambda ev: texts.append(ev.text) if isinstance(ev, StatusText)
        and ev.text.startswith("CIRCLE") else None)
    loop.fly(SETTLE_S)
    enter(loop, Mode.CIRCLE)
    loop.fly(TURN_IN_S)
    # CIRCLE_RATE 20 deg/s (ArduSub's default) is beyond this vehicle: the rudder's 3 deg/s
    assert texts == ["CIRCLE +3.0 deg/s, radius 15 m at 0.80 m/s",
                     "CIRCLE_RATE 20 deg/s limited by the rudder"]
    assert all(len(t) <= 50 for t in texts)  # one STATUSTEXT each
    cfg = loop.cfg.heading
    assert -cfg.sign * loop.cmds[-1].rudder_rad == pytest.approx(cfg.rudder_limit_rad)
    assert mean_rate_deg_s(loop, 10.0) > 2.0


def test_the_pilots_yaw_stick_overrides_until_circle_is_entered_again() -> None:
    loop = circling({"CIRCLE_RATE": RATE_DEG_S})
    loop.stick(yaw=-1.0)  # left, against the turn
    loop.fly(15.0)
    assert loop.r_rad_s < -0.5 * PILOT_YAW_RATE_MAX_RAD_S
    loop.stick()  # released: the turn stops and the heading is held, no circling again
    loop.fly(PILOT_YAW_DECEL_S + DT_S)
    held = loop.law.pilot_heading_rad
    assert held is not None
    loop.fly(30.0)  # the heading loop's overshoot (9 deg) settles, as in ALT_HOLD
    assert abs(mean_rate_deg_s(loop, 10.0)) < 0.2  # circling would be 1.5 deg/s
    assert abs(math.degrees(wrap_pi(loop.yaw_rad - held))) < 3.0
    assert loop.law.circle.overridden
    enter(loop, Mode.ALT_HOLD)
    loop.fly(1.0)
    enter(loop, Mode.CIRCLE)  # entered again: circling again
    loop.fly(TURN_IN_S)
    assert mean_rate_deg_s(loop, 10.0) == pytest.approx(RATE_DEG_S, abs=RATE_TOL_DEG_S)


def test_the_forward_stick_is_not_the_pilots_in_circle() -> None:
    quiet = Loop(Mode.CIRCLE, depth_target_m=START_DEPTH_M)
    pilot = Loop(Mode.CIRCLE, depth_target_m=START_DEPTH_M)
    pilot.stick(forward=1.0)
    quiet.fly(3.0)
    pilot.fly(3.0)
    assert pilot.cmds == quiet.cmds  # the speed and the turn are the circle's
    assert quiet.cmds[-1].rudder_rad != 0.0


def test_alt_hold_after_circle_stops_turning_and_holds_the_heading_then() -> None:
    loop = circling({"CIRCLE_RATE": RATE_DEG_S})
    assert loop.r_rad_s > 0.5 * math.radians(RATE_DEG_S)  # circling before the switch
    n = len(loop.depths)
    at_switch = loop.yaw_rad
    enter(loop, Mode.ALT_HOLD)
    loop.fly(30.0)
    assert abs(mean_rate_deg_s(loop, 10.0)) < 0.2
    assert abs(math.degrees(wrap_pi(loop.yaw_rad - at_switch))) < 3.0
    assert loop.max_depth_error_m(n) < DEPTH_TOL_M


def test_the_circle_rate_rule() -> None:
    u = 0.8
    r_max = math.degrees(PILOT_YAW_RATE_MAX_RAD_S)
    assert math.degrees(circle_rate_rad_s(1.5, 10.0, u)) == pytest.approx(1.5)
    assert math.degrees(circle_rate_rad_s(-20.0, 10.0, u)) == pytest.approx(-r_max)
    assert math.degrees(circle_rate_rad_s(20.0, 30.0, u)) == pytest.approx(
        math.degrees(u / 30.0))
    assert math.degrees(circle_rate_rad_s(2.0, 0.0, u)) == pytest.approx(2.0)  # no radius
    assert circle_rate_rad_s(20.0, 10.0, 0.0) == 0.0  # no way on: no turn
    plan = CirclePlan(rate_param_deg_s=0.0, radius_param_m=10.0, speed_m_s=u)
    assert plan.radius_m == math.inf
    assert plan.reports() == ["CIRCLE: no turn, heading held at 0.80 m/s"]


def test_circle_parameters_have_ardusubs_names_types_and_defaults() -> None:
    # libraries/AC_WPNav/AC_Circle.cpp: RADIUS cm 0..200000, AC_CIRCLE_RADIUS_DEFAULT 1000;
    # RATE deg/s -90..90, AC_CIRCLE_RATE_DEFAULT 20; both AP_Float
    specs = {s.name: s for s in PARAM_SPECS}
    radius, rate = specs["CIRCLE_RADIUS"], specs["CIRCLE_RATE"]
    assert (radius.param_type, radius.default, radius.minimum, radius.maximum, radius.unit) == (
        M.MAV_PARAM_TYPE_REAL32, 1000.0, 0.0, 200000.0, "cm")
    assert (rate.param_type, rate.default, rate.minimum, rate.maximum, rate.unit) == (
        M.MAV_PARAM_TYPE_REAL32, 20.0, -90.0, 90.0, "deg/s")


def test_circle_through_mavlink_turns_reports_and_refuses_a_bad_rate() -> None:
    # PARAM_SET, DO_SET_MODE and arming through GcsCore into AutopilotCore; the IPDT plant
    # reports no attitude (r = 0), so the rudder is the rate's feedforward plus kr * (0 - rate)
    rig = IpdtRig()
    rig.fly(1.0)
    bad = of_type(rig.send(M.MAVLink_param_set_message(1, 1, b"CIRCLE_RATE", 120.0,
                                                       M.MAV_PARAM_TYPE_REAL32)), "PARAM_VALUE")
    assert bad[0].param_value == 20.0  # out of -90..90: refused, unchanged
    assert rig.params.get("CIRCLE_RATE") == 20.0
    rig.send(M.MAVLink_param_set_message(1, 1, b"CIRCLE_RATE", -1.5, M.MAV_PARAM_TYPE_REAL32))
    assert rig.command(M.MAV_CMD_DO_SET_MODE, 1, int(Mode.CIRCLE)).result == 0
    assert rig.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == 0
    rig.fly(1.0)
    texts = [m.text for m in of_type(rig.sent, "STATUSTEXT")]
    assert "CIRCLE -1.5 deg/s, radius 31 m at 0.80 m/s" in texts
    cfg = AutopilotConfig().heading
    r_ref = math.radians(-1.5)
    ff = -r_ref / PILOT_YAW_RATE_MAX_RAD_S * cfg.rudder_limit_rad
    want = cfg.sign * (ff + cfg.k_r_s * (0.0 - r_ref))
    assert rig.state.telemetry.rudder_rad == pytest.approx(want)
    assert -cfg.sign * want < 0.0  # a left turn's rudder


def test_the_throttle_stick_moves_the_depth_target_in_circle() -> None:
    # ArduSub/mode_circle.cpp: get_pilot_desired_climb_rate, set_pos_target_U_from_climb_rate_cm
    link = ready_link(depth_m=5.0)
    link.set_mode(int(Mode.CIRCLE))
    link.arm()
    link.tick(0.0)
    before = link.state.depth_target_m
    assert before is not None
    for i in range(1, 21):  # full up stick for 2 s at PILOT_SPEED_UP = 50 cm/s: 1 m shallower
        t = i * 0.1
        link.send(M.MAVLink_manual_control_message(1, 0, 0, 1000, 0, 0), now_s=t)
        link.tick(t)
    assert link.state.depth_target_m == pytest.approx(before - 1.0, abs=1e-9)
