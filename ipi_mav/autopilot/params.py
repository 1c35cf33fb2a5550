"""The autopilot's parameters and the MAVLink parameter protocol, as ArduPilot speaks it.

This module owns

* the parameter table (:data:`PARAM_SPECS`): name (<= 16 characters),
  MAV_PARAM_TYPE, default, valid range, unit and meaning. ArduSub's names are
  used where ArduSub has the parameter (``ARMING_CHECK``, ``FS_GCS_ENABLE``,
  ``FS_GCS_TIMEOUT``, ``FS_PILOT_INPUT``, ``FS_PILOT_TIMEOUT``,
  ``SYSID_MYGCS``, ``SURFACE_DEPTH``, ``PILOT_SPEED_UP``/``_DN``,
  ``GCS_PID_MASK``); the controller tuning (``IPI_*``) and the failsafe
  settings ArduSub lacks (``FS_DEPTH_*``, ``FS_SIM_*``, sensor plausibility)
  are this project's own;
* :class:`ParamStore`: values, stable indices, range checks, atomic
  persistence to a text file (MAVProxy ``.parm`` format, ``NAME VALUE``
  lines), and the sans-IO protocol handler :meth:`ParamStore.handle` for
  PARAM_REQUEST_LIST, PARAM_REQUEST_READ (by name and by index) and PARAM_SET.

Protocol semantics (MAVLink parameter microservice; ArduPilot's
``GCS_Param.cpp`` where the spec leaves room):

* every PARAM_VALUE carries ``param_count`` = number of parameters and the
  parameter's own ``param_index`` (its position in the table; stable for the
  life of the process);
* **C-cast encoding** (``MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST``, as
  ArduPilot): ``param_value`` is the value converted to float; ``param_type``
  is the stored type (INT8/INT16/INT32 or REAL32). In PARAM_SET the stored
  type wins and the sender's ``param_type`` is ignored (ArduPilot does the same;
  MAVProxy sends REAL32 for every set);
* PARAM_SET of a known parameter is **always answered with PARAM_VALUE**: the
  new value if accepted, the unchanged value if refused (out of range,
  non-finite, not an integer for an INT type), plus a STATUSTEXT saying why;
* an unknown name or index gets no PARAM_VALUE (there is no NACK in the
  protocol) but a STATUSTEXT naming it.

REAL32 values are stored rounded to float32, so the echo is bit-identical to
what was stored and what a later read returns.
"""

from __future__ import annotations

import math
import os
import struct
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from ipi_mav.autopilot.core import NPSAUV_DEAD_TIME_S, NPSAUV_KP_M_S_PER_RAD
from ipi_mav.errors import ConfigError
from ipi_mav.fileio import atomic_write_text

__all__ = [
    "PARAM_NAME_MAX",
    "PARAM_SPECS",
    "ParamReply",
    "ParamSetResult",
    "ParamSpec",
    "ParamStore",
    "load_param_file",
    "tuning_error",
]

#: Longest parameter name the protocol carries (``param_id`` is char[16]).
PARAM_NAME_MAX = 16

_INT_RANGES: dict[int, tuple[int, int]] = {
    mavlink2.MAV_PARAM_TYPE_UINT8: (0, 255),
    mavlink2.MAV_PARAM_TYPE_INT8: (-128, 127),
    mavlink2.MAV_PARAM_TYPE_UINT16: (0, 65535),
    mavlink2.MAV_PARAM_TYPE_INT16: (-32768, 32767),
    mavlink2.MAV_PARAM_TYPE_UINT32: (0, 4294967295),
    mavlink2.MAV_PARAM_TYPE_INT32: (-2147483648, 2147483647),
}
_REAL32 = mavlink2.MAV_PARAM_TYPE_REAL32
_INT8 = mavlink2.MAV_PARAM_TYPE_INT8
_INT16 = mavlink2.MAV_PARAM_TYPE_INT16
_INT32 = mavlink2.MAV_PARAM_TYPE_INT32

_SEV_WARNING = mavlink2.MAV_SEVERITY_WARNING


