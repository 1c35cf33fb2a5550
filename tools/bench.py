"""Thin wrapper: ``python tools/bench.py [--json] [--quick]`` is ``ipi-mav bench``.

See :mod:`ipi_mav.experiments.bench` for what is measured and how.
"""

from __future__ import annotations

import sys

from ipi_mav.cli import main

if __name__ == "__main__":
    raise SystemExit(main(["bench", *sys.argv[1:]]))
