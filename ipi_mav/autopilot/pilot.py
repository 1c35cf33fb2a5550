"""The pilot's yaw and forward sticks in the modes where ArduSub lets the pilot steer.

One implementation for STABILIZE (issue 15 item 5) and the depth-holding modes that fly
the same sticks (ALT_HOLD, POSHOLD, SURFACE); :class:`~ipi_mav.autopilot.control_law.ControlLaw`
calls it in those modes (:func:`pilot_steers`) and runs its own loops elsewhere.

What ArduSub does (read in ArduPilot's source, ArduSub/):

* ``mode_stabilize.cpp`` ``ModeStabilize::run`` and ``mode_althold.cpp``
  ``ModeAlthold::run_pre`` turn the yaw stick (RC channel 4; MANUAL_CONTROL ``r`` in
  ``joystick.cpp``) into a target yaw *rate* (``get_pilot_desired_yaw_rate``,
  ``Attitude.cpp``: stick x ``ACRO_YAW_P``), fly it while the stick is out of its dead
  zone, then command a zero rate for 250 ms (so the vehicle's inertia does not bounce it
  back) and from then on hold the heading it had then (``last_pilot_heading``). Both modes'
  ``init`` set ``last_pilot_heading`` to the heading at entry; nothing waits for the sticks
  to be centred on entry (a held stick is flown at once).
* The forward stick (channel 5, MANUAL_CONTROL ``x``) is the forward thrust,
  ``motors.set_forward(channel_forward->norm_input())``: in STABILIZE and in ALT_HOLD
  (``ModeAlthold::run_post``), and in SURFACE ("pilot has control for repositioning",
  ``mode_surface.cpp``). The lateral stick is ``set_lateral`` (this vehicle has no lateral
  thruster: not flown).
* POSHOLD (``mode_poshold.cpp``; ``ModePoshold`` derives from ``ModeAlthold``, ``mode.h``)
  flies the same yaw logic; its forward stick is a velocity target for the position
  controller when a position is known and, without one (``sub.position_ok()`` false, our
  case: this autopilot has no position estimate), the forward effort straight from the
  stick.
* The throttle stick moves the depth target (a climb rate) in ALT_HOLD and POSHOLD
  (:data:`PILOT_CLIMB_MODES`); the pitch and roll sticks are lean angles in ArduSub, and
  not flown here in the depth-holding modes (the stern plane is the depth loop's).
* SURFACE flies the pilot's yaw rate (``input_euler_angle_roll_pitch_euler_rate_yaw_cd``);
  released, the rate is zero and the attitude target stays where it stopped. Here that
  is the same turn, stop and hold (the 250 ms zero-rate step included).
* GUIDED and AUTO (``mode_guided.cpp``, ``mode_auto.cpp``) are not pilot-steered here:
  there the yaw stick overrides the automatic heading (GUIDED: while it is held,
  ``AUTO_YAW_HOLD`` then ``AUTO_YAW_LOOK_AT_HEADING`` again; AUTO's waypoint legs: from
  then on, ``AUTO_YAW_HOLD``) and the forward effort is the navigation controller's, other
  rules (not built: a deviation).
* CIRCLE (``mode_circle.cpp``) turns at ``CIRCLE_RATE`` on its own
  (:mod:`ipi_mav.autopilot.circle`); the yaw stick overrides it from its first move until
  the mode is entered again (``circle_pilot_yaw_override``), flown as here (turn, stop,
  hold: :meth:`PilotSteering.rudder`); its forward stick is not the pilot's (ArduSub: the
  circle controller's forward effort).

ArduSub's vehicle has thrusters; ours has a rudder and a propeller, so:

* the yaw-rate target is ``r_ref = yaw x PILOT_YAW_RATE_MAX_RAD_S`` (+ = clockwise seen
  from above, NED), flown on the rudder by ``δr = s·lim·(−r_ref/r_max) + s·kr·(r − r_ref)``
  (feedforward of the rudder that turns at about ``r_ref``, plus the heading loop's rate
  gain ``kr`` on the rate error), clipped at the rudder limit; released: 250 ms at
  ``r_ref = 0``, then the :class:`~ipi_mav.control.loops.HeadingHold` on the heading at
  that moment. That heading is kept through a change between pilot-steered modes (taken
  again at the heading of that moment, as ArduSub's ``init``) and dropped when a ground
  station commands a new heading (``Intent.heading_target_rad`` changes: the newer
  command wins) or a mode the pilot does not steer is entered;
* until the pilot first turns, the heading held is the control law's own reference (the
  commanded heading, else the one the loops engaged on), as without a pilot: with the
  sticks neutral or stale every mode flies exactly as it did before the pilot could steer;
* the forward stick moves the surge loop's speed target: neutral = the cruise speed
  (a fin vehicle without way on cannot steer: ArduSub's zero thrust at neutral would
  stop it), full forward = the propeller limit's speed ``rpm_limit / rpm_per_m_s``, full
  back = 0 (propeller stopped; no astern). In the depth-holding modes the speed
  schedule and the low-speed guard of the depth loop see that target.

:func:`held_stick` names a stick held out of its dead zone by these same rules
(:func:`stick_out`, :func:`climb_stick_out`): the auto-tune ends on one
(:mod:`ipi_mav.autopilot.autotune_rules`).

Stale input (older than ``FS_PILOT_TIMEOUT``, :class:`ManualInputs.is_fresh
<ipi_mav.autopilot.vehicle_state.ManualInputs>`) counts as neutral sticks in every mode
(ArduSub: ``failsafe.pilot_input`` sets neutral controls). Sans-IO: time is ``now_s``.
"""

