"""The run plot's speed-and-gains panel (issue 17): surge speed and the flown ``Kc``.

The depth loop's ``Kc`` is read back from the run log itself: the feedback P term is
``fb_p = -Kc y`` (:mod:`ipi_mav.control.ipi`), so ``Kc = -fb_p_rad / depth_m`` at every
update where the loop is engaged, exactly the gain flown (scheduled or fixed), with no
extra column in ``run.csv`` (whose bytes stay those of earlier runs).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ipi_mav.autopilot.runlog import RunLog

__all__ = ["draw_speed_gains", "flown_kc"]


def flown_kc(log: RunLog) -> np.ndarray[Any, np.dtype[np.float64]]:
    """``Kc`` [rad/m] at each update (NaN where the loop is off or the depth is ~0)."""
    depth = np.asarray(log.depth_m, dtype=float)
    engaged = np.asarray(log.engaged_flag, dtype=float) > 0.5
    with np.errstate(divide="ignore", invalid="ignore"):
        kc = -np.asarray(log.fb_p_rad, dtype=float) / depth
    return np.where(engaged & (np.abs(depth) > 0.5), kc, np.nan)


def draw_speed_gains(ax: Any, log: RunLog) -> None:
    """Surge speed [m/s] (left axis) and the flown Kc [rad/m] (right axis, log scale)."""
    t = log.time_s
    ax.plot(t, log.surge_m_s, "k", lw=1.2, label="surge u")
    ax.set_ylabel("surge u [m/s]")
    kc = flown_kc(log)
    if bool(np.any(np.isfinite(kc) & (kc > 0.0))):
        ax2 = ax.twinx()
        ax2.plot(t, kc, color="tab:orange", lw=1.2, label="Kc (flown)")
        ax2.set_yscale("log")
        ax2.set_ylabel("Kc [rad/m]", color="tab:orange")
