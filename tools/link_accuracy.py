"""Delay accuracy of the ``ipi-mav link`` emulator in real time (:mod:`ipi_mav.link.accuracy`).

The code lives in the package (the bench reuses it); this script is its command line.
"""

from __future__ import annotations

import sys

from ipi_mav.link.accuracy import main

if __name__ == "__main__":
    sys.exit(main())
