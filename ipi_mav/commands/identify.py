"""``ipi-mav identify``: the paper's open-loop stern-plane step test on the NPS AUV II.

From level trim at depth, with the surge speed held, the stern planes step by 2°
(0.03491 rad); the depth response is fitted by an IPDT model ``Kp e^{-ds}/s`` with
the tangent method (Kp = steady dive rate per radian, d = where the steady-slope
asymptote crosses the initial depth) and cross-checked by a least-squares fit.

Examples::

    ipi-mav identify                              # 0.8 m/s, 2 deg: Kp and d
    ipi-mav identify --speeds 0.5,0.8,1.0,1.5,2.0 # Kp(u), d(u) table
    ipi-mav identify --json --plot ident.png      # machine output and the figure
    ipi-mav identify --method ipdt-lag --json     # one model: integrator + lag + dead time

Methods (``--method``): ``tangent`` (the paper's construction, the default headline),
``ipdt-lsq`` (Kp e^(-ds)/s by least squares over the record), ``ipdt-lag``
(Kp e^(-Ls)/(s (Ts + 1)) by least squares); each reports its RMS residual and the
record length it used.

See ``docs/identify.md`` for the method, the numbers and the comparison with the
paper's Kp = 0.7918.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

__all__ = ["add_parser", "plot_identification", "run"]

_PAPER_KP = 0.7918


def add_parser(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Register the ``identify`` subcommand."""
    p = subparsers.add_parser(
        "identify",
        help="open-loop stern-plane step on the NPS AUV II; fit Kp, d of an IPDT model",
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--speed", type=float, default=0.8, metavar="M_S",
                   help="held surge speed, m/s (default 0.8, the paper's)")
    p.add_argument("--speeds", type=str, default=None, metavar="U1,U2,...",
                   help="comma-separated speeds, m/s: one test per speed (overrides --speed)")
    step = p.add_mutually_exclusive_group()
    step.add_argument("--step-rad", type=float, default=None, metavar="RAD",
                      help="stern-plane step, rad (default 0.03491 = 2 deg)")
    step.add_argument("--step-deg", type=float, default=None, metavar="DEG",
                      help="stern-plane step, degrees")
    p.add_argument("--duration", type=float, default=200.0, metavar="SECONDS",
                   help="record length after the step, s (default 200: the dive rate is "
                        "steady over the last 50 s from 0.5 to 2 m/s)")
    p.add_argument("--steady-window", type=float, default=50.0, metavar="SECONDS",
                   help="end window whose slope is the steady dive rate, s (default 50)")
    p.add_argument("--depth", type=float, default=20.0, metavar="M",
                   help="trim depth, m (default 20)")
    p.add_argument("--json", action="store_true",
                   help="print a JSON list, one object per speed (speed_m_s, kp, dead_time_s, "
                        "fits and their quality)")
    p.add_argument("--method", choices=("tangent", "ipdt-lsq", "ipdt-lag"), default=None,
                   help="report one identified model: with --json a list of {method, kp, "
                        "dead_time_s, lag_s, fit_rmse, r_squared, record_s} per speed")
    p.add_argument("--plot", type=Path, default=None, metavar="FILE",
                   help="draw the response(s) and the fitted models to this image file")
    p.add_argument("--schedule-out", type=Path, default=None, metavar="FILE.json",
                   help="write the speeds' Kp, d as a gain-scheduling table "
                        "(ipi_mav.control.schedule; speeds where Kp <= 0 only locate the "
                        "stern plane's reversal; see docs/gain-scheduling.md)")
    p.set_defaults(func=run)


def _parse_speeds(args: argparse.Namespace) -> list[float]:
    from ipi_mav.errors import ConfigError

    if args.speeds is None:
        return [float(args.speed)]
    out: list[float] = []
    for item in args.speeds.split(","):
        item = item.strip()
        if not item:
            continue
        try:
            out.append(float(item))
        except ValueError:
            raise ConfigError(f"--speeds: {item!r} is not a number; give e.g. "
                              "--speeds 0.5,0.8,1.0") from None
    if not out:
        raise ConfigError("--speeds is empty; give e.g. --speeds 0.5,0.8,1.0")
    return out