def _f32(value: float) -> float:
    """Round to the nearest float32 (what goes on the wire)."""
    return float(struct.unpack("<f", struct.pack("<f", value))[0])


@dataclass(frozen=True)
class ParamSpec:
    """One parameter: name, MAVLink type, default, inclusive range, unit, meaning.

    Raises
    ------
    ConfigError
        Name empty, longer than 16 characters or not upper-case ASCII
        ``[A-Z0-9_]``; unknown ``param_type``; range empty or non-finite;
        default outside the range; integer type with non-integral bounds.
    """

    name: str
    param_type: int
    default: float
    minimum: float
    maximum: float
    unit: str = ""
    description: str = ""

    def __post_init__(self) -> None:
        if not (0 < len(self.name) <= PARAM_NAME_MAX) or not all(
            c.isascii() and (c.isupper() or c.isdigit() or c == "_") for c in self.name
        ):
            raise ConfigError(
                f"parameter name {self.name!r} is invalid: must be 1..{PARAM_NAME_MAX} "
                "characters of A-Z, 0-9 and _"
            )
        if self.param_type != _REAL32 and self.param_type not in _INT_RANGES:
            raise ConfigError(
                f"{self.name}: param_type={self.param_type!r} is invalid: use a MAV_PARAM_TYPE "
                "integer type (1..6) or REAL32 (9)"
            )
        if not (math.isfinite(self.minimum) and math.isfinite(self.maximum)
                and self.minimum <= self.maximum):
            raise ConfigError(
                f"{self.name}: range [{self.minimum!r}, {self.maximum!r}] is invalid: "
                "need finite minimum <= maximum"
            )
        if self.is_integer:
            lo, hi = _INT_RANGES[self.param_type]
            if not (float(self.minimum).is_integer() and float(self.maximum).is_integer()
                    and lo <= self.minimum and self.maximum <= hi):
                raise ConfigError(
                    f"{self.name}: integer range [{self.minimum}, {self.maximum}] must be "
                    f"whole numbers within the type's [{lo}, {hi}]"
                )
        if self.check(self.default):
            raise ConfigError(f"{self.name}: default {self.default!r} invalid: "
                              f"{self.check(self.default)}")

    @property
    def is_integer(self) -> bool:
        """True for the MAV_PARAM_TYPE integer types."""
        return self.param_type in _INT_RANGES

    def coerce(self, value: float) -> float:
        """The value as stored: rounded to an integer or to float32 (no range check)."""
        if self.is_integer:
            return float(round(value))
        return _f32(value)

    def check(self, value: float) -> str:
        """Empty string if ``value`` may be stored, else a short reason."""
        if not math.isfinite(value):
            return f"{value!r} is not finite"
        if self.is_integer and abs(value - round(value)) > 1e-6 * max(1.0, abs(value)):
            return f"{value!r} is not an integer"
        stored = self.coerce(value)
        # Compare in float32 so a range bound sent as float32 is never refused.
        if stored < _f32(self.minimum) or stored > _f32(self.maximum):
            unit = f" {self.unit}" if self.unit else ""
            return f"{value:g} out of range [{self.minimum:g}, {self.maximum:g}]{unit}"
        return ""


def _p(name: str, ptype: int, default: float, lo: float, hi: float, unit: str,
       text: str) -> ParamSpec:
    return ParamSpec(name, ptype, default, lo, hi, unit, text)


