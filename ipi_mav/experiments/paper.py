"""Regenerate the results of Kadam's paper on the benchmark ``0.0506 e^{-6s}/s``.

:func:`run_paper` writes, into one output directory:

* ``table.csv``, ``table.md``, ``table.json``: the paper's Table ("Comparison of
  Time Domain specifications") with the paper's value, ours and the difference
  side by side for each method;
* ``search.csv``: every point of the search for the I + PI row's ``zeta`` and ``k``;
* five PNG figures like the paper's: ``fig_setpoint_tracking.png``,
  ``fig_regulatory.png``, ``fig_zeta_sweep.png``, ``fig_k_sweep.png``,
  ``fig_dead_time_mismatch.png``.

Nothing is adjusted to match the paper: a row that does not reproduce is
reported as such, with the likely reason.

The simulation (all figures and rows)
-------------------------------------
:func:`ipi_mav.control.loopsim.simulate_ipdt_loop` (exact dead time, zero-order hold)
with :class:`ipi_mav.control.ipi.IpiController` (no saturation: the paper's benchmark is
linear) at ``dt_s`` = 0.02 s over 300 s, unit setpoint step at ``t = 0`` from
rest; metrics by :func:`ipi_mav.control.metrics.step_metrics` against the setpoint step
(rise 10-90 %, 2 % settling band, overshoot in % of the step).

The search for the I + PI row's zeta and k
-------------------------------------------
The paper gives rise 18.91 s, settling 60.10 s and overshoot 7.68 % for its
I + PI row but not the ``zeta`` and ``k`` (eq. (11)) that produced them. We
look for the pair whose simulated response is closest, with the cost

.. math:: J(\\zeta, k) = \\sqrt{\\tfrac13 \\sum_{m \\in \\{t_r, t_s, M_p\\}}
          \\left(\\frac{m_{ours} - m_{paper}}{m_{paper}}\\right)^2}

(root-mean-square relative error; ``inf`` if the loop is unstable or does not
rise or settle within the run). Two stages:

1. **grid** at ``dt_s = 0.1`` s: ``zeta`` = 0.40, 0.45, ..., 1.20 and
   ``k`` = 0.25, 0.50, ..., 3.00, skipping ``k >= 0.98 max_stable_k(zeta)``
   (:func:`ipi_mav.control.analysis.max_stable_k`);
2. **refinement**: Nelder-Mead (``scipy.optimize.minimize``) on ``J`` from the
   best grid point, simulated at ``dt_s = 0.05`` s, at most 60 evaluations;
3. the best pair is simulated again at the table's ``dt_s`` (0.02 s) and that
   run gives the row and the reported ``J``.

``quick=True`` (for tests) uses a 0.1/0.5 grid and a shorter refinement; the
result is then coarser, and is labelled as such.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ipi_mav.control.ipdt import PAPER_BENCHMARK, IpdtModel
from ipi_mav.control.metrics import (
    DisturbanceMetrics,
    StepMetrics,
    disturbance_metrics,
    step_metrics,
)
from ipi_mav.errors import ConfigError, SimulationError
from ipi_mav.fileio import atomic_write_bytes, atomic_write_text

__all__ = [
    "FIGURE_FILES",
    "PAPER_TABLE",
    "IpiSearchResult",
    "PaperReport",
    "PaperRow",
    "SearchPoint",
    "TableRow",
    "format_summary",
    "run_paper",
    "search_ipi_row",
]


@dataclass(frozen=True)
class PaperRow:
    """One row of the paper's Table, as printed (Kadam, Table I)."""

    key: str
    method: str
    rise_s: float
    settling_s: float
    overshoot_pct: float