def _step_rad(args: argparse.Namespace) -> float:
    if args.step_deg is not None:
        return math.radians(float(args.step_deg))
    if args.step_rad is not None:
        return float(args.step_rad)
    return 0.03491


def plot_identification(results: list[Any], path: Path) -> None:
    """Draw depth response, tangent asymptote and LS model (top) and stern plane and pitch
    (bottom) for each result, like the paper's identification figure; write atomically."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fig, (ax1, ax3, ax2) = plt.subplots(3, 1, figsize=(8.0, 9.0), sharex=True,
                                        gridspec_kw={"height_ratios": [2.0, 1.0, 1.0]})
    styles = {"tangent": "--", "ipdt-lsq": ":", "ipdt-lag": "-."}
    for res in results:
        t = res.time_s
        y0 = float(np.interp(res.step_time_s, t, res.depth_m))
        u = res.config.speed_m_s
        (line,) = ax1.plot(t, res.depth_m - y0, lw=1.8, label=f"model, u = {u:g} m/s")
        tan = res.tangent
        asym = tan.asymptote_offset_m + tan.steady_rate_m_s * t
        mask = t >= tan.intercept_time_s - 5.0
        ax1.plot(t[mask], asym[mask], "-", color=line.get_color(), lw=0.6, alpha=0.6)
        post = t >= res.step_time_s
        for name, fit in res.fits.items():
            model = fit.response(t, y0=0.0, step=res.config.step_rad,
                                 step_time_s=res.step_time_s)
            lag = "" if fit.lag_s is None else f", T = {fit.lag_s:.3g} s"
            ax1.plot(t, model, styles[name], color=line.get_color(), lw=1.2,
                     label=f"{name}: Kp = {fit.kp:.4g}, d = {fit.dead_time_s:.3g} s{lag}, "
                           f"rms {fit.fit_rmse:.2g} m")
            ax3.plot(t[post], (res.depth_m - y0 - model)[post], styles[name],
                     color=line.get_color(), lw=1.0, label=f"{name} ({u:g} m/s)")
        ax2.plot(t, np.degrees(res.stern_rad), color=line.get_color(), lw=1.2)
        ax2.plot(t, np.degrees(res.pitch_rad), "--", color=line.get_color(), lw=1.0)
    ax1.axhline(0.0, color="0.6", lw=0.6)
    ax1.set_ylabel("depth change [m] (down +)")
    ax1.set_title(r"NPS AUV II: stern-plane step; $K_p e^{-ds}/s$ (tangent, LS) and "
                  r"$K_p e^{-Ls}/(s(Ts+1))$")
    ax1.legend(fontsize=6, loc="upper left")
    ax1.grid(alpha=0.3)
    ax3.axhline(0.0, color="0.6", lw=0.6)
    ax3.set_ylabel("residual [m]")
    ax3.legend(fontsize=6, loc="lower left", ncol=3)
    ax3.grid(alpha=0.3)
    ax2.set_ylabel("stern plane (—), pitch (--) [deg]")
    ax2.set_xlabel("time [s]")
    ax2.grid(alpha=0.3)
    fig.tight_layout()
    from ipi_mav.fileio import atomic_path

    try:
        with atomic_path(path) as tmp:
            fig.savefig(tmp, dpi=110, format=(path.suffix.lstrip(".") or "png"))
    finally:
        plt.close(fig)


def _print_method(results: list[Any], method: str) -> None:
    """The table of one method's model, one line per speed."""
    print(f"method {method}; Kp in m/s of depth rate per rad (depth positive down)")
    print(f"{'speed_m_s':>9} {'kp':>10} {'d_s':>7} {'lag_s':>7} {'rmse_m':>9} {'r2':>10} "
          f"{'record_s':>8}")
    for r in results:
        f = r.fits[method]
        lag = "-" if f.lag_s is None else f"{f.lag_s:.3f}"
        print(f"{r.config.speed_m_s:9.3g} {f.kp:10.5g} {f.dead_time_s:7.3f} {lag:>7} "
              f"{f.fit_rmse:9.2e} {f.r_squared:10.7f} {f.record_s:8.4g}")


