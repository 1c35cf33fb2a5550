"""Euler-angle kinematics in Fossen's notation (pure functions, new arrays or tuples).

Frames: NED earth frame {n} (z positive down) and body frame {b} (x forward,
y starboard, z down). Attitude by the zyx convention (roll phi, pitch theta,
yaw psi), theta > 0 nose up. References: Fossen (2021), *Handbook of Marine
Craft Hydrodynamics and Motion Control*, 2nd ed., Ch. 2 (R_zyx, T_zyx, J)
and Ch. 3 (S); MSS ``Rzyx.m``, ``Tzyx.m``, ``eulerang.m``,
``Smtrx.m``.

The matrix forms (:func:`Rzyx`, :func:`Tzyx`, :func:`J`, :func:`Smtrx`) serve the
reference right-hand side; :func:`euler_to_quaternion`, :func:`quaternion_to_euler`,
:func:`ned_to_body` and :func:`gravity_body_m_s2` do the same rotations on plain floats
for the sensor models (:mod:`sim.sensors`, which re-exports them).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ipi_mav.errors import ConfigError, SimulationError

__all__ = [
    "COS_THETA_MIN",
    "J",
    "Quat",
    "Rzyx",
    "Smtrx",
    "Tzyx",
    "Vec3",
    "euler_to_quaternion",
    "gravity_body_m_s2",
    "ned_to_body",
    "quaternion_to_euler",
]

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]

#: Below this |cos(theta)| the Euler-angle rate transform is treated as
#: singular (theta within ~1e-9 rad of +-90 deg): :func:`Tzyx` raises.
COS_THETA_MIN = 1e-9


def Rzyx(phi_rad: float, theta_rad: float, psi_rad: float) -> NDArray[np.float64]:
    """Rotation matrix from body to NED, ``R = Rz(psi) Ry(theta) Rx(phi)``.

    ``v_ned = R @ v_body``; R is orthonormal with det +1 (Fossen 2021, Ch. 2).
    """
    cphi, sphi = math.cos(phi_rad), math.sin(phi_rad)
    cth, sth = math.cos(theta_rad), math.sin(theta_rad)
    cpsi, spsi = math.cos(psi_rad), math.sin(psi_rad)
    return np.array([
        [cpsi * cth, -spsi * cphi + cpsi * sth * sphi, spsi * sphi + cpsi * cphi * sth],
        [spsi * cth, cpsi * cphi + sphi * sth * spsi, -cpsi * sphi + sth * spsi * cphi],
        [-sth, cth * sphi, cth * cphi],
    ], dtype=np.float64)


def Tzyx(phi_rad: float, theta_rad: float) -> NDArray[np.float64]:
    """Euler-angle rate transform: ``[phi_dot, theta_dot, psi_dot] = T @ [p, q, r]``.

    Fossen 2021, Ch. 2. Singular at theta = +-90 deg.

    Raises
    ------
    SimulationError
        If ``|cos(theta)| < COS_THETA_MIN`` (the vehicle pitched to vertical,
        where zyx Euler angles are undefined).
    """
    cphi, sphi = math.cos(phi_rad), math.sin(phi_rad)
    cth, sth = math.cos(theta_rad), math.sin(theta_rad)
    if abs(cth) < COS_THETA_MIN:
        raise SimulationError(
            f"Euler-angle kinematics singular at theta = {theta_rad!r} rad (pitch +-90 deg); "
            "the zyx attitude is undefined there: keep |pitch| well below 90 deg"
        )
    tth = sth / cth
    return np.array([
        [1.0, sphi * tth, cphi * tth],
        [0.0, cphi, -sphi],
        [0.0, sphi / cth, cphi / cth],
    ], dtype=np.float64)


def Smtrx(a: ArrayLike) -> NDArray[np.float64]:
    """Skew-symmetric cross-product matrix: ``Smtrx(a) @ b == cross(a, b)``.

    Fossen 2021, Ch. 3; ``S(a) = -S(a)^T``.
    """
    v = np.asarray(a, dtype=np.float64).reshape(3)
    return np.array([
        [0.0, -v[2], v[1]],
        [v[2], 0.0, -v[0]],
        [-v[1], v[0], 0.0],
    ], dtype=np.float64)


def J(eta: ArrayLike) -> NDArray[np.float64]:
    """6x6 kinematic transform ``eta_dot = J(eta) @ nu`` (Fossen 2021, Ch. 2).

    ``eta = [N, E, D, phi, theta, psi]`` (m, rad); ``nu = [u, v, w, p, q, r]``
    (m/s, rad/s). ``J = blockdiag(Rzyx(phi, theta, psi), Tzyx(phi, theta))``.
    """
    e = np.asarray(eta, dtype=np.float64).reshape(6)
    out = np.zeros((6, 6), dtype=np.float64)
    out[:3, :3] = Rzyx(float(e[3]), float(e[4]), float(e[5]))
    out[3:, 3:] = Tzyx(float(e[3]), float(e[4]))
    return out


# ---- the same rotations on plain floats (the sensor models' hot path) ----------------


def euler_to_quaternion(phi_rad: float, theta_rad: float, psi_rad: float) -> Quat:
    """Unit quaternion (w, x, y, z) of the zyx Euler angles (roll φ, pitch θ, yaw ψ).

    The quaternion rotates body vectors into NED (Fossen 2021, eq. 2.69); w >= 0 is not
    enforced (it follows the half-angle formulas, w > 0 for |angles| < π/2).
    """
    cr, sr = math.cos(0.5 * phi_rad), math.sin(0.5 * phi_rad)
    cp, sp = math.cos(0.5 * theta_rad), math.sin(0.5 * theta_rad)
    cy, sy = math.cos(0.5 * psi_rad), math.sin(0.5 * psi_rad)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


def quaternion_to_euler(q: Quat) -> Vec3:
    """zyx Euler angles (φ, θ, ψ) in rad of a quaternion (w, x, y, z); normalises first."""
    w, x, y, z = q
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if not (math.isfinite(n) and n > 0.0):
        raise ConfigError(f"quaternion {q!r} is invalid: must be finite and non-zero")
    w, x, y, z = w / n, x / n, y / n, z / n
    phi = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    theta = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    psi = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return (phi, theta, psi)


def ned_to_body(vec_ned: Vec3, phi_rad: float, theta_rad: float, psi_rad: float) -> Vec3:
    """Express an NED vector in body axes: ``R_zyx(φ, θ, ψ)ᵀ · v`` (Fossen 2021, eq. 2.18)."""
    cphi, sphi = math.cos(phi_rad), math.sin(phi_rad)
    cth, sth = math.cos(theta_rad), math.sin(theta_rad)
    cpsi, spsi = math.cos(psi_rad), math.sin(psi_rad)
    n, e, d = vec_ned
    # rows of R^T = columns of R_zyx
    x = cpsi * cth * n + spsi * cth * e - sth * d
    y = ((cpsi * sth * sphi - spsi * cphi) * n + (spsi * sth * sphi + cpsi * cphi) * e
         + cth * sphi * d)
    z = ((cpsi * sth * cphi + spsi * sphi) * n + (spsi * sth * cphi - cpsi * sphi) * e
         + cth * cphi * d)
    return (x, y, z)


def gravity_body_m_s2(phi_rad: float, theta_rad: float, gravity_m_s2: float) -> Vec3:
    """Gravity (0, 0, g) NED in body axes: ``g·(−sin θ, cos θ sin φ, cos θ cos φ)``."""
    cth = math.cos(theta_rad)
    return (-gravity_m_s2 * math.sin(theta_rad), gravity_m_s2 * cth * math.sin(phi_rad),
            gravity_m_s2 * cth * math.cos(phi_rad))
