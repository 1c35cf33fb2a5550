"""CIRCLE (mode 7): a constant turn at ``CIRCLE_RATE`` on the rudder while the depth is held.

What ArduSub does (read in ArduPilot's source):

* ``ArduSub/mode_circle.cpp``: ``ModeCircle::init`` refuses the mode without a position
  estimate (``sub.position_ok()``), clears ``circle_pilot_yaw_override`` and calls
  ``circle_nav.init()``; ``ModeCircle::run`` sets the override as soon as the pilot's yaw
  stick asks for a non-zero yaw rate (``get_pilot_desired_yaw_rate``) and from then on, until
  the mode is entered again, flies the pilot's yaw *rate*
  (``input_euler_angle_roll_pitch_euler_rate_yaw_cd``; released: a zero rate), else the
  circle controller's heading (``circle_nav.get_yaw()``); the throttle stick is a climb
  rate (``get_pilot_desired_climb_rate``); forward and lateral efforts come from the circle
  controller (``translate_circle_nav_rp``), not from the pilot.
* ``libraries/AC_WPNav/AC_Circle.cpp``: ``init`` takes ``CIRCLE_RADIUS`` [cm, 0..200000,
  default 1000] and ``CIRCLE_RATE`` [deg/s, -90..90, default 20, + = clockwise seen from
  above], puts the centre ``CIRCLE_RADIUS`` ahead of the vehicle and points the vehicle at
  it; ``calc_velocities`` limits the angular rate to ``v_max / radius`` (``v_max`` the
  position controller's horizontal speed, at most ``sqrt(0.5 a_max radius)``); radius 0 is
  a "panorama": a turn on the spot at the rate. The heading turns at the angular rate (it
  keeps pointing at the centre). ArduSub's parameter table has them as ``CIRCLE_``
  (``GOBJECT(circle_nav, "CIRCLE_", AC_Circle)``, ``ArduSub/Parameters.cpp``, with
  ``CIRCLE_NAV_ENABLED`` 1 in ``ArduSub/config.h``).

What this vehicle can do: it has no position estimate (so no centre and no position loop)
and it turns only by moving ahead on its rudder, so a fin-and-propeller AUV circles by a
constant yaw rate at its speed. Here:

* the yaw rate flown is ``ω = sign(CIRCLE_RATE) · min(|CIRCLE_RATE|, u / CIRCLE_RADIUS,
  PILOT_YAW_RATE_MAX_RAD_S)`` (:func:`circle_rate_rad_s`): ``u`` is the surge-speed target
  (as ArduSub's ``v_max / radius``: the circle is never tighter than ``CIRCLE_RADIUS`` at the
  speed flown; radius 0: the rate alone) and the last term is the rate of the rudder at its
  limit (3 °/s at 0.8 m/s, :data:`~ipi_mav.autopilot.pilot.PILOT_YAW_RATE_MAX_RAD_S`);
  ArduSub's default 20 °/s is therefore a full-rudder turn here. The radius flown is then
  ``u / |ω|`` (15 m at the defaults and 0.8 m/s); both go out in a STATUSTEXT on entry;
* ``ω`` is flown on the rudder through the pilot's yaw-rate flight
  (:meth:`ipi_mav.autopilot.pilot.PilotSteering.fly_rate`: feedforward plus the heading
  loop's rate gain), the depth by the I + PI, the speed by the surge loop; ``ω = 0``
  (``CIRCLE_RATE`` 0, or no speed with a radius) holds the heading instead;
* ``CIRCLE_RATE`` and ``CIRCLE_RADIUS`` are read when the mode is entered, as ``init`` does
  (a change applies at the next entry); the speed target is followed at every update;
* the pilot's yaw stick overrides from its first move out of the dead zone until CIRCLE is
  entered again: then the pilot's turn, stop and heading hold of
  :meth:`~ipi_mav.autopilot.pilot.PilotSteering.rudder` (ArduSub's zero rate on release);
  the forward stick is not flown (ArduSub: the circle controller's); the throttle stick
  moves the depth target (:data:`~ipi_mav.autopilot.pilot.PILOT_CLIMB_MODES`);
* entering CIRCLE needs a healthy depth sensor (:mod:`ipi_mav.autopilot.modes`), not a
  position (deviation: ArduSub refuses CIRCLE without one).

Sans-IO: time is ``now_s``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

from ipi_mav.autopilot.intent import ControlKind
from ipi_mav.autopilot.modes import Mode
from ipi_mav.autopilot.param_table import param_or_default
from ipi_mav.autopilot.pilot import PILOT_YAW_RATE_MAX_RAD_S, PilotSteering, stick_out
from ipi_mav.control.loops import HeadingHold

__all__ = ["CirclePlan", "CircleTurn", "circle_rate_rad_s", "circles"]


def circles(kind: ControlKind, mode: Mode) -> bool:
    """True if control kind ``kind`` in mode ``mode`` flies CIRCLE's turn (depth held)."""
    return kind is ControlKind.DEPTH_HOLD and mode == Mode.CIRCLE


def circle_rate_rad_s(rate_deg_s: float, radius_m: float, speed_m_s: float) -> float:
    """CIRCLE's yaw rate [rad/s, + = clockwise seen from above] for ``CIRCLE_RATE``
    ``rate_deg_s`` [deg/s], ``CIRCLE_RADIUS`` ``radius_m`` [m] (0: no radius limit) and the
    surge-speed target ``speed_m_s`` [m/s] (module docstring)."""
    want = math.radians(rate_deg_s)
    cap = PILOT_YAW_RATE_MAX_RAD_S
    if radius_m > 0.0:
        cap = min(cap, max(speed_m_s, 0.0) / radius_m if math.isfinite(speed_m_s) else 0.0)
    return math.copysign(min(abs(want), cap), want)


