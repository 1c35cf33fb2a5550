"""The models a delay margin can be predicted from, and the margins of every delayed loop.

A link delays every loop the autopilot closes over it. For the NPS AUV II with held
surge those are the depth loop (I + PI on the stern plane) and the heading loop (PD on
the rudder); the surge loop acts on nothing (the simulator holds the speed, the
propeller sits at its self-propulsion point), so it has no margin to lose. The depth
plant the margin is computed on is one of :data:`MODELS`:

``tangent``, ``ipdt-lsq``, ``ipdt-lag``
    The models identified from the open-loop stern-plane step at the speed
    (:mod:`ipi_mav.control.identification`): they contain the actuator (the step went
    through it), so they are used as identified.
``linear``
    The 6-DOF model linearised at trim with the actuator's lag (:mod:`sim.linearise`).

The heading loop's margin always comes from the linearised sway-yaw plant. Every loop is
sampled at the control rate behind a zero-order hold, delays as ``e^{-s tau}``
(:mod:`ipi_mav.control.sampled_loop`). For the ``ipdt`` vehicle the plant *is*
``Kp e^{-ds}/s`` behind the simulator's actuator lag, whatever the model.

The identification and the linearisation are cached per speed in the process
(:func:`depth_plant`): a sweep's worker pays for them once.
"""

from __future__ import annotations

import functools
from dataclasses import asdict, dataclass
from typing import Any

from ipi_mav.control.identification import StepModelFit
from ipi_mav.control.sampled_loop import (
    LinearPlant,
    LoopMargin,
    ipdt_plant,
    ipi_feedback,
    sampled_loop_margin,
)
from ipi_mav.errors import ConfigError
from ipi_mav.validate import positive
from sim.actuators import DEFAULT_TIME_CONSTANT_S

__all__ = ["DEFAULT_MODEL", "MODELS", "LoopPredictions", "depth_plant", "identified_fits",
           "loop_predictions", "model_gain", "vehicle_depth_plant"]

#: The depth-plant models, in the order they are offered.
MODELS: tuple[str, ...] = ("tangent", "ipdt-lsq", "ipdt-lag", "linear")
#: The best available: the linearised vehicle.
DEFAULT_MODEL = "linear"


def _check_model(model: str) -> str:
    if model not in MODELS:
        raise ConfigError(f"model={model!r} is invalid: use one of {', '.join(MODELS)}")
    return model


@functools.lru_cache(maxsize=8)
def identified_fits(speed_m_s: float) -> dict[str, StepModelFit]:
    """Every identification method's model at ``speed_m_s`` (the default 2° step test)."""
    from sim.identify import IdentifyConfig, identify_ipdt

    return identify_ipdt(IdentifyConfig(speed_m_s=speed_m_s)).fits


@functools.lru_cache(maxsize=8)
def _linear(speed_m_s: float) -> Any:
    from sim.linearise import linearise_vehicle

    return linearise_vehicle(speed_m_s)


def depth_plant(model: str, speed_m_s: float) -> LinearPlant:
    """Stern-plane command -> depth of the NPS AUV II at ``speed_m_s`` as ``model`` sees it."""
    if _check_model(model) == "linear":
        plant: LinearPlant = _linear(speed_m_s).heave_pitch
        return plant
    fit = identified_fits(speed_m_s)[model]
    return ipdt_plant(fit.kp, max(fit.dead_time_s, 0.0), fit.lag_s)


def vehicle_depth_plant(*, vehicle: str, model: str, speed_m_s: float | None = None,
                        ipdt_kp: float = 0.0506, ipdt_dead_time_s: float = 6.0) -> LinearPlant:
    """The depth plant a prediction for ``vehicle`` uses: for ``ipdt`` the plant itself,
    ``Kp e^{-ds}/s`` behind the simulator's actuator lag (whatever ``model``); for the NPS
    AUV II :func:`depth_plant` at ``speed_m_s`` (default 0.8 m/s).

    Raises
    ------
    ConfigError
        Unknown model or vehicle.
    """
    _check_model(model)
    if vehicle == "ipdt":
        return ipdt_plant(ipdt_kp, ipdt_dead_time_s, DEFAULT_TIME_CONSTANT_S)
    if vehicle != "npsauv":
        raise ConfigError(f"vehicle={vehicle!r} has no loop model: use npsauv or ipdt")
    return depth_plant(model, 0.8 if speed_m_s is None else float(speed_m_s))


def model_gain(model: str, speed_m_s: float) -> tuple[float, float]:
    """``(Kp, d)`` the tuning uses for ``model``: the fit's, or for ``linear`` the linear
    plant's steady dive rate per rad with the tangent's dead time (only the k form of
    eq. (11) reads d)."""
    if _check_model(model) != "linear":
        fit = identified_fits(speed_m_s)[model]
        return fit.kp, max(fit.dead_time_s, 0.0)
    import numpy as np

    p = depth_plant("linear", speed_m_s)
    s = 1e-9
    kp = float((p.c @ np.linalg.solve(s * np.eye(p.a.shape[0]) - p.a, p.b))[0, 0]) * s
    return kp, max(identified_fits(speed_m_s)["tangent"].dead_time_s, 0.0)


@dataclass(frozen=True)
class LoopPredictions:
    """The delayed loops' margins at zero link delay (s of link delay each tolerates).

    ``depth_critical_link_delay_s`` / ``heading_critical_link_delay_s``: the largest link
    delay (both directions together) each loop tolerates, hold and actuator included
    (NaN: unstable without a link; None: no such loop). ``depth``, ``heading``: the
    margins themselves.
    """

    model: str
    depth: LoopMargin
    heading: LoopMargin | None
    depth_critical_link_delay_s: float
    heading_critical_link_delay_s: float | None

    def as_dict(self) -> dict[str, Any]:
        """Plain form (the margins as dicts)."""
        return asdict(self)


def loop_predictions(*, vehicle: str, model: str, kc: float, ti_s: float, rate_hz: float,
                     speed_m_s: float | None = None, ipdt_kp: float = 0.0506,
                     ipdt_dead_time_s: float = 6.0, heading_gains: tuple[float, float, int]
                     | None = None) -> LoopPredictions:
    """The margins of the depth loop (I + PI ``kc``, ``ti_s``) and, for the NPS AUV II with
    ``heading_gains = (k_psi, k_r_s, sign)``, the heading loop, at the control rate.

    Raises
    ------
    ConfigError
        Unknown model or vehicle, bad rate.
    """
    h = 1.0 / positive("rate_hz", rate_hz, "Hz")
    plant = vehicle_depth_plant(vehicle=vehicle, model=model, speed_m_s=speed_m_s,
                                ipdt_kp=ipdt_kp, ipdt_dead_time_s=ipdt_dead_time_s)
    depth = sampled_loop_margin(plant, ipi_feedback(kc, ti_s, h), h)
    if vehicle == "ipdt":
        return LoopPredictions(model, depth, None, depth.delay_margin_s, None)
    u = 0.8 if speed_m_s is None else float(speed_m_s)
    heading = None
    if heading_gains is not None:
        from sim.linearise import heading_loop_margin

        k_psi, k_r, sign = heading_gains
        heading = heading_loop_margin(_linear(u), k_psi=k_psi, k_r_s=k_r, sign=sign,
                                      rate_hz=rate_hz)
    return LoopPredictions(model, depth, heading, depth.delay_margin_s,
                           None if heading is None else heading.delay_margin_s)
