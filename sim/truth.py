"""Ground truth of the simulator at one sim time (:class:`TruthState`, what
``HIL_STATE_QUATERNION`` and ``truth.csv`` carry). Importable from :mod:`sim.core` too."""

from __future__ import annotations

import math
from typing import NamedTuple

from sim.actuators import ActuatorCommand

__all__ = ["TruthState", "body_to_ned"]

Vec3 = tuple[float, float, float]
_US_PER_S = 1_000_000


class TruthState(NamedTuple):
    """Ground truth at one sim time (what ``HIL_STATE_QUATERNION`` carries; immutable).

    A named tuple rather than a frozen dataclass, like :class:`sim.sensors.SensorSample`:
    it is built at the truth rate, and a tuple is built several times faster.

    Attributes
    ----------
    time_usec
        Sim time, µs.
    position_ned_m
        (north, east, down) position, m; down = depth.
    euler_rad
        (φ, θ, ψ) zyx Euler angles, rad; θ > 0 nose up.
    quaternion
        Attitude (w, x, y, z), body to NED.
    velocity_body_m_s
        (u, v, w) velocity over ground in body axes, m/s.
    velocity_ned_m_s
        The same in NED, m/s (the third component is the depth rate).
    rates_body_rad_s
        (p, q, r), rad/s.
    specific_force_body_m_s2
        Acceleration minus gravity in body axes, m/s² (the mean acceleration over the last
        :meth:`SimCore.advance` plus ω × v; (0, 0, −g) at rest).
    depth_m
        Depth, m, positive down.
    actuators
        *Actual* actuator positions (rad, rpm) after saturation, lag and rate limit,
        without the disturbance offset.
    """

    time_usec: int
    position_ned_m: Vec3
    euler_rad: Vec3
    quaternion: tuple[float, float, float, float]
    velocity_body_m_s: Vec3
    velocity_ned_m_s: Vec3
    rates_body_rad_s: Vec3
    specific_force_body_m_s2: Vec3
    depth_m: float
    actuators: ActuatorCommand

    @property
    def time_s(self) -> float:
        """Sim time, s."""
        return self.time_usec / _US_PER_S


def body_to_ned(v: Vec3, phi: float, theta: float, psi: float) -> Vec3:
    """Rotate a body-axis vector into NED: ``R_zyx(φ, θ, ψ) v``."""
    cphi, sphi = math.cos(phi), math.sin(phi)
    cth, sth = math.cos(theta), math.sin(theta)
    cpsi, spsi = math.cos(psi), math.sin(psi)
    x, y, z = v
    # R_zyx(φ, θ, ψ) · v (Fossen 2021, eq. 2.18)
    return (
        cpsi * cth * x + (cpsi * sth * sphi - spsi * cphi) * y
        + (cpsi * sth * cphi + spsi * sphi) * z,
        spsi * cth * x + (spsi * sth * sphi + cpsi * cphi) * y
        + (spsi * sth * cphi - cpsi * sphi) * z,
        -sth * x + cth * sphi * y + cth * cphi * z,
    )
