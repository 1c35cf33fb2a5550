"""Profile the lockstep loop: ``ipi-mav sim`` and ``ipi-mav autopilot`` each under cProfile.

Starts the two processes exactly as ``ipi-mav run`` does (:mod:`ipi_mav.experiments.runner`'s
command lines: NPS AUV II, lockstep, 100 Hz, truth CSV, tlog and CSV), but each
one as ``python -m cProfile -o FILE -m ipi_mav ...``; both end by themselves at
the duration and write their profiles. Prints, per process, the functions with
the most own time and a breakdown by area (pymavlink decode, encode/pack, CRC,
model, sensors, socket/select, logging, glue).

Usage::

    python tools/profile_lockstep.py [--sim-s 60] [--top 25] [--keep DIR]
    python tools/profile_lockstep.py --plain [--sim-s 60] [--sim-arg=--speculate=off]

``--plain`` runs the same pair without the profiler and prints the real-time
factor, the cycle, the CPU of both processes per cycle (``getrusage`` of the
children) and the sim's speculation counters: the quick A/B measurement.
``--sim-arg`` / ``--autopilot-arg`` (repeatable) pass extra options to one process.

The profiles count CPU time (``time.process_time``), so time spent waiting for the
peer or preempted by other jobs is left out: the shares are of the work each
process does. cProfile adds a per-call overhead that inflates many small calls,
so quote the shares, not the absolute times.
"""

from __future__ import annotations

import argparse
import pstats
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from ipi_mav.autopilot.schedule import parse_depth_steps
from ipi_mav.experiments.processes import autopilot_command, sim_command
from ipi_mav.experiments.specs import RunSpec

#: (area, substrings of "file:function") in matching order.
AREAS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("start-up (imports, compile)", ("importlib", "compile", "marshal", "builtins.exec",
                                     "cleandoc", "__build_class__", "_imp.", "typing.py",
                                     "dataclasses.py", "enum.py", "re/_", "sre_",
                                     "numba/", "llvmlite/", "inspect.py", "argparse.py")),
    ("socket + select", ("select", "recvfrom", "sendto", "transport.py")),
    ("pymavlink decode", ("decode", "parse_buffer", "parse_char", "__parse_char_legacy",
                          "_parse_char", "unpack")),
    ("pymavlink CRC", ("crc", "x25")),
    ("pymavlink encode/pack", ("pack", "_encode", "_message.__init__", "MAVLink_header")),
    ("model (RK4, kernel)", ("dynamics_fast", "rk4", "kernel", "_axpy")),
    ("sensors + noise", ("sensors.py", "normal", "random")),
    ("actuators", ("actuators.py",)),
    ("logging (tlog, csv, truth)", ("runlog", "outputs.py", "write", "flush", "repr")),
    ("autopilot control", ("autopilot.py", "ipi.py", "pressure.py")),
    ("failsafe + GCS port", ("failsafe.py", "gcs_port.py", "gcs.py", "vehicle_state.py")),
    ("sim glue (SimCore, SitlCore, hil)", ("core.py", "sitl_", "hil.py")),
    ("shell loop", ("sitl.py", "program.py", "autopilot_proc.py", "codec.py")),
)


def classify(key: tuple[str, int, str]) -> str:
    """The area of a profiled function ``(file, line, name)``."""
    where = f"{key[0]}:{key[2]}"
    for area, subs in AREAS:
        if any(s in where for s in subs):
            return area
    return "other"


def area_times(raw: dict[tuple[str, int, str], Any]) -> dict[str, float]:
    """Own time per area; a builtin's time (``len``, ``isinstance``, ...) goes to the
    areas of the functions that called it, in proportion, not to "other"."""
    areas: dict[str, float] = {}
    for key, v in raw.items():
        area = classify(key)
        callers = v[4]
        if area == "other" and key[0] == "~" and callers:
            for caller, cv in callers.items():
                a = classify(caller)
                areas[a] = areas.get(a, 0.0) + cv[2]
            continue
        areas[area] = areas.get(area, 0.0) + v[2]
    return areas


def report(path: Path, title: str, top: int) -> dict[str, float]:
    """Print the top functions by own time and the area shares; return the shares."""
    st = pstats.Stats(str(path))
    raw = st.stats  # type: ignore[attr-defined]
    areas = area_times(raw)
    total = sum(areas.values())
    startup = areas.get("start-up (imports, compile)", 0.0)
    loop = total - startup
    print(f"\n=== {title}: {total:.2f} s CPU in all, {loop:.2f} s after start-up ===")
    print(f"  {'area':<36} {'of all':>7} {'of loop':>8}")
    for area, t in sorted(areas.items(), key=lambda kv: -kv[1]):
        share_loop = "" if area.startswith("start-up") else f"{100 * t / loop:7.1f} %"
        print(f"  {area:<36} {100 * t / total:5.1f} % {share_loop}")
    print(f"  top {top} by own time:")
    st.sort_stats("tottime").print_stats(top)
    return {a: t / total for a, t in areas.items()}