#: The paper's Table, "Comparison of Time Domain specifications", in its order.
PAPER_TABLE: tuple[PaperRow, ...] = (
    PaperRow("ipi", "Proposed I + PI", 18.91, 60.10, 7.68),
    PaperRow("wang_cluett", "Wang - Cluett", 14.63, 146.45, 22.03),
    PaperRow("sree_chidambaram", "Sree - Chidambaram", 4.49, 70.7, 52.06),
    PaperRow("ali_majhi", "Ali - Majhi", 4.1, 51.6, 51.51),
)

#: Figure files written by :func:`run_paper`.
FIGURE_FILES: tuple[str, ...] = (
    "fig_setpoint_tracking.png",
    "fig_regulatory.png",
    "fig_zeta_sweep.png",
    "fig_k_sweep.png",
    "fig_dead_time_mismatch.png",
)

#: Relative tolerance under which a row counts as reproduced (each of rise, settling, overshoot).
REPRODUCED_REL_TOL = 0.05

_T_END_S = 300.0
_DT_S = 0.02
_GRID_DT_S = 0.1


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


@dataclass(frozen=True)
class TableRow:
    """One row of our Table: our values, the paper's, the differences, and a status."""

    key: str
    method: str
    rise_s: float
    settling_s: float
    overshoot_pct: float
    paper_rise_s: float
    paper_settling_s: float
    paper_overshoot_pct: float
    status: str
    note: str

    @property
    def diff_rise_s(self) -> float:
        """Ours minus the paper's rise time, s (NaN when we have no value)."""
        return self.rise_s - self.paper_rise_s

    @property
    def diff_settling_s(self) -> float:
        """Ours minus the paper's settling time, s."""
        return self.settling_s - self.paper_settling_s

    @property
    def diff_overshoot_pct(self) -> float:
        """Ours minus the paper's overshoot, percentage points."""
        return self.overshoot_pct - self.paper_overshoot_pct

    def as_json(self) -> dict[str, Any]:
        """JSON-ready dict; NaN (no value) becomes null."""
        out: dict[str, Any] = {"method": self.method, "key": self.key}
        for name in ("rise_s", "settling_s", "overshoot_pct"):
            out[name] = _json_num(getattr(self, name))
        for name in ("rise_s", "settling_s", "overshoot_pct"):
            out[f"paper_{name}"] = getattr(self, f"paper_{name}")
        for name in ("rise_s", "settling_s", "overshoot_pct"):
            out[f"diff_{name}"] = _json_num(getattr(self, f"diff_{name}"))
        out["status"] = self.status
        out["note"] = self.note
        return out


@dataclass(frozen=True)
class PaperReport:
    """What :func:`run_paper` produced."""

    out_dir: Path
    rows: tuple[TableRow, ...]
    search: IpiSearchResult
    regulatory: DisturbanceMetrics
    files: tuple[Path, ...]
    elapsed_s: float
    extra: dict[str, Any] = field(default_factory=dict)


# ----------------------------------------------------------------------------- helpers


def _json_num(value: float) -> float | None:
    return float(value) if math.isfinite(value) else None


def _fmt(value: float, digits: int = 2) -> str:
    return f"{value:.{digits}f}" if math.isfinite(value) else "-"


def _prepare_out_dir(out_dir: str | os.PathLike[str]) -> Path:
    path = Path(out_dir)
    if path.exists() and not path.is_dir():
        raise ConfigError(f"--out {str(path)!r} exists and is not a directory; give a directory")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"cannot create output directory {str(path)!r}: {exc.strerror}") from exc
    if not os.access(path, os.W_OK | os.X_OK):
        raise ConfigError(f"output directory {str(path)!r} is not writable")
    return path


@dataclass(frozen=True)
class _Run:
    time_s: NDArray[np.float64]
    y: NDArray[np.float64]
    u: NDArray[np.float64]


def _simulate_ipi(
    model: IpdtModel,
    kc: float,
    ti_s: float,
    *,
    dt_s: float,
    t_end_s: float = _T_END_S,
    setpoint: float = 1.0,
    disturbance: float = 0.0,
    disturbance_time_s: float = 0.0,
    real_dead_time_s: float | None = None,
    proportional_on_error: bool = False,
) -> _Run:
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
    return _Run(time_s=np.asarray(res.time_s), y=np.asarray(res.y), u=np.asarray(res.u))


