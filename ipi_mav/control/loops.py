"""The autopilot's loops as small sans-IO classes: depth, heading, surge and pitch.

Each takes its measurements and ``dt_s`` as arguments and returns the actuator command;
none has a clock or a socket. They sit beside :class:`ipi_mav.control.ipi.IpiController`,
which the depth loop drives by default.

:class:`DepthHold` (stern plane)
    Drives any :class:`~ipi_mav.control.ipi.Controller` (Kadam's I + PI by default,
    paper Fig. 1 and eq. (13)): engages it bumplessly from the stern plane in force,
    steps it, and holds the last output when a step is refused.
:class:`HeadingHold` (rudder)
    PD heading hold ``δr = s (kψ wrap(ψ − ψref) + kr r)``, clipped; ``s = +1`` when a
    positive rudder gives a negative yaw moment (the NPS AUV II: ``N'δr < 0``).
:class:`SurgeHold` (propeller)
    ``n = n_ff(u_ref) + kp (u_ref − u) + ki ∫(u_ref − u) dt`` [rpm], clipped, with the
    self-propulsion feedforward ``n_ff = rpm_per_m_s · u_ref`` and conditional integration.
:class:`PitchHold` (stern plane, no depth)
    ``δs = kθ (θ − θref) + kq q + ki ∫(θ − θref) dt`` [rad], clipped, with conditional
    integration: the open-loop surfacing climb (:mod:`ipi_mav.autopilot.surface`).

Anti-windup of the surge and pitch loops is one rule, :func:`conditional_integration`:
do not integrate further into the limit (the I + PI controller applies the same idea
against its total limited output, :mod:`ipi_mav.control.ipi`).
"""

from __future__ import annotations

import math
from typing import Any, Protocol, runtime_checkable

from ipi_mav.control.ipi import Controller, ControllerStep
from ipi_mav.errors import ConfigError

__all__ = [
    "BumplessController",
    "DepthHold",
    "HeadingHold",
    "PitchHold",
    "SurgeHold",
    "clip",
    "conditional_integration",
    "step_terms",
    "wrap_pi",
]

_TWO_PI = 2.0 * math.pi


def clip(value: float, limit: float) -> float:
    """``value`` clipped to ``[−limit, limit]``."""
    return min(limit, max(-limit, value))


def wrap_pi(angle_rad: float) -> float:
    """Wrap an angle to (−π, π]."""
    a = math.fmod(angle_rad + math.pi, _TWO_PI)
    if a <= 0.0:
        a += _TWO_PI
    return a - math.pi


def conditional_integration(integral: float, increment: float, output_unsat: float,
                            limit: float, error: float) -> float:
    """The integral after one step of conditional integration (clamping anti-windup).

    ``integral + increment``, unless the unsaturated output is at or beyond ``±limit``
    *and* the error (of the same sign as the increment) pushes it further out; then
    the integral is left as it is.
    """
    if abs(output_unsat) < limit or (output_unsat > 0.0) != (error > 0.0):
        return integral + increment
    return integral


@runtime_checkable
class BumplessController(Controller, Protocol):
    """A :class:`Controller` that engages and disengages itself and holds its output
    (:class:`~ipi_mav.control.ipi.IpiController` is one): :class:`DepthHold` then
    uses ``enable``/``disable`` instead of ``reset`` and asks it for the output to hold."""

    @property
    def enabled(self) -> bool:
        """Whether the controller is engaged."""
        ...

    @property
    def output(self) -> float:
        """The last applied output."""
        ...

    def enable(self, *, measurement: float, last_output: float,
               setpoint: float | None = None) -> None:
        """Engage so the next output continues from ``last_output``."""
        ...

    def disable(self) -> None:
        """Disengage."""
        ...


class DepthHold:
    """The depth loop: drives a :class:`Controller` on depth [m] to the stern plane [rad].

    Parameters
    ----------
    controller
        Any :class:`Controller`; one that is also a :class:`BumplessController` is
        engaged with ``enable`` (and starts disengaged), otherwise with ``reset``.
    """

    def __init__(self, controller: Controller) -> None:
        self._ctl = controller
        self._bumpless = isinstance(controller, BumplessController)
        self._engaged = False
        self._output = 0.0
        self.disengage()

    @property
    def controller(self) -> Controller:
        """The controller driven."""
        return self._ctl

    @property
    def engaged(self) -> bool:
        """True between :meth:`engage` (or the first :meth:`step`) and :meth:`disengage`."""
        return self._engaged

    @property
    def output(self) -> float:
        """The stern plane to hold [rad]: the controller's last applied output."""
        ctl = self._ctl
        if self._bumpless:
            return float(ctl.output)  # type: ignore[attr-defined]
        return self._output

    def replace_controller(self, controller: Controller) -> None:
        """Drive ``controller`` from now on, keeping the engagement state (a
        :class:`BumplessController` is disabled if the loop is disengaged)."""
        self._ctl = controller
        self._bumpless = isinstance(controller, BumplessController)
        if self._bumpless and not self._engaged:
            controller.disable()  # type: ignore[attr-defined]

    def engage(self, *, measurement: float, last_output: float, setpoint: float) -> None:
        """Engage bumplessly: the next output continues from ``last_output`` [rad]."""
        ctl = self._ctl
        if self._bumpless:
            ctl.enable(measurement=measurement, last_output=last_output,  # type: ignore[attr-defined]
                       setpoint=setpoint)
        else:
            ctl.reset(output=last_output, measurement=measurement)
        self._output = last_output
        self._engaged = True

    def disengage(self) -> None:
        """Disengage (nothing integrates until the next :meth:`engage`)."""
        if self._bumpless:
            self._ctl.disable()  # type: ignore[attr-defined]
        self._engaged = False

    def step(self, depth_m: float, target_m: float, dt_s: float,
             last_output: float) -> ControllerStep | None:
        """One control update: engage if needed (from ``last_output``) and step.

        Returns the controller's step, or None if it refused the inputs
        (:class:`ConfigError`: a non-finite value or ``dt_s``); then hold :attr:`output`.
        """
        if not self._engaged:
            self.engage(measurement=depth_m, last_output=last_output, setpoint=target_m)
        try:
            step = self._ctl.step(depth_m, target_m, dt_s)
        except ConfigError:
            return None
        self._output = step.u
        return step


