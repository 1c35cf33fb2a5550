"""A sweep's grid: axis values whose Cartesian product is the points; ``--set`` and TOML."""

from __future__ import annotations

import itertools
import os
import tomllib
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ipi_mav.errors import ConfigError
from ipi_mav.experiments.sweep.axes import AXES, axis_named
from ipi_mav.experiments.sweep.point import SweepPoint

__all__ = ["SweepGrid", "load_grid_toml", "parse_set"]


@dataclass(frozen=True)
class SweepGrid:
    """Axis name -> values; the points are their Cartesian product (first axis slowest).

    Build it with :meth:`from_mapping`, :func:`parse_set` or :func:`load_grid_toml`.
    """

    axes: tuple[tuple[str, tuple[Any, ...]], ...] = ()

    @classmethod
    def from_mapping(cls, mapping: Mapping[str, Any]) -> SweepGrid:
        """Validate ``{axis: value or list of values}`` (e.g. a TOML table).

        Raises
        ------
        ConfigError
            Unknown axis (message lists the valid ones), bad or empty value list.
        """
        axes: list[tuple[str, tuple[Any, ...]]] = []
        for name, raw in mapping.items():
            axis = axis_named(str(name))
            values = list(raw) if isinstance(raw, list | tuple) else [raw]
            if not values:
                raise ConfigError(f"axis {name}: empty list of values; valid: {axis.valid()}")
            checked = tuple(dict.fromkeys(axis.check(v) for v in values))
            axes.append((axis.name, checked))
        return cls(tuple(axes))

    def merged(self, other: SweepGrid) -> SweepGrid:
        """This grid with ``other``'s axes replacing (or adding to) its own."""
        out = dict(self.axes)
        out.update(dict(other.axes))
        return SweepGrid(tuple(out.items()))

    def as_dict(self) -> dict[str, list[Any]]:
        """Axis -> list of values (for the metadata)."""
        return {name: list(values) for name, values in self.axes}

    def points(self) -> list[SweepPoint]:
        """The distinct resolved points, in grid order (duplicates after resolution dropped)."""
        names = [n for n, _ in self.axes]
        seen: dict[str, SweepPoint] = {}
        for combo in itertools.product(*(v for _, v in self.axes)):
            point = SweepPoint(**dict(zip(names, combo, strict=True))).resolved()
            seen.setdefault(point.key(), point)
        return list(seen.values())


def parse_set(items: Iterable[str]) -> SweepGrid:
    """Parse ``--set AXIS=v1,v2,...`` items (repeatable; a later one replaces an earlier axis).

    Raises
    ------
    ConfigError
        No ``=``, unknown axis, empty or bad value.
    """
    axes: dict[str, tuple[Any, ...]] = {}
    for item in items:
        name, sep, values = item.partition("=")
        if not sep:
            raise ConfigError(f"--set {item!r}: expected AXIS=v1,v2,...; valid axes: "
                              f"{', '.join(AXES)}")
        axis = axis_named(name.strip())
        parts = [v for v in values.split(",") if v.strip()]
        if not parts:
            raise ConfigError(f"axis {axis.name}: no values; valid: {axis.valid()}")
        axes[axis.name] = tuple(dict.fromkeys(axis.parse(v) for v in parts))
    return SweepGrid(tuple(axes.items()))


def load_grid_toml(path: str | os.PathLike[str]) -> SweepGrid:
    """Read a grid from a TOML file: a ``[grid]`` table of ``axis = value or [values]``.

    Without a ``[grid]`` table the top-level keys are the axes. Example::

        [grid]
        vehicle = "ipdt"
        mode = "lockstep"
        link_delay_s = [8, 9, 9.5, 10, 10.5, 11, 12]

    Raises
    ------
    ConfigError
        Unreadable file, bad TOML (with the parser's message), unknown axis, bad value.
    """
    p = Path(path)
    try:
        data = tomllib.loads(p.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ConfigError(f"--grid {p}: cannot read it ({exc.strerror})") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"--grid {p}: not valid TOML: {exc}") from None
    table = data.get("grid", data)
    if not isinstance(table, dict):
        raise ConfigError(f"--grid {p}: [grid] must be a table of axis = values")
    return SweepGrid.from_mapping(table)

