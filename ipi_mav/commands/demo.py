"""``ipi-mav demo``: the paper's NPS AUV II depth step, flown over MAVLink by two processes.

Kadam's case (paper §III): the NPS AUV II at a held surge speed of 0.8 m/s,
the I + PI controller tuned with ωn = 0.03 rad/s and ζ = 0.7 from the IPDT
model identified on this simulator (``ipi-mav identify`` at 0.8 m/s with a 2°
stern-plane step: Kp = 0.5888 m/s per rad, d = 11.47 s; the paper reports
Kp = 0.7918), a 10 m depth step from the 20 m trim depth at t = 10 s, flown
for 250 s of sim time in lockstep. Same outputs as ``ipi-mav run``.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

__all__ = ["DEMO_DURATION_S", "DEMO_STEPS", "DEMO_TRIM_DEPTH_M", "add_parser", "run"]

#: Trim depth the vehicle starts at [m] (the simulator's default).
DEMO_TRIM_DEPTH_M = 20.0
#: The depth schedule: hold the trim depth, then a 10 m step at t = 10 s.
DEMO_STEPS = f"0:{DEMO_TRIM_DEPTH_M:g},10:{DEMO_TRIM_DEPTH_M + 10.0:g}"
#: Sim time flown [s]: the step settles (2 % band) about 155 s after it.
DEMO_DURATION_S = 250.0


def add_parser(subparsers: Any) -> None:
    """Register ``ipi-mav demo``."""
    p = subparsers.add_parser(
        "demo", help="the paper's case: NPS AUV II, 0.8 m/s, wn 0.03, zeta 0.7, 10 m step",
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, default=Path("ipi-mav-demo"),
                   help="output directory (default ./ipi-mav-demo)")
    p.add_argument("--seed", type=int, default=0, help="simulator noise seed (default 0)")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Fly the demo and print its summary."""
    from ipi_mav.autopilot.core import DepthLoopConfig
    from ipi_mav.autopilot.schedule import parse_depth_steps
    from ipi_mav.commands.run import execute
    from ipi_mav.experiments.specs import RunSpec

    spec = RunSpec(schedule=parse_depth_steps(DEMO_STEPS), duration_s=DEMO_DURATION_S,
                   vehicle="npsauv", lockstep=True, seed=args.seed,
                   depth_loop=DepthLoopConfig(zeta=0.7, wn_rad_s=0.03),
                   surge_speed_m_s=0.8, initial_depth_m=DEMO_TRIM_DEPTH_M,
                   cpu="auto")  # the host's measured placement (ipi_mav.placement)
    args.no_plot = False
    return execute(spec, args, title="ipi-mav demo: NPS AUV II, u = 0.8 m/s, I + PI "
                                      "(ζ = 0.7, ωn = 0.03 rad/s), 10 m depth step")
