"""Instructions per lockstep exchange, counted by callgrind: the in-process flight, or
(``--processes``) the simulator and the autopilot as the processes ``ipi-mav run`` starts.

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

``--mode logs`` flies ``ipi_mav.experiments.inprocess.run_inprocess`` of the lockstep
spec below, with the programs' ``run.tlog``, ``run.csv`` and ``truth.csv`` (the bench's
``inprocess_logs_*``, the denominator of issue 19's CPU ratio), for 3 s and ``3 + --sim-s``.

``--processes`` flies the bench's lockstep setup (``ipi-mav run``'s RunSpec: the demo's
depth steps, seed 1, 100 Hz, the sim's default model unless ``--backend`` is given) with
each child interpreter under callgrind, for 3 s and for ``3 + --sim-s`` s, and prints
each process's difference per exchange (start-up and the end of the run cancel; the
stats file's timing lists grow with the flight and are counted). ``--no-spin`` sets
both programs' receive spin to 0 (a busy-poll's instructions count the wait, not the
work).

Needs valgrind; takes a few minutes (the interpreter's start-up runs under it twice).
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
import tempfile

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
# the children's (and their children's) string hashing fixed: with a random seed the
# interpreter's start-up and dict layouts vary by a few thousand instructions per run
_ENV = {**os.environ, "PYTHONHASHSEED": "0"}

_LOGS_CHILD = """
import pathlib, sys, tempfile
sim_s, backend = float(sys.argv[1]), sys.argv[2]
from ipi_mav.autopilot.schedule import parse_depth_steps
from ipi_mav.experiments.inprocess import run_inprocess
from ipi_mav.experiments.runner import RunSpec
spec = RunSpec(schedule=parse_depth_steps("0:20,5:30"), duration_s=sim_s, vehicle="npsauv",
               lockstep=True, seed=1, sim_rate_hz=100.0, model_backend=backend)
with tempfile.TemporaryDirectory() as out:
    run_inprocess(spec, pathlib.Path(out) / "run", plot=False)
"""

_PROCESSES_CHILD = """
import json, pathlib, sys
wrapper, work, sim_s, backend, spin = sys.argv[1:6]
sys.executable = wrapper  # the runner starts its children with sys.executable
try:
    from ipi_mav.experiments.runner import RunSpec, SitlProcesses
    from ipi_mav.autopilot.schedule import parse_depth_steps
except ImportError:  # a tree from before the restructure (no receive spin either)
    from ipi_mav.runner import RunSpec, SitlProcesses
    from ipi_mav.schedule import parse_depth_steps
    spin = "spin"
spin_args = {} if spin == "spin" else {"sim_args": ("--lockstep-spin-max-us", "0"),
                                        "autopilot_args": ("--spin-max-us", "0")}
spec = RunSpec(schedule=parse_depth_steps("0:20,5:30"), duration_s=float(sim_s),
               vehicle="npsauv", lockstep=True, seed=1, sim_rate_hz=100.0,
               model_backend=None if backend == "default" else backend,
               wall_timeout_s=3000.0, **spin_args)
procs = SitlProcesses(spec, pathlib.Path(work), duration_s=float(sim_s),
                      ready_timeout_s=900.0)
procs.start()
try:
    procs.wait_autopilot(3000.0)
    procs.wait_sim(600.0)
finally:
    procs.stop(**({"grace_s": 600.0} if "grace_s" in procs.stop.__code__.co_varnames else {}))
