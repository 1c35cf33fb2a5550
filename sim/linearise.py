"""The linearised NPS AUV II at trim, with its actuators, and the autopilot's loops around it.

:func:`linearise_vehicle` trims the vehicle for straight level flight at a held surge
speed (:func:`sim.vehicles.npsauv.trim.trim_level`) and takes the central-difference
Jacobians of the 6-DOF right-hand side there (:func:`sim.vehicles.npsauv.trim.linearize`;
the model is a pure function of state and actual actuator positions). At level trim the
vertical and the horizontal plane nearly decouple (the cross terms of ``A`` are below
1.5e-3 in SI units at 0.8 m/s, against diagonal terms of 0.1-1; :attr:`VehicleLinear.coupling`
is their largest magnitude) and are taken apart, which gives

* **heave-pitch**: states ``[D, theta, w, q]`` (m, rad, m/s, rad/s), input the stern
  plane, output depth ``D`` (positive down);
* **sway-yaw**: states ``[phi, psi, v, p, r]``, input the rudder, outputs ``psi`` and
  ``r`` (what the heading hold feeds back: heading and the gyro's yaw rate).

Each gets the actuator in front of it: the first-order lag ``T`` of
:mod:`sim.actuators` (0.1 s; the 10 °/s rate limit and the ±20° saturation are
non-linear and left out), as one more state. The loops closed around them
(:mod:`ipi_mav.control.sampled_loop`: the zero-order hold at the control period, exact
delay margins with ``e^{-s tau}``):

* :func:`depth_loop_margin`: Kadam's I + PI feedback path on the depth;
* :func:`heading_loop_margin`: the PD heading hold ``dr = s (k_psi psi + k_r r)``
  (:class:`ipi_mav.autopilot.config.HeadingLoopConfig`).

Their ``delay_margin_s`` is the largest extra delay (a link's, both directions together)
the loop tolerates, the hold and the actuator lag included. Held surge: the propeller is
at its self-propulsion point and surge is no state; the surge loop has nothing to act on.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ipi_mav.control.sampled_loop import (
    LinearPlant,
    LoopMargin,
    ipi_feedback,
    sampled_loop_margin,
    static_feedback,
)
from ipi_mav.validate import positive
from sim.actuators import DEFAULT_TIME_CONSTANT_S
from sim.vehicles.npsauv.params import NpsAuvParams
from sim.vehicles.npsauv.trim import LinearModel, TrimPoint, linearize, trim_level

__all__ = ["HEAVE_PITCH_STATES", "SWAY_YAW_STATES", "VehicleLinear", "depth_loop_margin",
           "heading_loop_margin", "linearise_vehicle"]

FloatArray = NDArray[np.float64]

#: Indices in the 12-state vector (N, E, D, phi, theta, psi, u, v, w, p, q, r).
HEAVE_PITCH_STATES: tuple[int, ...] = (2, 4, 8, 10)
SWAY_YAW_STATES: tuple[int, ...] = (3, 5, 7, 9, 11)
_RUDDER, _STERN = 0, 1


@dataclass(frozen=True, eq=False)
class VehicleLinear:
    """The linearised vehicle at one speed (module docstring).

    Attributes
    ----------
    speed_m_s
        The held surge speed, m/s.
    params
        The vehicle's parameters (surge held at ``speed_m_s``).
    trim
        The trim point.
    full
        The 12-state Jacobians there (``a``, ``b``).
    heave_pitch
        Stern-plane command -> depth, actuator lag included (5 states).
    sway_yaw
        Rudder command -> ``[psi, r]``, actuator lag included (6 states).
    coupling
        Largest ``|A|`` entry between the two planes' states (neglected; 1.4e-3 at 0.8 m/s).
    actuator_lag_s
        The actuator's first-order time constant used, s.
    """

    speed_m_s: float
    params: NpsAuvParams
    trim: TrimPoint
    full: LinearModel
    heave_pitch: LinearPlant
    sway_yaw: LinearPlant
    coupling: float
    actuator_lag_s: float


def _with_actuator(a: FloatArray, b: FloatArray, c: FloatArray, lag_s: float) -> LinearPlant:
    """Append the actuator's lag ``x_a' = (u - x_a)/T`` in front of ``x' = A x + b x_a``."""
    n = a.shape[0]
    aa = np.zeros((n + 1, n + 1))
    aa[:n, :n], aa[:n, n] = a, b
    aa[n, n] = -1.0 / lag_s
    bb = np.zeros((n + 1, 1))
    bb[n, 0] = 1.0 / lag_s
    cc = np.hstack([c, np.zeros((c.shape[0], 1))])
    return LinearPlant(aa, bb, cc)


def linearise_vehicle(speed_m_s: float = 0.8, *, params: NpsAuvParams | None = None,
                      depth_m: float = 20.0,
                      actuator_lag_s: float = DEFAULT_TIME_CONSTANT_S) -> VehicleLinear:
    """Trim at ``speed_m_s`` (held surge) and linearise (module docstring).

    Raises
    ------
    ConfigError
        Bad speed or lag.
    SimulationError
        No level trim at this speed.
    """
    from dataclasses import replace

    u = positive("speed_m_s", speed_m_s, "m/s")
    lag = positive("actuator_lag_s", actuator_lag_s, "s")
    base = NpsAuvParams() if params is None else params
    p = replace(base, hold_u=True, u_hold_m_s=u)
    trim = trim_level(p, depth_m=depth_m, speed_m_s=u)
    lin = linearize(p, trim.x, trim.u)
    hp, sy = list(HEAVE_PITCH_STATES), list(SWAY_YAW_STATES)
    coupling = float(max(np.max(np.abs(lin.a[np.ix_(hp, sy)])),
                         np.max(np.abs(lin.a[np.ix_(sy, hp)]))))
    heave = _with_actuator(lin.a[np.ix_(hp, hp)], lin.b[hp, _STERN],
                           np.array([[1.0, 0.0, 0.0, 0.0]]), lag)
    c_yaw = np.zeros((2, len(sy)))
    c_yaw[0, sy.index(5)] = 1.0   # psi
    c_yaw[1, sy.index(11)] = 1.0  # r
    sway = _with_actuator(lin.a[np.ix_(sy, sy)], lin.b[sy, _RUDDER], c_yaw, lag)
    return VehicleLinear(speed_m_s=u, params=p, trim=trim, full=lin, heave_pitch=heave,
                         sway_yaw=sway, coupling=coupling, actuator_lag_s=lag)


def depth_loop_margin(vehicle: VehicleLinear, *, kc: float, ti_s: float, rate_hz: float,
                      extra_delay_s: float = 0.0) -> LoopMargin:
    """The I + PI depth loop on the linearised heave-pitch plant, sampled at ``rate_hz``."""
    h = 1.0 / positive("rate_hz", rate_hz, "Hz")
    return sampled_loop_margin(vehicle.heave_pitch, ipi_feedback(kc, ti_s, h), h,
                               extra_delay_s=extra_delay_s)


def heading_loop_margin(vehicle: VehicleLinear, *, k_psi: float, k_r_s: float, sign: int,
                        rate_hz: float, extra_delay_s: float = 0.0) -> LoopMargin:
    """The PD heading hold ``dr = sign (k_psi psi + k_r r)`` on the sway-yaw plant."""
    h = 1.0 / positive("rate_hz", rate_hz, "Hz")
    return sampled_loop_margin(vehicle.sway_yaw, static_feedback([sign * k_psi, sign * k_r_s]),
                               h, extra_delay_s=extra_delay_s)
