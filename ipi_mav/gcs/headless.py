"""The ground-station side without a ground station, and the seeding both sides share.

:class:`HeadlessGcs` (an autopilot run without ``--gcs``) announces the commander's
events; :func:`params_from_depth_loop` seeds the ``IPI_*`` parameters from the
command-line tuning; :func:`warn_refused_params` reports a ``--params`` file's refused
entries. :mod:`ipi_mav.gcs.port` re-exports them.
"""

from __future__ import annotations

import logging
import math
from pathlib import Path
from typing import Any

from ipi_mav.autopilot.params import ParamStore
from ipi_mav.autopilot.vehicle_state import VehicleState
from ipi_mav.gcs.core import GcsConfig, GcsCore

__all__ = ["HeadlessGcs", "headless_gcs", "params_from_depth_loop", "warn_refused_params"]

#: (the name the logs have always used for these warnings)
_log = logging.getLogger("ipi_mav.gcs.port")


def params_from_depth_loop(depth: Any) -> dict[str, float]:
    """``IPI_*`` parameter values matching an :class:`ipi_mav.autopilot.core.DepthLoopConfig`.

    So the parameter store starts from what the autopilot was started with
    (command-line tuning), not from the table's defaults.
    """
    values = {
        "IPI_KP": float(depth.kp_m_s_per_rad),
        "IPI_DEAD_T": float(depth.dead_time_s),
        "IPI_ZETA": float(depth.zeta),
        "IPI_RATE_HZ": float(depth.rate_hz),
        "IPI_LIM_DEG": math.degrees(float(depth.stern_limit_rad)),
        "IPI_SCHED": float(getattr(depth, "gain_schedule", 1)),
        "IPI_GUARD_U": float(getattr(depth, "guard_speed_m_s", 0.5)),
    }
    if depth.wn_rad_s is not None:
        values["IPI_WN"], values["IPI_K"] = float(depth.wn_rad_s), 0.0
    else:
        values["IPI_WN"], values["IPI_K"] = 0.0, float(depth.k)
    return values



class HeadlessGcs:
    """The ground-station core of an autopilot that serves no ground station.

    Without ``--gcs`` (``ipi-mav run``, ``demo``, sweeps) nothing would apply
    announce the mode changes a failsafe makes through the commander (surface on
    the depth limit, MANUAL on a failed depth sensor, ...) nor start or drop a
    mission on them: :meth:`GcsCore.tick` does. This side port ticks the core
    only when the commander has announced something (so a quiet run costs
    nothing), drops the telemetry and logs each STATUSTEXT at WARNING on stderr.
    """

    def __init__(self, core: GcsCore) -> None:
        self.core = core

    def service(self, *, sim_time_s: float, wall_s: float) -> None:
        """Announce the commander's pending events at sim time ``sim_time_s`` [s]; log texts."""
        if not self.core.has_pending():
            return
        for msg in self.core.tick(sim_time_s):
            if msg.get_type() == "STATUSTEXT":
                _log.warning("STATUSTEXT: %s", msg.text)

    def close(self) -> None:
        """Nothing to release (SidePort protocol)."""


def headless_gcs(*, core: Any, params_path: str | Path | None = None) -> HeadlessGcs:
    """A :class:`HeadlessGcs` on ``core.state``, parameters seeded as by :func:`build_gcs_ports`."""
    state: VehicleState = core.state
    overrides = params_from_depth_loop(core.depth_config) if hasattr(core, "depth_config") else {}
    params = ParamStore(overrides=overrides, path=params_path)
    ap_cfg = getattr(core, "config", None)
    config = GcsConfig(system_id=int(getattr(ap_cfg, "system_id", 1)),
                       component_id=int(getattr(ap_cfg, "component_id", 1)),
                       unix_epoch_s=0.0)
    gcs = GcsCore(state, params, config=config)
    warn_refused_params(params)
    return HeadlessGcs(gcs)


def warn_refused_params(params: ParamStore) -> None:
    """The refused entries of a loaded ``--params`` file: a warning on stderr each.

    The vehicle starts with the rest (issue 14): each refusal is logged at WARNING
    (stderr); :class:`~ipi_mav.gcs.core.GcsCore` sends them as STATUSTEXT (WARNING)
    to each ground station on its first heartbeat (one posted now would reach none).
    """
    for text in params.refused:
        _log.warning("parameter file: %s", text)