#: The parameter table, in index order (indices are positions in this tuple).
PARAM_SPECS: tuple[ParamSpec, ...] = (
    # --- ArduSub names -------------------------------------------------------------------
    _p("ARMING_CHECK", _INT32, 1, 0, 127, "",
       "pre-arm checks bitmask: 0 none, 1 all, 2 depth sensor and depth limit, "
       "16 simulator link (IMU), 32 parameters, 64 pilot input neutral"),
    _p("SYSID_MYGCS", _INT16, 255, 1, 255, "",
       "system id of the ground station whose heartbeat the GCS failsafe watches"),
    _p("FS_GCS_ENABLE", _INT8, 2, 0, 4, "",
       "GCS heartbeat-loss failsafe: 0 off, 1 warn, 2 disarm, 3 depth hold, 4 surface "
       "(ArduSub; only after a heartbeat from SYSID_MYGCS was seen)"),
    _p("FS_GCS_TIMEOUT", _REAL32, 5.0, 0.5, 120.0, "s",
       "GCS heartbeat timeout, in wall time (heartbeats come at 1 Hz of wall time)"),
    _p("FS_PILOT_INPUT", _INT8, 1, 0, 2, "",
       "pilot-input failsafe: 0 off, 1 warn and neutral inputs, 2 disarm (ArduSub default 2; "
       "1 here so scripts that send MANUAL_CONTROL once are not disarmed)"),
    _p("FS_PILOT_TIMEOUT", _REAL32, 3.0, 0.1, 3.0, "s",
       "pilot input older than this counts as neutral / lost"),
    _p("SURFACE_DEPTH", _REAL32, -10.0, -100.0, 0.0, "cm",
       "depth (as an altitude, negative) below which the vehicle counts as submerged; "
       "SURFACE mode holds this depth"),
    _p("PILOT_SPEED_UP", _INT16, 50, 20, 500, "cm/s",
       "ALT_HOLD: depth-target rate for full up pilot heave input"),
    _p("PILOT_SPEED_DN", _INT16, 0, 0, 500, "cm/s",
       "ALT_HOLD: depth-target rate for full down pilot heave input (0 = PILOT_SPEED_UP)"),
    _p("GCS_PID_MASK", _INT16, 0, 0, 15, "",
       "PID_TUNING stream bitmask (ArduSub): 8 = the depth loop (axis ACCZ)"),
    # --- I + PI depth controller (Kadam; ipi_mav.control.tuning eqs. (10)-(12)) -----------------
    _p("IPI_ZETA", _REAL32, 0.7, 0.05, 5.0, "",
       "damping factor zeta of the design 2nd-order loop (eq. (8))"),
    _p("IPI_WN", _REAL32, 0.03, 0.0, 5.0, "rad/s",
       "natural frequency wn (eq. (8)); 0 = derive wn from IPI_K"),
    _p("IPI_K", _REAL32, 0.0, 0.0, 100.0, "",
       "aggressiveness k of eq. (11), wn = 4k/(zeta(Ts+d)); used when IPI_WN is 0"),
    _p("IPI_KP", _REAL32, NPSAUV_KP_M_S_PER_RAD, -100.0, 100.0, "m/s/rad",
       "IPDT model gain Kp: depth rate per stern-plane angle (eq. (1)); non-zero; "
       "default the identified NPS AUV II value"),
    _p("IPI_DEAD_T", _REAL32, NPSAUV_DEAD_TIME_S, 0.0, 120.0, "s",
       "IPDT model dead time d (eq. (1)); enters the k form of the tuning; default the "
       "identified NPS AUV II value"),
    _p("IPI_RATE_HZ", _REAL32, 10.0, 1.0, 100.0, "Hz",
       "depth-loop rate in sim time"),
    _p("IPI_LIM_DEG", _REAL32, 20.0, 1.0, 45.0, "deg",
       "stern-plane command limit (saturation) of the depth loop"),
    _p("WP_DEPTH_TOL", _REAL32, 0.5, 0.05, 20.0, "m",
       "AUTO: a waypoint counts as reached within this depth error"),
    # --- failsafes this project adds (issue 7) ------------------------------------------
    _p("FS_DEPTH_MAX", _REAL32, 100.0, 1.0, 1000.0, "m",
       "depth limit: deeper targets are refused; exceeding it triggers FS_DEPTH_ENABLE"),
    _p("FS_DEPTH_ENABLE", _INT8, 2, 0, 2, "",
       "depth-limit failsafe: 0 off, 1 warn, 2 surface"),
    _p("FS_SIM_ENABLE", _INT8, 1, 0, 1, "",
       "simulator-link-loss failsafe: 0 off, 1 planes neutral, integrators frozen"),
    _p("FS_SIM_TIMEOUT", _REAL32, 1.0, 0.05, 60.0, "s",
       "no sensor message for this long = simulator link lost"),
    _p("FS_DRATE_MAX", _REAL32, 5.0, 0.1, 100.0, "m/s",
       "pressure samples implying a faster depth change are rejected as implausible"),
    _p("FS_BAD_SAMPLES", _INT16, 10, 1, 1000, "",
       "consecutive rejected samples that trip the depth-sensor failsafe (FS_PRESS_ACTION)"),
    _p("FS_PRESS_XTOL", _REAL32, 1.0, 0.0, 50.0, "m",
       "pressure depth vs the INS vertical velocity integrated (high-passed over 20 s): a "
       "larger disagreement is implausible (catches a stuck sensor while moving); 0 = off"),
    _p("FS_PRESS_ACTION", _INT8, 2, 0, 2, "",
       "depth-sensor failsafe: 0 warn only, 1 MANUAL with planes neutral and propeller off "
       "(ArduSub), 2 surface open loop (pitch FS_SURF_PITCH, cruise speed, time budget)"),
    _p("FS_SURF_PITCH", _REAL32, 15.0, 5.0, 30.0, "deg",
       "open-loop surfacing: nose-up pitch held by the stern plane from the attitude"),
    _p("FS_SURF_MARGIN", _REAL32, 1.5, 1.0, 3.0, "",
       "open-loop surfacing: climb until the estimated climb (integral of u sin(pitch)) is "
       "this times the last good depth"),
    _p("FS_SURF_TMAX", _REAL32, 1200.0, 10.0, 3600.0, "s",
       "open-loop surfacing: longest climb (sim time; 100 m at 15 deg and 0.8 m/s take "
       "about 730 s of budget); then planes neutral, propeller off"),
)