def _paper_row(key: str) -> PaperRow:
    for row in PAPER_TABLE:
        if row.key == key:
            return row
    raise ConfigError(f"no paper row {key!r}")


def _rel_errors(m: StepMetrics, p: PaperRow) -> tuple[float, float, float]:
    return (
        (m.rise_time_s - p.rise_s) / p.rise_s,
        (m.settling_time_s - p.settling_s) / p.settling_s,
        (m.overshoot_pct - p.overshoot_pct) / p.overshoot_pct,
    )


def _cost(m: StepMetrics | None, p: PaperRow) -> float:
    if m is None:
        return math.inf
    errs = _rel_errors(m, p)
    if not all(math.isfinite(e) for e in errs):
        return math.inf
    return math.sqrt(sum(e * e for e in errs) / 3.0)


# ----------------------------------------------------------------------------- search


def _evaluate(
    model: IpdtModel, zeta: float, k: float, dt_s: float
) -> tuple[float, float, StepMetrics | None]:
    from ipi_mav.control.analysis import loop_margins
    from ipi_mav.control.tuning import tune_ipi

    tuning = tune_ipi(model, zeta=zeta, k=k)
    if not loop_margins(model, kc=tuning.kc, ti_s=tuning.ti_s).stable:
        return tuning.kc, tuning.ti_s, None
    try:
        run = _simulate_ipi(model, tuning.kc, tuning.ti_s, dt_s=dt_s)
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
    *, model: IpdtModel = PAPER_BENCHMARK, quick: bool = False, dt_s: float = _DT_S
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
    from scipy.optimize import minimize

    from ipi_mav.control.analysis import max_stable_k
    from ipi_mav.control.tuning import tune_ipi

    target = _paper_row("ipi")
    if quick:
        zetas = np.round(np.arange(0.4, 1.2001, 0.1), 6)
        ks = np.round(np.arange(0.5, 3.0001, 0.5), 6)
        max_fev = 25
        refine_dt = max(dt_s, 0.05)
    else:
        zetas = np.round(np.arange(0.4, 1.2001, 0.05), 6)
        ks = np.round(np.arange(0.25, 3.0001, 0.25), 6)
        max_fev = 60
        refine_dt = max(dt_s, 0.05)
    points: list[SearchPoint] = []
    best: tuple[float, float, float] | None = None
    for z in zetas:
        k_lim = 0.98 * max_stable_k(model, zeta=float(z))
        for k in ks:
            if k >= k_lim:
                continue
            kc, ti, m = _evaluate(model, float(z), float(k), _GRID_DT_S)
            c = _cost(m, target)
            points.append(_point("grid", float(z), float(k), kc, ti, m, c))
            if math.isfinite(c) and (best is None or c < best[0]):
                best = (c, float(z), float(k))
    if best is None:
        raise SimulationError("the zeta/k search found no stable, settling grid point")

    cache: dict[tuple[float, float], float] = {}

    def objective(x: NDArray[np.float64]) -> float:
        z, k = float(x[0]), float(x[1])
        key = (round(z, 10), round(k, 10))
        if key in cache:
            return cache[key]
        if not (0.05 < z < 3.0 and 0.01 < k < 10.0):
            return math.inf
        kc, ti, m = _evaluate(model, z, k, refine_dt)
        c = _cost(m, target)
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
            "maxfev": max_fev,
            "initial_simplex": np.array(
                [x0, x0 + np.array([0.1 if quick else 0.05, 0.0]), x0 + np.array([0.0, 0.25])]
            ),
        },
    )
    z_best, k_best = float(res.x[0]), float(res.x[1])
    if not objective(np.array([z_best, k_best])) <= objective(x0):
        z_best, k_best = float(x0[0]), float(x0[1])
    tuning = tune_ipi(model, zeta=z_best, k=k_best)
    run = _simulate_ipi(model, tuning.kc, tuning.ti_s, dt_s=dt_s)
    m_best = step_metrics(run.time_s, run.y, setpoint=1.0)
    return IpiSearchResult(
        zeta=z_best,
        k=k_best,
        kc=tuning.kc,
        ti_s=tuning.ti_s,
        wn_rad_s=tuning.wn_rad_s,
        cost=_cost(m_best, target),
        metrics=m_best,
        points=tuple(points),
        quick=quick,
    )


