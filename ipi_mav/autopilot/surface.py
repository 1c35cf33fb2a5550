"""Open-loop surfacing: the climb the autopilot flies when its depth sensor has failed.

``ControlKind.OPEN_LOOP_SURFACE`` (``FS_PRESS_ACTION`` = 2, :mod:`ipi_mav.autopilot.failsafe`):
the depth loop is off, the stern plane holds a pitch (:class:`ipi_mav.control.loops.PitchHold`),
the heading and surge loops keep running, and the climb ends on a budget estimated from
the last good depth (:meth:`OpenLoopSurface.step`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from ipi_mav.autopilot.failsafe import param_value
from ipi_mav.autopilot.intent import Intent
from ipi_mav.autopilot.truth import Truth
from ipi_mav.autopilot.vehicle_state import VehicleState
from ipi_mav.control.loops import PitchHold

__all__ = ["SURF_K_I_PER_S", "SURF_K_Q_S", "SURF_K_THETA", "SURF_RAMP_RAD_S", "OpenLoopSurface"]

#: Open-loop surfacing pitch hold: ``δs = kθ (θ − θref) + kq q + ki ∫(θ − θref) dt`` [rad],
#: θref ramped at 2°/s.
SURF_K_THETA = 3.0
SURF_K_Q_S = 8.0
SURF_K_I_PER_S = 0.1
SURF_RAMP_RAD_S = math.radians(2.0)


@dataclass
class _SurfaceRun:
    """State of one open-loop surfacing climb."""

    start_s: float
    start_depth_m: float
    budget_m: float
    tmax_s: float
    theta_ref_rad: float
    pitch: PitchHold
    climbed_m: float = 0.0
    done: bool = False


@dataclass
class OpenLoopSurface:
    """The open-loop surfacing climb (one at a time; :meth:`reset` ends it).

    :meth:`step` reads the ``FS_*`` parameters from the vehicle state (and posts the
    closing STATUSTEXT there) and the speed target from the commander's
    :class:`~ipi_mav.autopilot.intent.Intent` (read only).

    Parameters
    ----------
    plane_limit_rad
        Stern-plane saturation [rad] (the vehicle's plane limit).
    cruise_speed_m_s
        Surge speed assumed when neither the truth nor a target gives one [m/s].
    """

    plane_limit_rad: float
    cruise_speed_m_s: float
    _run: _SurfaceRun | None = field(default=None, init=False)

    def reset(self) -> None:
        """Forget the climb (the mode left open-loop surfacing, or the run restarted)."""
        self._run = None

    def _start(self, st: VehicleState, truth: Truth, start_depth_m: float,
               now_s: float) -> _SurfaceRun:
        start = start_depth_m
        if not math.isfinite(start):
            start = param_value(st, "FS_DEPTH_MAX")
        start = max(start, 0.0)
        pitch = PitchHold(k_theta=SURF_K_THETA, k_q_s=SURF_K_Q_S, k_i_per_s=SURF_K_I_PER_S,
                          limit_rad=self.plane_limit_rad)
        return _SurfaceRun(start_s=now_s, start_depth_m=start,
                           budget_m=param_value(st, "FS_SURF_MARGIN") * start,
                           tmax_s=param_value(st, "FS_SURF_TMAX"),
                           theta_ref_rad=truth.pitch_rad if truth.valid else 0.0, pitch=pitch)

    def step(self, st: VehicleState, intent: Intent, truth: Truth, *, start_depth_m: float,
             pitch_rate_rad_s: float, now_s: float, dt_s: float) -> float | None:
        """The stern plane [rad] of the open-loop surfacing climb; None when it is over.

        No depth is used (the depth sensor failed). The stern plane holds the
        pitch ``θref`` = ``FS_SURF_PITCH`` nose up (ramped from the pitch at
        entry at 2°/s, so the planes do not slam over) from the attitude
        (``HIL_STATE_QUATERNION``) and the pitch rate q (``HIL_SENSOR.ygyro``)::

            δs = kθ (θ − θref) + kq q + ki ∫(θ − θref) dt,   |δs| <= 20°

        with kθ = 3, kq = 8 s, ki = 0.1 /s and conditional integration (no
        wind-up into the limit). Signs: θ > 0 nose up, q > 0 nose-up rate,
        δs > 0 pitches the NPS AUV II nose *down* (``M'δs < 0``,
        docs/npsauv.md §4), so a nose-up error is answered by a negative
        (trailing edge up) stern plane. The heading and surge loops keep
        running, so the propeller holds the cruise speed. At 0.8 m/s the NPS
        AUV II holds 15° with about −15° of stern plane (−19.7° at fixed rpm
        in free surge, where the speed sags to 0.69 m/s); a pitch the planes
        cannot hold saturates them and levels off below θref (30° gives
        19.9°): the integrator does not wind up, so the vehicle never loops.

        The climb ends on a budget: the estimated climb ``∫ u sin θ dt``
        (surge speed through the water times the pitch; the heave w is
        neglected, so it over-estimates the climb: at 15° and 0.8 m/s the
        true climb is 0.76 of it, the planes' lift pushing the hull down)
        reaching ``FS_SURF_MARGIN`` times the depth at the start
        (``start_depth_m``: the last good depth dead-reckoned by the INS, or
        ``FS_DEPTH_MAX`` if none was ever good), or ``FS_SURF_TMAX`` of sim
        time. Then every actuator goes neutral, propeller off (a STATUSTEXT
        says so): a vehicle at the surface stays there on its reserve
        buoyancy, and a propeller turning at the surface with no depth
        information is a hazard.
        """
        run = self._run
        if run is None:
            run = self._run = self._start(st, truth, start_depth_m, now_s)
        if run.done or not truth.valid:  # over, or no attitude either: nothing safe to hold
            return None
        u = truth.surge_m_s
        if not math.isfinite(u):
            tgt = intent.speed_target_m_s
            u = tgt if tgt is not None and math.isfinite(tgt) else self.cruise_speed_m_s
        theta = truth.pitch_rad
        run.climbed_m += u * math.sin(theta) * dt_s
        elapsed = now_s - run.start_s
        if run.climbed_m >= run.budget_m or elapsed >= run.tmax_s:
            run.done = True
            why = "estimated climb reached" if run.climbed_m >= run.budget_m else "FS_SURF_TMAX"
            st.post_status(2, f"Open-loop surfacing over after {elapsed:.0f} s ({why}: "
                              f"{run.climbed_m:.1f} m for {run.start_depth_m:.1f} m): planes "
                              "neutral, propeller off")
            return None
        target = math.radians(param_value(st, "FS_SURF_PITCH"))
        ramp = SURF_RAMP_RAD_S * dt_s
        ref = run.theta_ref_rad
        run.theta_ref_rad = ref = min(target, ref + ramp) if ref <= target else max(target,
                                                                                   ref - ramp)
        return run.pitch.step(theta, ref, pitch_rate_rad_s, dt_s)