def write_schedule(results: list[Any], path: Path, *, argv: str = "") -> None:
    """Write the identified ``Kp(u)``, ``d(u)`` as a gain schedule (``IpdtSchedule``).

    Rows with ``Kp <= 0`` (below the stern plane's reversal) are left out of the table;
    the reversal speed is where ``Kp`` crosses zero between the last such row and the
    first positive one (linear interpolation), 0 if no row is below it. The design
    speed is 0.8 m/s (the paper's, where the vehicle profile's Kp and d were identified)
    when the table covers it, else its first speed. ConfigError if fewer than two rows
    have ``Kp > 0``.
    """
    from ipi_mav.control.schedule import IpdtSchedule

    rows = sorted((r.config.speed_m_s, r.kp, r.dead_time_s) for r in results)
    good = [row for row in rows if row[1] > 0.0]
    below = [row for row in rows if row[1] <= 0.0 and (not good or row[0] < good[0][0])]
    reversal = 0.0
    if below and good:
        (u1, k1, _), (u2, k2, _) = below[-1], good[0]
        reversal = u1 + (u2 - u1) * (-k1) / (k2 - k1)
    speeds = [row[0] for row in good]
    design = 0.8 if speeds and speeds[0] <= 0.8 <= speeds[-1] else (speeds or [0.0])[0]
    text = argv or "ipi-mav identify --speeds " + ",".join(f"{r[0]:g}" for r in rows)
    IpdtSchedule(speeds_m_s=tuple(speeds), kp_m_s_per_rad=tuple(r[1] for r in good),
                 dead_time_s=tuple(r[2] for r in good), design_speed_m_s=design,
                 reversal_speed_m_s=reversal,
                 source=f"{text} --step-rad {results[0].config.step_rad!r} (sim.identify, "
                        "tangent fit, held surge)").write(path)


def run(args: argparse.Namespace) -> int:
    """Run the step test(s), print the table or JSON, optionally draw the figure."""

    speeds = _parse_speeds(args)
    step = _step_rad(args)
    for opt, path in (("--plot", args.plot), ("--schedule-out", args.schedule_out)):
        if path is not None:  # before the step tests, not after them
            from ipi_mav.pathcheck import check_output_file

            check_output_file(path, opt)

    from sim.identify import IdentifyConfig, identify_ipdt

    configs = [IdentifyConfig(speed_m_s=u, step_rad=step, duration_s=args.duration,
                              steady_window_s=args.steady_window, initial_depth_m=args.depth)
               for u in speeds]  # validate every speed before running any
    results = [identify_ipdt(cfg) for cfg in configs]
    for res in results:
        if not res.steady:
            print(f"ipi-mav identify: warning: at {res.config.speed_m_s:g} m/s the dive rate "
                  f"still changed by {100 * res.tangent.slope_change:.2g} % between the last "
                  "two windows; lengthen --duration", file=sys.stderr)
    if args.plot is not None:
        plot_identification(results, args.plot)
    if args.schedule_out is not None:
        write_schedule(results, args.schedule_out, argv=getattr(args, "argv_text", ""))
    if args.json:
        rows = ([r.method_dict(args.method) for r in results] if args.method is not None
                else [r.to_dict() for r in results])
        print(json.dumps(rows, indent=2))
        return 0
    if args.method is not None:
        _print_method(results, args.method)
        return 0
    print(f"stern-plane step {step:.5g} rad ({math.degrees(step):.3g} deg), surge held; "
          "Kp in m/s of depth rate per rad (depth positive down)")
    print(f"{'speed_m_s':>9} {'kp':>10} {'d_s':>7} {'kp_ls':>10} {'d_ls_s':>7} "
          f"{'rms_ls_m':>9} {'r2_ls':>8} {'steady':>6}")
    for r in results:
        ls = r.least_squares
        print(f"{r.config.speed_m_s:9.3g} {r.kp:10.5g} {r.dead_time_s:7.3f} {ls.kp:10.5g} "
              f"{ls.dead_time_s:7.3f} {ls.rms_residual_m:9.2e} {ls.r_squared:8.5f} "
              f"{'yes' if r.steady else 'NO':>6}")
    if any(abs(r.config.speed_m_s - 0.8) < 1e-9 for r in results):
        print(f"paper (Kadam, 0.8 m/s): Kp = {_PAPER_KP}; see docs/identify.md for the comparison")
    if args.plot is not None:
        print(f"figure: {args.plot}")
    return 0
