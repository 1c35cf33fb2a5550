"""The loop every row and figure is simulated with: the I + PI (or a PI) on the IPDT plant.

:func:`ipi_mav.control.loopsim.simulate_ipdt_loop` (exact dead time, zero-order
hold) with :class:`ipi_mav.control.ipi.IpiController` (no saturation: the paper's
benchmark is linear) at :data:`DT_S` over :data:`T_END_S`, from rest.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ipi_mav.control.ipdt import IpdtModel

__all__ = ["DT_S", "GRID_DT_S", "T_END_S", "IpiRun", "simulate_ipi"]

#: Length of every simulated response [s].
T_END_S = 300.0
#: Step of the table's and the figures' simulations [s].
DT_S = 0.02
#: Step of the search's grid stage [s].
GRID_DT_S = 0.1


@dataclass(frozen=True)
class IpiRun:
    """One simulated response: time [s], output y and controller output u."""

    time_s: NDArray[np.float64]
    y: NDArray[np.float64]
    u: NDArray[np.float64]


def simulate_ipi(
    model: IpdtModel,
    kc: float,
    ti_s: float,
    *,
    dt_s: float,
    t_end_s: float = T_END_S,
    setpoint: float = 1.0,
    disturbance: float = 0.0,
    disturbance_time_s: float = 0.0,
    real_dead_time_s: float | None = None,
    proportional_on_error: bool = False,
) -> IpiRun:
    from ipi_mav.control.ipi import IpiConfig, IpiController
    from ipi_mav.control.loopsim import Controller, simulate_ipdt_loop

    controller: Controller
    if proportional_on_error:
        from ipi_mav.control.peers import PidController, PidSettings

        controller = PidController(PidSettings(kc=kc, ti_s=ti_s, b=1.0))
    else:
        controller = IpiController(IpiConfig(kc=kc, ti_s=ti_s))
    res = simulate_ipdt_loop(
        model,
        controller,
        t_end_s=t_end_s,
        dt_s=dt_s,
        setpoint=setpoint,
        disturbance=disturbance,
        disturbance_time_s=disturbance_time_s,
        real_dead_time_s=real_dead_time_s,
    )
    return IpiRun(time_s=np.asarray(res.time_s), y=np.asarray(res.y), u=np.asarray(res.u))