def tuning_error(values: Mapping[str, float]) -> str:
    """Empty string if the ``IPI_*`` values give a valid I + PI tuning, else why not.

    The rule (:func:`ipi_mav.control.tuning.tune_ipi`, and what
    :class:`ipi_mav.autopilot.core.AutopilotCore` applies): ``IPI_WN > 0`` gives
    ``wn`` directly; ``IPI_WN = 0`` selects the k form (eqs. (11), (12)) with
    ``IPI_K > 0``; ``IPI_KP`` must be non-zero. Used as the "parameters"
    pre-arm check.
    """
    from ipi_mav.control.ipdt import IpdtModel
    from ipi_mav.control.tuning import tune_ipi

    try:
        model = IpdtModel(kp=values["IPI_KP"], dead_time_s=values["IPI_DEAD_T"])
        wn = values["IPI_WN"]
        k = values["IPI_K"]
        if wn > 0.0:
            tune_ipi(model, zeta=values["IPI_ZETA"], wn_rad_s=wn)
        elif k > 0.0:
            tune_ipi(model, zeta=values["IPI_ZETA"], k=k)
        else:
            return "IPI_WN and IPI_K are both 0: set one of them"
    except ConfigError as exc:
        return str(exc)
    except KeyError as exc:
        return f"missing tuning parameter {exc}"
    return ""


@dataclass(frozen=True)
class ParamSetResult:
    """Outcome of :meth:`ParamStore.set`: accepted or not, the stored value, why."""

    name: str
    accepted: bool
    value: float
    reason: str = ""


@dataclass
class ParamReply:
    """What :meth:`ParamStore.handle` produced.

    ``messages``: PARAM_VALUE messages to send; ``statustexts``: (MAV_SEVERITY,
    text) pairs for STATUSTEXT; ``changed``: names whose value changed.
    """

    messages: list[mavlink2.MAVLink_message] = field(default_factory=list)
    statustexts: list[tuple[int, str]] = field(default_factory=list)
    changed: list[str] = field(default_factory=list)


