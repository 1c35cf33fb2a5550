"""The water around the vehicle: ocean current, density, external load.

An :class:`Environment` is an immutable value passed to the right-hand side
(:func:`sim.vehicles.npsauv.dynamics.rhs`) on every call, so a disturbance that switches on at
a time is simply a different ``Environment`` from that time on (the stepping
shell chooses which one to pass).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from ipi_mav.errors import ConfigError

__all__ = ["Environment"]


def _check_tuple(name: str, value: object, n: int, unit: str) -> None:
    if not isinstance(value, tuple) or len(value) != n:
        raise ConfigError(
            f"Environment.{name} must be a tuple of {n} floats ({unit}), got {value!r}"
        )
    for i, c in enumerate(value):
        if isinstance(c, bool) or not isinstance(c, int | float) or not math.isfinite(c):
            raise ConfigError(
                f"Environment.{name}[{i}] must be a finite real number ({unit}), got {c!r}"
            )


@dataclass(frozen=True)
class Environment:
    """Ocean current, external load and optional water density.

    Parameters
    ----------
    current_ned_m_s : tuple of 3 float
        Constant, irrotational ocean current in NED (m/s): (north, east, down).
        The hydrodynamic, cross-flow, control and rigid-body terms use the
        velocity relative to the water ``nu_r = nu - [R^T v_c; 0]`` (Fossen
        2021, §10.3; MSS ``npsauv.m``); the state keeps the velocity over
        ground.
    tau_ext_body : tuple of 6 float
        External load disturbance in body axes: force (N) X, Y, Z and moment
        (N m) K, M, N, added to the right-hand side as it is (e.g. a heave
        force from a dropped payload, or a pitch moment equivalent to a plane
        offset).
    rho_kg_m3 : float or None
        Water density override (kg/m^3), > 0. ``None`` uses
        ``NpsAuvParams.rho_kg_m3``. A different density also scales the
        buoyancy ``B * rho / params.rho_kg_m3`` (fixed displaced volume), so a
        density change is a buoyancy disturbance as well.
    """

    current_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    tau_ext_body: tuple[float, float, float, float, float, float] = (
        0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
    )
    rho_kg_m3: float | None = None

    def __post_init__(self) -> None:
        _check_tuple("current_ned_m_s", self.current_ned_m_s, 3, "m/s")
        _check_tuple("tau_ext_body", self.tau_ext_body, 6, "N, N m")
        if self.rho_kg_m3 is not None:
            rho = self.rho_kg_m3
            if (isinstance(rho, bool) or not isinstance(rho, int | float)
                    or not math.isfinite(rho) or not rho > 0.0):
                raise ConfigError(
                    f"Environment.rho_kg_m3 must be None or a finite density > 0 kg/m^3, "
                    f"got {rho!r}"
                )


#: The default environment: still water, no load, the params' density.
CALM = Environment()
