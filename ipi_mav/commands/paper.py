"""``ipi-mav paper``: regenerate the paper's Table and figures on ``0.0506 e^{-6s}/s``.

Example::

    ipi-mav paper --out results/paper

writes ``table.csv``, ``table.md``, ``table.json``, ``search.csv`` and five PNG
figures into ``results/paper`` (created if missing), then the AUV section (``auv.*``,
``auv_identification.csv``, four ``fig_auv_*.png``, the flights in ``auv_runs/``;
``--no-auv`` skips it) and prints a summary. See
:mod:`ipi_mav.experiments.paper` and ``docs/paper.md`` for what is computed and how.
"""

from __future__ import annotations

import argparse
import sys

__all__ = ["add_parser", "run"]


def add_parser(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Register the ``paper`` subcommand."""
    parser = subparsers.add_parser(
        "paper",
        help="regenerate the paper's Table and figures (IPDT benchmark 0.0506 e^(-6s)/s)",
        description=(
            "Simulate Kadam's I + PI controller on the benchmark 0.0506 e^(-6s)/s, search the "
            "zeta and k that reproduce the paper's I + PI row, and write the Table "
            "(ours / paper / difference) as CSV, Markdown and JSON plus the paper's figures "
            "as PNG. Peer rows whose tuning formula is not available are reported as such."
        ),
    )
    parser.add_argument("--out", required=True, metavar="DIR",
                        help="output directory (created if missing)")
    parser.add_argument("--quick", action="store_true",
                        help="coarse zeta/k search and 0.1 s simulation step, and a short "
                             "AUV section (two speeds, 120 s flights): a fast check")
    parser.add_argument("--no-auv", action="store_true",
                        help="skip the AUV section (identification, the paper's and the "
                             "identified Kp flown on the 6-DOF NPS AUV II, Kp(u) and d(u))")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run ``ipi-mav paper``; return the exit code (0)."""
    from ipi_mav.experiments.paper import format_summary, run_paper
    from ipi_mav.pathcheck import check_output_dir

    check_output_dir(args.out, "--out")

    report = run_paper(
        args.out,
        quick=args.quick,
        dt_s=0.1 if args.quick else 0.02,
        progress=lambda msg: print(f"ipi-mav paper: {msg} ...", file=sys.stderr),
        auv=not args.no_auv,
    )
    print(format_summary(report))
    return 0
