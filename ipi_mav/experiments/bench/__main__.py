"""``python -m ipi_mav.experiments.bench``: ``ipi-mav bench``, or the raw floor's echo child.

``--echo-child READY`` runs :func:`ipi_mav.experiments.bench.raw.echo_main` (the
child the bench starts itself); anything else is passed to ``ipi-mav bench``.
"""

from __future__ import annotations

import sys

if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "--echo-child":
        from ipi_mav.experiments.bench.raw import echo_main

        raise SystemExit(echo_main(sys.argv[2]))
    from ipi_mav.cli import main

    raise SystemExit(main(["bench", *sys.argv[1:]]))
