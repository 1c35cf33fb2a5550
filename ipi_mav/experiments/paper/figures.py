"""The paper's five figures, drawn from our simulations (matplotlib's Agg canvas)."""

from __future__ import annotations

import io
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ipi_mav.control.ipdt import IpdtModel
from ipi_mav.control.metrics import DisturbanceMetrics, disturbance_metrics, step_metrics
from ipi_mav.experiments.paper.rows import metric_json
from ipi_mav.experiments.paper.search import IpiSearchResult
from ipi_mav.experiments.paper.simulate import simulate_ipi
from ipi_mav.fileio import atomic_write_bytes

__all__ = ["FIGURE_FILES", "draw_figures", "new_figure", "save_figure"]

#: Figure files written by :func:`ipi_mav.experiments.paper.run_paper`, in order.
FIGURE_FILES: tuple[str, ...] = (
    "fig_setpoint_tracking.png",
    "fig_regulatory.png",
    "fig_zeta_sweep.png",
    "fig_k_sweep.png",
    "fig_dead_time_mismatch.png",
)


def save_figure(fig: Any, path: Path) -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    FigureCanvasAgg(fig)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    atomic_write_bytes(path, buf.getvalue())


def new_figure(rows: int = 1) -> tuple[Any, list[Any]]:
    from matplotlib.figure import Figure

    fig = Figure(figsize=(8.0, 3.2 + 2.2 * (rows - 1)), layout="constrained")
    axes = [fig.add_subplot(rows, 1, i + 1) for i in range(rows)]
    return fig, axes


@dataclass(frozen=True)
class _Context:
    """What every figure draws from: the plant, the search's best pair, the step."""

    out: Path
    model: IpdtModel
    search: IpiSearchResult
    dt_s: float
    label_best: str
    missing: str  # the peers not plotted (no formula), comma-separated


def draw_figures(
    out: Path, model: IpdtModel, search: IpiSearchResult, dt_s: float
) -> tuple[list[Path], dict[str, Any], DisturbanceMetrics]:
    """Draw :data:`FIGURE_FILES` into ``out`` (PNG, atomically).

    Returns the paths, the figures' data for ``table.json`` (``zeta_sweep``,
    ``k_sweep``, ``dead_time_mismatch``, the best pair's margins) and the
    regulatory response's metrics.
    """
    import matplotlib

    matplotlib.use("Agg")
    from ipi_mav.control.peers import PEER_METHODS

    c = _Context(out=out, model=model, search=search, dt_s=dt_s,
                 label_best=f"I + PI (zeta = {search.zeta:.3f}, k = {search.k:.3f})",
                 missing=", ".join(p.name for p in PEER_METHODS if p.tune is None))
    written = [_setpoint_tracking(c)]
    path, reg_m = _regulatory(c)
    written.append(path)
    path, zeta_rows = _zeta_sweep(c)
    written.append(path)
    path, k_rows = _k_sweep(c)
    written.append(path)
    path, mismatch = _dead_time_mismatch(c)
    written.append(path)
    return written, {"zeta_sweep": zeta_rows, "k_sweep": k_rows, **mismatch}, reg_m


def _setpoint_tracking(c: _Context) -> Path:
    """1. Setpoint tracking."""
    kc, ti = c.search.kc, c.search.ti_s
    fig, (ax_y, ax_u) = new_figure(2)
    ipi = simulate_ipi(c.model, kc, ti, dt_s=c.dt_s)
    pi = simulate_ipi(c.model, kc, ti, dt_s=c.dt_s, proportional_on_error=True)
    ax_y.plot(ipi.time_s, ipi.y, label=c.label_best)
    ax_y.plot(pi.time_s, pi.y, "--", label="PI on the error, same Kc, Ti (reference, not a peer)")
    ax_y.axhline(1.0, color="k", lw=0.6)
    ax_y.set_ylabel("y")
    ax_y.set_title("Setpoint tracking, 0.0506 e^(-6s)/s")
    ax_y.legend(loc="lower right", fontsize=8)
    if c.missing:
        ax_y.text(0.98, 0.95, f"not plotted (formula not found):\n{c.missing}",
                  transform=ax_y.transAxes, ha="right", va="top", fontsize=8, color="0.35")
    ax_u.plot(ipi.time_s, ipi.u, label="I + PI")
    ax_u.plot(pi.time_s, pi.u, "--", label="PI on the error")
    ax_u.set_ylabel("u")
    ax_u.set_xlabel("time (s)")
    ax_u.legend(loc="upper right", fontsize=8)
    path = c.out / "fig_setpoint_tracking.png"
    save_figure(fig, path)
    return path