def main(argv: list[str] | None = None) -> int:
    """Command-line entry."""
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sim-s", type=float, default=60.0, help="sim time to fly [s]")
    ap.add_argument("--top", type=int, default=25, help="functions to list per process")
    ap.add_argument("--keep", type=Path, default=None, help="keep the profiles in this dir")
    ap.add_argument("--plain", action="store_true",
                    help="no profiler: print RTF, cycle and CPU per cycle only")
    ap.add_argument("--sim-arg", action="append", default=[],
                    help="extra option for the sim process (repeatable)")
    ap.add_argument("--autopilot-arg", action="append", default=[],
                    help="extra option for the autopilot process (repeatable)")
    args = ap.parse_args(argv)
    work = args.keep or Path(tempfile.mkdtemp(prefix="ipi-mav-prof-"))
    work.mkdir(parents=True, exist_ok=True)
    spec = RunSpec(schedule=parse_depth_steps("0:20,5:30"), duration_s=args.sim_s,
                   sim_args=tuple(args.sim_arg), autopilot_args=tuple(args.autopilot_arg))
    ready = work / "sim.ready"
    ready.unlink(missing_ok=True)

    def profiled(cmd: list[str], out: Path) -> list[str]:
        if args.plain:
            return cmd
        # CPU-time profile (time.process_time): waiting and being preempted by other
        # jobs on a loaded machine do not count, only the work each process does
        i = cmd.index("-m")
        code = ("import cProfile, runpy, sys, time\n"
                "pr = cProfile.Profile(time.process_time)\n"
                f"sys.argv = ['ipi_mav', *{cmd[i + 2:]!r}]\n"
                "pr.enable()\n"
                "try:\n"
                "    runpy.run_module('ipi_mav', run_name='__main__')\n"
                "except SystemExit:\n"
                "    pass\n"
                "finally:\n"
                "    pr.disable()\n"
                f"    pr.dump_stats({str(out)!r})\n")
        return [*cmd[:i], "-c", code]

    sim_cmd = profiled(sim_command(spec, work=work, duration_s=args.sim_s),
                       work / "sim.prof")
    sim = subprocess.Popen(sim_cmd, stdin=subprocess.DEVNULL)
    deadline = time.monotonic() + 60.0
    while not ready.exists():
        if sim.poll() is not None or time.monotonic() > deadline:
            print("profile_lockstep: the sim did not start", file=sys.stderr)
            return 3
        time.sleep(0.05)
    import json

    port = int(json.loads(ready.read_text())["port"])
    ap_cmd = profiled(autopilot_command(spec, sim_port=port, work=work, duration_s=args.sim_s),
                      work / "autopilot.prof")
    t0 = time.monotonic()
    auto = subprocess.Popen(ap_cmd, stdin=subprocess.DEVNULL)
    try:
        auto.wait(timeout=600.0)
        sim.wait(timeout=60.0)
    finally:
        for p in (auto, sim):
            if p.poll() is None:
                p.terminate()
                p.wait(timeout=10.0)
    wall = time.monotonic() - t0
    stats = json.loads((work / "autopilot.json").read_text())
    if args.plain:
        ru = resource.getrusage(resource.RUSAGE_CHILDREN)
        sim_sum = json.loads((work / "sim.json").read_text())
        cycles = max(1, int(stats["sensor_messages"]))
        rtf = float(stats["realtime_factor"])
        loop_cpu = (float(sim_sum.get("cpu_s") or "nan") + float(stats.get("cpu_s") or "nan"))
        print(f"RTF {rtf:.1f}  cycle {1e6 / (100.0 * rtf):.0f} us  median interval "
              f"{stats['sensor_interval_us']['median']:.0f} us  CPU/cycle (both, with "
              f"start-up) {1e6 * (ru.ru_utime + ru.ru_stime) / cycles:.0f} us, in flight "
              f"{1e6 * loop_cpu / cycles:.0f} us (sim "
              f"{1e6 * float(sim_sum.get('cpu_s') or 'nan') / cycles:.0f}, autopilot "
              f"{1e6 * float(stats.get('cpu_s') or 'nan') / cycles:.0f})  AP processing "
              f"p50 {stats['processing_us']['median']:.0f} us  sim RTT p50 "
              f"{sim_sum['rtt_median_us']:.0f} us  speculated {sim_sum.get('speculated')} "
              f"hits {sim_sum.get('speculation_hits')} epochs on "
              f"{sim_sum.get('speculation_epochs_on')}/{sim_sum.get('speculation_epochs')} "
              f"predicted {sim_sum.get('predicted_answers')} packed ahead "
              f"{stats.get('answers_packed_ahead')}")
        return 0
    print(f"flew {args.sim_s:g} s sim in {wall:.1f} s wall (with start-up), profiled RTF "
          f"{stats.get('realtime_factor')}")
    report(work / "sim.prof", "sim process", args.top)
    report(work / "autopilot.prof", "autopilot process", args.top)
    print(f"\nprofiles in {work}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
