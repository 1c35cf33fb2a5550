"""The sweep figure: overshoot, settling time and IAE against the total dead time.

One column of three panels (overshoot %, 2 % settling time s, IAE m·s), x = the
loop's total dead time ``dead_time_s`` (plant + link (+ transport), see
:mod:`ipi_mav.control.predict`). Per series (rows that differ only in the link delay and
the seed: e.g. one vehicle, mode and tuning):

* **measured**: filled circles for runs the stability rule calls stable,
  crosses for unstable ones; values beyond the panel's range are drawn as
  triangles on its top edge (a diverging run's overshoot is off any useful scale);
* **predicted**: the identified IPDT model simulated with the same controller
  (a line over a dense grid of dead times, hollow squares at the measured points);
* every model's **predicted boundary** of the depth loop (tangent, ipdt-lsq, ipdt-lag,
  linear; :mod:`sim.loop_models`) and the heading loop's, thin grey lines at the plant's
  ``d`` plus each critical link delay;
* the chosen model's **predicted stability boundary**: a dashed vertical line at
  ``critical_dead_time_s - sampling_delay_s`` (the total dead time beyond which
  the linear theory says the loop is unstable; the sampling delay is half a
  control period, see :mod:`ipi_mav.control.predict`).

A settling time is drawn only where the response settled: within the
2 % band for the last third of the record at least (the stability rule's
``settled``). matplotlib is
imported lazily with the ``Agg`` backend.
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterable, Mapping
from dataclasses import fields
from pathlib import Path
from typing import Any

from ipi_mav.errors import ConfigError
from ipi_mav.fileio import atomic_path

__all__ = ["plot_results", "plot_sweep"]

_PANELS = (("overshoot_pct", "overshoot [%]"), ("settling_s", "settling time (2 %) [s]"),
           ("iae", "IAE [m·s]"))
_SERIES_SKIP = {"link_delay_s", "seed"}


def _f(v: Any) -> float:
    if v is None or isinstance(v, bool):
        return math.nan
    try:
        return float(v)
    except (TypeError, ValueError):
        return math.nan


def _series(rows: Iterable[Mapping[str, Any]]) -> dict[tuple[Any, ...], list[Mapping[str, Any]]]:
    from ipi_mav.experiments.sweep import SweepPoint

    names = [f.name for f in fields(SweepPoint) if f.name not in _SERIES_SKIP]
    out: dict[tuple[Any, ...], list[Mapping[str, Any]]] = {}
    for row in rows:
        out.setdefault(tuple(row.get(n) for n in names), []).append(row)
    return out


def _label(rows: list[Mapping[str, Any]]) -> str:
    r = rows[0]
    mode = r.get("mode")
    timing = mode if mode == "lockstep" else f"realtime x{_f(r.get('speedup')):g}"
    tune = (f"k={_f(r.get('k')):g}" if r.get("k") is not None
            else f"wn={_f(r.get('wn_rad_s')):g}")
    heading = " heading off" if r.get("heading_loop") == "off" else ""
    return f"{r.get('vehicle')} {timing} zeta={_f(r.get('zeta')):g} {tune}{heading}"


def _dense_prediction(row: Mapping[str, Any], lo: float, hi: float, n: int
                      ) -> dict[str, list[float]]:
    """Predicted metrics of the series of ``row`` on ``n`` total dead times in [lo, hi], from
    the row's chosen model (:func:`ipi_mav.experiments.sweep.evaluate.predict_for_point`:
    the link delay is the total dead time less ``model_dead_time_s``)."""
    from dataclasses import fields

    from ipi_mav.experiments.sweep.evaluate import predict_for_point
    from ipi_mav.experiments.sweep.point import SweepPoint

    point = SweepPoint(**{f.name: row[f.name] for f in fields(SweepPoint)
                          if row.get(f.name) is not None})
    d_model = _f(row["model_dead_time_s"])
    out: dict[str, list[float]] = {"dead_time_s": [], **{k: [] for k, _ in _PANELS}}
    for i in range(n):
        d = lo + (hi - lo) * i / max(1, n - 1)
        if d < d_model:
            continue
        pred = predict_for_point(point, d - d_model)
        out["dead_time_s"].append(d)
        out["overshoot_pct"].append(pred.overshoot_pct)
        out["settling_s"].append(pred.settling_s)
        out["iae"].append(pred.iae)
    return out


def plot_sweep(rows: Iterable[Mapping[str, Any]], path: str | os.PathLike[str], *,
               title: str | None = None, dense_points: int = 25) -> Path:
    """Draw the sweep figure (module docstring) for ``rows`` into ``path`` (PNG), atomically.

    Parameters
    ----------
    rows : iterable of mapping
        Result rows (``results.json``'s ``rows``); failed rows are skipped.
    path : path
        Output PNG.
    title : str, optional
        Figure title.
    dense_points : int
        Dead times of the predicted curve per series (0: only the points' predictions).

    Returns
    -------
    Path

    Raises
    ------
    ConfigError
        No successful row to draw.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ok = [r for r in rows if r.get("status") == "ok"]
    if not ok:
        raise ConfigError("no successful sweep point to plot (every row failed or none ran)")
    groups = _series(ok)
    fig, axes = plt.subplots(3, 1, figsize=(8.0, 10.0), sharex=True)
    colors = plt.rcParams["axes.prop_cycle"].by_key().get("color", ["C0"])
    boundaries: dict[float, str] = {}
    for gi, (_key, grp) in enumerate(groups.items()):
        grp = sorted(grp, key=lambda r: _f(r.get("dead_time_s")))
        _draw_series(axes, grp, colors[gi % len(colors)], dense_points, boundaries)
    for d_b, color in boundaries.items():
        for ax in axes:
            ax.axvline(d_b, color=color, ls="--", lw=1.0)
        axes[0].plot([], [], "--", color=color, label=f"predicted boundary d = {d_b:.2f} s")
    _draw_theory(axes, ok)
    for ax in axes:
        ax.grid(True, alpha=0.3)
    axes[-1].set_xlabel("total dead time d = plant + link (+ transport) [s]")
    axes[0].legend(fontsize=7, loc="upper left")
    fig.suptitle(title or "I + PI depth loop: measured vs predicted against dead time")
    fig.tight_layout()
    target = Path(path)
    try:
        with atomic_path(target) as tmp:
            fig.savefig(tmp, dpi=110, format=(target.suffix.lstrip(".") or "png"))
    finally:
        plt.close(fig)
    return target


#: Every model's boundary (sim.loop_models.MODELS) and the heading loop's, as drawn.
_THEORY = (("critical_link_delay_tangent_s", "depth, tangent", (0, (1, 1))),
           ("critical_link_delay_ipdt_lsq_s", "depth, ipdt-lsq", (0, (3, 1, 1, 1))),
           ("critical_link_delay_ipdt_lag_s", "depth, ipdt-lag", "-."),
           ("critical_link_delay_linear_s", "depth, linear", "-"),
           ("heading_critical_link_delay_s", "heading loop, linear", (0, (5, 2))))


def _draw_theory(axes: Any, rows: list[Mapping[str, Any]]) -> None:
    """Thin grey lines at every model's predicted boundary (total dead time = plant d +
    critical link delay), one per distinct value."""
    seen: set[tuple[str, float]] = set()
    for row in rows:
        for key, label, style in _THEORY:
            crit = _f(row.get(key))
            if not math.isfinite(crit):
                continue
            x = round(_f(row.get("model_dead_time_s")) + crit, 3)
            if (key, x) in seen:
                continue
            seen.add((key, x))
            for ax in axes:
                ax.axvline(x, color="0.35", ls=style, lw=0.8)
            axes[0].plot([], [], ls=style, color="0.35", lw=0.8,
                         label=f"{label}: link {crit:.2f} s")


def _draw_series(axes: Any, grp: list[Mapping[str, Any]], color: Any, dense_points: int,
                 boundaries: dict[float, str]) -> None:
    """One series (rows sorted by dead time) on the three panels; notes its boundary."""
    label = _label(grp)
    xs = [_f(r.get("dead_time_s")) for r in grp]
    d_b = _f(grp[0].get("critical_dead_time_s")) - _f(grp[0].get("sampling_delay_s"))
    if math.isfinite(d_b):
        boundaries.setdefault(round(d_b, 3), color)
    dense = None
    if dense_points > 1:
        lo, hi = min(xs), max(xs)
        pad = 0.05 * (hi - lo if hi > lo else max(1.0, hi))
        dense = _dense_prediction(grp[0], max(0.0, lo - pad), hi + pad, dense_points)
    record_s = _f(grp[0].get("duration_s")) - _f(grp[0].get("step_time_s"))
    for ax, (name, ylabel) in zip(axes, _PANELS, strict=True):
        _draw_panel(ax, name, grp, xs, dense, record_s, color, label)
        ax.set_ylabel(ylabel)
    axes[0].plot([], [], "o", color=color, label=f"measured (stable), {label}")
    axes[0].plot([], [], "x", color=color, mew=2, label="measured (unstable)")


def _draw_panel(ax: Any, name: str, grp: list[Mapping[str, Any]], xs: list[float],
                dense: dict[str, list[float]] | None, record_s: float, color: Any,
                label: str) -> None:
    """Metric ``name`` of one series: predicted curve and points, measured points."""
    meas = [_f(r.get(name)) for r in grp]
    pred = [_f(r.get(f"pred_{name}")) for r in grp]
    if name == "settling_s":  # "settled" only if in the band for the last third
        meas = [v if v <= 2.0 * record_s / 3.0 else math.nan for v in meas]
        pred = [v if v <= 2.0 * record_s / 3.0 else math.nan for v in pred]
        if dense is not None:
            dense[name] = [v if v <= 2.0 * record_s / 3.0 else math.nan for v in dense[name]]
    stable_vals = [v for v, r in zip(meas, grp, strict=True)
                   if r.get("stable") and math.isfinite(v)]
    ref = [v for v in stable_vals + [p for p in pred if math.isfinite(p)]]
    cap = 1.6 * max(ref) if ref and max(ref) > 0 else math.inf
    if dense is not None:
        ys = [v if v <= cap else math.nan for v in dense[name]]
        ax.plot(dense["dead_time_s"], ys, "-", color=color, lw=1.2, alpha=0.8,
                label=f"predicted, {label}")
    ax.plot(xs, [p if p <= cap else math.nan for p in pred], "s", mfc="none",
            color=color, ms=6, label=None if dense is not None else f"predicted, {label}")
    for x, v, r in zip(xs, meas, grp, strict=True):
        if not math.isfinite(v):
            continue
        if v > cap:
            ax.plot([x], [cap], "^", color=color, ms=8)
            continue
        ax.plot([x], [v], "o" if r.get("stable") else "x", color=color,
                ms=7 if r.get("stable") else 9, mew=2)
    if math.isfinite(cap):
        ax.set_ylim(bottom=min(0.0, ax.get_ylim()[0]), top=cap * 1.04)


def plot_results(out_dir: str | os.PathLike[str], path: str | os.PathLike[str] | None = None,
                 *, title: str | None = None) -> Path:
    """Plot ``OUT/results.json`` to ``path`` (default ``OUT/sweep.png``).

    Raises
    ------
    ConfigError
        No ``results.json`` in ``out_dir`` or no successful row.
    """
    from ipi_mav.experiments.sweep import SweepResult

    res = SweepResult.load(out_dir)
    if not res.rows:
        raise ConfigError(f"{Path(out_dir) / 'results.json'}: no sweep results to plot; "
                          "run a sweep with --out first")
    return plot_sweep(res.rows.values(), path or Path(out_dir) / "sweep.png", title=title)