# ----------------------------------------------------------------------------- table


def _build_rows(search: IpiSearchResult) -> tuple[TableRow, ...]:
    from ipi_mav.control.peers import peer_method

    rows: list[TableRow] = []
    p = _paper_row("ipi")
    m = search.metrics
    errs = _rel_errors(m, p)
    reproduced = all(math.isfinite(e) and abs(e) <= REPRODUCED_REL_TOL for e in errs)
    settings = (
        f"zeta = {search.zeta:.4f}, k = {search.k:.4f} (found by search, the paper does not "
        f"state them): Kc = {search.kc:.4f}, Ti = {search.ti_s:.3f} s, "
        f"wn = {search.wn_rad_s:.5f} rad/s; RMS relative error {100 * search.cost:.2f} %"
    )
    if reproduced:
        status = "reproduced (zeta, k fitted)"
        note = settings + (
            f"; every metric within {100 * REPRODUCED_REL_TOL:.0f} %. This shows the row is "
            "attainable with the paper's tuning rule; being fitted, it does not confirm the "
            "paper's (unstated) zeta and k"
        )
    else:
        status = "not reproduced"
        worst = max(range(3), key=lambda i: abs(errs[i]))
        name = ("rise time", "settling time", "overshoot")[worst]
        note = (
            settings + f"; closest pair still misses the {name} by {100 * errs[worst]:+.1f} %. "
            "Likely reasons: zeta and k are not stated in the paper (only 2 free parameters for "
            "3 targets), and the paper's simulation details (solver, step, settling definition) "
            "are not stated"
        )
    if search.quick:
        note += " [quick search: coarse grid, short refinement]"
    rows.append(
        TableRow(
            key="ipi",
            method=p.method,
            rise_s=m.rise_time_s,
            settling_s=m.settling_time_s,
            overshoot_pct=m.overshoot_pct,
            paper_rise_s=p.rise_s,
            paper_settling_s=p.settling_s,
            paper_overshoot_pct=p.overshoot_pct,
            status=status,
            note=note,
        )
    )
    for p in PAPER_TABLE[1:]:
        peer = peer_method(p.key)
        if peer.tune is None:
            rows.append(
                TableRow(
                    key=p.key,
                    method=p.method,
                    rise_s=math.nan,
                    settling_s=math.nan,
                    overshoot_pct=math.nan,
                    paper_rise_s=p.rise_s,
                    paper_settling_s=p.settling_s,
                    paper_overshoot_pct=p.overshoot_pct,
                    status="formula not found",
                    note=(
                        f"not simulated: the published tuning formula of {peer.citation} "
                        "could not be found in the available literature, and is not invented "
                        "(see docs/paper.md)"
                    ),
                )
            )
        else:  # pragma: no cover - no peer formula is available yet
            raise SimulationError(f"peer {p.key} has a formula but no simulation path yet")
    return tuple(rows)


_CSV_FIELDS = (
    "method",
    "rise_s",
    "paper_rise_s",
    "diff_rise_s",
    "settling_s",
    "paper_settling_s",
    "diff_settling_s",
    "overshoot_pct",
    "paper_overshoot_pct",
    "diff_overshoot_pct",
    "status",
    "note",
)


