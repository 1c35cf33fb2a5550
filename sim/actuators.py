"""Actuator dynamics of the NPS AUV II: saturation, first-order lag and rate limit.

A sans-IO model with its own state, separate from the vehicle's right-hand side
(style anchor P3: step commands are unphysical). Five channels, in the order of the
model's input vector (``sim.vehicles.npsauv.dynamics``)::

    index  channel                     command field     unit  limit
    0      rudder δr                   rudder_rad        rad   ±deflection_limit_rad (20°)
    1      stern planes δs             stern_rad         rad   ±deflection_limit_rad
    2      port bow plane δbp          bow_port_rad      rad   ±deflection_limit_rad
    3      starboard bow plane δbs     bow_stbd_rad      rad   ±deflection_limit_rad
    4      propeller shaft speed n     prop_rpm          rpm   ±prop_limit_rpm (1500)

Each channel obeys, with the saturated command ``c = clip(command, -limit, +limit)``::

    dx/dt = clip((c - x) / T, -R, +R)

a first-order lag of time constant ``T`` (0.1 s on all channels, as in MSS
``CRAFT/AUV/models/npsauv.m``; reference notes §2.3, §2.5) whose rate is limited to
``R``. :meth:`Actuators.step` solves this ODE *exactly* over ``dt_s`` for a command
held constant over the step: a straight ramp at ``±R`` while the lag would demand
more than ``R``, then the exponential approach. ``T = 0`` means no lag (pure rate
limit, or an instantaneous actuator when ``R`` is None too).

Rate limit defaults (the published model has none, reference notes §2.5):

* planes and rudder: **10 °/s**. A deliberately conservative figure for the geared
  electric drives of the large (5.3 m, 5.4 t) NPS AUV II's planes, whose hinge moments
  are far above those of small-AUV servos (those slew 50–300 °/s). It matters only in
  the first seconds after a large command jump: the paper's depth loop
  (ωn = 0.03 rad/s) moves the stern plane at a fraction of a degree per second.
* propeller: none (``None``); the 0.1 s lag already stands for the motor, and surge
  itself responds with a ≈ 68 s time constant (reference notes §2.2).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from ipi_mav.errors import ConfigError
from ipi_mav.validate import finite, nonnegative, positive
from ipi_mav.vehicles import NPSAUV_II

__all__ = [
    "DEFAULT_DEFLECTION_LIMIT_RAD",
    "DEFAULT_PROP_LIMIT_RPM",
    "DEFAULT_SURFACE_RATE_LIMIT_RAD_S",
    "DEFAULT_TIME_CONSTANT_S",
    "ActuatorCommand",
    "ActuatorConfig",
    "Actuators",
]

#: ±20° on every control surface (MSS ``npsauv.m``; the NPS AUV II's profile), rad.
DEFAULT_DEFLECTION_LIMIT_RAD = NPSAUV_II.plane_limit_rad
#: ±1500 rpm on the propeller shaft (MSS ``npsauv.m``; the NPS AUV II's profile).
DEFAULT_PROP_LIMIT_RPM = NPSAUV_II.prop_max_rpm
#: First-order lag of every channel (MSS CRAFT ``npsauv.m``), s.
DEFAULT_TIME_CONSTANT_S = 0.1
#: Plane/rudder slew limit, 10 °/s (see the module docstring), rad/s.
DEFAULT_SURFACE_RATE_LIMIT_RAD_S = math.radians(10.0)


@dataclass(frozen=True, slots=True)
class ActuatorCommand:
    """Commanded (or, where documented, actual) actuator positions in physical units.

    Parameters
    ----------
    rudder_rad
        Rudder δr, rad; > 0 turns the vehicle to port (ψ decreases), reference notes §2.1.
    stern_rad
        Stern planes δs, rad; > 0 (trailing edge down) pitches the nose down and the
        vehicle dives (depth grows).
    bow_port_rad, bow_stbd_rad
        Port / starboard bow planes, rad; > 0 pitches the nose up (climb).
    prop_rpm
        Propeller shaft speed, rpm (the model converts to rad/s).

    Values outside the actuator limits are accepted here and saturated by
    :class:`Actuators`; non-finite values raise :class:`~ipi_mav.errors.ConfigError`.
    """

    rudder_rad: float = 0.0
    stern_rad: float = 0.0
    bow_port_rad: float = 0.0
    bow_stbd_rad: float = 0.0
    prop_rpm: float = 0.0

    def __post_init__(self) -> None:
        a, b, c, d, e = (self.rudder_rad, self.stern_rad, self.bow_port_rad, self.bow_stbd_rad,
                         self.prop_rpm)
        # fast path (built ~100 times a second by the sim loop): plain floats whose sum is
        # finite are all finite; anything else gets the per-field check that names the field
        if (type(a) is float and type(b) is float and type(c) is float and type(d) is float
                and type(e) is float and math.isfinite(a + b + c + d + e)):
            return
        finite("rudder_rad", self.rudder_rad)
        finite("stern_rad", self.stern_rad)
        finite("bow_port_rad", self.bow_port_rad)
        finite("bow_stbd_rad", self.bow_stbd_rad)
        finite("prop_rpm", self.prop_rpm)

    def as_tuple(self) -> tuple[float, float, float, float, float]:
        """The five values in model input order ``(δr, δs, δbp, δbs, n_rpm)``."""
        return (self.rudder_rad, self.stern_rad, self.bow_port_rad, self.bow_stbd_rad,
                self.prop_rpm)

    @classmethod
    def from_sequence(cls, values: tuple[float, ...] | list[float]) -> ActuatorCommand:
        """Build from five values in model input order ``(δr, δs, δbp, δbs, n_rpm)``."""
        if len(values) != 5:
            raise ConfigError(f"actuator vector has {len(values)} values: expected 5 "
                              "(rudder, stern, bow port, bow starboard, prop rpm)")
        return cls(float(values[0]), float(values[1]), float(values[2]), float(values[3]),
                   float(values[4]))


@dataclass(frozen=True, slots=True)
class ActuatorConfig:
    """Saturation, lag and rate-limit parameters of the five actuator channels.

    Parameters
    ----------
    deflection_limit_rad
        Symmetric limit of every control surface, rad, in (0, π/2]. Default 20°.
    prop_limit_rpm
        Symmetric propeller shaft-speed limit, rpm, > 0. Default 1500.
    surface_time_constant_s
        First-order lag of the rudder and planes, s, >= 0 (0 = no lag). Default 0.1.
    prop_time_constant_s
        First-order lag of the propeller, s, >= 0. Default 0.1.
    surface_rate_limit_rad_s
        Slew-rate limit of the rudder and planes, rad/s, > 0, or None for no limit.
        Default 10 °/s (module docstring).
    prop_rate_limit_rpm_s
        Slew-rate limit of the propeller, rpm/s, > 0, or None (default) for no limit.
    """

    deflection_limit_rad: float = DEFAULT_DEFLECTION_LIMIT_RAD
    prop_limit_rpm: float = DEFAULT_PROP_LIMIT_RPM
    surface_time_constant_s: float = DEFAULT_TIME_CONSTANT_S
    prop_time_constant_s: float = DEFAULT_TIME_CONSTANT_S
    surface_rate_limit_rad_s: float | None = DEFAULT_SURFACE_RATE_LIMIT_RAD_S
    prop_rate_limit_rpm_s: float | None = None

    def __post_init__(self) -> None:
        finite("deflection_limit_rad", self.deflection_limit_rad, "rad")
        if not 0.0 < self.deflection_limit_rad <= math.pi / 2:
            raise ConfigError(
                f"deflection_limit_rad={self.deflection_limit_rad!r} is out of range: "
                f"must be in (0, {math.pi / 2:.4f}] rad (0..90°)"
            )
        positive("prop_limit_rpm", self.prop_limit_rpm, "rpm")
        for name in ("surface_time_constant_s", "prop_time_constant_s"):
            value = getattr(self, name)
            nonnegative(name, value, "s")  # 0 = no lag
        for name in ("surface_rate_limit_rad_s", "prop_rate_limit_rpm_s"):
            value = getattr(self, name)
            if value is None:
                continue
            positive(name, value)  # or None for no rate limit

    @classmethod
    def ideal(
        cls,
        *,
        deflection_limit_rad: float = DEFAULT_DEFLECTION_LIMIT_RAD,
        prop_limit_rpm: float = DEFAULT_PROP_LIMIT_RPM,
    ) -> ActuatorConfig:
        """Saturation only: no lag and no rate limit (e.g. the pure IPDT plant)."""
        return cls(
            deflection_limit_rad=deflection_limit_rad,
            prop_limit_rpm=prop_limit_rpm,
            surface_time_constant_s=0.0,
            prop_time_constant_s=0.0,
            surface_rate_limit_rad_s=None,
            prop_rate_limit_rpm_s=None,
        )


def _lag_rate_step(x: float, c: float, time_constant_s: float, rate: float | None,
                   dt_s: float) -> tuple[float, float]:
    """Exact solution over ``dt_s`` of dx/dt = clip((c - x)/T, -R, R) for constant c.

    Returns ``(x(dt_s), mean of x over the step)``; the mean is the exact time average of
    the path (the input a zero-order-hold integrator should see over the step).
    """
    e = c - x
    if e == 0.0 or dt_s == 0.0:
        return (c, c) if e == 0.0 else (x, x)
    tau = time_constant_s
    if rate is None:
        if tau == 0.0:
            return c, c
        decay = math.exp(-dt_s / tau)
        return c - e * decay, c - e * tau * (1.0 - decay) / dt_s
    a = abs(e)
    s = 1.0 if e > 0.0 else -1.0
    if tau == 0.0:
        t_hit = a / rate
        if t_hit >= dt_s:
            return x + s * rate * dt_s, x + 0.5 * s * rate * dt_s
        area = x * t_hit + 0.5 * s * rate * t_hit * t_hit + c * (dt_s - t_hit)
        return c, area / dt_s
    band = rate * tau  # below this error the lag is slower than the limit
    if a > band:
        t_ramp = (a - band) / rate
        if t_ramp >= dt_s:
            return x + s * rate * dt_s, x + 0.5 * s * rate * dt_s
        rest = dt_s - t_ramp
        decay = math.exp(-rest / tau)
        area = (x * t_ramp + 0.5 * s * rate * t_ramp * t_ramp
                + c * rest - s * band * tau * (1.0 - decay))
        return c - s * band * decay, area / dt_s
    decay = math.exp(-dt_s / tau)
    return c - e * decay, c - e * tau * (1.0 - decay) / dt_s


class Actuators:
    """State of the five actuators; :meth:`step` moves them toward a command.

    Parameters
    ----------
    config
        Limits, lags and rate limits.
    initial
        Initial actual positions (saturated to the limits); default all zero.
    """

    __slots__ = ("_channels", "_config", "_pos")

    def __init__(self, config: ActuatorConfig | None = None, *,
                 initial: ActuatorCommand | None = None) -> None:
        self._config = config if config is not None else ActuatorConfig()
        cfg = self._config
        lim = cfg.deflection_limit_rad
        # (limit, time constant, rate limit) per channel, in model input order
        self._channels: tuple[tuple[float, float, float | None], ...] = (
            (lim, cfg.surface_time_constant_s, cfg.surface_rate_limit_rad_s),
            (lim, cfg.surface_time_constant_s, cfg.surface_rate_limit_rad_s),
            (lim, cfg.surface_time_constant_s, cfg.surface_rate_limit_rad_s),
            (lim, cfg.surface_time_constant_s, cfg.surface_rate_limit_rad_s),
            (cfg.prop_limit_rpm, cfg.prop_time_constant_s, cfg.prop_rate_limit_rpm_s),
        )
        self._pos: list[float] = [0.0] * 5
        self.reset(initial if initial is not None else ActuatorCommand())

    @property
    def config(self) -> ActuatorConfig:
        """The configuration this model was built with."""
        return self._config

    @property
    def positions(self) -> tuple[float, float, float, float, float]:
        """Actual positions ``(δr, δs, δbp, δbs [rad], n [rpm])``, model input order."""
        p = self._pos
        return (p[0], p[1], p[2], p[3], p[4])

    def position_command(self) -> ActuatorCommand:
        """Actual positions as an :class:`ActuatorCommand` (a value object, not a command)."""
        return ActuatorCommand(*self._pos)

    def saturate(self, command: ActuatorCommand) -> tuple[float, float, float, float, float]:
        """The command clipped to the limits, model input order."""
        lim = self._config.deflection_limit_rad
        plim = self._config.prop_limit_rpm
        nlim, nplim = -lim, -plim
        a, b, c = command.rudder_rad, command.stern_rad, command.bow_port_rad
        d, e = command.bow_stbd_rad, command.prop_rpm
        # min(max(v, -lim), lim) written out (the values are finite: ActuatorCommand)
        return (nlim if a < nlim else (lim if a > lim else a),
                nlim if b < nlim else (lim if b > lim else b),
                nlim if c < nlim else (lim if c > lim else c),
                nlim if d < nlim else (lim if d > lim else d),
                nplim if e < nplim else (plim if e > plim else e))

    def reset(self, positions: ActuatorCommand) -> None:
        """Set the actual positions directly (saturated), e.g. to a trim."""
        self._pos = list(self.saturate(positions))

    def step(self, command: ActuatorCommand, dt_s: float) -> tuple[float, float, float, float,
                                                                    float]:
        """Advance every channel by ``dt_s`` toward ``command`` (held constant).

        Parameters
        ----------
        command
            Commanded positions; saturated first.
        dt_s
            Step, s, finite and >= 0. The lag and rate limit are solved exactly over it.

        Returns
        -------
        tuple of 5 float
            The new actual positions ``(δr, δs, δbp, δbs [rad], n [rpm])``.
        """
        self.advance(command, dt_s)
        return self.positions

    def advance(self, command: ActuatorCommand, dt_s: float) -> list[float]:
        """Like :meth:`step`, but return each channel's *mean* position over the step.

        The mean is the exact time average of the actuator path over ``dt_s``: the input a
        zero-order-hold integrator of the vehicle should hold over that step (it makes the
        area under the actuator signal, hence e.g. the IPDT plant's depth change, exact).
        The new end positions are in :attr:`positions`.
        """
        if not (math.isfinite(dt_s) and dt_s >= 0.0):
            raise ConfigError(f"dt_s={dt_s!r} is invalid: must be finite and >= 0 s")
        return self.advance_to(self.saturate(command), dt_s)

    def advance_to(self, target: tuple[float, float, float, float, float],
                   dt_s: float) -> list[float]:
        """:meth:`advance` toward an already saturated target (:meth:`saturate`), without
        re-validating ``dt_s`` (finite, >= 0): the hot path of :class:`sim.core.SimCore`."""
        pos = self._pos
        means = list(target)  # a channel at its target stays there: its mean is the target
        channels = self._channels
        for i in range(5):
            xi = pos[i]
            if xi != target[i]:
                _, tau, rate = channels[i]
                pos[i], means[i] = _lag_rate_step(xi, target[i], tau, rate, dt_s)
        return means
