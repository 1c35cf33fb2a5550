"""The depth limit a scripted schedule must respect, checked before a run starts (issue 14).

A ``--depth-steps`` schedule deeper than ``FS_DEPTH_MAX`` would fly the vehicle into the
depth-limit failsafe, whose SURFACE then holds against the schedule
(:mod:`ipi_mav.autopilot.commander`); such a schedule is refused up front by ``run``,
``up``, ``autopilot`` and :class:`ipi_mav.experiments.specs.RunSpec`.
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from pathlib import Path

from ipi_mav.autopilot.param_table import PARAM_SPECS
from ipi_mav.autopilot.params import load_param_file
from ipi_mav.errors import ConfigError

__all__ = ["check_schedule_depth", "depth_limit_m"]


def depth_limit_m(params_path: str | os.PathLike[str] | None = None) -> float:
    """``FS_DEPTH_MAX`` [m] the autopilot will fly with: the ``--params`` file's (if it
    exists and holds a valid value), else the table's default."""
    spec = PARAM_SPECS[[s.name for s in PARAM_SPECS].index("FS_DEPTH_MAX")]
    if params_path is not None and Path(params_path).is_file():
        value = load_param_file(params_path).get("FS_DEPTH_MAX")
        if value is not None and not spec.check(value):
            return spec.coerce(value)
    return float(spec.default)


def check_schedule_depth(depths_m: Iterable[float],
                         params_path: str | os.PathLike[str] | None = None) -> None:
    """Refuse a depth schedule deeper than the depth limit up front (issue 14, item 4).

    Raises
    ------
    ConfigError
        A scheduled depth [m] beyond :func:`depth_limit_m` (the vehicle would fly into
        the depth-limit failsafe).
    """
    limit = depth_limit_m(params_path)
    deepest = max(depths_m, default=0.0)
    if deepest > limit:
        from_file = params_path is not None and Path(params_path).is_file()
        where = f" (from {params_path})" if from_file else " (default)"
        raise ConfigError(f"depth step {deepest:g} m is beyond the depth limit FS_DEPTH_MAX "
                          f"{limit:g} m{where}: the depth-limit failsafe would surface the "
                          "vehicle; choose shallower steps or raise FS_DEPTH_MAX")