def load_param_file(path: str | os.PathLike[str]) -> dict[str, float]:
    """Read a ``NAME VALUE`` parameter file (MAVProxy ``.parm``; ``#`` comments, ``,`` ok).

    Raises
    ------
    ConfigError
        The file cannot be read, or a line is not ``NAME VALUE`` with a number.
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"cannot read parameter file {p}: {exc.strerror}") from exc
    out: dict[str, float] = {}
    for lineno, raw in enumerate(text.splitlines(), start=1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        parts = line.replace(",", " ").split()
        if len(parts) != 2:
            raise ConfigError(f"{p}:{lineno}: expected 'NAME VALUE', got {raw.strip()!r}")
        try:
            out[parts[0]] = float(parts[1])
        except ValueError:
            raise ConfigError(f"{p}:{lineno}: value {parts[1]!r} of {parts[0]} "
                              "is not a number") from None
    return out


class ParamStore:
    """Parameter values with stable indices, range checks and optional persistence.

    Parameters
    ----------
    specs : iterable of ParamSpec
        The table; order gives the indices. Default :data:`PARAM_SPECS`.
    overrides : mapping, optional
        Initial values replacing defaults (e.g. from the autopilot's command
        line); each is range-checked.
    path : path, optional
        Parameter file. If it exists, its values are loaded (after
        ``overrides``, so a user's saved tuning wins); every accepted change
        rewrites it atomically (temporary file + ``os.replace``). Unknown names
        in the file are kept in :attr:`ignored` and otherwise ignored.

    Raises
    ------
    ConfigError
        Duplicate names, an unknown override name, an out-of-range override or
        file value, an unreadable/malformed file, or a file in a missing directory.
    """

    def __init__(self, specs: Iterable[ParamSpec] = PARAM_SPECS, *,
                 overrides: Mapping[str, float] | None = None,
                 path: str | os.PathLike[str] | None = None) -> None:
        self._specs: tuple[ParamSpec, ...] = tuple(specs)
        self._index: dict[str, int] = {}
        for i, spec in enumerate(self._specs):
            if spec.name in self._index:
                raise ConfigError(f"duplicate parameter name {spec.name!r}")
            self._index[spec.name] = i
        if len(self._specs) > 65535:
            raise ConfigError("more than 65535 parameters cannot be indexed by MAVLink")
        self._values: dict[str, float] = {s.name: s.coerce(s.default) for s in self._specs}
        self._view: Mapping[str, float] = MappingProxyType(self._values)
        self._path: Path | None = Path(path) if path is not None else None
        if self._path is not None and not self._path.parent.is_dir():
            raise ConfigError(f"parameter file {self._path}: directory {self._path.parent} "
                              "does not exist; create it first")
        self.ignored: list[str] = []
        for name, value in (overrides or {}).items():
            self._initial(name, float(value), origin="override")
        if self._path is not None and self._path.exists():
            for name, value in load_param_file(self._path).items():
                if name not in self._index:
                    self.ignored.append(name)
                    continue
                self._initial(name, value, origin=str(self._path))

    def _initial(self, name: str, value: float, *, origin: str) -> None:
        spec = self.spec(name)
        why = spec.check(value)
        if why:
            raise ConfigError(f"{origin}: parameter {name}: {why}")
        self._values[name] = spec.coerce(value)

    # --- lookup ---------------------------------------------------------------------------
    @property
    def count(self) -> int:
        """Number of parameters (PARAM_VALUE.param_count)."""
        return len(self._specs)

    @property
    def names(self) -> tuple[str, ...]:
        """Names in index order."""
        return tuple(s.name for s in self._specs)

    @property
    def values(self) -> Mapping[str, float]:
        """A live read-only view of the current values (name -> float)."""
        return self._view

    @property
    def path(self) -> Path | None:
        """The persistence file, if any."""
        return self._path

    def spec(self, name: str) -> ParamSpec:
        """The spec of ``name``; ConfigError if unknown."""
        try:
            return self._specs[self._index[name]]
        except KeyError:
            raise ConfigError(f"unknown parameter {name!r}") from None

    def index(self, name: str) -> int:
        """Index of ``name``; ConfigError if unknown."""
        self.spec(name)
        return self._index[name]

    def __contains__(self, name: object) -> bool:
        return name in self._index

    def get(self, name: str) -> float:
        """Current value of ``name``; ConfigError if unknown."""
        self.spec(name)
        return self._values[name]

    # --- change ---------------------------------------------------------------------------
    def set(self, name: str, value: float) -> ParamSetResult:
        """Set ``name`` to ``value`` if valid; persist on change. Never raises.

        Returns a :class:`ParamSetResult` whose ``value`` is the value now
        stored (the old one when refused). An unknown name is a refusal too, and
        so is a change that cannot be written to the parameter file (the value
        then stays as it was, so memory and file never disagree).
        """
        if name not in self._index:
            return ParamSetResult(name, False, math.nan, f"unknown parameter {name!r}")
        spec = self.spec(name)
        old = self._values[name]
        why = spec.check(value)
        if why:
            return ParamSetResult(name, False, old, f"{name} refused: {why}")
        new = spec.coerce(value)
        if new != old:
            self._values[name] = new
            try:
                self.save()
            except ConfigError as exc:  # not persisted: not accepted either
                self._values[name] = old
                return ParamSetResult(name, False, old, f"{name} not saved: {exc}")
        return ParamSetResult(name, True, new)

    def save(self) -> None:
        """Write every value to :attr:`path` atomically (no-op without a path).

        Raises
        ------
        ConfigError
            The directory is not writable.
        """
        if self._path is None:
            return
        lines = ["# ipi-mav parameters (NAME VALUE); written atomically on every change"]
        for spec in self._specs:
            v = self._values[spec.name]
            text = str(int(v)) if spec.is_integer else repr(v)
            lines.append(f"{spec.name:<16} {text}")
        try:
            atomic_write_text(self._path, "\n".join(lines) + "\n")
        except OSError as exc:
            raise ConfigError(f"cannot write parameter file {self._path}: {exc.strerror}; "
                              "choose a writable --params path") from exc

    # --- protocol -------------------------------------------------------------------------
    def param_value(self, name: str) -> mavlink2.MAVLink_param_value_message:
        """The PARAM_VALUE message for ``name`` (C-cast encoding)."""
        spec = self.spec(name)
        return mavlink2.MAVLink_param_value_message(
            param_id=name.encode("ascii"),
            param_value=self._values[name],
            param_type=spec.param_type,
            param_count=self.count,
            param_index=self._index[name],
        )

    def handle(self, msg: mavlink2.MAVLink_message) -> ParamReply:
        """Answer one PARAM_REQUEST_LIST / PARAM_REQUEST_READ / PARAM_SET message.

        Targeting (system/component) is the caller's job. Other messages give
        an empty reply.
        """
        reply = ParamReply()
        kind = msg.get_type()
        if kind == "PARAM_REQUEST_LIST":
            reply.messages.extend(self.param_value(n) for n in self.names)
        elif kind == "PARAM_REQUEST_READ":
            index = int(msg.param_index)
            name = _clean_id(msg.param_id)
            if index >= 0:
                if index < self.count:
                    reply.messages.append(self.param_value(self._specs[index].name))
                else:
                    reply.statustexts.append(
                        (_SEV_WARNING, f"Param index {index} out of range 0..{self.count - 1}"))
            elif name in self._index:
                reply.messages.append(self.param_value(name))
            else:
                reply.statustexts.append((_SEV_WARNING, f"Unknown parameter {name}"))
        elif kind == "PARAM_SET":
            name = _clean_id(msg.param_id)
            if name not in self._index:
                reply.statustexts.append((_SEV_WARNING, f"Unknown parameter {name}"))
                return reply
            old = self._values[name]
            result = self.set(name, float(msg.param_value))
            if not result.accepted:
                reply.statustexts.append((_SEV_WARNING, result.reason))
            elif result.value != old:
                reply.changed.append(name)
            reply.messages.append(self.param_value(name))
        return reply


def _clean_id(param_id: object) -> str:
    """A PARAM_* ``param_id`` as a plain str (pymavlink gives str, NUL-stripped)."""
    if isinstance(param_id, bytes):
        param_id = param_id.decode("ascii", errors="replace")
    return str(param_id).split("\x00", 1)[0].strip()