def _table_csv(rows: Sequence[TableRow]) -> str:
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(_CSV_FIELDS)
    for row in rows:
        js = row.as_json()
        writer.writerow(
            ["" if js[f] is None else (f"{js[f]:.4f}" if isinstance(js[f], float) else js[f])
             for f in _CSV_FIELDS]
        )
    return buf.getvalue()


def _table_md(rows: Sequence[TableRow], search: IpiSearchResult) -> str:
    lines = [
        "# Kadam, Table I: comparison of time-domain specifications",
        "",
        "Plant `0.0506 e^(-6 s)/s`, unit setpoint step at t = 0; rise 10-90 %, settling into a "
        "2 % band, overshoot in % of the step. Each cell: ours / paper (ours - paper).",
        "",
        "| Method | Rise time (s) | Settling time (s) | Overshoot (%) | Status |",
        "|---|---|---|---|---|",
    ]
    for r in rows:
        def cell(ours: float, paper: float) -> str:
            if not math.isfinite(ours):
                return f"- / {paper:g}"
            return f"{ours:.2f} / {paper:g} ({ours - paper:+.2f})"

        lines.append(
            f"| {r.method} | {cell(r.rise_s, r.paper_rise_s)} | "
            f"{cell(r.settling_s, r.paper_settling_s)} | "
            f"{cell(r.overshoot_pct, r.paper_overshoot_pct)} | {r.status} |"
        )
    lines += ["", "Notes:", ""]
    lines += [f"- **{r.method}**: {r.note}." for r in rows]
    lines += [
        "",
        f"I + PI search: {sum(1 for p in search.points if p.stage == 'grid')} grid points, "
        f"{sum(1 for p in search.points if p.stage == 'refine')} refinement evaluations "
        "(all in `search.csv`); cost = RMS relative error over rise, settling and overshoot.",
        "",
    ]
    return "\n".join(lines)


def _search_csv(search: IpiSearchResult) -> str:
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(
        ["stage", "zeta", "k", "kc", "ti_s", "rise_s", "settling_s", "overshoot_pct", "cost"]
    )
    for p in search.points:
        writer.writerow(
            [p.stage]
            + [
                "" if not math.isfinite(v) else f"{v:.6g}"
                for v in (p.zeta, p.k, p.kc, p.ti_s, p.rise_s, p.settling_s, p.overshoot_pct,
                          p.cost)
            ]
        )
    return buf.getvalue()


# ----------------------------------------------------------------------------- figures


def _save_figure(fig: Any, path: Path) -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    FigureCanvasAgg(fig)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    atomic_write_bytes(path, buf.getvalue())


def _new_figure(rows: int = 1) -> tuple[Any, list[Any]]:
    from matplotlib.figure import Figure

    fig = Figure(figsize=(8.0, 3.2 + 2.2 * (rows - 1)), layout="constrained")
    axes = [fig.add_subplot(rows, 1, i + 1) for i in range(rows)]
    return fig, axes