def step_terms(step: ControllerStep | None, u: float) -> tuple[float, float, float, float, bool]:
    """``(u_unsat, ff_i, fb_p, fb_i, saturated)`` of a step, for logs and telemetry.

    An :class:`~ipi_mav.control.ipi.IpiStep` has them all; another controller's step
    reports what it has (``u_unsat`` defaults to ``u``, the terms to 0). ``None`` (no
    step this update) gives ``(u, 0, 0, 0, False)``.
    """
    if step is None:
        return u, 0.0, 0.0, 0.0, False
    get: Any = getattr
    return (float(get(step, "u_unsat", u)), float(get(step, "ff_i", 0.0)),
            float(get(step, "fb_p", 0.0)), float(get(step, "fb_i", 0.0)),
            bool(get(step, "saturated", False)))


class HeadingHold:
    """PD heading hold on the rudder: ``δr = s (kψ wrap(ψ − ψref) + kr r)``, clipped.

    Parameters
    ----------
    k_psi
        Heading gain [rad of rudder per rad of heading error].
    k_r_s
        Yaw-rate gain [rad of rudder per rad/s].
    limit_rad
        Rudder saturation [rad].
    sign
        +1 if a positive rudder gives a negative yaw moment, else −1.
    enabled
        False: the rudder stays neutral.
    """

    def __init__(self, *, k_psi: float, k_r_s: float, limit_rad: float, sign: int = 1,
                 enabled: bool = True) -> None:
        self.k_psi, self.k_r_s, self.limit_rad = k_psi, k_r_s, limit_rad
        self.sign, self.enabled = sign, enabled

    def step(self, heading_rad: float, reference_rad: float | None,
             yaw_rate_rad_s: float) -> float:
        """The rudder [rad] for heading ψ and yaw rate r; 0 without a reference or heading."""
        if not self.enabled or reference_rad is None or not math.isfinite(heading_rad):
            return 0.0
        err = wrap_pi(heading_rad - reference_rad)
        raw = self.sign * (self.k_psi * err + self.k_r_s * yaw_rate_rad_s)
        return clip(raw, self.limit_rad)


class SurgeHold:
    """PI speed hold on the propeller with the self-propulsion feedforward [rpm].

    Parameters
    ----------
    rpm_per_m_s
        Feedforward [rpm per m/s].
    kp_rpm_s_m
        Proportional gain [rpm per m/s of speed error].
    ki_rpm_per_m
        Integral gain [rpm per m of integrated speed error].
    limit_rpm
        Propeller limit [rpm].
    enabled
        False: feedforward only.
    """

    def __init__(self, *, rpm_per_m_s: float, kp_rpm_s_m: float, ki_rpm_per_m: float,
                 limit_rpm: float, enabled: bool = True) -> None:
        self.rpm_per_m_s, self.kp_rpm_s_m = rpm_per_m_s, kp_rpm_s_m
        self.ki_rpm_per_m, self.limit_rpm, self.enabled = ki_rpm_per_m, limit_rpm, enabled
        self.integral_m = 0.0

    def reset(self) -> None:
        """Clear the integral (the loop is off)."""
        self.integral_m = 0.0

    def step(self, speed_m_s: float, target_m_s: float, dt_s: float) -> float:
        """The propeller [rpm] for surge speed u [m/s] (NaN: unknown) and target u_ref."""
        ff = self.rpm_per_m_s * target_m_s
        lim = self.limit_rpm
        if not self.enabled or not math.isfinite(speed_m_s):
            return clip(ff, lim)
        err = target_m_s - speed_m_s
        raw = ff + self.kp_rpm_s_m * err + self.ki_rpm_per_m * (self.integral_m + err * dt_s)
        self.integral_m = conditional_integration(self.integral_m, err * dt_s, raw, lim, err)
        return clip(raw, lim)


class PitchHold:
    """Pitch hold on the stern plane: ``δs = kθ (θ − θref) + kq q + ki ∫(θ − θref) dt``.

    Parameters
    ----------
    k_theta
        Pitch gain [rad of stern plane per rad of pitch error].
    k_q_s
        Pitch-rate gain [rad per rad/s].
    k_i_per_s
        Integral gain [rad per rad·s].
    limit_rad
        Stern-plane saturation [rad].
    """

    def __init__(self, *, k_theta: float, k_q_s: float, k_i_per_s: float,
                 limit_rad: float) -> None:
        self.k_theta, self.k_q_s, self.k_i_per_s = k_theta, k_q_s, k_i_per_s
        self.limit_rad = limit_rad
        self.integral_rad_s = 0.0

    def step(self, pitch_rad: float, reference_rad: float, pitch_rate_rad_s: float,
             dt_s: float) -> float:
        """The stern plane [rad] for pitch θ, reference θref and pitch rate q."""
        err = pitch_rad - reference_rad
        lim = self.limit_rad
        raw = (self.k_theta * err + self.k_q_s * pitch_rate_rad_s
               + self.k_i_per_s * (self.integral_rad_s + err * dt_s))
        self.integral_rad_s = conditional_integration(self.integral_rad_s, err * dt_s, raw,
                                                      lim, err)
        return clip(raw, lim)
