"""Vehicle profiles: the facts about a vehicle that the sim, the sim link and the autopilot share.

A :class:`VehicleProfile` is a frozen record of what both sides of the sim link must
agree on (plane and propeller limits, the channel map of ``HIL_ACTUATOR_CONTROLS``),
what the autopilot's loops start from (the self-propulsion feedforward, the cruise
speed, the identified depth model, the rudder's sign), and where the sim finds the
vehicle's plant. :data:`VEHICLES` is the registry every ``--vehicle`` choice and every
vehicle check reads.

Why here and not in ``sim/vehicles/``: ``ipi_mav`` never imports ``sim`` at module
level (the autopilot runs without the simulator's models, and ``sim``'s package import
is heavy), yet the autopilot and :mod:`ipi_mav.mavlink.hil` need these numbers at
import time. So the profiles live in this small module, with no import beyond the
standard library and :mod:`ipi_mav.validate`; each names its plant by a dotted path
(``"package.module:factory"``, an entry point) that :mod:`sim.vehicles` resolves
only when a simulation is built.

Adding a vehicle touches two files: the plant module in ``sim/vehicles/`` (its
right-hand side and a ``make_plant(config, dt_s)`` factory, see
:class:`sim.vehicles.base.Plant`) and one :func:`register` call here with its profile.

Examples
--------
>>> vehicle_names()
('npsauv', 'ipdt')
>>> round(math.degrees(vehicle_profile("npsauv").plane_limit_rad), 6)
20.0
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from ipi_mav.errors import ConfigError
from ipi_mav.validate import finite, positive

__all__ = [
    "DEFAULT_VEHICLE",
    "IPDT",
    "NPSAUV_II",
    "VEHICLES",
    "ChannelMap",
    "VehicleProfile",
    "max_plane_limit_rad",
    "register",
    "vehicle_names",
    "vehicle_profile",
]


@dataclass(frozen=True, slots=True)
class ChannelMap:
    """Where each actuator sits in ``HIL_ACTUATOR_CONTROLS.controls[]`` (0-based indices).

    Attributes
    ----------
    stern, rudder, bow_port, bow_stbd, prop : int
        Indices of the stern planes, the rudder, the port and starboard bow planes and
        the propeller; distinct, in ``[0, count)``.
    count : int
        Length of ``controls[]`` (16 in MAVLink); the other channels are sent as 0.
    """

    stern: int = 0
    rudder: int = 1
    bow_port: int = 2
    bow_stbd: int = 3
    prop: int = 4
    count: int = 16

    def __post_init__(self) -> None:
        idx = self.order
        if len(set(idx)) != len(idx) or not all(0 <= i < self.count for i in idx):
            raise ConfigError(f"channel map {idx} is invalid: the five indices must be "
                              f"distinct and in [0, {self.count})")

    @property
    def order(self) -> tuple[int, int, int, int, int]:
        """The indices in the order stern, rudder, bow port, bow starboard, propeller."""
        return (self.stern, self.rudder, self.bow_port, self.bow_stbd, self.prop)


@dataclass(frozen=True, slots=True)
class VehicleProfile:
    """One vehicle's shared facts (see the module docstring).

    Attributes
    ----------
    name
        The ``--vehicle`` value.
    description
        One line for help texts.
    plant
        ``"module:factory"`` of the sim's plant factory (resolved by :mod:`sim.vehicles`).
    plane_limit_rad
        Deflection limit of every plane and the rudder [rad]; also the full scale of
        their ``controls[]`` channels (controls = ±1 at ±limit).
    prop_max_rpm
        Propeller limit [rpm]; the full scale of the propeller channel.
    channels
        The channel map of ``HIL_ACTUATOR_CONTROLS``.
    rpm_per_m_s
        Self-propulsion feedforward [rpm per m/s of surge speed] (straight, level flight).
    cruise_speed_m_s
        Default surge speed [m/s].
    depth_kp_m_s_per_rad, depth_dead_time_s
        The IPDT depth model ``Kp e^{-ds}/s`` the autopilot's depth loop is tuned for by
        default: Kp [m/s of depth rate per rad of stern plane], d [s] (paper eq. (1)).
    rudder_sign
        +1 if a positive rudder gives a negative yaw moment, else −1.
    has_attitude
        True for a 6-DOF vehicle (attitude, rates, body loads); False for a plant with
        depth only (level attitude, no body forces).
    """

    name: str
    description: str
    plant: str
    plane_limit_rad: float
    prop_max_rpm: float
    channels: ChannelMap = field(default_factory=ChannelMap)
    rpm_per_m_s: float = 0.0
    cruise_speed_m_s: float = 0.8
    depth_kp_m_s_per_rad: float = 1.0
    depth_dead_time_s: float = 0.0
    rudder_sign: int = 1
    has_attitude: bool = True

    def __post_init__(self) -> None:
        if not self.name or not self.name.isidentifier():
            raise ConfigError(f"vehicle name {self.name!r} is invalid: use a short identifier")
        module, _, factory = self.plant.partition(":")
        if not module or not factory:
            raise ConfigError(f"plant={self.plant!r} is invalid: use 'package.module:factory'")
        positive("plane_limit_rad", self.plane_limit_rad, "rad")
        positive("prop_max_rpm", self.prop_max_rpm, "rpm")
        if finite("rpm_per_m_s", self.rpm_per_m_s) < 0.0:
            raise ConfigError(f"rpm_per_m_s={self.rpm_per_m_s!r} is invalid: must be >= 0")
        if finite("depth_kp_m_s_per_rad", self.depth_kp_m_s_per_rad) == 0.0:
            raise ConfigError("depth_kp_m_s_per_rad=0.0 is invalid: the gain must be non-zero")
        if finite("depth_dead_time_s", self.depth_dead_time_s) < 0.0:
            raise ConfigError(f"depth_dead_time_s={self.depth_dead_time_s!r} must be >= 0 s")
        finite("cruise_speed_m_s", self.cruise_speed_m_s)
        if self.rudder_sign not in (1, -1):
            raise ConfigError(f"rudder_sign={self.rudder_sign!r} is invalid: use +1 or -1")


#: The registry: vehicle name -> profile, in registration order.
VEHICLES: dict[str, VehicleProfile] = {}


def register(profile: VehicleProfile) -> VehicleProfile:
    """Add ``profile`` to :data:`VEHICLES` (and return it); a name registers once."""
    if profile.name in VEHICLES:
        raise ConfigError(f"vehicle {profile.name!r} is already registered")
    VEHICLES[profile.name] = profile
    return profile


def vehicle_names() -> tuple[str, ...]:
    """The registered vehicle names, in registration order (the ``--vehicle`` choices)."""
    return tuple(VEHICLES)


def vehicle_profile(name: str) -> VehicleProfile:
    """The profile registered as ``name``.

    Raises
    ------
    ConfigError
        No vehicle of that name (the message lists the valid ones).
    """
    profile = VEHICLES.get(name)
    if profile is None:
        raise ConfigError(f"vehicle={name!r} is invalid: must be one of {vehicle_names()}")
    return profile


def max_plane_limit_rad() -> float:
    """The largest plane limit of any registered vehicle [rad] (for vehicle-free checks)."""
    return max(p.plane_limit_rad for p in VEHICLES.values())


#: The NPS AUV II (Healey & Lienard 1993; MSS ``npsauv.m``): ±20° on every surface,
#: ±1500 rpm, straight-and-level self-propulsion ``u = 0.012 n`` (n in rad/s,
#: ``npsauv-model.md`` §2.5), a positive rudder gives a negative yaw moment
#: (``N'δr < 0``). Its depth model at 0.8 m/s held surge, from ``ipi-mav identify``
#: (2° stern step, paper §III; the paper reports Kp = 0.7918):
#: ``tests/test_autopilot_core.py`` re-identifies it so it cannot drift from the simulator.
NPSAUV_II = register(VehicleProfile(
    name="npsauv",
    description="NPS AUV II (Healey & Lienard 1993), 6-DOF",
    plant="sim.vehicles.npsauv.plant:make_plant",
    plane_limit_rad=math.radians(20.0),
    prop_max_rpm=1500.0,
    rpm_per_m_s=60.0 / (2.0 * math.pi * 0.012),
    cruise_speed_m_s=0.8,
    depth_kp_m_s_per_rad=0.5888,
    depth_dead_time_s=11.47,
    rudder_sign=1,
    has_attitude=True,
))

#: Kadam's IPDT process ``Kp e^{-ds}/s`` (paper eq. (1)) with the paper's example
#: (Kp = 0.0506, d = 6 s, eq. (14)), fed the stern-plane position of the NPS AUV II's
#: actuators (hence the same limits and channel map); depth only, level attitude.
IPDT = register(VehicleProfile(
    name="ipdt",
    description="IPDT plant Kp e^-ds/s (Kadam, eq. (1)), depth only",
    plant="sim.vehicles.ipdt:make_plant",
    plane_limit_rad=math.radians(20.0),
    prop_max_rpm=1500.0,
    rpm_per_m_s=60.0 / (2.0 * math.pi * 0.012),
    cruise_speed_m_s=0.8,
    depth_kp_m_s_per_rad=0.0506,
    depth_dead_time_s=6.0,
    rudder_sign=1,
    has_attitude=False,
))

#: The vehicle flown when none is named.
DEFAULT_VEHICLE = NPSAUV_II.name
