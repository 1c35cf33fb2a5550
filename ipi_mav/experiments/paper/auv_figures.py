"""The AUV section's four figures (matplotlib's Agg canvas), like the paper's AUV figures.

* ``fig_auv_identification.png``: the 0.8 m/s stern-plane step, the tangent asymptote
  and the three identified models (paper Fig. "Approximating depth dynamics as an
  integrating process with dead-time"), their residuals, the stern plane and pitch;
* ``fig_auv_depth_step.png``: both flown cases' depth and stern plane (paper Fig. "Depth
  responses and corresponding stern plane displacement");
* ``fig_auv_states.png``: their pitch, pitch rate and heave (paper Fig. "Other parameters
  comprising the depth dynamics of the AUV");
* ``fig_auv_kp_d_vs_speed.png``: Kp(u), d(u) and the lag T(u) of every method.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from ipi_mav.experiments.paper.figures import new_figure, save_figure

__all__ = ["draw_auv_figures"]

_STYLES = {"tangent": "--", "ipdt-lsq": ":", "ipdt-lag": "-."}


def draw_auv_figures(out: Path, ident: dict[float, Any], speed_m_s: float, paper_kp: float,
                     flights: list[tuple[Any, Path]], *, setpoint_m: float) -> list[Path]:
    """Draw the four figures into ``out``; ``flights``: (case, its run.csv) pairs."""
    import matplotlib

    matplotlib.use("Agg")
    runs = [(c, _read_run(p)) for c, p in flights]
    return [_identification(out, ident[speed_m_s]), _depth_step(out, runs, setpoint_m),
            _states(out, runs), _kp_d(out, ident, speed_m_s, paper_kp)]


def _read_run(path: Path) -> dict[str, Any]:
    data = np.genfromtxt(path, delimiter=",", names=True)
    return {name: np.asarray(data[name], dtype=np.float64) for name in data.dtype.names or ()}


def _identification(out: Path, res: Any) -> Path:
    fig, (ax, ax_r, ax_s) = new_figure(3)
    t = res.time_s
    y0 = float(np.interp(res.step_time_s, t, res.depth_m))
    ax.plot(t, res.depth_m - y0, "k", lw=1.8, label="6-DOF model")
    tan = res.tangent
    mask = t >= tan.intercept_time_s - 5.0
    ax.plot(t[mask], (tan.asymptote_offset_m + tan.steady_rate_m_s * t)[mask], color="0.5",
            lw=0.7, label="tangent (steady-slope asymptote)")
    post = t >= res.step_time_s
    for name, fit in res.fits.items():
        model = fit.response(t, y0=0.0, step=res.config.step_rad, step_time_s=res.step_time_s)
        lag = "" if fit.lag_s is None else f", T = {fit.lag_s:.2f} s"
        ax.plot(t, model, _STYLES[name], lw=1.2,
                label=f"{name}: Kp = {fit.kp:.4f}, d = {fit.dead_time_s:.2f} s{lag}")
        ax_r.plot(t[post], (res.depth_m - y0 - model)[post], _STYLES[name], lw=1.0,
                  label=f"{name} (rms {fit.fit_rmse:.2g} m)")
    ax.set_title(f"Stern-plane step {np.degrees(res.config.step_rad):.0f} deg at "
                 f"{res.config.speed_m_s:g} m/s: the IPDT models")
    ax.set_ylabel("depth change (m, down +)")
    ax.legend(fontsize=7, loc="upper left")
    ax_r.axhline(0.0, color="0.6", lw=0.6)
    ax_r.set_ylabel("residual (m)")
    ax_r.legend(fontsize=7, loc="lower left", ncol=3)
    ax_s.plot(t, np.degrees(res.stern_rad), label="stern plane")
    ax_s.plot(t, np.degrees(res.pitch_rad), "--", label="pitch")
    ax_s.set_ylabel("deg")
    ax_s.set_xlabel("time (s)")
    ax_s.legend(fontsize=7)
    path = out / "fig_auv_identification.png"
    save_figure(fig, path)
    return path


def _depth_step(out: Path, runs: list[tuple[Any, dict[str, Any]]], setpoint_m: float) -> Path:
    fig, (ax, ax_s) = new_figure(2)
    for case, run in runs:
        ax.plot(run["time_s"], run["true_depth_m"], label=case.label)
        ax_s.plot(run["time_s"], np.degrees(run["stern_rad"]), label=case.label)
    ax.plot(runs[0][1]["time_s"], runs[0][1]["setpoint_m"], "k", lw=0.6, label="setpoint")
    ax.axhline(setpoint_m, color="0.7", lw=0.5)
    ax.invert_yaxis()
    ax.set_ylabel("depth (m)")
    ax.set_title("NPS AUV II, 0.8 m/s, I + PI (zeta = 0.7, wn = 0.03): 10 m depth step")
    ax.legend(fontsize=8, loc="lower right")
    ax_s.set_ylabel("stern plane (deg)")
    ax_s.set_xlabel("time (s)")
    ax_s.legend(fontsize=8)
    path = out / "fig_auv_depth_step.png"
    save_figure(fig, path)
    return path


def _states(out: Path, runs: list[tuple[Any, dict[str, Any]]]) -> Path:
    fig, axes = new_figure(3)
    for case, run in runs:
        t = run["time_s"]
        axes[0].plot(t, np.degrees(run["pitch_rad"]), label=case.label)
        axes[1].plot(t, np.degrees(run["pitch_rate_rad_s"]), label=case.label)
        axes[2].plot(t, run["heave_m_s"], label=case.label)
    for ax, name in zip(axes, ("pitch theta (deg)", "pitch rate q (deg/s)", "heave w (m/s)"),
                        strict=True):
        ax.set_ylabel(name)
        ax.grid(alpha=0.3)
    axes[0].set_title("The depth dynamics' other states")
    axes[0].legend(fontsize=8)
    axes[2].set_xlabel("time (s)")
    path = out / "fig_auv_states.png"
    save_figure(fig, path)
    return path


def _kp_d(out: Path, ident: dict[float, Any], speed_m_s: float, paper_kp: float) -> Path:
    fig, (ax_k, ax_d) = new_figure(2)
    speeds = sorted(ident)
    methods = list(ident[speeds[0]].fits)
    for m in methods:
        kp = [ident[u].fits[m].kp for u in speeds]
        ax_k.plot(speeds, kp, _STYLES[m], marker="o", label=m)
        (line,) = ax_d.plot(speeds, [ident[u].fits[m].dead_time_s for u in speeds], _STYLES[m],
                            marker="o", label=f"{m}: d")
        lags = [ident[u].fits[m].lag_s for u in speeds]
        if all(lag is not None for lag in lags):
            ax_d.plot(speeds, lags, _STYLES[m], marker="s", color=line.get_color(),
                      label=f"{m}: T (lag)")
    ax_k.plot([speed_m_s], [paper_kp], "k*", ms=10, label=f"paper: Kp = {paper_kp}")
    ax_k.set_yscale("log")
    ax_k.set_ylabel("Kp (m/s per rad)")
    ax_k.set_title("Identified models against the surge speed (2 deg stern-plane step)")
    ax_k.legend(fontsize=8)
    ax_k.grid(alpha=0.3, which="both")
    ax_d.set_ylabel("d, T (s)")
    ax_d.set_xlabel("surge speed u (m/s)")
    ax_d.legend(fontsize=7, ncol=2)
    ax_d.grid(alpha=0.3)
    path = out / "fig_auv_kp_d_vs_speed.png"
    save_figure(fig, path)
    return path
