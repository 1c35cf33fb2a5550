"""Instructions per lockstep exchange of the in-process flight, counted by callgrind.

A load-independent measure of what one exchange costs (sim step, autopilot, MAVLink
bytes both ways, the router): on a VM whose speed swings by 2x from minute to minute
(the bench's codec micro-benchmark measured 9.5 and 4.8 us for the same encode 4 minutes
apart on one 2-vCPU AMD EPYC), wall-clock A/B runs cannot resolve a few per cent; the
instruction count can. Runs ``valgrind --tool=callgrind`` on a child interpreter twice,
flying the bench's in-process trial (``ipi_mav.experiments.bench.inprocess``) for 0 s and
for ``--sim-s`` after the same warm-up, and divides the difference by the exchanges.

Compare two trees by pointing ``PYTHONPATH`` at each::

    PYTHONPATH=/path/to/old python tools/exchange_instructions.py --backend numba
    PYTHONPATH=$PWD python tools/exchange_instructions.py --backend numba

Needs valgrind; takes a few minutes (the interpreter's start-up runs under it twice).
"""

from __future__ import annotations

import argparse
import re
import shutil
import subprocess
import sys

_CHILD = """
import sys
sim_s, backend, codec = float(sys.argv[1]), sys.argv[2], sys.argv[3] == "codec"
try:
    from ipi_mav.experiments.bench.inprocess import _inprocess_trial
except ImportError:  # a tree from before the bench package
    from ipi_mav.bench import _inprocess_trial
_inprocess_trial(1.0, codec=codec, seed=0, model_backend=backend)  # warm-up (numba: cache)
if sim_s > 0:
    _inprocess_trial(sim_s, codec=codec, seed=1, model_backend=backend)
"""
_RATE_HZ = 100.0  # the bench's exchange rate


def instructions(sim_s: float, backend: str, mode: str, timeout_s: float) -> int:
    """Instructions callgrind collected for one child flying ``sim_s`` after the warm-up."""
    argv = ["valgrind", "--tool=callgrind", "--callgrind-out-file=/dev/null",
            sys.executable, "-c", _CHILD, repr(sim_s), backend, mode]
    done = subprocess.run(argv, capture_output=True, text=True, timeout=timeout_s, check=False)
    found = re.search(r"Collected : (\d+)", done.stderr)
    if done.returncode != 0 or found is None:
        tail = done.stderr.strip().splitlines()[-3:]
        raise SystemExit(f"exchange_instructions: the child failed ({done.returncode}): "
                         f"{' | '.join(tail)}")
    return int(found.group(1))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n", 1)[0])
    p.add_argument("--backend", choices=("numba", "python"), default="numba",
                   help="the sim's model step (default numba)")
    p.add_argument("--mode", choices=("codec", "direct"), default="codec",
                   help="codec: MAVLink bytes both ways (the bench's inprocess_rtf); "
                        "direct: message objects")
    p.add_argument("--sim-s", type=float, default=10.0, help="sim time counted [s]")
    p.add_argument("--timeout-s", type=float, default=1800.0, help="per child [s]")
    args = p.parse_args(argv)
    if shutil.which("valgrind") is None:
        print("exchange_instructions: valgrind is not installed: install it "
              "(apt install valgrind) and run again", file=sys.stderr)
        return 2
    if not 1.0 <= args.sim_s <= 600.0:
        print(f"exchange_instructions: --sim-s {args.sim_s:g} is out of range: use 1..600",
              file=sys.stderr)
        return 2
    base = instructions(0.0, args.backend, args.mode, args.timeout_s)
    total = instructions(args.sim_s, args.backend, args.mode, args.timeout_s)
    exchanges = round(args.sim_s * _RATE_HZ)
    print(f"{args.backend} {args.mode}: {(total - base) / exchanges:.0f} instructions per "
          f"exchange ({exchanges} exchanges)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