"""
_LEAD_S = 3.0  # the shorter flight of --processes [s of sim time]


def process_instructions(sim_s: float, backend: str, spin: bool,
                         timeout_s: float) -> dict[str, int]:
    """Instructions callgrind collected in each child (``sim``, ``autopilot``) of one
    lockstep flight of ``sim_s``."""
    import stat
    from pathlib import Path

    with tempfile.TemporaryDirectory(prefix="exchange-instr-") as tmp:
        out = Path(tmp) / "cg"
        out.mkdir()
        wrapper = Path(tmp) / "python-under-callgrind"
        wrapper.write_text("#!/bin/sh\nexec valgrind --tool=callgrind "
                           f"--callgrind-out-file={out}/cg.%p {sys.executable} \"$@\"\n")
        wrapper.chmod(wrapper.stat().st_mode | stat.S_IXUSR)
        argv = [sys.executable, "-c", _PROCESSES_CHILD, str(wrapper), str(Path(tmp) / "run"),
                repr(sim_s), backend, "spin" if spin else "nospin"]
        done = subprocess.run(argv, capture_output=True, text=True, timeout=timeout_s,
                              check=False, cwd=tmp, env=_ENV)  # (see instructions())
        counts: dict[str, int] = {}
        for f in out.iterdir():
            text = f.read_text(errors="replace")
            cmd = re.search(r"^cmd: (.*)$", text, re.M)
            total = re.search(r"^totals: (\d+)", text, re.M)
            if cmd is None or total is None:
                continue
            line = cmd.group(1)
            # (the autopilot is pre-started: its command line names its modules)
            role = ("sim" if " ipi_mav sim " in f" {line} "
                    else "autopilot" if "autopilot" in line else "other")
            counts[role] = counts.get(role, 0) + int(total.group(1))
        if done.returncode != 0 or not {"sim", "autopilot"} <= counts.keys():
            tail = done.stderr.strip().splitlines()[-3:]
            raise SystemExit(f"exchange_instructions: the flight failed ({done.returncode}, "
                             f"counted {sorted(counts)}): {' | '.join(tail)}")
        return counts


def instructions(sim_s: float, backend: str, mode: str, timeout_s: float) -> int:
    """Instructions callgrind collected for one child flying ``sim_s`` after the warm-up."""
    child = _LOGS_CHILD if mode == "logs" else _CHILD
    argv = ["valgrind", "--tool=callgrind", "--callgrind-out-file=/dev/null",
            sys.executable, "-c", child, repr(sim_s), backend, mode]
    with tempfile.TemporaryDirectory(prefix="exchange-instr-") as cwd:
        # (not the caller's directory: a child's sys.path starts with its own, and
        # PYTHONPATH picks the tree)
        done = subprocess.run(argv, capture_output=True, text=True, timeout=timeout_s,
                              check=False, cwd=cwd, env=_ENV)
    found = re.search(r"Collected : (\d+)", done.stderr)
    if done.returncode != 0 or found is None:
        tail = done.stderr.strip().splitlines()[-3:]
        raise SystemExit(f"exchange_instructions: the child failed ({done.returncode}): "
                         f"{' | '.join(tail)}")
    return int(found.group(1))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n", 1)[0])
    p.add_argument("--backend", choices=("numba", "python"), default=None,
                   help="the sim's model step (default: numba in process; with "
                        "--processes, the sim's own default)")
    p.add_argument("--mode", choices=("codec", "direct", "logs"), default="codec",
                   help="codec: MAVLink bytes both ways (the bench's inprocess_rtf); "
                        "direct: message objects; logs: run_inprocess with the programs' "
                        "logs (the bench's inprocess_logs_*)")
    p.add_argument("--sim-s", type=float, default=10.0,
                   help="sim time counted [s] (--processes: 20 makes the 2000 exchanges "
                        "of docs/bench.md's table)")
    p.add_argument("--timeout-s", type=float, default=1800.0, help="per child [s]")
    p.add_argument("--processes", action="store_true",
                   help="count the lockstep programs as processes (sim, autopilot) "
                        "instead of the in-process flight")
    p.add_argument("--no-spin", action="store_true",
                   help="with --processes: both programs' receive spin off")
    args = p.parse_args(argv)
    if shutil.which("valgrind") is None:
        print("exchange_instructions: valgrind is not installed: install it "
              "(apt install valgrind) and run again", file=sys.stderr)
        return 2
    if not 1.0 <= args.sim_s <= 600.0:
        print(f"exchange_instructions: --sim-s {args.sim_s:g} is out of range: use 1..600",
              file=sys.stderr)
        return 2
    if args.processes:
        backend = args.backend or "default"
        short = process_instructions(_LEAD_S, backend, not args.no_spin, args.timeout_s)
        long = process_instructions(_LEAD_S + args.sim_s, backend, not args.no_spin,
                                    args.timeout_s)
        exchanges = round(args.sim_s * _RATE_HZ)
        figures = ", ".join(f"{role} {(long[role] - short[role]) / exchanges:.0f}"
                            for role in ("sim", "autopilot"))
        print(f"processes (model {backend}, spin {'off' if args.no_spin else 'on'}): "
              f"{figures} instructions per exchange ({exchanges} exchanges)")
        return 0
    backend = args.backend or "numba"
    lead = _LEAD_S if args.mode == "logs" else 0.0  # (logs: the ends of the run cancel)
    base = instructions(lead, backend, args.mode, args.timeout_s)
    total = instructions(lead + args.sim_s, backend, args.mode, args.timeout_s)
    exchanges = round(args.sim_s * _RATE_HZ)
    print(f"{backend} {args.mode}: {(total - base) / exchanges:.0f} instructions per "
          f"exchange ({exchanges} exchanges)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
