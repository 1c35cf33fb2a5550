"""What :class:`sim.core.SimCore` needs of a vehicle's plant (:class:`Plant`).

A plant is built by its module's factory, ``make_plant(config, dt_s) -> Plant``
(:data:`PlantFactory`), named in the vehicle's profile (:mod:`ipi_mav.vehicles`) and
resolved by :func:`sim.vehicles.make_plant`. It integrates the vehicle over one fixed
physics step from the actuator positions; the actuators, the disturbance's
stern-plane offset, the sensors and time stay :class:`~sim.core.SimCore`'s.

State layout (both vehicles): 12 floats ``[N, E, D, φ, θ, ψ, u, v, w, p, q, r]``
(NED position m, zyx Euler angles rad, body velocity m/s, body rates rad/s; Fossen's
η, ν). Input layout: the five actuator positions in model order
``[rudder δr, stern δs, bow port δbp, bow starboard δbs (rad), propeller n (rpm)]``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Protocol

from sim.environment import Environment

if TYPE_CHECKING:
    from sim.config import SimConfig

__all__ = ["Plant", "PlantFactory", "PlantStart", "StepFunction"]

#: One physics step: ``(t_s, x, u, dt_s, env) -> x_next`` (a new list; ``x`` is not
#: mutated).
StepFunction = Callable[[float, Sequence[float], Sequence[float], float, Environment],
                        list[float]]
#: Where a plant starts: the state, the stern plane [rad] it is trimmed at, and the
#: propeller [rpm] of its trim (None: the configured or self-propulsion rpm).
PlantStart = tuple[list[float], float, float | None]


class Plant(Protocol):
    """One vehicle's model as :class:`sim.core.SimCore` steps it."""

    @property
    def backend(self) -> str | None:
        """The implementation stepping it (e.g. ``"python"``, ``"numba"``); None if one."""
        ...

    @property
    def params(self) -> object | None:
        """The model's parameters (e.g. :class:`~sim.vehicles.npsauv.params.NpsAuvParams`)."""
        ...

    def start(self) -> PlantStart:
        """The initial state, trim stern plane and trim propeller (see :data:`PlantStart`)."""
        ...

    def stepper(self) -> StepFunction:
        """The function advancing the state by one physics step (fetched once, when the
        :class:`sim.core.SimCore` is built: it must not change over the plant's life)."""
        ...

    def snapshot(self) -> object:
        """An opaque copy of the plant's own mutable state (None if it has none)."""
        ...

    def restore(self, snapshot: object) -> None:
        """Return to a :meth:`snapshot` of this plant."""
        ...


#: A plant module's factory: ``make_plant(config, dt_s)``, ``dt_s`` the physics step [s].
PlantFactory = Callable[["SimConfig", float], Plant]
