"""A bounded CPU load: one busy loop per core for a given time, then exit (issue 14 item 9).

For running the real-time tests on a loaded machine, as a user's CI might::

    python tools/busy_load.py --seconds 200 &
    python -m pytest -rs tests/test_link_loss_sitl.py tests/test_transport.py \
        -k "realtime or kernel"

Each loop is a child process ended by its own deadline (and by this process on Ctrl-C, by PID);
nothing outlives ``--seconds``.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys

_LOOP = "import time\nend = time.monotonic() + {s!r}\nwhile time.monotonic() < end:\n    pass\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=60.0, help="how long (default 60, max 3600)")
    p.add_argument("--loops", type=int, default=os.cpu_count() or 2,
                   help="busy loops (default: one per core)")
    args = p.parse_args(argv)
    if not 0.0 < args.seconds <= 3600.0 or not 1 <= args.loops <= 64:
        p.error("--seconds must be in (0, 3600] and --loops in [1, 64]")
    procs = [subprocess.Popen([sys.executable, "-c", _LOOP.format(s=args.seconds)])
             for _ in range(args.loops)]
    try:
        for proc in procs:
            proc.wait(timeout=args.seconds + 10.0)
    except (KeyboardInterrupt, subprocess.TimeoutExpired):
        for proc in procs:
            proc.kill()
            proc.wait(timeout=10.0)
        return 130
    print(f"busy_load: {args.loops} loops for {args.seconds:g} s ended", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
