"""One experiment of a sweep (:class:`SweepPoint`): vehicle defaults, normalisation, key."""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass, replace
from typing import Any

from ipi_mav.errors import ConfigError

__all__ = ["AUTOTUNE_AT_S", "AUTOTUNE_LEAD_S", "KEY_SCHEMA", "SweepPoint"]

#: Bumped when the meaning of a point's parameters changes (it enters every key).
KEY_SCHEMA = "ipi-mav-sweep-1"
#: Sim time an ``autotune = "on"`` point starts its auto-tune [s].
AUTOTUNE_AT_S = 30.0
#: Earliest step time of an ``autotune = "on"`` point [s] (the auto-tune's defaults take
#: about 280 s of sim time on the NPS AUV II, at most ATUN_TMAX_S = 600 s).
AUTOTUNE_LEAD_S = 400.0


@dataclass(frozen=True)
class SweepPoint:
    """One experiment of a sweep; field meanings and units: :data:`.axes.AXES`.

    ``None`` means "the vehicle's default" (filled in by :meth:`resolved`):

    ======================  ===================  ================================
    field                   ``ipdt``             ``npsauv``
    ======================  ===================  ================================
    ``model_kp``            0.0506               identified, 0.5888 m/s per rad
    ``model_dead_time_s``   6.0                  identified, 11.47 s
    ``k`` / ``wn_rad_s``    k = 1                wn = 0.03 rad/s (paper's demo)
    ``step_m``              0.5 m                2 m
    ``duration_s``          900 s                1500 s
    ``speed_m_s``           (not used)           0.8 m/s
    ``model``               linear (the plant)   linear (the linearised 6-DOF)
    ``gain_schedule``       (not used)           on
    ======================  ===================  ================================

    ``model`` only chooses the prediction (:mod:`sim.loop_models`); the controller is
    always tuned on ``model_kp``, ``model_dead_time_s``.

    ``autotune = "on"`` (issue 18): the auto-tune starts at :data:`AUTOTUNE_AT_S` through
    the point's link and writes the identified Kp and d before the step (so the step
    must come at :data:`AUTOTUNE_LEAD_S` or later); the model fields are then only
    where the auto-tune starts from.

    The default steps keep the stern plane inside its ±20° limit over the stable
    range (0.5 m: peak 17.8° at the ipdt's own d; 2 m: peak 3.9° on the NPS AUV II's
    model, 10 m would saturate it), so the measured metrics test the linear theory.
    """

    vehicle: str = "ipdt"
    mode: str = "lockstep"
    speedup: float | None = None
    link_delay_s: float = 0.0
    link_jitter_s: float = 0.0
    link_loss: float = 0.0
    zeta: float = 0.7
    k: float | None = None
    wn_rad_s: float | None = None
    speed_m_s: float | None = None
    gain_schedule: str | None = None
    step_m: float | None = None
    step_time_s: float = 10.0
    initial_depth_m: float = 20.0
    duration_s: float | None = None
    rate_hz: float = 10.0
    sim_rate_hz: float = 100.0
    model_kp: float | None = None
    model_dead_time_s: float | None = None
    seed: int = 0
    heading_loop: str = "on"
    model: str | None = None
    autotune: str = "off"

    def resolved(self) -> SweepPoint:
        """Fill the vehicle defaults in and normalise what does not apply.

        Raises
        ------
        ConfigError
            ``k`` and ``wn_rad_s`` both given; a zero step; a step that would
            leave the surface; the step after the end of the run.
        """
        from ipi_mav.autopilot.core import NPSAUV_DEAD_TIME_S, NPSAUV_KP_M_S_PER_RAD

        p = self
        if p.k is not None and p.wn_rad_s is not None:
            raise ConfigError("axes k and wn_rad_s are exclusive: give one of them "
                              f"(got k={p.k!r}, wn_rad_s={p.wn_rad_s!r})")
        ipdt = p.vehicle == "ipdt"
        if p.model_kp is None:
            p = replace(p, model_kp=0.0506 if ipdt else NPSAUV_KP_M_S_PER_RAD)
        if p.model_dead_time_s is None:
            p = replace(p, model_dead_time_s=6.0 if ipdt else NPSAUV_DEAD_TIME_S)
        if p.k is None and p.wn_rad_s is None:
            p = replace(p, k=1.0) if ipdt else replace(p, wn_rad_s=0.03)
        if p.step_m is None:
            p = replace(p, step_m=0.5 if ipdt else 2.0)
        if p.duration_s is None:
            p = replace(p, duration_s=900.0 if ipdt else 1500.0)
        if ipdt:
            p = replace(p, speed_m_s=None, gain_schedule=None)
        else:
            if p.speed_m_s is None:
                p = replace(p, speed_m_s=0.8)
            if p.gain_schedule is None:
                p = replace(p, gain_schedule="on")
        if p.model is None or ipdt:
            p = replace(p, model="linear")  # ipdt: every model is the plant itself
        if p.mode == "lockstep":
            p = replace(p, speedup=None)
        elif p.speedup is None:
            p = replace(p, speedup=1.0)
        _check_resolved(p)
        return p

    def params(self) -> dict[str, Any]:
        """The point's parameters (field -> value), as they enter the key."""
        return asdict(self)

    def key(self) -> str:
        """A stable 16-hex-digit key: SHA-256 of the resolved parameters in canonical JSON."""
        p = self.resolved().params()
        for name, default in _KEY_DEFAULTS.items():
            if p.get(name) == default:
                del p[name]  # axes added later: at their default, a point keeps its old key
        if p["gain_schedule"] is None:  # (issue 17) only where it applies: older keys unchanged
            del p["gain_schedule"]
        canon = json.dumps({"schema": KEY_SCHEMA, **{k: _canon(v) for k, v in p.items()}},
                           sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(canon.encode("utf-8")).hexdigest()[:16]

    @property
    def sim_step_s(self) -> float:
        """The sim's exchange period, ``1 / sim_rate_hz`` [s]: a lockstep delay's resolution."""
        return 1.0 / self.sim_rate_hz

    @property
    def lockstep(self) -> bool:
        """True for a lockstep point."""
        return self.mode == "lockstep"

    def link_delay_applied_s(self) -> float:
        """The link delay as the experiment realises it, s of sim time.

        Lockstep: whole exchange periods, ``round(link_delay_s / h) * h`` with
        ``h = 1 / sim_rate_hz``;
        real time: ``link_delay_s`` (held to the wall clock as ``link_delay_s / speedup``).
        """
        if self.lockstep:
            h = self.sim_step_s
            return round(self.link_delay_s / h) * h
        return self.link_delay_s

    def has_link(self) -> bool:
        """Does the point need the link emulator (any impairment, or real-time)?"""
        return self.link_delay_s > 0.0 or self.link_jitter_s > 0.0 or self.link_loss > 0.0


#: Axes added after :data:`KEY_SCHEMA` was fixed, with the value every earlier point had.
_KEY_DEFAULTS: dict[str, Any] = {"heading_loop": "on", "model": "linear", "autotune": "off"}


def _canon(v: Any) -> Any:
    # ints and integral floats hash alike (TOML "8" and CLI "8.0" are the same point)
    if isinstance(v, float) and v.is_integer():
        return int(v)
    return v


def _check_resolved(p: SweepPoint) -> None:
    """The checks of :meth:`SweepPoint.resolved` on the filled-in point (ConfigError)."""
    assert p.step_m is not None and p.duration_s is not None
    if p.step_m == 0.0:
        raise ConfigError("axis step_m: bad value 0.0; valid: a non-zero step [m]")
    if p.initial_depth_m + p.step_m < 0.0:
        raise ConfigError(f"axis step_m: {p.step_m!r} from initial_depth_m="
                          f"{p.initial_depth_m!r} would leave the surface")
    if p.step_time_s >= p.duration_s:
        raise ConfigError(f"axis step_time_s: {p.step_time_s!r} is not before the end of "
                          f"the run (duration_s={p.duration_s!r})")
    if p.autotune == "on" and p.step_time_s < AUTOTUNE_LEAD_S:
        raise ConfigError(f"axis step_time_s: {p.step_time_s!r} is too early for autotune=on"
                          f" (it runs from {AUTOTUNE_AT_S:g} s): use >= {AUTOTUNE_LEAD_S:g}")
    if p.model_kp == 0.0:
        raise ConfigError("axis model_kp: bad value 0.0; valid: a non-zero gain")
    physics_us = 10_000  # the sim's physics step, 0.01 s
    period_us = 1e6 / p.sim_rate_hz
    if abs(period_us / physics_us - round(period_us / physics_us)) > 1e-9:
        raise ConfigError(f"axis sim_rate_hz: bad value {p.sim_rate_hz!r}; valid: 100 Hz "
                          "divided by a whole number (100, 50, 25, 20, 10, ...)")
    ratio = p.sim_rate_hz / p.rate_hz
    if ratio < 1.0 - 1e-9 or abs(ratio - round(ratio)) > 1e-9:
        raise ConfigError(f"axis rate_hz: bad value {p.rate_hz!r}; valid: sim_rate_hz="
                          f"{p.sim_rate_hz:g} Hz divided by a whole number")
