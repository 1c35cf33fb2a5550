"""Fly fixed-seed lockstep runs and compare their files with a baseline, byte for byte.

A restructure must not change what the programs write. This flies a set of fixed
lockstep cases, as the programs (``ipi-mav run``) and in one process
(``ipi_mav.experiments.inprocess``), and either records their ``run.csv``, ``run.tlog`` and
``truth.csv`` (``--record DIR``) or compares them with a recorded set
(``--compare DIR``). Every in-process flight is also compared with the programs'.

Usage::

    python tools/check_identity.py --record /tmp/identity-base     # on the old code
    python tools/check_identity.py --compare /tmp/identity-base    # on the new code

Cases (``--cases`` picks some by name):

- ``npsauv-py``: NPS AUV II, 100 Hz, 300 s, steps 20 -> 25 -> 15 m, seed 3, Python model;
- ``npsauv-numba``: the same with the sim's numba step (skipped without numba);
- ``ipdt-link``: the IPDT plant at 10 Hz through a lockstep link with delay, jitter and
  15 % loss, seed 5.

Exit status 0 when every file is identical, 1 otherwise (the differing files are named).
"""

from __future__ import annotations

import argparse
import filecmp
import importlib.util
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

FILES = ("run.csv", "run.tlog", "truth.csv")

CASES: dict[str, list[str]] = {
    "npsauv-py": ["--depth-steps", "0:20,10:25,150:15", "--duration-s", "300", "--seed", "3",
                  "--model-backend", "python"],
    "npsauv-numba": ["--depth-steps", "0:20,10:25,150:15", "--duration-s", "300", "--seed", "3",
                     "--model-backend", "numba"],
    "ipdt-link": ["--vehicle", "ipdt", "--kp", "0.0506", "--dead-time", "6",
                  "--sim-rate-hz", "10", "--depth-steps", "0:0,10:10", "--duration-s", "300",
                  "--seed", "5", "--link-delay-ms", "2000", "--link-jitter-ms", "300",
                  "--link-loss", "0.15"],
}


def _run_programs(args: list[str], out: Path) -> None:
    cmd = [sys.executable, "-m", "ipi_mav", "run", "--lockstep", "--no-plot",
           "--out", str(out), *args]
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)


def _run_inprocess(args: list[str], out: Path) -> None:
    # the same command line, parsed by the CLI into its RunSpec, flown in this process
    code = (
        "from ipi_mav.cli import build_parser\n"
        "from ipi_mav.commands.run import spec_from_args\n"
        "try:\n"
        "    from ipi_mav.experiments.inprocess import run_inprocess\n"
        "except ImportError:\n"
        "    from ipi_mav.experiments.inprocess import run_inprocess\n"
        "a = build_parser().parse_args(['run', '--lockstep', '--no-plot', "
        f"'--out', {str(out)!r}, *{args!r}])\n"
        f"run_inprocess(spec_from_args(a, depth_steps=a.depth_steps), {str(out)!r}, "
        "plot=False)\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, stdout=subprocess.DEVNULL)


def _same(a: Path, b: Path) -> bool:
    return a.exists() and b.exists() and filecmp.cmp(a, b, shallow=False)


def main(argv: list[str] | None = None) -> int:
    """Record or compare; return the exit status."""
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--record", type=Path, help="write the baseline here")
    g.add_argument("--compare", type=Path, help="compare with the baseline here")
    p.add_argument("--cases", default=",".join(CASES), help="comma-separated case names")
    p.add_argument("--no-inprocess", action="store_true", help="skip the in-process flights")
    a = p.parse_args(argv)
    names = [n for n in a.cases.split(",") if n]
    if "npsauv-numba" in names and importlib.util.find_spec("numba") is None:
        print("numba is not installed: skipping npsauv-numba")
        names.remove("npsauv-numba")
    base = a.record if a.record is not None else a.compare
    bad: list[str] = []
    with tempfile.TemporaryDirectory(prefix="identity-") as tmp:
        for name in names:
            prog = Path(tmp) / name / "programs"
            _run_programs(CASES[name], prog)
            runs = {"programs": prog}
            if not a.no_inprocess:
                inp = Path(tmp) / name / "inprocess"
                _run_inprocess(CASES[name], inp)
                runs["inprocess"] = inp
            for how, d in runs.items():
                for f in FILES:
                    if how == "inprocess" and not _same(d / f, prog / f):
                        bad.append(f"{name}: in-process {f} differs from the programs'")
                    if a.record is not None and how == "programs":
                        (base / name).mkdir(parents=True, exist_ok=True)
                        shutil.copy2(d / f, base / name / f)
                    elif a.compare is not None and not _same(d / f, base / name / f):
                        bad.append(f"{name}: {how} {f} differs from the baseline")
            print(f"{name}: {'recorded' if a.record is not None else 'compared'}")
    for line in bad:
        print("DIFFERS:", line)
    if not bad:
        print("all identical")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
