"""The simulator's ground truth as the autopilot sees it: ``HIL_STATE_QUATERNION`` decoded.

Attitude and velocity come from the simulator's ground truth (a perfect AHRS and
DVL); depth for control comes from pressure, as on the real vehicle
(:mod:`ipi_mav.autopilot.core`). Angles are ZYX Euler (φ, θ, ψ), body to NED
(Fossen 2021, eq. 2.69); θ > 0 nose up.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

__all__ = ["Truth", "ned_to_body", "quat_euler"]


def quat_euler(q: Sequence[float]) -> tuple[float, float, float]:
    """ZYX Euler angles (φ, θ, ψ) of a unit quaternion (w, x, y, z), body to NED (Fossen 2.69)."""
    w, x, y, z = q
    phi = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    s = max(-1.0, min(1.0, 2.0 * (w * y - z * x)))
    theta = math.asin(s)
    psi = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return phi, theta, psi


def ned_to_body(q: Sequence[float], v: Sequence[float]) -> tuple[float, float, float]:
    """Rotate an NED vector into body axes: ``R(q)^T v`` (R body to NED)."""
    w, x, y, z = q
    vx, vy, vz = v
    r00 = 1 - 2 * (y * y + z * z)
    r01 = 2 * (x * y - w * z)
    r02 = 2 * (x * z + w * y)
    r10 = 2 * (x * y + w * z)
    r11 = 1 - 2 * (x * x + z * z)
    r12 = 2 * (y * z - w * x)
    r20 = 2 * (x * z - w * y)
    r21 = 2 * (y * z + w * x)
    r22 = 1 - 2 * (x * x + y * y)
    return (r00 * vx + r10 * vy + r20 * vz,
            r01 * vx + r11 * vy + r21 * vz,
            r02 * vx + r12 * vy + r22 * vz)


@dataclass
class Truth:
    """The last ground truth received (mutable; ``valid`` once a state message came).

    Attributes
    ----------
    quat
        Attitude (w, x, y, z), body to NED, normalised.
    v_ned_m_s
        NED velocity [m/s] (1 cm/s wire resolution).
    depth_m
        True depth [m] (1 mm wire resolution).
    roll_rad, pitch_rad, yaw_rad
        ZYX Euler angles [rad].
    surge_m_s, heave_m_s
        Body-axis velocity u and w [m/s] (NaN before the first message).
    """

    quat: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    v_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    depth_m: float = math.nan
    roll_rad: float = 0.0
    pitch_rad: float = 0.0
    yaw_rad: float = 0.0
    surge_m_s: float = math.nan
    heave_m_s: float = math.nan
    valid: bool = False

    def update(self, msg: Any) -> bool:
        """Take a ``HIL_STATE_QUATERNION``; False (nothing changed) if its quaternion is bad."""
        qw, qx, qy, qz = msg.attitude_quaternion
        qw, qx, qy, qz = float(qw), float(qx), float(qy), float(qz)
        norm = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
        if not math.isfinite(norm) or norm < 1e-6:
            return False
        quat = (qw / norm, qx / norm, qy / norm, qz / norm)
        v_ned = (msg.vx / 100.0, msg.vy / 100.0, msg.vz / 100.0)
        self.quat = quat
        self.v_ned_m_s = v_ned
        self.depth_m = -msg.alt / 1000.0
        self.roll_rad, self.pitch_rad, self.yaw_rad = quat_euler(quat)
        u, _v, w = ned_to_body(quat, v_ned)
        self.surge_m_s, self.heave_m_s = u, w
        self.valid = True
        return True
