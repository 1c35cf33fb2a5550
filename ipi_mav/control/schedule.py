"""The IPDT depth model over speed: ``Kp(u)``, ``d(u)`` from identification at a set of speeds.

A :class:`IpdtSchedule` is the table ``ipi-mav identify --speeds ... --schedule-out FILE.json``
writes: the surge speeds ``u`` [m/s] (strictly increasing), the IPDT gain ``Kp(u)``
[m/s of depth rate per rad of stern plane] and dead time ``d(u)`` [s] of paper eq. (1)
identified at each (tangent method, :mod:`sim.identify`), the speed the vehicle's fixed
tuning was designed at (``design_speed_m_s``), the speed below which the stern plane
loses its authority (``reversal_speed_m_s``) and the command that made it (``source``).

:meth:`IpdtSchedule.model_at` interpolates linearly between the table's speeds and holds
the end values outside them (a vehicle faster or slower than the table is flown on the
nearest identified model; the low-speed guard, :mod:`ipi_mav.control.schedule_gains`,
keeps the depth loop off below the table anyway). At a table speed it returns that row
exactly (no arithmetic), so the design speed gives back the identified design model.

The NPS AUV II's table ships with the package (``ipi_mav/control/data/npsauv_ipdt_schedule.json``,
:func:`vehicle_schedule`); its source command is in the file and in
``docs/gain-scheduling.md``.
"""

from __future__ import annotations

import bisect
import itertools
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ipi_mav.control.ipdt import IpdtModel
from ipi_mav.errors import ConfigError
from ipi_mav.validate import finite, positive

__all__ = ["SCHEDULE_FILES", "IpdtSchedule", "vehicle_schedule"]

#: The schedule shipped for each vehicle (by profile name), in ``ipi_mav/control/data/``.
SCHEDULE_FILES: dict[str, str] = {"npsauv": "npsauv_ipdt_schedule.json"}


def _floats(name: str, values: object) -> tuple[float, ...]:
    if not isinstance(values, (list, tuple)):
        raise ConfigError(f"schedule {name} must be a list of numbers, got {values!r}")
    return tuple(positive(f"schedule {name}[{i}]", v) for i, v in enumerate(values))


