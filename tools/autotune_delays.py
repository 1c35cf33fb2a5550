"""The auto-tune against the link delay (issue 18, docs/autotune.md): lockstep, reproducible.

For each loop delay (the link's hold, both directions together: ``--link-delay-ms`` is
half of it, each way) two in-process lockstep flights of the NPS AUV II, seed 0:

* **auto-tuned**: the auto-tune starts at 30 s around 20 m (the doublet, defaults of the
  ATUN_* parameters) through the link, writes the identified Kp and d, and the loop
  retunes by Kadam's k form (``IPI_WN`` = 0, ``IPI_K`` = 0.16 or ``--k``, ζ = 0.7); at
  400 s a 10 m step (20 -> 30 m);
* **untuned**: the same step with the fixed parameters (Kp 0.5888, d 11.47: the
  vehicle's identification without a link).

Each loop's *design* overshoot is what the tuning rule's own model predicts
(:func:`ipi_mav.control.predict.predict_point` on the IPDT the gains were computed from,
with that model's dead time): the auto-tuned loop's model is the identified one, the
untuned loop's the fixed one. Prints a Markdown table and, with ``--json FILE``, the
figures. ``--method relay`` / ``pulse`` and ``--delays`` choose; ``--compare-methods``
runs only the zero-delay identification with both methods.

    python tools/autotune_delays.py --delays 0,2,5 --json /tmp/autotune.json
"""

from __future__ import annotations

import argparse
import json
import math
import tempfile
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

from ipi_mav.autopilot.core import NPSAUV_DEAD_TIME_S, NPSAUV_KP_M_S_PER_RAD, DepthLoopConfig
from ipi_mav.autopilot.schedule import parse_depth_steps
from ipi_mav.control.predict import predict_point
from ipi_mav.experiments.inprocess import run_inprocess
from ipi_mav.experiments.runner import run_sitl
from ipi_mav.experiments.specs import LinkSpec, RunSpec

K_FORM = 0.16
ZETA = 0.7
STEP_AT_S = 400.0
DURATION_S = 900.0


def flight(loop_delay_s: float, *, autotune: bool, method: int = 0,
           sim_rate_hz: float = 20.0, step: bool = True, k: float = K_FORM) -> dict[str, Any]:
    """One flight; its summary's step metrics and auto-tune outcome (``step=False``: the
    auto-tune only, 330 s)."""
    loop = DepthLoopConfig(kp_m_s_per_rad=NPSAUV_KP_M_S_PER_RAD,
                           dead_time_s=NPSAUV_DEAD_TIME_S, zeta=ZETA, wn_rad_s=None, k=k)
    steps, duration = (f"0:20,{STEP_AT_S:g}:30", DURATION_S) if step else ("0:20", 330.0)
    spec = RunSpec(schedule=parse_depth_steps(steps), duration_s=duration,
                   depth_loop=loop, sim_rate_hz=sim_rate_hz,
                   link=LinkSpec(delay_s=0.5 * loop_delay_s) if loop_delay_s > 0.0 else None,
                   autotune_at_s=30.0 if autotune else None)
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as out:
        if method == 0:  # the default doublet: the programs in this process
            summary = run_inprocess(spec, out, plot=False).summary
        else:  # ATUN_METHOD through a parameter file: the programs as processes
            parm = Path(out) / "atun.parm"
            parm.write_text(f"ATUN_METHOD {method}\n", encoding="utf-8")
            spec = replace(spec, autopilot_args=("--params", str(parm)))
            summary = run_sitl(spec, Path(out) / "run", plot=False).summary
    metrics = next((s for s in summary["steps"] if s.get("to_m") == 30.0), {})
    at = summary.get("autotune") or {}
    kp = float(at["kp"]) if at.get("phase") == "done" else NPSAUV_KP_M_S_PER_RAD
    d = float(at["dead_time_s"]) if at.get("phase") == "done" else NPSAUV_DEAD_TIME_S
    design = DepthLoopConfig(kp_m_s_per_rad=kp, dead_time_s=d, zeta=ZETA, wn_rad_s=None, k=k)
    pred = predict_point(design.model(), design.tuning(), dead_time_s=d, step=10.0,
                         duration_s=DURATION_S - STEP_AT_S)
    return {"loop_delay_s": loop_delay_s, "autotune": autotune, "method": method, "k": k,
            "kp": kp, "dead_time_s": d, "autotune_text": at.get("text"),
            "overshoot_pct": metrics.get("overshoot_pct"),
            "settling_s": metrics.get("settling_time_s"),
            "design_overshoot_pct": pred.overshoot_pct, "kc": design.tuning().kc,
            "ti_s": design.tuning().ti_s, "wall_s": time.perf_counter() - t0}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    ap.add_argument("--delays", default="0,2,5", help="loop delays [s], comma-separated")
    ap.add_argument("--method", choices=("pulse", "relay"), default="pulse")
    ap.add_argument("--k", type=float, default=K_FORM, help=f"IPI_K (default {K_FORM})")
    ap.add_argument("--json", default=None, help="write the figures here")
    args = ap.parse_args()
    method = 0 if args.method == "pulse" else 1
    rows = []
    for delay in (float(x) for x in args.delays.split(",")):
        for tuned in (True, False):
            rows.append(flight(delay, autotune=tuned, method=method, k=args.k))
            r = rows[-1]
            print(json.dumps(r), flush=True)
    base = next((r["dead_time_s"] for r in rows if r["autotune"] and r["loop_delay_s"] == 0.0),
                math.nan)  # no zero-delay point asked: no growth column
    print("\n| loop delay (s) | loop | Kp | d (s) | d - d(0) (s) | Kc | Ti (s) | "
          "overshoot (%) | design (%) |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        grow = r["dead_time_s"] - base if r["autotune"] else math.nan
        print(f"| {r['loop_delay_s']:g} | {'auto-tuned' if r['autotune'] else 'untuned'} | "
              f"{r['kp']:.4f} | {r['dead_time_s']:.2f} | {grow:.2f} | {r['kc']:.4f} | "
              f"{r['ti_s']:.1f} | {r['overshoot_pct']:.1f} | {r['design_overshoot_pct']:.1f} |")
    if args.json:
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump(rows, fh, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
