"""The simulated vehicles: each a plant module, registered by its profile.

The registry is :data:`ipi_mav.vehicles.VEHICLES` (profiles live in ``ipi_mav`` so the
autopilot and :mod:`ipi_mav.mavlink.hil` read them without importing ``sim``). Each
profile names its plant factory as ``"module:function"``; :func:`plant_factory`
resolves it here, on first use, so importing this package loads no vehicle model.

========  ======================================  ==================================
name      plant module                            model
========  ======================================  ==================================
npsauv    :mod:`sim.vehicles.npsauv.plant`        NPS AUV II 6-DOF (three backends)
ipdt      :mod:`sim.vehicles.ipdt`                ``Kp e^{-ds}/s``, depth only
========  ======================================  ==================================

A new vehicle: its module here (a :class:`~sim.vehicles.base.Plant` and
``make_plant(config, dt_s)``) and one :func:`ipi_mav.vehicles.register` call with its
profile: two files.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, cast

from ipi_mav.errors import ConfigError
from ipi_mav.vehicles import VehicleProfile, vehicle_profile
from sim.vehicles.base import Plant, PlantFactory

if TYPE_CHECKING:
    from sim.config import SimConfig

__all__ = ["Plant", "PlantFactory", "make_plant", "plant_factory"]

_FACTORIES: dict[str, PlantFactory] = {}


def plant_factory(vehicle: str | VehicleProfile) -> PlantFactory:
    """The plant factory of a registered vehicle (its profile's ``plant`` entry point).

    Raises
    ------
    ConfigError
        Unknown vehicle, or an entry point that does not name a callable.
    """
    profile = vehicle if isinstance(vehicle, VehicleProfile) else vehicle_profile(vehicle)
    factory = _FACTORIES.get(profile.plant)
    if factory is None:
        module_name, _, attr = profile.plant.partition(":")
        found = getattr(importlib.import_module(module_name), attr, None)
        if not callable(found):
            raise ConfigError(f"vehicle {profile.name!r}: plant entry point {profile.plant!r} "
                              "does not name a callable")
        factory = _FACTORIES[profile.plant] = cast(PlantFactory, found)
    return factory


def make_plant(config: SimConfig, dt_s: float) -> Plant:
    """Build the plant of ``config.vehicle`` for physics steps of ``dt_s`` [s]."""
    return plant_factory(config.vehicle)(config, dt_s)