@dataclass(frozen=True)
class CirclePlan:
    """What CIRCLE flies, taken on entry: the parameters and the turn at the speed then.

    Attributes
    ----------
    rate_param_deg_s
        ``CIRCLE_RATE`` [deg/s].
    radius_param_m
        ``CIRCLE_RADIUS`` [m] (the parameter is in cm).
    speed_m_s
        The surge-speed target on entry [m/s].
    """

    rate_param_deg_s: float
    radius_param_m: float
    speed_m_s: float

    def rate_rad_s(self, speed_m_s: float) -> float:
        """The yaw rate [rad/s] at the speed target ``speed_m_s`` [m/s]."""
        return circle_rate_rad_s(self.rate_param_deg_s, self.radius_param_m, speed_m_s)

    @property
    def radius_m(self) -> float:
        """The radius [m] flown at the entry speed, ``u / |ω|`` (inf: no turn)."""
        rate = abs(self.rate_rad_s(self.speed_m_s))
        return self.speed_m_s / rate if rate > 0.0 else math.inf

    def reports(self) -> list[str]:
        """STATUSTEXT lines (each under 50 characters): the turn, and why it is slower than
        ``CIRCLE_RATE`` if it is."""
        rate = math.degrees(self.rate_rad_s(self.speed_m_s))
        if rate == 0.0:
            lines = [f"CIRCLE: no turn, heading held at {self.speed_m_s:.2f} m/s"]
        else:
            lines = [f"CIRCLE {rate:+.1f} deg/s, radius {self.radius_m:.0f} m "
                     f"at {self.speed_m_s:.2f} m/s"]
        if abs(rate) < abs(self.rate_param_deg_s) - 1e-9:
            rudder = math.degrees(PILOT_YAW_RATE_MAX_RAD_S)
            why = "the rudder" if abs(abs(rate) - rudder) < 1e-9 else "CIRCLE_RADIUS"
            lines.append(f"CIRCLE_RATE {self.rate_param_deg_s:g} deg/s limited by {why}")
        return lines


class CircleTurn:
    """CIRCLE's rudder: the turn at the plan's rate until the pilot's yaw stick overrides.

    Parameters
    ----------
    pilot
        The pilot's steering (its yaw-rate flight flies the turn, its turn-stop-hold the
        override).
    hold
        The heading loop (holds the heading when the plan's rate is 0).
    """

    def __init__(self, pilot: PilotSteering, hold: HeadingHold) -> None:
        self._pilot = pilot
        self._hold = hold
        self._plan: CirclePlan | None = None
        self._override = False  # the pilot's yaw stick moved since entry
        self._rate_flown = False  # the last rudder flew the plan's rate

    @property
    def plan(self) -> CirclePlan | None:
        """The plan taken on entry (None: not circling)."""
        return self._plan

    @property
    def turning(self) -> bool:
        """The last :meth:`rudder` flew the plan's (non-zero) rate: the heading is CIRCLE's,
        neither the pilot's nor a held one."""
        return self._rate_flown

    @property
    def overridden(self) -> bool:
        """The pilot's yaw stick has moved since CIRCLE was entered."""
        return self._override

    def reset(self) -> None:
        """Not in CIRCLE (another mode, disarmed, a new run): the next call is an entry."""
        self._plan, self._override, self._rate_flown = None, False, False

    def enter(self, params: Mapping[str, float], speed_m_s: float) -> CirclePlan:
        """Enter CIRCLE: take ``CIRCLE_RATE`` and ``CIRCLE_RADIUS`` from ``params`` (table
        defaults behind them) at the speed target ``speed_m_s`` [m/s]; the pilot's override
        is cleared and the pilot's last turn forgotten (``ModeCircle::init``)."""
        self._plan = CirclePlan(rate_param_deg_s=param_or_default(params, "CIRCLE_RATE"),
                                radius_param_m=param_or_default(params, "CIRCLE_RADIUS") / 100.0,
                                speed_m_s=speed_m_s)
        self._override = False
        self._pilot.reset()
        return self._plan

    def rudder(self, yaw: float, heading_rad: float, yaw_rate_rad_s: float, *,
               speed_m_s: float, commanded_rad: float | None, reference_rad: float | None,
               now_s: float) -> float:
        """The rudder [rad] for yaw stick ``yaw`` (-1..1, 0 if stale), heading ψ [rad], yaw
        rate r [rad/s] and the speed target ``speed_m_s`` [m/s]; ``commanded_rad`` and
        ``reference_rad`` as :meth:`PilotSteering.rudder` takes them (the override's
        heading hold). Before :meth:`enter` (no plan) the heading loop holds ``reference_rad``."""
        plan = self._plan
        self._rate_flown = False
        if plan is not None and stick_out(yaw):
            self._override = True  # circle_pilot_yaw_override: until CIRCLE is entered again
        if self._override:
            return self._pilot.rudder(yaw, heading_rad, yaw_rate_rad_s, mode=Mode.CIRCLE,
                                      commanded_rad=commanded_rad,
                                      reference_rad=reference_rad, now_s=now_s)
        rate = 0.0 if plan is None else plan.rate_rad_s(speed_m_s)
        if rate == 0.0:
            return self._hold.step(heading_rad, reference_rad, yaw_rate_rad_s)
        self._rate_flown = True
        return self._pilot.fly_rate(rate, yaw_rate_rad_s)