def _figures(
    out: Path, model: IpdtModel, search: IpiSearchResult, dt_s: float
) -> tuple[list[Path], dict[str, Any], DisturbanceMetrics]:
    import matplotlib

    matplotlib.use("Agg")
    from ipi_mav.control.analysis import loop_margins, max_stable_k
    from ipi_mav.control.peers import PEER_METHODS
    from ipi_mav.control.tuning import tune_ipi

    written: list[Path] = []
    extra: dict[str, Any] = {}
    kc, ti = search.kc, search.ti_s
    label_best = f"I + PI (zeta = {search.zeta:.3f}, k = {search.k:.3f})"
    missing = ", ".join(p.name for p in PEER_METHODS if p.tune is None)

    # 1. Setpoint tracking.
    fig, (ax_y, ax_u) = _new_figure(2)
    ipi = _simulate_ipi(model, kc, ti, dt_s=dt_s)
    pi = _simulate_ipi(model, kc, ti, dt_s=dt_s, proportional_on_error=True)
    ax_y.plot(ipi.time_s, ipi.y, label=label_best)
    ax_y.plot(pi.time_s, pi.y, "--", label="PI on the error, same Kc, Ti (reference, not a peer)")
    ax_y.axhline(1.0, color="k", lw=0.6)
    ax_y.set_ylabel("y")
    ax_y.set_title("Setpoint tracking, 0.0506 e^(-6s)/s")
    ax_y.legend(loc="lower right", fontsize=8)
    if missing:
        ax_y.text(0.98, 0.95, f"not plotted (formula not found):\n{missing}",
                  transform=ax_y.transAxes, ha="right", va="top", fontsize=8, color="0.35")
    ax_u.plot(ipi.time_s, ipi.u, label="I + PI")
    ax_u.plot(pi.time_s, pi.u, "--", label="PI on the error")
    ax_u.set_ylabel("u")
    ax_u.set_xlabel("time (s)")
    ax_u.legend(loc="upper right", fontsize=8)
    path = out / "fig_setpoint_tracking.png"
    _save_figure(fig, path)
    written.append(path)

    # 2. Regulatory: unit step load disturbance at the plant input, setpoint 0.
    t_d = 20.0
    fig, (ax_y, ax_u) = _new_figure(2)
    reg = _simulate_ipi(model, kc, ti, dt_s=dt_s, setpoint=0.0, disturbance=1.0,
                        disturbance_time_s=t_d)
    reg_m = disturbance_metrics(reg.time_s, reg.y, setpoint=0.0, disturbance_time_s=t_d)
    ax_y.plot(reg.time_s, reg.y, label=label_best + " (the PI on the error is identical here)")
    ax_y.axhline(0.0, color="k", lw=0.6)
    ax_y.set_ylabel("y")
    ax_y.set_title(f"Regulatory response: unit step disturbance at the plant input, t = {t_d:g} s")
    ax_y.legend(loc="upper right", fontsize=8)
    if missing:
        ax_y.text(0.98, 0.6, f"not plotted (formula not found):\n{missing}",
                  transform=ax_y.transAxes, ha="right", va="top", fontsize=8, color="0.35")
    ax_u.plot(reg.time_s, reg.u)
    ax_u.set_ylabel("u")
    ax_u.set_xlabel("time (s)")
    path = out / "fig_regulatory.png"
    _save_figure(fig, path)
    written.append(path)

    # 3. Several zeta at fixed k.
    fig, (ax,) = _new_figure(1)
    k_fix = search.k
    zeta_rows: list[dict[str, Any]] = []
    for z in (0.5, 0.6, 0.7, 0.8, 1.0):
        if k_fix >= max_stable_k(model, zeta=z):
            zeta_rows.append({"zeta": z, "k": k_fix, "stable": False})
            continue
        t = tune_ipi(model, zeta=z, k=k_fix)
        run = _simulate_ipi(model, t.kc, t.ti_s, dt_s=dt_s)
        m = step_metrics(run.time_s, run.y, setpoint=1.0)
        zeta_rows.append({"zeta": z, "k": k_fix, "stable": True, **_metric_json(m)})
        ax.plot(run.time_s, run.y, label=f"zeta = {z:g}")
    ax.axhline(1.0, color="k", lw=0.6)
    ax.set_title(f"Responses for several zeta, k = {k_fix:.3f} fixed")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("y")
    ax.legend(fontsize=8)
    path = out / "fig_zeta_sweep.png"
    _save_figure(fig, path)
    written.append(path)
    extra["zeta_sweep"] = zeta_rows

    # 4. Several k at fixed zeta.
    fig, (ax,) = _new_figure(1)
    z_fix = search.zeta
    k_rows: list[dict[str, Any]] = []
    k_max = max_stable_k(model, zeta=z_fix)
    for k in (0.5, 1.0, 1.5, 2.0, 2.5):
        if k >= k_max:
            k_rows.append({"zeta": z_fix, "k": k, "stable": False})
            continue
        t = tune_ipi(model, zeta=z_fix, k=k)
        run = _simulate_ipi(model, t.kc, t.ti_s, dt_s=dt_s)
        m = step_metrics(run.time_s, run.y, setpoint=1.0)
        k_rows.append({"zeta": z_fix, "k": k, "stable": True, **_metric_json(m)})
        ax.plot(run.time_s, run.y, label=f"k = {k:g}")
    ax.axhline(1.0, color="k", lw=0.6)
    ax.set_title(f"Responses for several k, zeta = {z_fix:.3f} fixed (max stable k = {k_max:.2f})")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("y")
    ax.legend(fontsize=8)
    path = out / "fig_k_sweep.png"
    _save_figure(fig, path)
    written.append(path)
    extra["k_sweep"] = k_rows

    # 5. Modelled vs real dead time: tuned on d = 6 s, run on other real dead times.
    fig, (ax,) = _new_figure(1)
    margins = loop_margins(model, kc=kc, ti_s=ti)
    d_rows: list[dict[str, Any]] = []
    for d_real in (3.0, 4.5, 6.0, 7.5, 9.0, 10.5):
        real = model.with_dead_time(d_real)
        stable = loop_margins(real, kc=kc, ti_s=ti).stable
        run = _simulate_ipi(model, kc, ti, dt_s=dt_s, real_dead_time_s=d_real)
        m = step_metrics(run.time_s, run.y, setpoint=1.0)
        d_rows.append({"real_dead_time_s": d_real, "stable": stable, **_metric_json(m)})
        label = f"real d = {d_real:g} s" + ("" if stable else " (unstable)")
        ax.plot(run.time_s, run.y, label=label)
    ax.axhline(1.0, color="k", lw=0.6)
    ax.set_title(
        f"Tuned for d = {model.dead_time_s:g} s ({label_best}); "
        f"critical d = {margins.critical_dead_time_s:.2f} s"
    )
    ax.set_xlabel("time (s)")
    ax.set_ylabel("y")
    ax.set_ylim(-0.2, 2.2)
    ax.legend(fontsize=8)
    path = out / "fig_dead_time_mismatch.png"
    _save_figure(fig, path)
    written.append(path)
    extra["dead_time_mismatch"] = d_rows
    extra["critical_dead_time_s"] = margins.critical_dead_time_s
    extra["delay_margin_s"] = margins.delay_margin_s
    extra["phase_margin_deg"] = margins.phase_margin_deg
    return written, extra, reg_m