def _regulatory(c: _Context) -> tuple[Path, DisturbanceMetrics]:
    """2. Regulatory: unit step load disturbance at the plant input, setpoint 0."""
    kc, ti = c.search.kc, c.search.ti_s
    t_d = 20.0
    fig, (ax_y, ax_u) = new_figure(2)
    reg = simulate_ipi(c.model, kc, ti, dt_s=c.dt_s, setpoint=0.0, disturbance=1.0,
                       disturbance_time_s=t_d)
    reg_m = disturbance_metrics(reg.time_s, reg.y, setpoint=0.0, disturbance_time_s=t_d)
    ax_y.plot(reg.time_s, reg.y, label=c.label_best + " (the PI on the error is identical here)")
    ax_y.axhline(0.0, color="k", lw=0.6)
    ax_y.set_ylabel("y")
    ax_y.set_title(f"Regulatory response: unit step disturbance at the plant input, t = {t_d:g} s")
    ax_y.legend(loc="upper right", fontsize=8)
    if c.missing:
        ax_y.text(0.98, 0.6, f"not plotted (formula not found):\n{c.missing}",
                  transform=ax_y.transAxes, ha="right", va="top", fontsize=8, color="0.35")
    ax_u.plot(reg.time_s, reg.u)
    ax_u.set_ylabel("u")
    ax_u.set_xlabel("time (s)")
    path = c.out / "fig_regulatory.png"
    save_figure(fig, path)
    return path, reg_m


def _zeta_sweep(c: _Context) -> tuple[Path, list[dict[str, Any]]]:
    """3. Several zeta at fixed k."""
    from ipi_mav.control.analysis import max_stable_k
    from ipi_mav.control.tuning import tune_ipi

    fig, (ax,) = new_figure(1)
    k_fix = c.search.k
    zeta_rows: list[dict[str, Any]] = []
    for z in (0.5, 0.6, 0.7, 0.8, 1.0):
        if k_fix >= max_stable_k(c.model, zeta=z):
            zeta_rows.append({"zeta": z, "k": k_fix, "stable": False})
            continue
        t = tune_ipi(c.model, zeta=z, k=k_fix)
        run = simulate_ipi(c.model, t.kc, t.ti_s, dt_s=c.dt_s)
        m = step_metrics(run.time_s, run.y, setpoint=1.0)
        zeta_rows.append({"zeta": z, "k": k_fix, "stable": True, **metric_json(m)})
        ax.plot(run.time_s, run.y, label=f"zeta = {z:g}")
    ax.axhline(1.0, color="k", lw=0.6)
    ax.set_title(f"Responses for several zeta, k = {k_fix:.3f} fixed")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("y")
    ax.legend(fontsize=8)
    path = c.out / "fig_zeta_sweep.png"
    save_figure(fig, path)
    return path, zeta_rows


def _k_sweep(c: _Context) -> tuple[Path, list[dict[str, Any]]]:
    """4. Several k at fixed zeta."""
    from ipi_mav.control.analysis import max_stable_k
    from ipi_mav.control.tuning import tune_ipi

    fig, (ax,) = new_figure(1)
    z_fix = c.search.zeta
    k_rows: list[dict[str, Any]] = []
    k_max = max_stable_k(c.model, zeta=z_fix)
    for k in (0.5, 1.0, 1.5, 2.0, 2.5):
        if k >= k_max:
            k_rows.append({"zeta": z_fix, "k": k, "stable": False})
            continue
        t = tune_ipi(c.model, zeta=z_fix, k=k)
        run = simulate_ipi(c.model, t.kc, t.ti_s, dt_s=c.dt_s)
        m = step_metrics(run.time_s, run.y, setpoint=1.0)
        k_rows.append({"zeta": z_fix, "k": k, "stable": True, **metric_json(m)})
        ax.plot(run.time_s, run.y, label=f"k = {k:g}")
    ax.axhline(1.0, color="k", lw=0.6)
    ax.set_title(f"Responses for several k, zeta = {z_fix:.3f} fixed (max stable k = {k_max:.2f})")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("y")
    ax.legend(fontsize=8)
    path = c.out / "fig_k_sweep.png"
    save_figure(fig, path)
    return path, k_rows


def _dead_time_mismatch(c: _Context) -> tuple[Path, dict[str, Any]]:
    """5. Modelled vs real dead time: tuned on d = 6 s, run on other real dead times."""
    from ipi_mav.control.analysis import loop_margins

    kc, ti = c.search.kc, c.search.ti_s
    fig, (ax,) = new_figure(1)
    margins = loop_margins(c.model, kc=kc, ti_s=ti)
    d_rows: list[dict[str, Any]] = []
    for d_real in (3.0, 4.5, 6.0, 7.5, 9.0, 10.5):
        real = c.model.with_dead_time(d_real)
        stable = loop_margins(real, kc=kc, ti_s=ti).stable
        run = simulate_ipi(c.model, kc, ti, dt_s=c.dt_s, real_dead_time_s=d_real)
        m = step_metrics(run.time_s, run.y, setpoint=1.0)
        d_rows.append({"real_dead_time_s": d_real, "stable": stable, **metric_json(m)})
        label = f"real d = {d_real:g} s" + ("" if stable else " (unstable)")
        ax.plot(run.time_s, run.y, label=label)
    ax.axhline(1.0, color="k", lw=0.6)
    ax.set_title(
        f"Tuned for d = {c.model.dead_time_s:g} s ({c.label_best}); "
        f"critical d = {margins.critical_dead_time_s:.2f} s"
    )
    ax.set_xlabel("time (s)")
    ax.set_ylabel("y")
    ax.set_ylim(-0.2, 2.2)
    ax.legend(fontsize=8)
    path = c.out / "fig_dead_time_mismatch.png"
    save_figure(fig, path)
    return path, {"dead_time_mismatch": d_rows,
                  "critical_dead_time_s": margins.critical_dead_time_s,
                  "delay_margin_s": margins.delay_margin_s,
                  "phase_margin_deg": margins.phase_margin_deg}

