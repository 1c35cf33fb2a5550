"""Depth <-> absolute pressure, shared by the simulator's pressure sensor and the autopilot.

Hydrostatics of a uniform water column under an atmosphere::

    p_abs_hpa = p_atm_hpa + rho * g * depth_m / 100        (1 hPa = 100 Pa)

and its inverse. The simulator turns true depth into the ``HIL_SENSOR.abs_pressure``
it sends (hPa, as PX4's simulator API defines it); the autopilot turns the received
pressure back into depth with the *same* constants, so a noise-free sensor round-trips
exactly (to floating-point round-off). Using different constants on the two sides is
how a real vehicle gets a depth bias (e.g. fresh water, ``rho = 1000``), and these
functions make that an explicit, named choice.

Defaults: standard atmosphere 1013.25 hPa (ISO 2533), sea water 1025 kg/m³ (the
NPS AUV II model's ρ, MSS ``npsauv.m``), standard gravity 9.80665 m/s² (CGPM 1901).
Depth is positive down (NED z). Pure functions; bad input raises
:class:`~ipi_mav.errors.ConfigError`.
"""

from __future__ import annotations

from ipi_mav.errors import ConfigError
from ipi_mav.validate import finite, nonnegative, positive

__all__ = [
    "ATMOSPHERE_HPA",
    "GRAVITY_M_S2",
    "SEAWATER_DENSITY_KG_M3",
    "depth_to_pressure_hpa",
    "pressure_to_depth_m",
]

#: Standard sea-level atmosphere (ISO 2533), hPa.
ATMOSPHERE_HPA = 1013.25
#: Sea-water density used by the NPS AUV II model (MSS ``npsauv.m``), kg/m³.
SEAWATER_DENSITY_KG_M3 = 1025.0
#: Standard gravity, m/s².
GRAVITY_M_S2 = 9.80665


def _check_constants(atmosphere_hpa: float, density_kg_m3: float, gravity_m_s2: float) -> None:
    nonnegative("atmosphere_hpa", atmosphere_hpa, "hPa")
    positive("density_kg_m3", density_kg_m3, "kg/m³")
    positive("gravity_m_s2", gravity_m_s2, "m/s²")


def depth_to_pressure_hpa(
    depth_m: float,
    *,
    atmosphere_hpa: float = ATMOSPHERE_HPA,
    density_kg_m3: float = SEAWATER_DENSITY_KG_M3,
    gravity_m_s2: float = GRAVITY_M_S2,
) -> float:
    """Absolute pressure (hPa) at a depth below the surface.

    Parameters
    ----------
    depth_m
        Depth in metres, positive down (NED z). Negative depths (above the surface)
        are converted by the same formula; a sensor model that leaves the water should
        clamp before calling.
    atmosphere_hpa, density_kg_m3, gravity_m_s2
        Surface pressure (hPa), water density (kg/m³) and gravity (m/s²).

    Returns
    -------
    float
        ``atmosphere_hpa + density_kg_m3 * gravity_m_s2 * depth_m / 100``, in hPa.

    Raises
    ------
    ConfigError
        If any argument is non-finite, the constants are out of range, or the result
        would be a negative absolute pressure.
    """
    _check_constants(atmosphere_hpa, density_kg_m3, gravity_m_s2)
    finite("depth_m", depth_m, "m")
    pressure_hpa = atmosphere_hpa + density_kg_m3 * gravity_m_s2 * depth_m / 100.0
    if pressure_hpa < 0.0:
        raise ConfigError(
            f"depth_m={depth_m!r} is invalid: it gives a negative absolute pressure "
            f"({pressure_hpa:.3f} hPa); depths must be >= "
            f"{-100.0 * atmosphere_hpa / (density_kg_m3 * gravity_m_s2):.3f} m"
        )
    return pressure_hpa


def pressure_to_depth_m(
    abs_pressure_hpa: float,
    *,
    atmosphere_hpa: float = ATMOSPHERE_HPA,
    density_kg_m3: float = SEAWATER_DENSITY_KG_M3,
    gravity_m_s2: float = GRAVITY_M_S2,
) -> float:
    """Depth (m, positive down) from an absolute pressure (hPa); the inverse of
    :func:`depth_to_pressure_hpa`.

    Parameters
    ----------
    abs_pressure_hpa
        Absolute pressure in hPa (e.g. ``HIL_SENSOR.abs_pressure``), >= 0. A pressure
        below ``atmosphere_hpa`` gives a negative depth (sensor noise at the surface).
    atmosphere_hpa, density_kg_m3, gravity_m_s2
        As in :func:`depth_to_pressure_hpa`; use the same values on both sides.

    Returns
    -------
    float
        ``100 * (abs_pressure_hpa - atmosphere_hpa) / (density_kg_m3 * gravity_m_s2)``, m.

    Raises
    ------
    ConfigError
        If the pressure is non-finite or negative, or the constants are out of range.
    """
    _check_constants(atmosphere_hpa, density_kg_m3, gravity_m_s2)
    nonnegative("abs_pressure_hpa", abs_pressure_hpa, "hPa")
    return 100.0 * (abs_pressure_hpa - atmosphere_hpa) / (density_kg_m3 * gravity_m_s2)
