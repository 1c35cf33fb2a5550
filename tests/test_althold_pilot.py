"""ALT_HOLD flies the pilot's yaw and forward sticks while the depth loop holds the depth.

ArduSub/mode_althold.cpp: ``ModeAlthold::run_pre`` turns the yaw stick into a target yaw
rate (``get_pilot_desired_yaw_rate``, ArduSub/Attitude.cpp), holds a zero rate for 250 ms
after release and then ``last_pilot_heading`` (set to the heading on entry by
``ModeAlthold::init``), the same logic as ArduSub/mode_stabilize.cpp; ``run_post`` sends
the forward stick to ``motors.set_forward``; ``control_depth`` keeps the depth, the
throttle stick a climb rate. ArduSub/mode_poshold.cpp (``ModePoshold``, derived from
``ModeAlthold``) flies the same yaw logic, the forward stick straight through without a
position, and ``control_depth``; ArduSub/mode_surface.cpp flies the yaw rate and the
forward stick. MANUAL_CONTROL ``r`` and ``x`` are RC channels 4 and 5 (ArduSub/joystick.cpp).
Here (ipi_mav/autopilot/pilot.py) the rate is flown on the rudder and the forward stick
moves the surge loop's speed target, one implementation with STABILIZE's
(tests/test_stabilize_pilot.py).

In memory: ControlLaw <-> SimCore (NPS AUV II, free surge; tests/pilot_harness.py), and
one MANUAL_CONTROL path through GcsCore and AutopilotCore (tests/gcs_harness.py).
Signs: NED, yaw rate r > 0 = clockwise seen from above = a right turn.
"""

from __future__ import annotations

import math
from dataclasses import replace

import pytest
from gcs_harness import IpdtRig, M, ready_link
from pilot_harness import DT_S, START_DEPTH_M, Loop

from ipi_mav.autopilot.config import AutopilotConfig
from ipi_mav.autopilot.intent import Intent
from ipi_mav.autopilot.modes import Mode
from ipi_mav.autopilot.pilot import PILOT_YAW_DECEL_S, PILOT_YAW_RATE_MAX_RAD_S
from ipi_mav.autopilot.vehicle_state import ControlKind
from ipi_mav.control.loops import wrap_pi

#: Depth error [m] allowed while the pilot turns or changes speed in ALT_HOLD. A turn
#: at full rudder pushes the NPS AUV II down: with the depth loop off (STABILIZE, stern
#: neutral) it sinks 0.024 m/s, 1.2 m in the 80 s turn below; the I + PI (wn 0.03 rad/s)
#: holds the sag to 0.38 m (measured, 80 s turn at 0.8 m/s) and to 0.28 m over a 30 s turn
#: and its release; a speed change moves the depth by 0.05 m. 0.6 m passes the loop that
#: holds and fails the one that does not.
DEPTH_TOL_M = 0.6
#: Time [s] flown in ALT_HOLD before the sticks move (the loops engaged, the depth held).
SETTLE_S = 10.0


def althold(mode: Mode = Mode.ALT_HOLD) -> Loop:
    """A vehicle holding START_DEPTH_M in ``mode`` for SETTLE_S, sticks untouched."""
    loop = Loop(mode, depth_target_m=START_DEPTH_M)
    loop.fly(SETTLE_S)
    assert loop.intent.control_kind() is ControlKind.DEPTH_HOLD
    return loop


@pytest.mark.parametrize("yaw", [1.0, -1.0])
def test_held_yaw_stick_turns_while_the_depth_is_held(yaw: float) -> None:
    loop = althold()
    psi0, n = loop.yaw_rad, len(loop.depths)
    loop.stick(yaw=yaw)
    loop.fly(40.0)
    # a right stick turns clockwise seen from above: r > 0 (NED), the heading grows
    assert math.copysign(1.0, loop.r_rad_s) == yaw
    assert abs(loop.r_rad_s) > 0.5 * PILOT_YAW_RATE_MAX_RAD_S
    assert yaw * wrap_pi(loop.yaw_rad - psi0) > math.radians(30.0)
    loop.fly(40.0)  # the sag of a long turn (DEPTH_TOL_M)
    assert loop.law.depth.engaged
    assert loop.max_depth_error_m(n) < DEPTH_TOL_M