def _metric_json(m: StepMetrics) -> dict[str, float | None]:
    return {
        "rise_s": _json_num(m.rise_time_s),
        "settling_s": _json_num(m.settling_time_s),
        "overshoot_pct": _json_num(m.overshoot_pct),
    }


# ----------------------------------------------------------------------------- entry point


def run_paper(
    out_dir: str | os.PathLike[str],
    *,
    quick: bool = False,
    dt_s: float = _DT_S,
    progress: Callable[[str], None] | None = None,
) -> PaperReport:
    """Regenerate the paper's Table and figures into ``out_dir`` (created if missing).

    Parameters
    ----------
    out_dir : path
        Output directory; every file is written atomically (temp file + rename).
    quick : bool
        Coarse zeta/k search (for tests); labelled in the outputs.
    dt_s : float
        Simulation step for the table and figures, s (> 0, <= 0.1).
    progress : callable, optional
        Called with a short message at each stage (the CLI prints them).

    Returns
    -------
    PaperReport

    Raises
    ------
    ConfigError
        ``out_dir`` exists and is not a directory, or cannot be created/written;
        bad ``dt_s``.
    """
    t0 = time.perf_counter()
    if not (isinstance(dt_s, int | float) and math.isfinite(dt_s) and 0.0 < dt_s <= 0.1):
        raise ConfigError(f"dt_s must be in (0, 0.1] s, got {dt_s!r}")
    out = _prepare_out_dir(out_dir)
    say = progress or (lambda _msg: None)
    model = PAPER_BENCHMARK

    say("searching zeta and k for the I + PI row" + (" (quick)" if quick else ""))
    search = search_ipi_row(model=model, quick=quick, dt_s=float(dt_s))
    rows = _build_rows(search)

    say("drawing figures")
    fig_paths, extra, reg_m = _figures(out, model, search, float(dt_s))

    say("writing the table")
    table_json = {
        "plant": {"kp": model.kp, "dead_time_s": model.dead_time_s},
        "simulation": {
            "dt_s": float(dt_s),
            "t_end_s": _T_END_S,
            "setpoint_step": 1.0,
            "metrics": "rise 10-90 %, settling 2 % band, overshoot % of the setpoint step",
        },
        "rows": [r.as_json() for r in rows],
        "ipi_search": {
            "zeta": search.zeta,
            "k": search.k,
            "kc": search.kc,
            "ti_s": search.ti_s,
            "wn_rad_s": search.wn_rad_s,
            "cost_rms_relative_error": search.cost,
            "quick": search.quick,
            "n_grid": sum(1 for p in search.points if p.stage == "grid"),
            "n_refine": sum(1 for p in search.points if p.stage == "refine"),
            "cost_definition": (
                "sqrt(mean(((ours - paper)/paper)^2)) over rise, settling, overshoot"
            ),
        },
        "regulatory": {
            "disturbance": "unit step at the plant input at t = 20 s, setpoint 0",
            **{k: _json_num(v) for k, v in reg_m.as_dict().items()},
        },
        "figures": list(FIGURE_FILES),
        **{k: v for k, v in extra.items()},
    }
    paths = [out / "table.csv", out / "table.md", out / "table.json", out / "search.csv"]
    atomic_write_text(paths[0], _table_csv(rows))
    atomic_write_text(paths[1], _table_md(rows, search))
    atomic_write_text(paths[2], json.dumps(table_json, indent=2, allow_nan=False) + "\n")
    atomic_write_text(paths[3], _search_csv(search))
    return PaperReport(
        out_dir=out,
        rows=rows,
        search=search,
        regulatory=reg_m,
        files=tuple(paths + fig_paths),
        elapsed_s=time.perf_counter() - t0,
        extra=extra,
    )