from __future__ import annotations

import math
from typing import Protocol

from ipi_mav.autopilot.config import SurgeLoopConfig
from ipi_mav.autopilot.intent import ControlKind
from ipi_mav.autopilot.modes import Mode
from ipi_mav.control.loops import HeadingHold, clip

__all__ = ["PILOT_CLIMB_MODES", "PILOT_DEAD_ZONE", "PILOT_STEERED_MODES", "PILOT_YAW_DECEL_S",
           "PILOT_YAW_RATE_MAX_RAD_S", "PilotSteering", "Sticks", "climb_stick_out",
           "held_stick", "pilot_steers", "stick_out"]

#: Yaw rate [rad/s] for a full yaw stick (+1 = right = clockwise seen from above).
#: ArduSub's is ``4500 cd x ACRO_YAW_P`` (3.375 by default, ArduSub/config.h), 152 deg/s, a
#: thruster vehicle's. The NPS AUV II at its 0.8 m/s cruise turns at 2.9 deg/s with the
#: rudder at its 20 deg limit (sim, surge held; 2.2 deg/s in free surge), so a full stick
#: asks for 3 deg/s: the full rudder, and half a stick about half of it.
PILOT_YAW_RATE_MAX_RAD_S = math.radians(3.0)
#: After the yaw stick is released, a zero yaw rate is flown this long [s] before the
#: heading is captured and held (ArduSub/mode_stabilize.cpp, mode_althold.cpp: 250 ms).
PILOT_YAW_DECEL_S = 0.25
#: A yaw or forward stick within this of neutral counts as neutral (5 % of full stick,
#: 20 us of the +-400 us RC range).
PILOT_DEAD_ZONE = 0.05

#: The depth-holding modes whose yaw and forward sticks are the pilot's (module docstring);
#: STABILIZE's are always.
PILOT_STEERED_MODES: frozenset[Mode] = frozenset({Mode.ALT_HOLD, Mode.POSHOLD, Mode.SURFACE})
#: The modes whose throttle (heave) stick moves the depth target at ``PILOT_SPEED_UP`` /
#: ``_DN`` (:mod:`ipi_mav.gcs.setpoints`): ALT_HOLD's ``control_depth``
#: (``get_pilot_desired_climb_rate``, ArduSub/mode_althold.cpp, Attitude.cpp), which
#: POSHOLD runs too (``ModePoshold::run`` calls it, ArduSub/mode_poshold.cpp); CIRCLE
#: flies the same climb rate (``ModeCircle::run``: ``get_pilot_desired_climb_rate``, then
#: ``set_pos_target_U_from_climb_rate_cm``, ArduSub/mode_circle.cpp); SURFACE climbs at a
#: fixed rate whatever the stick (ArduSub/mode_surface.cpp).
PILOT_CLIMB_MODES: frozenset[Mode] = frozenset({Mode.ALT_HOLD, Mode.POSHOLD, Mode.CIRCLE})


def pilot_steers(kind: ControlKind, mode: Mode) -> bool:
    """True if the pilot's yaw and forward sticks steer in control kind ``kind``, mode ``mode``."""
    return kind is ControlKind.STABILIZE or (kind is ControlKind.DEPTH_HOLD
                                             and mode in PILOT_STEERED_MODES)


def stick_out(value: float) -> bool:
    """True if a yaw or forward stick at ``value`` (-1..1) is out of its dead zone (it turns
    the vehicle or moves the speed target)."""
    return abs(value) > PILOT_DEAD_ZONE


def climb_stick_out(heave: float) -> bool:
    """True if the throttle (heave) stick at ``heave`` (-1..1) moves the depth target in
    :data:`PILOT_CLIMB_MODES` (:mod:`ipi_mav.gcs.setpoints`: from 5 % of full stick on)."""
    return abs(heave) >= PILOT_DEAD_ZONE


class Sticks(Protocol):
    """The pilot's sticks as :func:`held_stick` reads them: what
    :class:`~ipi_mav.autopilot.vehicle_state.ManualInputs` is (a protocol, so that the
    auto-tune, which ``vehicle_state`` holds, need not import it)."""

    @property
    def yaw(self) -> float:
        """The yaw stick (-1..1, + = right)."""

    @property
    def forward(self) -> float:
        """The forward stick (-1..1, + = ahead)."""

    @property
    def heave(self) -> float:
        """The throttle stick (-1..1, + = up)."""

    def is_fresh(self, now_s: float) -> bool:
        """True if the input is younger than ``FS_PILOT_TIMEOUT`` at sim time ``now_s`` [s]."""