def test_released_yaw_stick_holds_the_new_heading_at_depth() -> None:
    loop = althold()
    psi0, n = loop.yaw_rad, len(loop.depths)
    loop.stick(yaw=1.0)
    loop.fly(30.0)
    loop.stick()  # released
    loop.fly(PILOT_YAW_DECEL_S + DT_S)
    held = loop.law.pilot_heading_rad
    assert held is not None
    assert wrap_pi(held - psi0) > math.radians(20.0)  # the new heading, not the old one
    loop.fly(80.0)
    assert abs(loop.r_rad_s) < math.radians(0.2)
    assert abs(wrap_pi(loop.yaw_rad - held)) < math.radians(3.0)
    assert loop.law.pilot_heading_rad == held  # captured once, after the 250 ms
    assert loop.law.heading_target(loop.intent) == held  # what run.csv records
    assert loop.max_depth_error_m(n) < DEPTH_TOL_M


def test_forward_stick_raises_the_speed_and_back_lowers_it_at_depth() -> None:
    loop = althold()
    n = len(loop.depths)
    cruise = loop.u_m_s
    assert cruise == pytest.approx(loop.cfg.surge.speed_m_s, abs=0.05)
    loop.stick(forward=1.0)
    loop.fly(60.0)
    assert loop.u_m_s > cruise + 0.3  # surge up
    # a quarter back: 0.6 m/s, still above the depth loop's low-speed guard (0.5 m/s)
    loop.stick(forward=-0.25)
    loop.fly(60.0)
    assert loop.u_m_s < cruise - 0.1
    assert not loop.law.scheduler.guarded
    assert loop.max_depth_error_m(n) < DEPTH_TOL_M


def test_neutral_sticks_fly_exactly_as_no_pilot_input() -> None:
    quiet = Loop(Mode.ALT_HOLD, depth_target_m=START_DEPTH_M)  # no pilot message ever
    neutral = Loop(Mode.ALT_HOLD, depth_target_m=START_DEPTH_M)
    for i in range(40):  # a MANUAL_CONTROL a second: centred, or inside the dead zone
        neutral.stick(yaw=0.04 * (-1) ** i, forward=-0.04 * (-1) ** i)
        neutral.fly(1.0)
        quiet.fly(1.0)
    assert neutral.cmds == quiet.cmds  # bit for bit
    assert neutral.law.pilot_heading_rad is None


@pytest.mark.parametrize("mode", [Mode.ALT_HOLD, Mode.STABILIZE])
def test_stale_sticks_count_as_neutral_as_in_stabilize(mode: Mode) -> None:
    # FS_PILOT_TIMEOUT: one MANUAL_CONTROL, then silence; after stale_after_s the sticks
    # are neutral: the turn stops, the heading of that moment is held, the cruise speed
    loop = Loop(mode, depth_target_m=START_DEPTH_M if mode is Mode.ALT_HOLD else None)
    loop.fly(SETTLE_S)
    psi0, rpm0 = loop.yaw_rad, loop.cmds[-1].prop_rpm
    loop.stick(yaw=1.0, forward=1.0, stale_after_s=3.0)
    loop.fly(3.0)
    assert loop.cmds[-1].prop_rpm > rpm0 + 100.0  # the sticks were flown while fresh
    loop.fly(60.0)
    held = loop.law.pilot_heading_rad
    assert held is not None and wrap_pi(held - psi0) > 0.0
    assert abs(loop.r_rad_s) < math.radians(0.2)
    assert abs(wrap_pi(loop.yaw_rad - held)) < math.radians(2.0)
    assert loop.u_m_s == pytest.approx(loop.cfg.surge.speed_m_s, abs=0.05)


@pytest.mark.parametrize(("mode", "steered"), [
    (Mode.ALT_HOLD, True), (Mode.POSHOLD, True), (Mode.SURFACE, True),
    (Mode.GUIDED, False), (Mode.AUTO, False)])
def test_the_depth_modes_the_pilot_steers(mode: Mode, steered: bool) -> None:
    quiet = Loop(mode, depth_target_m=START_DEPTH_M)
    pilot = Loop(mode, depth_target_m=START_DEPTH_M)
    pilot.stick(yaw=1.0, forward=1.0)
    quiet.fly(3.0)
    pilot.fly(3.0)
    if not steered:  # GUIDED, AUTO: their own heading and speed (not built here); CIRCLE's
        # yaw stick overrides its turn: tests/test_circle.py
        assert pilot.cmds == quiet.cmds
        return
    lim = pilot.cfg.heading.rudder_limit_rad
    sign = pilot.cfg.heading.sign
    assert -sign * pilot.cmds[-1].rudder_rad > 0.5 * lim  # a right turn's rudder
    assert pilot.cmds[-1].prop_rpm > quiet.cmds[-1].prop_rpm + 100.0


