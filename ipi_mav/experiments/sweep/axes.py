"""The sweepable axes: name, type, unit and valid range of every sweep parameter."""

from __future__ import annotations

import math
from dataclasses import dataclass

from ipi_mav.errors import ConfigError
from ipi_mav.vehicles import vehicle_names

__all__ = ["AXES", "Axis", "axis_named"]

@dataclass(frozen=True)
class Axis:
    """One sweepable parameter.

    Parameters
    ----------
    name : str
        Axis name (``--set NAME=...``, TOML key, CSV column).
    kind : {"float", "int", "str"}
        Value type.
    help : str
        One line, with the unit.
    choices : tuple of str
        Allowed values of a ``str`` axis.
    lo, hi : float
        Allowed range of a numeric axis (``lo_open``/``hi_open``: exclusive ends).
    """

    name: str
    kind: str
    help: str
    choices: tuple[str, ...] = ()
    lo: float = -math.inf
    hi: float = math.inf
    lo_open: bool = False
    hi_open: bool = False

    def valid(self) -> str:
        """The valid values, for error messages."""
        if self.kind == "str":
            return "one of " + ", ".join(self.choices)
        lo = "(" if self.lo_open else "["
        hi = ")" if self.hi_open else "]"
        what = "an integer" if self.kind == "int" else "a number"
        return f"{what} in {lo}{self.lo:.10g}, {self.hi:.10g}{hi}"

    def check(self, value: object) -> str | float | int:
        """Validate a value (a parsed string or a TOML value) and return it typed.

        Raises
        ------
        ConfigError
            Naming the axis, the bad value and the valid values.
        """
        bad = ConfigError(f"axis {self.name}: bad value {value!r}; valid: {self.valid()}")
        if self.kind == "str":
            if not isinstance(value, str) or value not in self.choices:
                raise bad
            return value
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise bad
        if self.kind == "int":
            if isinstance(value, float) and not value.is_integer():
                raise bad
            out: float | int = int(value)
        else:
            out = float(value)
        if not math.isfinite(out):
            raise bad
        if (out < self.lo or (self.lo_open and out == self.lo)
                or out > self.hi or (self.hi_open and out == self.hi)):
            raise bad
        return out

    def parse(self, text: str) -> str | float | int:
        """Parse one command-line value (``--set NAME=v1,v2``) and validate it."""
        t = text.strip()
        if self.kind == "str":
            return self.check(t)
        try:
            value: float | int = int(t) if self.kind == "int" else float(t)
        except ValueError:
            raise ConfigError(
                f"axis {self.name}: bad value {t!r}; valid: {self.valid()}") from None
        return self.check(value)


_AXIS_LIST: tuple[Axis, ...] = (
    Axis("vehicle", "str", "simulated vehicle: npsauv (NPS AUV II) or ipdt (Kp e^-ds/s)",
         choices=vehicle_names()),
    Axis("mode", "str", "timing: lockstep (deterministic) or realtime (wall clock x speedup)",
         choices=("lockstep", "realtime")),
    Axis("speedup", "float", "real-time speed-up factor (realtime only)", lo=0.0, hi=200.0,
         lo_open=True),
    Axis("link_delay_s", "float",
         "dead time the link adds to the loop, both directions together [s of sim time]",
         lo=0.0, hi=600.0),
    Axis("link_jitter_s", "float", "standard deviation of the link delay [s of sim time]",
         lo=0.0, hi=60.0),
    Axis("link_loss", "float", "per-datagram loss probability, each direction", lo=0.0,
         hi=1.0, hi_open=True),
    Axis("zeta", "float", "damping factor of Kadam's tuning (eq. (8))", lo=0.0, hi=10.0,
         lo_open=True),
    Axis("k", "float", "aggressiveness factor of eq. (11) (exclusive with wn_rad_s)", lo=0.0,
         hi=100.0, lo_open=True),
    Axis("wn_rad_s", "float", "natural frequency of the tuning [rad/s] (exclusive with k)",
         lo=0.0, hi=10.0, lo_open=True),
    Axis("speed_m_s", "float", "surge speed held (npsauv) [m/s]", lo=0.0, hi=3.0,
         lo_open=True),
    Axis("gain_schedule", "str",
         "depth gains scheduled on speed (npsauv; docs/gain-scheduling.md): on (measured "
         "speed, the default), commanded, off (the fixed tuning)",
         choices=("on", "off", "commanded")),
    Axis("step_m", "float", "depth setpoint step [m] (positive: dive)", lo=-100.0, hi=100.0),
    Axis("step_time_s", "float", "sim time of the depth step [s]", lo=0.0, hi=1e4),
    Axis("initial_depth_m", "float", "depth the run starts (and holds before the step) [m]",
         lo=0.0, hi=900.0),
    Axis("duration_s", "float", "sim time flown [s]", lo=0.0, hi=1e5, lo_open=True),
    Axis("rate_hz", "float", "controller rate [Hz] (sim_rate_hz / rate_hz a whole number)",
         lo=0.0, hi=100.0, lo_open=True),
    Axis("sim_rate_hz", "float",
         "sim exchange rate [Hz] (HIL_SENSOR rate; lockstep delay resolution 1/sim_rate_hz; "
         "a divisor of the 100 Hz physics)", lo=1.0, hi=100.0),
    Axis("model_kp", "float",
         "Kp of the IPDT model the controller is tuned on [m/s per rad] (ipdt: also the plant)",
         lo=-100.0, hi=100.0),
    Axis("model_dead_time_s", "float",
         "d of the IPDT model the controller is tuned on [s] (ipdt: also the plant's)",
         lo=0.0, hi=600.0),
    Axis("heading_loop", "str",
         "the autopilot's PD heading hold on the rudder: on (default) or off (rudder at zero: "
         "the link delays the depth loop only)", choices=("on", "off")),
    Axis("model", "str",
         "the depth model the predicted columns come from (the controller stays tuned on "
         "model_kp): tangent, ipdt-lsq, ipdt-lag or linear (default)",
         choices=("tangent", "ipdt-lsq", "ipdt-lag", "linear")),
    Axis("seed", "int", "seed of the sensor noise and the link's random draws", lo=0,
         hi=2**31 - 1),
    Axis("autotune", "str",
         "on: the vehicle auto-tunes (issue 18) through its link at 30 s, then flies the step "
         "(step_time_s >= 400 s); off: the fixed tuning", choices=("off", "on")),
)

#: Every sweepable axis by name.
AXES: dict[str, Axis] = {a.name: a for a in _AXIS_LIST}



def axis_named(name: str) -> Axis:
    """The axis called ``name``.

    Raises
    ------
    ConfigError
        No such axis (the message lists the valid ones).
    """
    axis = AXES.get(name)
    if axis is None:
        raise ConfigError(f"unknown axis {name!r}; valid axes: {', '.join(AXES)}")
    return axis
