"""``ipi-mav bench``: how fast the loops run on this machine (issue 8).

Measures, in one run and with medians and spread over repeated trials: the raw
UDP round trip between two processes, the lockstep loop (sim + autopilot over
UDP, NPS AUV II, 100 Hz) and its cycle as a multiple of that floor, the same
cores in one process, the model step and codec costs, the autopilot's
processing latency, real-time pacing and link-emulator delay errors, sweep
throughput with 1 and 2 workers, and each process's peak memory. Prints a
table, or JSON with ``--json`` (``--out FILE`` also writes the JSON, atomically).
The full run takes about two minutes (126 s on a quiet 2-vCPU AMD EPYC); ``--quick``
about half a minute.
The machine's load changes the figures: compare medians and ratios of one run.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

__all__ = ["add_parser", "run"]


def add_parser(subparsers: Any) -> None:
    """Register ``ipi-mav bench``."""
    p = subparsers.add_parser(
        "bench", help="benchmark the loops (lockstep RTF vs the raw UDP floor, ...)",
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--json", action="store_true", help="print JSON instead of the table")
    p.add_argument("--quick", action="store_true",
                   help="fewer trials and shorter runs (about 30 s; for tests)")
    p.add_argument("--trials", type=int, default=None, metavar="N",
                   help="repeated trials (default 5, --quick 2)")
    p.add_argument("--out", type=Path, default=None, metavar="FILE",
                   help="also write the JSON result to FILE (atomically)")
    p.add_argument("--markdown", type=Path, default=None, metavar="FILE",
                   help="also write the figures as a Markdown table to FILE (atomically)")
    p.add_argument("--no-progress", action="store_true", help="no progress notes on stderr")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run the benchmark; print the table or JSON."""
    from dataclasses import replace

    from ipi_mav.experiments.bench import (
        BenchConfig,
        format_markdown,
        format_table,
        run_bench,
        to_json,
    )
    from ipi_mav.fileio import atomic_write_text
    from ipi_mav.pathcheck import check_output_file

    cfg = BenchConfig.quick_config() if args.quick else BenchConfig()
    if args.trials is not None:
        cfg = replace(cfg, trials=args.trials)

    for opt, path in (("--out", args.out), ("--markdown", args.markdown)):
        # refuse an unwritable destination before minutes of benchmarking, not after
        if path is not None:
            check_output_file(path, opt)

    def note(text: str) -> None:
        print(f"ipi-mav bench: {text} ...", file=sys.stderr, flush=True)

    res = run_bench(cfg, progress=None if args.no_progress else note)
    text = to_json(res)
    if args.out is not None:
        atomic_write_text(args.out, text)
    if args.markdown is not None:
        atomic_write_text(args.markdown, format_markdown(res))
    print(text if args.json else format_table(res), end="" if args.json else "\n")
    return 0