def held_stick(manual: Sticks, mode: Mode, now_s: float) -> str:
    """The first stick that flies in depth-holding mode ``mode`` which the pilot holds out of
    its dead zone at sim time ``now_s`` [s], as ``"yaw +0.50"`` ("" if none). Yaw and
    forward count in :data:`PILOT_STEERED_MODES`, the throttle in :data:`PILOT_CLIMB_MODES`;
    stale input (``FS_PILOT_TIMEOUT``) is neutral, as everywhere."""
    if not manual.is_fresh(now_s):
        return ""
    sticks: list[tuple[str, float, bool]] = []
    if mode in PILOT_STEERED_MODES:
        sticks += [("yaw", manual.yaw, stick_out(manual.yaw)),
                   ("forward", manual.forward, stick_out(manual.forward))]
    if mode in PILOT_CLIMB_MODES:
        sticks.append(("throttle", manual.heave, climb_stick_out(manual.heave)))
    for name, value, out in sticks:
        if out:
            return f"{name} {value:+.2f}"
    return ""


class PilotSteering:
    """The yaw stick as a yaw rate or a heading hold, the forward stick as a speed target.

    Parameters
    ----------
    hold
        The heading loop (its gains, rudder limit and sign fly the pilot's rate too).
    surge
        The surge loop's settings (the propeller limit's speed is full forward).
    """

    def __init__(self, hold: HeadingHold, surge: SurgeLoopConfig) -> None:
        self._hold = hold
        self._surge = surge
        self._heading: float | None = None  # the heading the pilot left [rad]
        self._yaw_s = -math.inf  # when the yaw stick was last out [s]
        self._commanded: float | None = None  # the commanded heading while the pilot turned
        self._mode: Mode | None = None

    @property
    def heading_rad(self) -> float | None:
        """The heading [rad] held since the pilot's last turn (None: the pilot has not turned)."""
        return self._heading

    def reset(self) -> None:
        """Forget the pilot's turn (a mode the pilot does not steer, disarmed, a new run)."""
        self._heading, self._yaw_s, self._commanded, self._mode = None, -math.inf, None, None

    def rudder(self, yaw: float, heading_rad: float, yaw_rate_rad_s: float, *, mode: Mode,
               commanded_rad: float | None, reference_rad: float | None, now_s: float,
               ) -> float:
        """The rudder [rad] for yaw stick ``yaw`` (-1..1, neutral if stale), heading ψ [rad]
        and yaw rate r [rad/s] (module docstring). ``commanded_rad`` is
        ``Intent.heading_target_rad``; ``reference_rad`` the heading held until the pilot
        turns (the control law's reference)."""
        hold = self._hold
        if mode != self._mode:  # a pilot-steered mode entered: ArduSub's init takes the heading
            self._mode = mode
            if self._heading is not None and math.isfinite(heading_rad):
                self._heading = heading_rad
        if stick_out(yaw):
            self._yaw_s = now_s
            r_ref = clip(yaw, 1.0) * PILOT_YAW_RATE_MAX_RAD_S
        elif now_s < self._yaw_s + PILOT_YAW_DECEL_S:
            r_ref = 0.0  # stop the turn before the heading is captured
        else:
            if self._heading is not None and commanded_rad != self._commanded:
                self._heading = None  # a ground station's newer heading wins
            ref = self._heading
            return hold.step(heading_rad, reference_rad if ref is None else ref,
                             yaw_rate_rad_s)
        if math.isfinite(heading_rad):
            self._heading = heading_rad
            self._commanded = commanded_rad
        return self.fly_rate(r_ref, yaw_rate_rad_s)

    def fly_rate(self, r_ref_rad_s: float, yaw_rate_rad_s: float) -> float:
        """The rudder [rad] that flies the yaw rate ``r_ref_rad_s`` [rad/s, + = clockwise
        seen from above] at the yaw rate r [rad/s]: the feedforward of the rudder that turns
        at about ``r_ref`` plus the heading loop's rate gain on the rate error, clipped
        (module docstring; also CIRCLE's turn, :mod:`ipi_mav.autopilot.circle`)."""
        hold = self._hold
        if not hold.enabled or not math.isfinite(yaw_rate_rad_s):
            return 0.0
        lim = hold.limit_rad
        ff = -r_ref_rad_s / PILOT_YAW_RATE_MAX_RAD_S * lim
        return clip(hold.sign * (ff + hold.k_r_s * (yaw_rate_rad_s - r_ref_rad_s)), lim)

    def speed(self, forward: float, cruise_m_s: float) -> float:
        """The surge-speed target [m/s] for forward stick ``forward`` (-1..1): neutral the
        cruise speed ``cruise_m_s``, full forward the propeller limit's speed, full back 0."""
        if not stick_out(forward):
            return cruise_m_s
        surge = self._surge
        f = clip(forward, 1.0)
        if f > 0.0:
            top = max(cruise_m_s, surge.rpm_limit / surge.rpm_per_m_s)
            return cruise_m_s + f * (top - cruise_m_s)
        return cruise_m_s * (1.0 + f)