@dataclass(frozen=True)
class IpdtSchedule:
    """``Kp(u)`` and ``d(u)`` of the IPDT depth model at a set of surge speeds.

    Parameters
    ----------
    speeds_m_s
        Surge speeds through the water [m/s], strictly increasing, finite, > 0; at least two.
    kp_m_s_per_rad
        ``Kp`` at each speed [m/s per rad], finite, > 0 (the stern plane dives the vehicle).
    dead_time_s
        ``d`` at each speed [s], finite, > 0.
    design_speed_m_s
        The speed the fixed tuning's model was identified at [m/s], within the table.
    reversal_speed_m_s
        Speed below which the stern plane's effect on depth reverses [m/s], >= 0 and below
        the table's first speed.
    source
        How the table was made (the command line).

    Raises
    ------
    ConfigError
        A rule above broken (the message names the entry).
    """

    speeds_m_s: tuple[float, ...]
    kp_m_s_per_rad: tuple[float, ...]
    dead_time_s: tuple[float, ...]
    design_speed_m_s: float
    reversal_speed_m_s: float = 0.0
    source: str = ""

    def __post_init__(self) -> None:
        u = _floats("speeds_m_s", self.speeds_m_s)
        kp = _floats("kp_m_s_per_rad", self.kp_m_s_per_rad)
        d = _floats("dead_time_s", self.dead_time_s)
        if len(u) < 2 or not len(u) == len(kp) == len(d):
            raise ConfigError(f"schedule needs at least two speeds and one Kp and one d per "
                              f"speed, got {len(u)} speeds, {len(kp)} Kp, {len(d)} d")
        for a, b in itertools.pairwise(u):
            if not b > a:
                raise ConfigError(f"schedule speeds must increase strictly: {b:g} m/s "
                                  f"follows {a:g} m/s")
        u0 = finite("schedule design_speed_m_s", self.design_speed_m_s, "m/s")
        if not u[0] <= u0 <= u[-1]:
            raise ConfigError(f"schedule design_speed_m_s={u0:g} is outside the table's "
                              f"[{u[0]:g}, {u[-1]:g}] m/s")
        rev = finite("schedule reversal_speed_m_s", self.reversal_speed_m_s, "m/s")
        if not 0.0 <= rev < u[0]:
            raise ConfigError(f"schedule reversal_speed_m_s={rev:g} must be in [0, "
                              f"{u[0]:g}) m/s (below the table's first speed)")
        for name, value in (("speeds_m_s", u), ("kp_m_s_per_rad", kp), ("dead_time_s", d)):
            object.__setattr__(self, name, value)
        object.__setattr__(self, "design_speed_m_s", u0)
        object.__setattr__(self, "reversal_speed_m_s", rev)

    # ------------------------------------------------------------------ reading
    @property
    def min_speed_m_s(self) -> float:
        """The table's lowest speed [m/s]."""
        return self.speeds_m_s[0]

    def model_at(self, speed_m_s: float) -> IpdtModel:
        """The IPDT model at ``speed_m_s`` [m/s]: linear interpolation, ends held.

        A table speed gives its row exactly. ConfigError for a non-finite speed.
        """
        u = finite("speed_m_s", speed_m_s, "m/s")
        us = self.speeds_m_s
        if u <= us[0]:
            return IpdtModel(kp=self.kp_m_s_per_rad[0], dead_time_s=self.dead_time_s[0])
        if u >= us[-1]:
            return IpdtModel(kp=self.kp_m_s_per_rad[-1], dead_time_s=self.dead_time_s[-1])
        i = bisect.bisect_left(us, u)
        if us[i] == u:
            return IpdtModel(kp=self.kp_m_s_per_rad[i], dead_time_s=self.dead_time_s[i])
        w = (u - us[i - 1]) / (us[i] - us[i - 1])
        kp = self.kp_m_s_per_rad[i - 1] + w * (self.kp_m_s_per_rad[i] - self.kp_m_s_per_rad[i - 1])
        d = self.dead_time_s[i - 1] + w * (self.dead_time_s[i] - self.dead_time_s[i - 1])
        return IpdtModel(kp=kp, dead_time_s=d)

    def design_model(self) -> IpdtModel:
        """The model at :attr:`design_speed_m_s`."""
        return self.model_at(self.design_speed_m_s)

    # ------------------------------------------------------------------ files
    def to_data(self) -> dict[str, Any]:
        """The JSON object of the schedule file."""
        return {"speeds_m_s": list(self.speeds_m_s), "kp_m_s_per_rad": list(self.kp_m_s_per_rad),
                "dead_time_s": list(self.dead_time_s),
                "design_speed_m_s": self.design_speed_m_s,
                "reversal_speed_m_s": self.reversal_speed_m_s, "source": self.source}

    @classmethod
    def from_data(cls, data: object) -> IpdtSchedule:
        """Build from the JSON object of :meth:`to_data` (ConfigError if malformed)."""
        if not isinstance(data, dict):
            raise ConfigError(f"a schedule is a JSON object, got {type(data).__name__}")
        keys = {"speeds_m_s", "kp_m_s_per_rad", "dead_time_s", "design_speed_m_s",
                "reversal_speed_m_s", "source"}
        unknown = set(data) - keys
        missing = {"speeds_m_s", "kp_m_s_per_rad", "dead_time_s", "design_speed_m_s"} - set(data)
        if unknown or missing:
            raise ConfigError(f"schedule keys: unknown {sorted(unknown)}, missing "
                              f"{sorted(missing)}; expected {sorted(keys)}")
        return cls(speeds_m_s=data["speeds_m_s"], kp_m_s_per_rad=data["kp_m_s_per_rad"],
                   dead_time_s=data["dead_time_s"],
                   design_speed_m_s=data["design_speed_m_s"],
                   reversal_speed_m_s=data.get("reversal_speed_m_s", 0.0),
                   source=str(data.get("source", "")))

    @classmethod
    def read(cls, path: str | Path) -> IpdtSchedule:
        """Load a schedule file (ConfigError naming the file if unreadable or invalid)."""
        try:
            data = json.loads(Path(path).read_text(encoding="utf-8"))
        except (OSError, ValueError) as exc:
            raise ConfigError(f"schedule file {path}: {exc}") from None
        try:
            return cls.from_data(data)
        except ConfigError as exc:
            raise ConfigError(f"schedule file {path}: {exc}") from None

    def write(self, path: str | Path) -> None:
        """Write the schedule file atomically."""
        from ipi_mav.fileio import atomic_write_json

        atomic_write_json(path, self.to_data())

    def __str__(self) -> str:  # a one-line description for logs
        return (f"IPDT schedule {self.speeds_m_s[0]:g}..{self.speeds_m_s[-1]:g} m/s "
                f"({len(self.speeds_m_s)} speeds, design {self.design_speed_m_s:g} m/s)")


def vehicle_schedule(vehicle: str) -> IpdtSchedule | None:
    """The schedule shipped for ``vehicle`` (a profile name), None if it has none."""
    name = SCHEDULE_FILES.get(vehicle)
    if name is None:
        return None
    return _load_shipped(name)


_CACHE: dict[str, IpdtSchedule] = {}


def _load_shipped(name: str) -> IpdtSchedule:
    if name not in _CACHE:
        _CACHE[name] = IpdtSchedule.read(Path(__file__).with_name("data") / name)
    return _CACHE[name]

