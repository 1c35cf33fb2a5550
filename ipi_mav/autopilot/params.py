"""The autopilot's parameters: the table, the store, the file, as ArduPilot keeps them.

This module owns

* the parameter table (:data:`PARAM_SPECS`): name (<= 16 characters),
  MAV_PARAM_TYPE, default, valid range, unit and meaning. ArduSub's names are
  used where ArduSub has the parameter (``ARMING_CHECK``, ``FS_GCS_ENABLE``,
  ``FS_GCS_TIMEOUT``, ``FS_PILOT_INPUT``, ``FS_PILOT_TIMEOUT``,
  ``SYSID_MYGCS``, ``SURFACE_DEPTH``, ``PILOT_SPEED_UP``/``_DN``,
  ``GCS_PID_MASK``, ``CIRCLE_RADIUS``/``_RATE``, and, stored but not flown, the ones
  ground stations read:
  ``SYSID_THISMAV``, ``FRAME_CONFIG``, ``FS_LEAK_ENABLE``, ``FS_PRESS_ENABLE``/``_MAX``,
  ``FS_TEMP_ENABLE``/``_MAX``, ``FS_EKF_ACTION``/``_THRESH``, ``FS_TERRAIN_ENAB``,
  ``FS_CRASH_CHECK``; ArduSub/Parameters.cpp); the controller tuning (``IPI_*``) and the failsafe
  settings ArduSub lacks (``FS_DEPTH_*``, ``FS_SIM_*``, sensor plausibility)
  are this project's own;
* :class:`ParamStore`: values, stable indices, range checks, atomic
  persistence to a text file (MAVProxy ``.parm`` format, ``NAME VALUE``
  lines) and the PARAM_VALUE of a parameter (:meth:`ParamStore.param_value`):
  ``param_count`` = number of parameters, ``param_index`` its position in the
  table (stable for the life of the process), **C-cast encoding**
  (``MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST``, as ArduPilot: ``param_value``
  is the value converted to float, ``param_type`` the stored type, INT8/INT16/INT32
  or REAL32); :meth:`ParamStore.set` says why a value is refused and with which
  MAV_PARAM_ERROR. The protocol's answers (PARAM_REQUEST_READ, PARAM_SET,
  PARAM_ERROR) are :mod:`ipi_mav.gcs.param_protocol`'s.

REAL32 values are stored rounded to float32, so the echo is bit-identical to
what was stored and what a later read returns.
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from ipi_mav.autopilot.param_table import (
    NPSAUV_DEAD_TIME_S,
    NPSAUV_KP_M_S_PER_RAD,
    PARAM_NAME_MAX,
    PARAM_SPECS,
    ParamSpec,
    tuning_error,
)
from ipi_mav.errors import ConfigError
from ipi_mav.fileio import atomic_write_text

__all__ = [
    "NPSAUV_DEAD_TIME_S",
    "NPSAUV_KP_M_S_PER_RAD",
    "PARAM_NAME_MAX",
    "PARAM_SPECS",
    "ParamSetResult",
    "ParamSpec",
    "ParamStore",
    "load_param_file",
    "tuning_error",
]

_TUNING_NAMES = ("IPI_KP", "IPI_DEAD_T", "IPI_ZETA", "IPI_WN", "IPI_K")


@dataclass(frozen=True)
class ParamSetResult:
    """Outcome of :meth:`ParamStore.set`: accepted or not, the stored value, why, and the
    MAV_PARAM_ERROR of a refusal (0 when accepted)."""

    name: str
    accepted: bool
    value: float
    reason: str = ""
    error: int = mavlink2.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE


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
        Duplicate names, an unknown override name, an override out of range or
        giving a refused tuning, an unreadable/malformed file, or a file in a
        missing directory. A file *value* out of range or giving a refused tuning
        does not raise: it is refused (kept in :attr:`refused`, the caller warns).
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
        #: debounce (ipi_mav.gcs.persist): while set, a change marks ``dirty`` instead of
        #: writing the file (the holder saves later); ``saves`` counts the files written
        self.hold_saves, self.dirty, self.saves = False, False, 0
        #: Why entries of the parameter file were refused (the vehicle starts with the rest).
        self.refused: list[str] = []
        self._apply_overrides(overrides or {})
        if self._path is not None and self._path.exists():
            self._load_file(self._path)

    def _apply_overrides(self, overrides: Mapping[str, float]) -> None:
        """Store the overrides; each in range, and the ``IPI_*`` ones judged together (the k
        form sets ``IPI_WN = 0`` and ``IPI_K`` in one go, like a file may), else ConfigError."""
        tuning: dict[str, float] = {}
        for name, value in overrides.items():
            spec = self.spec(name)
            why = spec.check(float(value))
            if why:
                raise ConfigError(f"override: parameter {name}: {why}")
            if name.startswith("IPI_"):
                tuning[name] = spec.coerce(float(value))
            else:
                self._values[name] = spec.coerce(float(value))
        if tuning and self._checks_tuning():
            why = tuning_error({**self._values, **tuning})
            if why and not tuning_error(self._values):
                raise ConfigError(f"override: parameters {', '.join(sorted(tuning))}: {why}")
        self._values.update(tuning)

    def _load_file(self, path: Path) -> None:
        """Load a saved file: bad entries are refused (:attr:`refused`), the rest apply.

        The tuning entries (``IPI_*``) are applied together (a file may switch from the
        wn form to the k form in two lines); if together they give a tuning the rule of
        :func:`tuning_error` refuses, all of them are refused and the previous tuning kept.
        """
        tuning: dict[str, float] = {}
        for name, value in load_param_file(path).items():
            if name not in self._index:
                self.ignored.append(name)
                continue
            spec = self.spec(name)
            why = spec.check(value)
            if why:
                self.refused.append(f"{path.name}: {name} refused: {why}")
            elif name.startswith("IPI_"):
                tuning[name] = spec.coerce(value)
            else:
                self._values[name] = spec.coerce(value)
        if tuning:
            candidate = {**self._values, **tuning}
            why = tuning_error(candidate) if self._checks_tuning() else ""
            if why and not tuning_error(self._values):
                self.refused.append(f"{path.name}: {', '.join(sorted(tuning))} refused: {why}")
            else:
                self._values.update(tuning)

    def _checks_tuning(self) -> bool:
        return all(n in self._index for n in _TUNING_NAMES)

    def _tuning_refusal(self, name: str, new: float) -> str:
        """Why setting ``name`` to ``new`` gives a tuning the rule refuses ("" if it does not).

        Only a change that turns a valid tuning into an invalid one is refused, so a
        tuning that is invalid already (a custom table) can still be repaired step by step.
        """
        if not name.startswith("IPI_") or not self._checks_tuning():
            return ""
        why = tuning_error({**self._values, name: new})
        if why and not tuning_error(self._values):
            return why
        return ""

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
            return ParamSetResult(name, False, math.nan, f"unknown parameter {name!r}",
                                  mavlink2.MAV_PARAM_ERROR_DOES_NOT_EXIST)
        spec = self.spec(name)
        old = self._values[name]
        why = spec.check(value) or self._tuning_refusal(name, spec.coerce(value))
        if why:
            return ParamSetResult(name, False, old, f"{name} refused: {why}")
        new = spec.coerce(value)
        if new != old:
            self._values[name] = new
            if self.hold_saves:  # written later by the holder (debounced)
                self.dirty = True
                return ParamSetResult(name, True, new, error=0)
            try:
                self.save()
            except ConfigError as exc:  # not persisted: not accepted either
                self._values[name] = old
                return ParamSetResult(name, False, old, f"{name} not saved: {exc}",
                                      mavlink2.MAV_PARAM_ERROR_PERMISSION_DENIED)
        return ParamSetResult(name, True, new, error=0)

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
        self.dirty = False
        self.saves += 1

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
