"""The water around the vehicle: ocean current, density, external load.

An :class:`Environment` is an immutable value passed to the right-hand side
(:func:`sim.vehicles.npsauv.dynamics.rhs`) on every call, so a disturbance that switches on at
a time is simply a different ``Environment`` from that time on (the stepping
shell chooses which one to pass).
"""

from __future__ import annotations

from dataclasses import dataclass

from ipi_mav.validate import finite_tuple, positive

__all__ = ["Environment"]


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
        finite_tuple("Environment.current_ned_m_s", self.current_ned_m_s, 3, "m/s")
        finite_tuple("Environment.tau_ext_body", self.tau_ext_body, 6, "N, N m")
        if self.rho_kg_m3 is not None:  # None: the params' density
            positive("Environment.rho_kg_m3", self.rho_kg_m3, "kg/m^3")


#: The default environment: still water, no load, the params' density.
CALM = Environment()
