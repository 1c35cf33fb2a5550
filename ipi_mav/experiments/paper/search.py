"""The search for the ``zeta`` and ``k`` of the paper's I + PI row (the paper does not state them).

Cost, grid and refinement: see :mod:`ipi_mav.experiments.paper`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ipi_mav.control.ipdt import PAPER_BENCHMARK, IpdtModel
from ipi_mav.control.metrics import StepMetrics, step_metrics
from ipi_mav.errors import SimulationError
from ipi_mav.experiments.paper.published import PaperRow, paper_row
from ipi_mav.experiments.paper.simulate import DT_S, GRID_DT_S, simulate_ipi

__all__ = ["IpiSearchResult", "SearchPoint", "rel_errors", "row_cost", "search_ipi_row"]


@dataclass(frozen=True)
class SearchPoint:
    """One evaluated (zeta, k) of the search (NaN metrics: unstable/unsettled)."""

    stage: str
    zeta: float
    k: float
    kc: float
    ti_s: float
    rise_s: float
    settling_s: float
    overshoot_pct: float
    cost: float


@dataclass(frozen=True)
class IpiSearchResult:
    """The ``zeta`` and ``k`` that best reproduce the paper's I + PI row, and how well.

    Attributes
    ----------
    zeta, k : float
        The best pair (eq. (11)).
    kc, ti_s, wn_rad_s : float
        The I + PI settings they give (eq. (10)), rad/m-like units, s, rad/s.
    cost : float
        ``J`` at the best pair (RMS relative error against the paper's row).
    metrics : StepMetrics
        Our step metrics at the best pair (table ``dt_s``).
    points : tuple of SearchPoint
        Every evaluation, grid then refinement.
    quick : bool
        Whether the coarse (test) search was used.
    """

    zeta: float
    k: float
    kc: float
    ti_s: float
    wn_rad_s: float
    cost: float
    metrics: StepMetrics
    points: tuple[SearchPoint, ...]
    quick: bool


def rel_errors(m: StepMetrics, p: PaperRow) -> tuple[float, float, float]:
    """Relative errors of rise, settling and overshoot against the paper's row ``p``."""
    return (
        (m.rise_time_s - p.rise_s) / p.rise_s,
        (m.settling_time_s - p.settling_s) / p.settling_s,
        (m.overshoot_pct - p.overshoot_pct) / p.overshoot_pct,
    )


def row_cost(m: StepMetrics | None, p: PaperRow) -> float:
    """The search's cost J: RMS of :func:`rel_errors` (``inf`` without finite metrics)."""
    if m is None:
        return math.inf
    errs = rel_errors(m, p)
    if not all(math.isfinite(e) for e in errs):
        return math.inf
    return math.sqrt(sum(e * e for e in errs) / 3.0)


def _evaluate(
    model: IpdtModel, zeta: float, k: float, dt_s: float
) -> tuple[float, float, StepMetrics | None]:
    from ipi_mav.control.analysis import loop_margins
    from ipi_mav.control.tuning import tune_ipi

    tuning = tune_ipi(model, zeta=zeta, k=k)
    if not loop_margins(model, kc=tuning.kc, ti_s=tuning.ti_s).stable:
        return tuning.kc, tuning.ti_s, None
    try:
        run = simulate_ipi(model, tuning.kc, tuning.ti_s, dt_s=dt_s)
    except SimulationError:
        return tuning.kc, tuning.ti_s, None
    return tuning.kc, tuning.ti_s, step_metrics(run.time_s, run.y, setpoint=1.0)


def _point(
    stage: str, zeta: float, k: float, kc: float, ti: float, m: StepMetrics | None, cost: float
) -> SearchPoint:
    nan = math.nan
    return SearchPoint(
        stage=stage,
        zeta=zeta,
        k=k,
        kc=kc,
        ti_s=ti,
        rise_s=m.rise_time_s if m else nan,
        settling_s=m.settling_time_s if m else nan,
        overshoot_pct=m.overshoot_pct if m else nan,
        cost=cost,
    )


def search_ipi_row(
    *, model: IpdtModel = PAPER_BENCHMARK, quick: bool = False, dt_s: float = DT_S
) -> IpiSearchResult:
    """Find the ``zeta`` and ``k`` whose I + PI response best matches the paper's row.

    See the module docstring for the cost and the two stages. ``quick`` uses a
    coarse grid (``zeta`` step 0.1, ``k`` step 0.5) and at most 25 refinement
    evaluations, for tests.

    Returns
    -------
    IpiSearchResult

    Raises
    ------
    SimulationError
        No stable grid point at all (cannot happen for the paper's benchmark).
    """
    from ipi_mav.control.tuning import tune_ipi

    target = paper_row("ipi")
    points: list[SearchPoint] = []
    best = _grid_stage(model, target, quick, points)
    z_best, k_best = _refine_stage(model, target, best, quick, max(dt_s, 0.05), points)
    tuning = tune_ipi(model, zeta=z_best, k=k_best)
    run = simulate_ipi(model, tuning.kc, tuning.ti_s, dt_s=dt_s)
    m_best = step_metrics(run.time_s, run.y, setpoint=1.0)
    return IpiSearchResult(
        zeta=z_best,
        k=k_best,
        kc=tuning.kc,
        ti_s=tuning.ti_s,
        wn_rad_s=tuning.wn_rad_s,
        cost=row_cost(m_best, target),
        metrics=m_best,
        points=tuple(points),
        quick=quick,
    )


def _grid_stage(model: IpdtModel, target: PaperRow, quick: bool,
                points: list[SearchPoint]) -> tuple[float, float, float]:
    """Stage 1, the grid at :data:`GRID_DT_S`: the best (cost, zeta, k); appends to ``points``."""
    from ipi_mav.control.analysis import max_stable_k

    if quick:
        zetas = np.round(np.arange(0.4, 1.2001, 0.1), 6)
        ks = np.round(np.arange(0.5, 3.0001, 0.5), 6)
    else:
        zetas = np.round(np.arange(0.4, 1.2001, 0.05), 6)
        ks = np.round(np.arange(0.25, 3.0001, 0.25), 6)
    best: tuple[float, float, float] | None = None
    for z in zetas:
        k_lim = 0.98 * max_stable_k(model, zeta=float(z))
        for k in ks:
            if k >= k_lim:
                continue
            kc, ti, m = _evaluate(model, float(z), float(k), GRID_DT_S)
            c = row_cost(m, target)
            points.append(_point("grid", float(z), float(k), kc, ti, m, c))
            if math.isfinite(c) and (best is None or c < best[0]):
                best = (c, float(z), float(k))
    if best is None:
        raise SimulationError("the zeta/k search found no stable, settling grid point")
    return best


def _refine_stage(model: IpdtModel, target: PaperRow, best: tuple[float, float, float],
                  quick: bool, refine_dt: float, points: list[SearchPoint]
                  ) -> tuple[float, float]:
    """Stage 2, Nelder-Mead from the best grid point at ``refine_dt``: the best (zeta, k)."""
    from scipy.optimize import minimize

    cache: dict[tuple[float, float], float] = {}

    def objective(x: NDArray[np.float64]) -> float:
        z, k = float(x[0]), float(x[1])
        key = (round(z, 10), round(k, 10))
        if key in cache:
            return cache[key]
        if not (0.05 < z < 3.0 and 0.01 < k < 10.0):
            return math.inf
        kc, ti, m = _evaluate(model, z, k, refine_dt)
        c = row_cost(m, target)
        points.append(_point("refine", z, k, kc, ti, m, c))
        cache[key] = c
        return c

    x0 = np.array([best[1], best[2]])
    res = minimize(
        objective,
        x0,
        method="Nelder-Mead",
        options={
            "xatol": 1e-4,
            "fatol": 1e-5,
            "maxfev": 25 if quick else 60,
            "initial_simplex": np.array(
                [x0, x0 + np.array([0.1 if quick else 0.05, 0.0]), x0 + np.array([0.0, 0.25])]
            ),
        },
    )
    z_best, k_best = float(res.x[0]), float(res.x[1])
    if not objective(np.array([z_best, k_best])) <= objective(x0):
        z_best, k_best = float(x0[0]), float(x0[1])
    return z_best, k_best
