"""One control update of the autopilot: the vehicle's intent and measurements in, a command out.

:class:`ControlLaw` composes the loops of :mod:`ipi_mav.control.loops` by control kind
(:meth:`ipi_mav.autopilot.intent.Intent.control_kind` of the commander's snapshot, which
it only reads: mode, arming and targets are written by the
:class:`~ipi_mav.autopilot.commander.Commander` alone):

* ``DEPTH_HOLD``: the depth loop on the stern plane (engaged bumplessly from the plane in
  force; with no depth yet, the last plane is held), heading and surge loops; in ALT_HOLD,
  POSHOLD and SURFACE the pilot's yaw and forward sticks steer (see *The pilot* below); in
  CIRCLE the rudder turns at ``CIRCLE_RATE`` instead of holding the heading, until the
  pilot's yaw stick overrides (:mod:`ipi_mav.autopilot.circle`; its plan, the rate and the
  radius at the speed, goes out in a STATUSTEXT on entry); the heading it turned to is
  the one held when another mode follows;
* ``STABILIZE``: the pilot's pitch stick (+ = nose up) on the stern plane; the yaw stick a
  yaw-rate target on the rudder (released: the heading is held), the forward stick the
  surge-speed target of the propeller (see *The pilot* below);
* ``MANUAL``: the sticks on every actuator (full deflection = the vehicle's plane limit);
* ``OPEN_LOOP_SURFACE``: the pitch hold of :mod:`ipi_mav.autopilot.surface`, heading and
  surge loops, everything neutral when the climb is over;
* otherwise (disarmed, ...) everything neutral.

The heading reference is the heading when a steering kind engages, unless
``Intent.heading_target_rad`` is set; the surge target is
``Intent.speed_target_m_s``, else the configured cruise speed. Sans-IO: time comes
as ``now_s`` and ``dt_s``.

Open-loop surfacing (``ControlKind.OPEN_LOOP_SURFACE``): when the depth sensor
has failed and ``FS_PRESS_ACTION`` = 2 (:mod:`ipi_mav.autopilot.failsafe`), the depth
loop is off, the stern plane holds ``FS_SURF_PITCH`` nose up from the attitude
and pitch rate, the heading and surge loops keep running, and the climb ends on
a budget estimated from the last good depth (:class:`ipi_mav.autopilot.surface.OpenLoopSurface`).

Bumpless engage: on entering depth hold the controller starts from the stern
plane currently commanded (``IpiController.enable(last_output=...)``); on
leaving it, it is disabled and tracks the held output. With no depth target
yet, entering depth hold targets the depth measured then (as ArduSub's
ALT_HOLD does; the commander applies that rule in ``Commander.advance``).

The pilot (issue 15 item 5; ALT_HOLD, POSHOLD and SURFACE too since round 6): in
STABILIZE and in the depth-holding modes where ArduSub flies the pilot's yaw and forward
sticks (ArduSub/mode_stabilize.cpp, mode_althold.cpp, mode_poshold.cpp, mode_surface.cpp),
the yaw stick is a yaw-rate target on the rudder (released: 250 ms at zero rate, then
the heading of that moment held) and the forward stick the surge loop's speed target,
:class:`ipi_mav.autopilot.pilot.PilotSteering` (one implementation for every such mode;
:func:`~ipi_mav.autopilot.pilot.pilot_steers` says where). The depth loop keeps holding
the depth meanwhile; ALT_HOLD's throttle (heave) stick moves the depth target
(:mod:`ipi_mav.gcs.setpoints`). MANUAL stays ArduSub's pass-through
(ArduSub/mode_manual.cpp: ``set_yaw(yaw stick)``, ``set_forward(forward stick)``):
rudder and propeller straight from the sticks.

Active gains (the hook for anything that changes the depth gains at run time: the
``IPI_*`` parameters, the speed schedule, an auto-tuner): :meth:`ControlLaw.set_active_gains`
is the one place where the I + PI's ``Kc`` and ``Ti`` are set (bumplessly,
``IpiController.set_gains``). The gain scheduler (:mod:`ipi_mav.control.schedule_gains`,
``docs/gain-scheduling.md``) runs at every update before the loops: it retunes through that
hook, and its low-speed guard makes ``DEPTH_HOLD`` hold the stern plane neutral (the depth
loop disengaged, re-engaged bumplessly when the speed is back) and reports it (STATUSTEXT,
``Telemetry.depth_ctl_ok`` False: SYS_STATUS Z_ALTITUDE_CONTROL unhealthy).
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

from ipi_mav.autopilot.circle import CircleTurn, circles
from ipi_mav.autopilot.config import AutopilotConfig, DepthLoopConfig, depth_changes_from_params
from ipi_mav.autopilot.intent import Intent
from ipi_mav.autopilot.pilot import PilotSteering, pilot_steers
from ipi_mav.autopilot.surface import OpenLoopSurface
from ipi_mav.autopilot.truth import Truth
from ipi_mav.autopilot.vehicle_state import ControlKind, VehicleState
from ipi_mav.control.ipi import Controller, ControllerStep, IpiController
from ipi_mav.control.loops import DepthHold, HeadingHold, SurgeHold, clip
from ipi_mav.control.schedule import vehicle_schedule
from ipi_mav.control.schedule_gains import GainScheduler
from ipi_mav.control.schedule_rule import ScheduledGains
from ipi_mav.errors import ConfigError
from ipi_mav.mavlink.hil import HilCommand

__all__ = ["PILOT_PITCH_TO_STERN", "STEERING", "ControlLaw"]

#: Stern plane [per unit of plane limit] per unit of the pilot's pitch input. The
#: pilot's pitch (ManualInputs.pitch, from RC channel 1 or MANUAL_CONTROL ``s``) is
#: +1 = nose up, as in ArduSub: ArduSub/joystick.cpp overrides channel 1 with
#: ``s + pitchTrim + 1500`` and ArduSub/mode_stabilize.cpp turns channel 1 above trim
#: into a positive (nose-up) target pitch. On the NPS AUV II a positive stern-plane
#: deflection pitches the nose down, hence the minus sign (issue 15 item 1: ch1 = 1900
#: gave -16.5 deg, a dive, before this sign).
PILOT_PITCH_TO_STERN = -1.0

#: The control kinds in which the heading and surge loops run.
STEERING = frozenset({ControlKind.DEPTH_HOLD, ControlKind.STABILIZE,
                      ControlKind.OPEN_LOOP_SURFACE})


class ControlLaw:
    """The autopilot's loops, composed by control kind (see the module docstring).

    Parameters
    ----------
    config
        The loops' settings and the vehicle.
    controller
        The depth controller; default the I + PI of ``config.depth``.
    """

    def __init__(self, config: AutopilotConfig, controller: Controller | None = None) -> None:
        self._config = config
        self.depth_config: DepthLoopConfig = config.depth
        self._plane_limit_rad = config.profile.plane_limit_rad
        self.depth = DepthHold(controller if controller is not None
                               else IpiController(config.depth.ipi_config()))
        heading, surge = config.heading, config.surge
        self.heading = HeadingHold(k_psi=heading.k_psi, k_r_s=heading.k_r_s,
                                   limit_rad=heading.rudder_limit_rad, sign=heading.sign,
                                   enabled=heading.enabled)
        self.surge = SurgeHold(rpm_per_m_s=surge.rpm_per_m_s, kp_rpm_s_m=surge.kp_rpm_s_m,
                               ki_rpm_per_m=surge.ki_rpm_per_m, limit_rpm=surge.rpm_limit,
                               enabled=surge.enabled)
        self.surface = OpenLoopSurface(plane_limit_rad=self._plane_limit_rad,
                                       cruise_speed_m_s=surge.speed_m_s)
        self._kind: ControlKind | None = None
        self._heading_ref: float | None = None
        #: the pilot's yaw and forward sticks where they steer (module docstring)
        self.pilot = PilotSteering(self.heading, surge)
        #: CIRCLE's turn at CIRCLE_RATE (module docstring)
        self.circle = CircleTurn(self.pilot, self.heading)
        #: speed schedule, retunes and low-speed guard (the module docstring)
        self.scheduler = GainScheduler(vehicle_schedule(config.vehicle),
                                       self.depth_config.design_point(),
                                       self.depth_config.schedule_config())

    def reset(self) -> None:
        """Start over (a new run): every loop off, no heading reference."""
        self._kind = None
        self._heading_ref = None
        self.pilot.reset()
        self.circle.reset()
        self.surge.reset()
        self.surface.reset()
        self.depth.disengage()

    @property
    def pilot_heading_rad(self) -> float | None:
        """The heading [rad] held since the pilot's last turn (None: none)."""
        return self.pilot.heading_rad

    def heading_target(self, intent: Intent) -> float | None:
        """The heading reference [rad]: the one the pilot left, else the commanded one, else
        the one held since the loops engaged (None: none yet)."""
        pilot = self.pilot.heading_rad
        return self._own_heading(intent) if pilot is None else pilot

    def _own_heading(self, intent: Intent) -> float | None:
        """The heading reference [rad] without the pilot: the commanded one, else the held one."""
        tgt = intent.heading_target_rad
        if tgt is not None and math.isfinite(tgt):
            return tgt
        return self._heading_ref

    def update(self, kind: ControlKind, intent: Intent, st: VehicleState, truth: Truth, *,
               gyro: tuple[float, float, float], depth_m: float, start_depth_m: float,
               now_s: float, dt_s: float, prev: HilCommand,
               ) -> tuple[HilCommand, ControllerStep | None]:
        """One control update: the command and the depth controller's step (None if it
        did not step). ``kind`` is ``intent.control_kind()``; the targets come from
        ``intent`` (read only), the pilot's inputs and parameters from ``st``.
        ``start_depth_m`` is where an open-loop climb starts from (the dead-reckoned
        depth); ``prev`` the command in force."""
        heading = truth.yaw_rad if truth.valid else math.nan
        steering = kind in STEERING
        was_steering = self._kind in STEERING
        if truth.valid and (self._heading_ref is None or (steering and not was_steering)):
            self._heading_ref = heading  # hold the heading we have when the loop engages
        tgt = intent.speed_target_m_s
        u_ref = tgt if tgt is not None and math.isfinite(tgt) else self._config.surge.speed_m_s
        pilot, yaw, u_ref = self._pilot_sticks(kind, intent, st, u_ref, now_s)
        guarded = self._schedule(kind, st, truth, u_ref, now_s, dt_s)
        stern, step = self._stern(kind, intent, depth_m, dt_s, prev, guarded=guarded)
        rudder, bow, rpm = 0.0, 0.0, 0.0
        if kind is ControlKind.MANUAL:
            man = st.manual.effective(now_s)
            lim = self._plane_limit_rad
            stern = PILOT_PITCH_TO_STERN * clip(man.pitch, 1.0) * lim
            bow = clip(man.heave, 1.0) * lim
            rudder = -self._config.heading.sign * clip(man.yaw, 1.0) * lim
            rpm = clip(man.forward, 1.0) * self._config.surge.rpm_limit
        elif kind is ControlKind.STABILIZE:
            man = st.manual.effective(now_s)
            stern = PILOT_PITCH_TO_STERN * clip(man.pitch, 1.0) * self._plane_limit_rad
        if kind is ControlKind.OPEN_LOOP_SURFACE:
            stern_ol = self.surface.step(st, intent, truth, start_depth_m=start_depth_m,
                                         pitch_rate_rad_s=gyro[1], now_s=now_s, dt_s=dt_s)
            if stern_ol is None:  # climb over (or no attitude): everything neutral
                steering = False
            else:
                stern = stern_ol
        else:
            self.surface.reset()
        if steering:
            rudder = self._rudder(kind, intent, st, (pilot, yaw), heading, gyro[2], u_ref,
                                  now_s)
            rpm = self.surge.step(truth.surge_m_s, u_ref, dt_s)
        else:
            self.surge.reset()
        self._kind = kind
        cmd = HilCommand(stern_rad=stern, rudder_rad=rudder, bow_port_rad=bow,
                         bow_stbd_rad=bow, prop_rpm=rpm)
        return cmd, step

    def take_stern(self, cmd: HilCommand, step: ControllerStep | None, plane_rad: float | None,
                   ) -> tuple[HilCommand, ControllerStep | None]:
        """Issue 18: an auto-tune's stern plane [rad] (None: none) replaces the depth loop's in
        ``cmd``; the loop is then off and re-engages bumplessly from that plane."""
        if plane_rad is None:
            return cmd, step
        self.depth.disengage()
        lim = self.depth_config.stern_limit_rad
        return replace(cmd, stern_rad=max(-lim, min(lim, plane_rad))), None

    def _rudder(self, kind: ControlKind, intent: Intent, st: VehicleState,
                sticks: tuple[bool, float], heading: float, r: float, u_ref: float,
                now_s: float) -> float:
        """The rudder [rad] in a steering kind: CIRCLE's turn (:mod:`~ipi_mav.autopilot.circle`;
        its plan is reported on entry), else the pilot's (``sticks`` = whether the pilot
        steers, the yaw stick), else the heading loop. ψ ``heading`` [rad], r [rad/s]."""
        pilot, yaw = sticks
        if circles(kind, intent.mode):
            turn = self.circle
            if turn.plan is None:
                for text in turn.enter(st.params, u_ref).reports():
                    st.post_status(6, text)  # MAV_SEVERITY_INFO
            rudder = turn.rudder(yaw, heading, r, speed_m_s=u_ref,
                                 commanded_rad=intent.heading_target_rad,
                                 reference_rad=self._own_heading(intent), now_s=now_s)
            if turn.turning and math.isfinite(heading):
                self._heading_ref = heading  # the mode entered next holds the heading then
            return rudder
        if pilot:
            return self.pilot.rudder(yaw, heading, r, mode=intent.mode,
                                     commanded_rad=intent.heading_target_rad,
                                     reference_rad=self._own_heading(intent), now_s=now_s)
        return self.heading.step(heading, self.heading_target(intent), r)

    def _pilot_sticks(self, kind: ControlKind, intent: Intent, st: VehicleState,
                      u_ref: float, now_s: float) -> tuple[bool, float, float]:
        """Whether the pilot steers now (:func:`pilot_steers`, or CIRCLE, whose yaw stick
        overrides; if not, the pilot's last turn is forgotten, and CIRCLE's plan), the yaw
        stick (0 when stale) and the speed target [m/s] the forward stick makes of ``u_ref``
        (before the gain schedule, which follows that speed; not in CIRCLE, whose forward
        effort is the circle's: ArduSub/mode_circle.cpp ``translate_circle_nav_rp``)."""
        circling = circles(kind, intent.mode)
        if not circling:
            self.circle.reset()
        if not (circling or pilot_steers(kind, intent.mode)):
            self.pilot.reset()
            return False, 0.0, u_ref
        man = st.manual
        if not man.is_fresh(now_s):  # FS_PILOT_TIMEOUT: neutral sticks
            return True, 0.0, u_ref
        if circling:
            return True, man.yaw, u_ref
        return True, man.yaw, self.pilot.speed(man.forward, u_ref)

    def _schedule(self, kind: ControlKind, st: VehicleState, truth: Truth, u_ref: float,
                  now_s: float, dt_s: float) -> bool:
        """The gain scheduler's update: retune, report; True while the guard holds."""
        prev_kp = self.scheduler.gains.kp_m_s_per_rad
        point = self.scheduler.update(
            now_s, dt_s, measured_m_s=truth.surge_m_s if truth.valid else math.nan,
            commanded_m_s=u_ref, holding_depth=kind is ControlKind.DEPTH_HOLD)
        if point.retuned:  # the plant's gain moved with the speed: keep Kp * plane
            self.set_active_gains(point.gains, plant_ratio=(
                prev_kp / point.gains.kp_m_s_per_rad))
        for severity, text in point.reports:
            st.post_status(severity, text)
        return point.guarded

    def _stern(self, kind: ControlKind, intent: Intent, depth_m: float, dt_s: float,
               prev: HilCommand, *, guarded: bool) -> tuple[float, ControllerStep | None]:
        """The depth loop's stern plane [rad] and step (0 and None outside depth hold, and
        while the low-speed guard holds it off)."""
        loop = self.depth
        if kind is ControlKind.DEPTH_HOLD and math.isfinite(depth_m) and not guarded:
            target = float(intent.depth_target_m)  # type: ignore[arg-type]
            step = loop.step(depth_m, target, dt_s, prev.stern_rad)
            return (loop.output if step is None else step.u), step
        if loop.engaged:
            loop.disengage()
        if kind is ControlKind.DEPTH_HOLD and not guarded:  # no depth yet: hold the plane
            return prev.stern_rad, None
        return 0.0, None

    # ------------------------------------------------------------------ tuning
    @property
    def gains(self) -> ScheduledGains:
        """The active depth-loop model and gains (the scheduler's; fixed when it is off)."""
        return self.scheduler.gains

    def set_active_gains(self, gains: ScheduledGains, *, plant_ratio: float = 1.0) -> None:
        """THE place the depth loop's ``Kc``, ``Ti`` change at run time; a depth controller
        that is not an I + PI keeps its own gains. Callers: the scheduler's retunes,
        :meth:`retune`; an auto-tuner too (through :meth:`retune`, so that the schedule is
        re-anchored on its design).

        ``plant_ratio`` = 1 (a retune of the design): bumpless in the plane,
        :meth:`IpiController.set_gains`. A speed retune passes ``Kp_old / Kp_new``: the
        plane the loop holds is scaled by it (``IpiController.reset``), so the depth rate
        it commands, ``Kp δ``, continues without a bump while the plane's authority changes
        (the plane at 18° of a dive would otherwise dive 8 times faster at 1.5 m/s than at
        0.8 m/s); retunes come in 0.01 m/s steps, so the plane moves by 3 Δu/u each.
        """
        ctl = self.depth.controller
        if not isinstance(ctl, IpiController):
            return
        ctl.set_gains(gains.kc, gains.ti_s)
        if plant_ratio != 1.0 and math.isfinite(plant_ratio) and self.depth.engaged:
            ctl.reset(output=ctl.output * plant_ratio,
                      measurement=ctl.state().last_measurement)

    def retune(self, **changes: Any) -> None:
        """Change depth-loop settings live (bumpless), e.g. ``retune(zeta=0.8, wn_rad_s=0.04)``.

        Keywords are :class:`DepthLoopConfig` fields. The new design re-anchors the gain
        schedule; the gains for the current speed are set by :meth:`set_active_gains`
        (no output jump); a new rate takes effect at the next update; a new stern limit
        rebuilds the controller from the current output (bumpless).

        Raises
        ------
        ConfigError
            Unknown field or invalid value, or a depth controller that is not an
            :class:`IpiController` (nothing changes).
        """
        new = self.depth_config.with_changes(**changes)
        ctl = self.depth.controller
        if not isinstance(ctl, IpiController):
            raise ConfigError(f"the depth controller is a {type(ctl).__name__}, not the "
                              "I + PI: it has no tuning to change")
        gains = self.scheduler.reconfigure(new.design_point(), new.schedule_config())
        old = self.depth_config
        self.depth_config = new
        # (a limit that went through degrees and back may differ by an ulp: not a change)
        limits_changed = (abs(new.stern_limit_rad - old.stern_limit_rad) > 1e-12
                          or new.stern_rate_limit_rad_s != old.stern_rate_limit_rad_s)
        if limits_changed:
            y = ctl.state().last_measurement
            u = max(-new.stern_limit_rad, min(new.stern_limit_rad, ctl.output))
            rebuilt = IpiController(new.ipi_config())
            rebuilt.reset(output=u, measurement=y)
            self.depth.replace_controller(rebuilt)
        self.set_active_gains(gains)

    def apply_params(self, st: VehicleState) -> None:
        """Retune from the ``IPI_*`` parameters; a refusal is posted as a STATUSTEXT."""
        try:
            self.retune(**depth_changes_from_params(st.params))
        except ConfigError as exc:
            st.post_status(4, f"tuning rejected: {exc}"[:200])

