"""One control update of the autopilot: the vehicle's intent and measurements in, a command out.

:class:`ControlLaw` composes the loops of :mod:`ipi_mav.control.loops` by control kind
(:meth:`ipi_mav.autopilot.intent.Intent.control_kind` of the commander's snapshot, which
it only reads: mode, arming and targets are written by the
:class:`~ipi_mav.autopilot.commander.Commander` alone):

* ``DEPTH_HOLD``: the depth loop on the stern plane (engaged bumplessly from the plane in
  force; with no depth yet, the last plane is held), heading and surge loops;
* ``STABILIZE``: the pilot's pitch stick (+ = nose up) on the stern plane, heading and surge loops;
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
"""

from __future__ import annotations

import math
from typing import Any

from ipi_mav.autopilot.config import AutopilotConfig, DepthLoopConfig, depth_changes_from_params
from ipi_mav.autopilot.intent import Intent
from ipi_mav.autopilot.surface import OpenLoopSurface
from ipi_mav.autopilot.truth import Truth
from ipi_mav.autopilot.vehicle_state import ControlKind, VehicleState
from ipi_mav.control.ipi import Controller, ControllerStep, IpiController
from ipi_mav.control.loops import DepthHold, HeadingHold, SurgeHold, clip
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

    def reset(self) -> None:
        """Start over (a new run): every loop off, no heading reference."""
        self._kind = None
        self._heading_ref = None
        self.surge.reset()
        self.surface.reset()
        self.depth.disengage()

    def heading_target(self, intent: Intent) -> float | None:
        """The heading reference [rad]: the commanded one, else the held one (None: none yet)."""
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
        stern, step = self._stern(kind, intent, depth_m, dt_s, prev)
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
            rudder = self.heading.step(heading, self.heading_target(intent), gyro[2])
            tgt = intent.speed_target_m_s
            u_ref = tgt if tgt is not None and math.isfinite(tgt) else self._config.surge.speed_m_s
            rpm = self.surge.step(truth.surge_m_s, u_ref, dt_s)
        else:
            self.surge.reset()
        self._kind = kind
        cmd = HilCommand(stern_rad=stern, rudder_rad=rudder, bow_port_rad=bow,
                         bow_stbd_rad=bow, prop_rpm=rpm)
        return cmd, step

    def _stern(self, kind: ControlKind, intent: Intent, depth_m: float, dt_s: float,
               prev: HilCommand) -> tuple[float, ControllerStep | None]:
        """The depth loop's stern plane [rad] and step (0 and None outside depth hold)."""
        loop = self.depth
        if kind is ControlKind.DEPTH_HOLD and math.isfinite(depth_m):
            target = float(intent.depth_target_m)  # type: ignore[arg-type]
            step = loop.step(depth_m, target, dt_s, prev.stern_rad)
            return (loop.output if step is None else step.u), step
        if loop.engaged:
            loop.disengage()
        if kind is ControlKind.DEPTH_HOLD:  # no depth yet: hold the last stern plane
            return prev.stern_rad, None
        return 0.0, None

    # ------------------------------------------------------------------ tuning
    def retune(self, **changes: Any) -> None:
        """Change depth-loop settings live (bumpless), e.g. ``retune(zeta=0.8, wn_rad_s=0.04)``.

        Keywords are :class:`DepthLoopConfig` fields. Gains change by
        :meth:`IpiController.set_gains` (no output jump); a new rate takes
        effect at the next update; a new stern limit rebuilds the controller
        from the current output (bumpless).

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
        else:
            t = new.tuning()
            ctl.set_gains(t.kc, t.ti_s)

    def apply_params(self, st: VehicleState) -> None:
        """Retune from the ``IPI_*`` parameters; a refusal is posted as a STATUSTEXT."""
        try:
            self.retune(**depth_changes_from_params(st.params))
        except ConfigError as exc:
            st.post_status(4, f"tuning rejected: {exc}"[:200])

