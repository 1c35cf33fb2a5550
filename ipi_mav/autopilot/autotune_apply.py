"""The ground-station side of the auto-tune: start checks, announcements, the result applied.

:func:`start_refusal` is the rule for ``MAV_CMD_DO_AUTOTUNE_ENABLE`` param1 = 1 (armed, in
ALT_HOLD, a depth, no failsafe; :mod:`ipi_mav.autopilot.autotune_rules`, which also has
the rule that stops a running one); :func:`config_from_params` reads the ``ATUN_*``
parameters; :func:`apply_result` writes the identified model through the parameter
store's validated path (:meth:`ipi_mav.autopilot.params.ParamStore.set`, so the tuning
rule of :func:`~ipi_mav.autopilot.param_table.tuning_error` judges it, and a
``--params`` file persists it): the previous ``IPI_KP``/``IPI_DEAD_T`` go to
``ATUN_OLD_KP``/``ATUN_OLD_DEAD_T`` first, then the new values; the control side picks
them up at its next update (``params_revision``) and retunes bumplessly
(:meth:`~ipi_mav.control.ipi.IpiController.set_gains`). If any write is refused, every
value written is put back and nothing changes.

Kadam's rule (paper eqs. (10)-(12)) from ``IPI_ZETA`` and ``IPI_WN`` (> 0) or ``IPI_K``:
note that with ``IPI_WN`` > 0 the dead time does not enter the gains (eq. (10) has only
``Kp``); only the k form (``IPI_WN`` = 0, eqs. (11)-(12)) lets an identified link delay
slow the loop down.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass

from ipi_mav.autopilot.autotune import AutotuneConfig, AutotuneMethod, AutotuneResult
from ipi_mav.autopilot.autotune_rules import start_refusal
from ipi_mav.autopilot.params import ParamStore
from ipi_mav.control.ipdt import IpdtModel
from ipi_mav.control.tuning import IpiTuning, tune_ipi
from ipi_mav.errors import ConfigError

__all__ = ["AppliedTuning", "apply_result", "config_from_params", "start_refusal",
           "tuning_from_params"]


@dataclass(frozen=True)
class AppliedTuning:
    """The outcome of :func:`apply_result`: the text to send and, on success, the values."""

    ok: bool
    text: str
    kp: float = math.nan
    dead_time_s: float = math.nan
    kc: float = math.nan
    ti_s: float = math.nan


def config_from_params(param: Callable[[str], float]) -> AutotuneConfig:
    """The experiment the ``ATUN_*`` parameters describe (ConfigError if they cannot)."""
    return AutotuneConfig(band_m=param("ATUN_BAND_M"),
                          plane_rad=math.radians(param("ATUN_PLANE_DEG")),
                          tmax_s=param("ATUN_TMAX_S"),
                          method=AutotuneMethod(int(param("ATUN_METHOD"))))


def tuning_from_params(values: Mapping[str, float]) -> IpiTuning:
    """Kadam's tuning the ``IPI_*`` values give (ConfigError if none)."""
    model = IpdtModel(kp=values["IPI_KP"], dead_time_s=values["IPI_DEAD_T"])
    wn = values["IPI_WN"]
    if wn > 0.0:
        return tune_ipi(model, zeta=values["IPI_ZETA"], wn_rad_s=wn)
    return tune_ipi(model, zeta=values["IPI_ZETA"], k=values["IPI_K"])


def apply_result(params: ParamStore, result: AutotuneResult) -> AppliedTuning:
    """Write the identified ``Kp``, ``d`` (old ones to ``ATUN_OLD_*``); all or nothing."""
    old = {n: params.get(n) for n in ("IPI_KP", "IPI_DEAD_T", "ATUN_OLD_KP", "ATUN_OLD_DEAD_T")}
    writes = (("ATUN_OLD_KP", old["IPI_KP"]), ("ATUN_OLD_DEAD_T", old["IPI_DEAD_T"]),
              ("IPI_KP", result.kp), ("IPI_DEAD_T", result.dead_time_s))
    for name, value in writes:
        res = params.set(name, value)
        if not res.accepted:
            for back in ("IPI_DEAD_T", "IPI_KP", "ATUN_OLD_DEAD_T", "ATUN_OLD_KP"):
                params.set(back, old[back])
            return AppliedTuning(False, f"Autotune: failed: {res.reason}")
    try:
        t = tuning_from_params(params.values)
    except ConfigError as exc:  # the store's rule accepted it, so this cannot happen
        return AppliedTuning(False, f"Autotune: failed: {exc}")
    kp, d = params.get("IPI_KP"), params.get("IPI_DEAD_T")
    return AppliedTuning(True, f"Autotune: done Kp={kp:.4g} d={d:.3g} Kc={t.kc:.3g} "
                         f"Ti={t.ti_s:.3g}", kp=kp, dead_time_s=d, kc=t.kc, ti_s=t.ti_s)
