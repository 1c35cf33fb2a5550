"""``ipi-mav sweep``: latency-vs-performance experiments, measured beside theory.

Examples::

    ipi-mav sweep --set vehicle=ipdt --set link_delay_s=0,2,4,8 --out runs/lat
    ipi-mav sweep --grid grid.toml --out runs/lat --workers 2
    ipi-mav sweep --grid grid.toml --out runs/lat --scheduler tcp://127.0.0.1:8786
    ipi-mav sweep --plot runs/lat            # draw runs/lat/sweep.png
    ipi-mav sweep --plot runs/rt runs/lat    # both sweeps in one figure, runs/rt/sweep.png

Each point is one ``ipi-mav run`` on its own free ports (with the link emulator
between autopilot and simulator when the point has a link delay, jitter or
loss). ``OUT/results.csv`` and ``OUT/results.json`` are rewritten after every
point; a rerun with the same ``--out`` skips the points already done (and runs
the failed ones again). Axes: ``--list-axes``. Exit 0 when every point ran, 1
when some failed (their rows carry the error), 2 on bad input.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

__all__ = ["add_parser", "run"]


def add_parser(subparsers: Any) -> None:
    """Register ``ipi-mav sweep``."""
    p = subparsers.add_parser(
        "sweep", help="latency experiments: a grid of runs, measured vs predicted",
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--set", action="append", default=[], metavar="AXIS=V1,V2,...",
                   dest="set_items", help="an axis and its values (repeatable; overrides --grid)")
    p.add_argument("--grid", type=Path, default=None, metavar="FILE",
                   help="TOML file with a [grid] table of axis = value or [values]")
    p.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help="results directory (results.csv, results.json, points/KEY/)")
    p.add_argument("--workers", type=int, default=None, metavar="N",
                   help="local worker processes (default: the usable cores; 1: in-process)")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="run the points on this Dask distributed scheduler instead "
                        "(needs pip install 'ipi-mav[dask]')")
    p.add_argument("--plot", type=Path, nargs="+", default=None, metavar="DIR",
                   help="draw DIR/sweep.png from DIR/results.json (after the sweep if --out "
                        "is given too); with several DIRs, all their rows in one figure, "
                        "written to the first DIR")
    p.add_argument("--plots", action="store_true",
                   help="also draw each point's run.png (off by default: it costs a large "
                        "share of a short point's time)")
    p.add_argument("--executor", choices=("auto", "processes"), default="auto",
                   help="auto (default): lockstep points in-process (the sim, link and "
                        "autopilot cores, MAVLink bytes, no sockets: byte-identical results, "
                        "one CPU per point), real-time points as programs; processes: every "
                        "point as `ipi-mav run` does it (sim, autopilot, link as processes "
                        "over UDP; adds the measured UDP round trip to the results)")
    p.add_argument("--no-progress", action="store_true", help="no progress line on stderr")
    p.add_argument("--list-axes", action="store_true", help="list the axes and exit")
    p.set_defaults(func=run)


def _fmt(v: Any, spec: str = ".3g") -> str:
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "NO"
    if isinstance(v, float):
        return format(v, spec)
    return str(v)


def _print_table(rows: list[dict[str, Any]]) -> None:
    head = (f"{'key':16} {'vehicle':7} {'mode':8} {'link_s':>7} {'dead_s':>7} {'stable':>6} "
            f"{'pred':>5} {'ovs_%':>7} {'pred':>7} {'settl_s':>8} {'pred':>8} {'iae':>8} "
            f"{'pred':>8}  status")
    print(head)
    for r in rows:
        status = r.get("status", "")
        if status != "ok":
            status = f"{status}: {str(r.get('error', ''))[:60]}"
        print(f"{r.get('key', ''):16} {r.get('vehicle', ''):7} {r.get('mode', ''):8} "
              f"{_fmt(r.get('link_delay_s')):>7} {_fmt(r.get('dead_time_s'), '.4g'):>7} "
              f"{_fmt(r.get('stable')):>6} {_fmt(r.get('pred_stable')):>5} "
              f"{_fmt(r.get('overshoot_pct')):>7} {_fmt(r.get('pred_overshoot_pct')):>7} "
              f"{_fmt(r.get('settling_s')):>8} {_fmt(r.get('pred_settling_s')):>8} "
              f"{_fmt(r.get('iae')):>8} {_fmt(r.get('pred_iae')):>8}  {status}")


def _check_options(args: argparse.Namespace) -> None:
    from ipi_mav.errors import ConfigError

    if args.out is None and args.plot is None:
        raise ConfigError("give --out DIR to run a sweep (with --set/--grid), or --plot DIR "
                          "to draw an earlier one")
    if args.out is None and (args.set_items or args.grid is not None):
        raise ConfigError("--set/--grid need --out DIR for the results")
    if args.workers is not None and args.workers < 1:
        raise ConfigError(f"--workers {args.workers}: must be >= 1")
    if args.workers is not None and args.scheduler is not None:
        raise ConfigError("--workers and --scheduler are exclusive: the cluster has its own "
                          "workers")


def _print_boundaries(rows: list[dict[str, Any]]) -> None:
    from ipi_mav.experiments.sweep import stability_boundary

    bounds = [*stability_boundary(rows), *stability_boundary(rows, loop="heading")]
    for b in bounds:
        what = "boundary" if b["loop"] == "depth" else "heading boundary"
        if b["estimate"] is None:
            verdict = "all stable" if b["all_stable"] else (
                "all unstable" if b["all_unstable"] else "no stable->unstable transition")
            print(f"{what}: {verdict} over the swept link delays "
                  f"(predicted {_fmt(b['predicted'], '.4g')} s)")
            continue
        rel = b["rel_error"]
        print(f"{what}: stable at {b['stable_below']:g} s, unstable at "
              f"{b['unstable_from']:g} s of link delay; estimate {b['estimate']:.3g} s, "
              f"predicted {_fmt(b['predicted'], '.4g')} s"
              + ("" if rel is None else f" ({100 * rel:+.1f} %)"))


def _run_grid(args: argparse.Namespace) -> int:
    """Fly the grid of ``--set``/``--grid`` into ``--out``; 1 if a point failed."""
    from ipi_mav.errors import ConfigError
    from ipi_mav.experiments.sweep import SweepGrid, load_grid_toml, parse_set, run_sweep

    grid = load_grid_toml(args.grid) if args.grid is not None else SweepGrid()
    grid = grid.merged(parse_set(args.set_items))
    if not grid.axes:
        raise ConfigError("empty grid: give --set AXIS=V1,V2,... or --grid FILE "
                          "(ipi-mav sweep --list-axes lists the axes)")
    points = grid.points()  # validates every point before anything runs
    from ipi_mav.pathcheck import check_output_dir

    check_output_dir(args.out, "--out")
    print(f"ipi-mav sweep: {len(points)} points -> {args.out}", file=sys.stderr)
    executor = None
    if args.executor == "processes":
        import functools

        from ipi_mav.experiments.sweep import run_point_sitl

        executor = functools.partial(run_point_sitl, plot=args.plots)
    result = run_sweep(grid, args.out, executor=executor, workers=args.workers,
                       scheduler=args.scheduler,
                       progress=None if args.no_progress else sys.stderr,
                       plots=args.plots)
    keys = [p.key() for p in points]
    rows = [result.rows[k] for k in keys if k in result.rows]
    _print_table(rows)
    _print_boundaries(rows)
    failed = len([r for r in rows if r.get("status") != "ok"])
    print(f"results: {result.csv_path} ({result.ran} ran, {result.skipped} skipped, "
          f"{failed} failed)")
    return 1 if failed else 0


def _plot(args: argparse.Namespace) -> None:
    from ipi_mav.errors import ConfigError
    from ipi_mav.experiments.sweep_plot import plot_results

    if len(args.plot) == 1:
        path = plot_results(args.plot[0])
    else:
        from ipi_mav.experiments.sweep import SweepResult
        from ipi_mav.experiments.sweep_plot import plot_sweep

        rows = [r for d in args.plot for r in SweepResult.load(d).rows.values()]
        if not rows:
            raise ConfigError(f"no sweep results in {', '.join(map(str, args.plot))}; "
                              "run a sweep with --out first")
        path = plot_sweep(rows, args.plot[0] / "sweep.png")
    print(f"plot: {path}")


def run(args: argparse.Namespace) -> int:
    """Run the sweep and/or draw its plot; 0 if every point ran, 1 if some failed."""
    from ipi_mav.experiments.sweep import AXES

    if args.list_axes:
        for axis in AXES.values():
            print(f"{axis.name:18} {axis.help}; {axis.valid()}")
        return 0
    _check_options(args)
    code = _run_grid(args) if args.out is not None else 0
    if args.plot is not None:
        _plot(args)
    return code