def format_summary(report: PaperReport) -> str:
    """A short plain-text summary of a :class:`PaperReport` (what the CLI prints)."""
    s = report.search
    lines = [
        f"Kadam Table I on 0.0506 e^(-6s)/s (ours / paper), written to {report.out_dir}",
        f"  {'method':<20} {'rise s':>16} {'settling s':>18} {'overshoot %':>16}  status",
    ]
    for r in report.rows:
        def cell(a: float, b: float) -> str:
            return f"{_fmt(a)} / {b:g}"

        lines.append(
            f"  {r.method:<20} {cell(r.rise_s, r.paper_rise_s):>16} "
            f"{cell(r.settling_s, r.paper_settling_s):>18} "
            f"{cell(r.overshoot_pct, r.paper_overshoot_pct):>16}  {r.status}"
        )
    lines.append(
        f"  I + PI: zeta = {s.zeta:.4f}, k = {s.k:.4f} (search{', quick' if s.quick else ''}; "
        f"Kc = {s.kc:.4f}, Ti = {s.ti_s:.2f} s), RMS relative error {100 * s.cost:.2f} %"
    )
    g = report.regulatory
    lines.append(
        f"  regulatory (unit input step): peak deviation {g.peak_deviation:.3f}, "
        f"{g.peak_time_s:.1f} s after the step; recovery {_fmt(g.recovery_time_s, 1)} s, "
        f"IAE {g.iae:.1f}"
    )
    lines.append(f"  {len(report.files)} files in {report.elapsed_s:.1f} s")
    return "\n".join(lines)