def test_a_pilot_heading_carries_from_stabilize_into_alt_hold() -> None:
    # ArduSub's ModeAlthold::init sets last_pilot_heading to the heading on entry; here
    # the heading the pilot left in STABILIZE is taken again at the switch
    loop = Loop(Mode.STABILIZE)
    loop.fly(5.0)
    psi0 = loop.yaw_rad
    loop.stick(yaw=1.0)
    loop.fly(25.0)
    loop.stick()
    loop.fly(10.0)
    at_switch = loop.yaw_rad
    assert wrap_pi(at_switch - psi0) > math.radians(20.0)
    loop.intent = Intent(mode=Mode.ALT_HOLD, armed=True, depth_target_m=loop.depth_m)
    n = len(loop.depths)
    loop.fly(60.0)
    assert loop.law.pilot_heading_rad == pytest.approx(at_switch)
    assert abs(wrap_pi(loop.yaw_rad - at_switch)) < math.radians(3.0)  # not back to psi0
    assert loop.max_depth_error_m(n) < DEPTH_TOL_M


def test_a_heading_commanded_after_the_pilots_turn_wins() -> None:
    loop = althold()
    psi0 = loop.yaw_rad
    loop.stick(yaw=1.0)
    loop.fly(20.0)
    loop.stick()
    loop.fly(5.0)
    assert loop.law.pilot_heading_rad is not None
    loop.intent = replace(loop.intent, heading_target_rad=psi0)  # e.g. CONDITION_YAW
    loop.fly(120.0)
    assert loop.law.pilot_heading_rad is None
    assert abs(wrap_pi(loop.yaw_rad - psi0)) < math.radians(3.0)


def test_manual_control_steers_alt_hold_through_the_ground_station() -> None:
    # MANUAL_CONTROL bytes -> GcsCore -> VehicleState.manual -> AutopilotCore's command.
    # The IPDT plant reports no attitude: the rudder is the yaw rate's feedforward alone.
    rig = IpdtRig()
    rig.fly(1.0)
    assert rig.command(M.MAV_CMD_DO_SET_MODE, 1, int(Mode.ALT_HOLD)).result == 0
    assert rig.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == 0
    rig.fly(1.0)
    quiet = rig.state.telemetry
    target = rig.state.depth_target_m
    assert quiet.rudder_rad == 0.0
    # x = 1000 full ahead, z = 500 heave neutral, r = 1000 full right
    rig.send(M.MAVLink_manual_control_message(1, 1000, 0, 500, 1000, 0))
    rig.fly(0.5)
    tel = rig.state.telemetry
    cfg = AutopilotConfig()
    assert tel.rudder_rad == pytest.approx(-cfg.heading.sign * cfg.heading.rudder_limit_rad)
    assert tel.propeller > quiet.propeller + 0.1
    assert rig.state.depth_target_m == target  # the depth target stays
    rig.fly(3.0)  # FS_PILOT_TIMEOUT (3 s) later the sticks are stale: neutral
    tel = rig.state.telemetry
    assert tel.rudder_rad == 0.0
    assert tel.propeller == pytest.approx(quiet.propeller)


@pytest.mark.parametrize(("mode", "moves"), [
    (Mode.POSHOLD, True), (Mode.SURFACE, False), (Mode.GUIDED, False)])
def test_the_throttle_stick_moves_the_depth_target_in_poshold_too(
        mode: Mode, moves: bool) -> None:
    # ALT_HOLD's: tests/test_gcs.py (test_pilot_heave_moves_the_alt_hold_target_at_pilot_speed)
    link = ready_link(depth_m=5.0)
    link.set_mode(int(mode))
    link.arm()
    link.tick(0.0)
    before = link.state.depth_target_m
    assert before is not None
    # full up stick (z = 1000) for 2 s at PILOT_SPEED_UP = 50 cm/s: 1 m shallower
    for i in range(1, 21):
        t = i * 0.1
        link.send(M.MAVLink_manual_control_message(1, 0, 0, 1000, 0, 0), now_s=t)
        link.tick(t)
    want = before - 1.0 if moves else before
    assert link.state.depth_target_m == pytest.approx(want, abs=1e-9)
