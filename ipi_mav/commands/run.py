"""``ipi-mav run``: fly a depth schedule with the sim and the autopilot as two processes.

Starts ``ipi-mav sim`` and ``ipi-mav autopilot`` (and, with any ``--link-*``
option, ``ipi-mav link`` between them) on free loopback ports, flies
``--depth-steps`` for ``--duration-s`` of sim time, stops both, and writes to
``--out DIR``: ``run.tlog`` (pymavlink's ``mavlogdump.py`` reads it; sim-time
stamps), ``run.csv``, ``truth.csv``, ``run.png`` and ``summary.json``. Prints
the summary (with ``--link-*``: the link's datagrams in / dropped / reordered
per direction, also in summary.json under ``link``). A run that fails (a child
dies, SIGINT/SIGTERM) keeps what it wrote in DIR, with ``summary.json`` saying
``"status": "failed"`` and why; a bad option leaves nothing (checked before DIR
is created).

Example: 20 % loss and reordering each way, real time x10::

    ipi-mav run --realtime --speedup 10 --link-loss 0.2 --link-reorder 0.2 \
        --depth-steps 0:20,10:25 --duration-s 200 --out runs/lossy
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Any

from ipi_mav.vehicles import vehicle_names

__all__ = ["add_link_arguments", "add_parser", "add_run_arguments", "cpu_from_args",
           "format_summary", "link_from_args", "run", "spec_from_args"]


def add_run_arguments(p: argparse.ArgumentParser, *, steps_required: bool) -> None:
    """Options shared by ``run`` and ``demo``."""
    from ipi_mav.commands.autopilot import add_depth_loop_arguments

    p.add_argument("--depth-steps", required=steps_required, default=None, metavar="T:D,...",
                   help="depth schedule in sim time: 0:20,60:30 = 20 m from t = 0 s, "
                        "30 m from t = 60 s")
    p.add_argument("--speed-steps", default=None, metavar="T:U,...",
                   help="surge-speed targets in sim time: 0:0.8,100:1.5 = 0.8 m/s from t = 0 s, "
                        "1.5 m/s from t = 100 s (the sim's surge is then free, driven by the "
                        "propeller; without it the sim holds --speed)")
    p.add_argument("--duration-s", type=float, default=None,
                   help="sim time to fly [s] (default: 240 s after the last step)")
    p.add_argument("--out", type=Path, required=True, help="output directory")
    p.add_argument("--vehicle", choices=vehicle_names(), default="npsauv",
                   help="npsauv (NPS AUV II, default) or ipdt (Kp e^-ds / s; uses --kp, "
                        "--dead-time)")
    p.add_argument("--initial-depth", type=float, default=None,
                   help="depth the vehicle starts at [m] (default: the simulator's, 20 m)")
    timing = p.add_mutually_exclusive_group()
    timing.add_argument("--lockstep", dest="realtime", action="store_false",
                        help="lockstep (default): deterministic, as fast as the machine allows")
    timing.add_argument("--realtime", dest="realtime", action="store_true",
                        help="real time paced by the wall clock x --speedup")
    p.set_defaults(realtime=False)
    p.add_argument("--speedup", type=float, default=1.0,
                   help="real-time speed-up factor (with --realtime; default 1)")
    p.add_argument("--seed", type=int, default=0, help="simulator noise seed (default 0)")
    p.add_argument("--sim-rate-hz", type=float, default=100.0,
                   help="sensor/actuator exchange rate in sim time [Hz] (default 100; the "
                        "controller runs at --rate-hz; a lower exchange rate runs faster)")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.add_argument("--no-plot", action="store_true", help="skip run.png")
    p.add_argument("--cpu", default="auto", metavar="none|auto|N",
                   help="CPU affinity of the children (Linux): auto (default) places a "
                        "lockstep run as measured once on this host (both on the idlest CPU, "
                        "or one each; cached in ~/.cache/ipi-mav/placement.json); none leaves "
                        "them to the scheduler; N pins them to CPU N")
    p.add_argument("--model-backend", choices=("python", "numba", "auto"), default=None,
                   help="the simulator's NPS AUV II step: python (the default unless "
                        "IPI_MAV_MODEL is set), numba (pip install 'ipi-mav[fast]'; lockstep "
                        "about 1.4x faster, ~1 s start-up, ~110 MB more in the sim process) "
                        "or auto (numba when installed); every choice flies the same bytes")
    add_link_arguments(p)
    add_depth_loop_arguments(p)


def add_link_arguments(p: argparse.ArgumentParser) -> None:
    """The ``--link-*`` options (``run``, and ``up``'s simulator link): :func:`link_from_args`."""
    g = p.add_argument_group(
        "link emulator", "any of these puts `ipi-mav link` between the autopilot and the "
        "simulator (a third process); the same impairment each way; times are sim time "
        "(held as wall time / --speedup in real time; whole exchange periods in lockstep)")
    g.add_argument("--link-delay-ms", type=float, default=None, metavar="MS",
                   help="one-way delay, each direction [ms of sim time]")
    g.add_argument("--link-jitter-ms", type=float, default=None, metavar="MS",
                   help="standard deviation of the delay, each direction [ms of sim time]")
    g.add_argument("--link-loss", type=float, default=None, metavar="P",
                   help="random loss probability, each direction, 0..1")
    g.add_argument("--link-reorder", type=float, default=None, metavar="P",
                   help="reordering probability, each direction, 0..1 (--realtime only)")
    g.add_argument("--link-reorder-delay-ms", type=float, default=None, metavar="MS",
                   help="extra hold of a reordered datagram [ms of sim time] (default 1.5 "
                        "exchange periods: it moves one or two places)")


_LINK_OPTIONS = ("link_delay_ms", "link_jitter_ms", "link_loss", "link_reorder",
                 "link_reorder_delay_ms")


def link_from_args(args: argparse.Namespace) -> Any:
    """The :class:`ipi_mav.experiments.runner.LinkSpec` the ``--link-*`` options describe (None:
    no link)."""
    from ipi_mav.experiments.specs import LinkSpec

    if all(getattr(args, name, None) is None for name in _LINK_OPTIONS):
        return None

    def ms(name: str) -> float:
        v = getattr(args, name)
        return 0.0 if v is None else float(v) * 1e-3

    return LinkSpec(delay_s=ms("link_delay_ms"), jitter_s=ms("link_jitter_ms"),
                    loss=args.link_loss or 0.0, reorder=args.link_reorder or 0.0,
                    reorder_delay_s=(None if args.link_reorder_delay_ms is None
                                     else args.link_reorder_delay_ms * 1e-3))


def cpu_from_args(text: str) -> int | str:
    """``--cpu``: ``auto``, ``none`` or a CPU number (ConfigError otherwise)."""
    from ipi_mav.errors import ConfigError

    t = text.strip().lower()
    if t in ("auto", "none"):
        return t
    if t.isdigit():
        cpu = int(t)
        import os

        usable = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
        if usable and cpu not in usable:
            raise ConfigError(f"--cpu {text}: not a CPU this process may use; use one of "
                              f"{', '.join(map(str, usable))}, auto or none")
        return cpu
    raise ConfigError(f"--cpu {text!r} is invalid: use auto, none or a CPU number")


def add_parser(subparsers: Any) -> None:
    """Register ``ipi-mav run``."""
    p = subparsers.add_parser(
        "run", help="fly a depth schedule: sim + autopilot as two processes over UDP",
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_run_arguments(p, steps_required=True)
    p.set_defaults(func=run)


def spec_from_args(args: argparse.Namespace, *, depth_steps: str) -> Any:
    """The :class:`ipi_mav.experiments.runner.RunSpec` the options describe."""
    from ipi_mav.autopilot.schedule import parse_depth_steps, parse_speed_steps
    from ipi_mav.commands.autopilot import depth_loop_from_args
    from ipi_mav.errors import ConfigError
    from ipi_mav.experiments.specs import RunSpec

    schedule = parse_depth_steps(depth_steps)
    duration = args.duration_s
    if duration is None:
        duration = schedule.end_time_s + 240.0
    if args.speedup != 1.0 and not args.realtime:
        raise ConfigError("--speedup applies to --realtime runs only (lockstep runs as fast as "
                          "it can); add --realtime")
    return RunSpec(schedule=schedule, duration_s=duration, vehicle=args.vehicle,
                   lockstep=not args.realtime, speedup=args.speedup, seed=args.seed,
                   depth_loop=depth_loop_from_args(args), surge_speed_m_s=args.speed,
                   initial_depth_m=args.initial_depth, sim_rate_hz=args.sim_rate_hz,
                   link=link_from_args(args), cpu=cpu_from_args(args.cpu),
                   model_backend=args.model_backend,
                   speed_schedule=(parse_speed_steps(args.speed_steps)
                                   if getattr(args, "speed_steps", None) else None))


def _fmt(v: Any, spec: str = ".2f", unit: str = "") -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "n/a"
    return f"{v:{spec}}{unit}"


def format_summary(summary: dict[str, Any], out_dir: Path) -> str:
    """The human-readable summary ``run`` and ``demo`` print."""
    lat = summary.get("link_latency_us") or {}
    ctl = summary.get("controller") or {}
    lines = [
        f"ipi-mav run: {summary.get('vehicle')} {summary.get('timing')}, "
        f"{_fmt(summary.get('duration_s'), '.1f', ' s')} of sim time, schedule "
        f"{summary.get('schedule')}",
        f"  controller: Kp {_fmt(ctl.get('kp_m_s_per_rad'), '.4g')} m/s/rad, "
        f"d {_fmt(ctl.get('dead_time_s'), '.3g', ' s')}, zeta {_fmt(ctl.get('zeta'), '.3g')}, "
        f"wn {_fmt(ctl.get('wn_rad_s'), '.3g', ' rad/s')} -> Kc {_fmt(ctl.get('kc'), '.4g')} "
        f"rad/m, Ti {_fmt(ctl.get('ti_s'), '.4g', ' s')}, {_fmt(ctl.get('rate_hz'), 'g')} Hz"
        + {0: " (fixed)", 1: ", scheduled on the measured speed",
           2: ", scheduled on the commanded speed"}.get(int(ctl.get("gain_schedule", -1)), ""),
    ]
    if summary.get("speed_schedule"):
        lines.append(f"  speed schedule {summary['speed_schedule']} m/s (free surge)")
    for st in summary.get("steps", []):
        lines.append(
            f"  step at {_fmt(st.get('step_time_s'), '.1f')} s, {_fmt(st.get('from_m'), '.2f')}"
            f" -> {_fmt(st.get('to_m'), '.2f')} m: rise {_fmt(st.get('rise_time_s'), '.1f', ' s')},"
            f" settling (2 %) {_fmt(st.get('settling_time_s'), '.1f', ' s')}, overshoot "
            f"{_fmt(st.get('overshoot_pct'), '.1f', ' %')}, final error "
            f"{_fmt(st.get('steady_state_error'), '.3f', ' m')}")
    lines.append(f"  peak stern plane {_fmt(summary.get('peak_stern_deg'), '.1f', ' deg')}, "
                 f"saturated {_fmt(100 * (summary.get('saturated_fraction') or 0.0), '.1f')} % "
                 "of updates")
    lines.append(f"  link round trip (sensor -> echoed actuator): median "
                 f"{_fmt(lat.get('median'), '.0f', ' us')}, "
                 f"p90 {_fmt(lat.get('p90'), '.0f', ' us')}, "
                 f"p99 {_fmt(lat.get('p99'), '.0f', ' us')}")
    link = summary.get("link")
    if isinstance(link, dict):
        parts = []
        for name in ("up", "down"):
            d = link.get(name) or {}
            parts.append(f"{name} {d.get('packets_in', 0)} in, {d.get('dropped', 0)} dropped, "
                         f"{d.get('reordered', 0)} reordered")
        lines.append(f"  link emulator ({link.get('mode')}: delay "
                     f"{_fmt(1e3 * (link.get('delay_s') or 0.0), '.3g', ' ms')}, loss "
                     f"{_fmt(link.get('loss'), '.3g')}, reorder {_fmt(link.get('reorder'), '.3g')}"
                     f"): " + "; ".join(parts))
    lines.append(f"  real-time factor {_fmt(summary.get('realtime_factor'), '.1f', 'x')} "
                 f"(sim s per wall s over the flight), run wall time "
                 f"{_fmt(summary.get('run_wall_time_s'), '.1f', ' s')}")
    names = [n for n in ("run.tlog", "run.csv", "truth.csv", "link.json", "run.png",
                         "summary.json") if (out_dir / n).exists()]
    lines.append(f"  wrote {out_dir}/{', '.join(names)}")
    return "\n".join(lines)


def execute(spec: Any, args: argparse.Namespace, *, title: str | None = None) -> int:
    """Run ``spec`` into ``args.out`` and print the summary (``--out`` checked first: a
    directory that exists as a file or cannot be written is refused before any process)."""
    from ipi_mav.experiments.runner import run_sitl
    from ipi_mav.pathcheck import check_output_dir

    check_output_dir(args.out, "--out")
    result = run_sitl(spec, args.out, plot=not args.no_plot, title=title)
    if args.json:
        print(json.dumps(result.summary, indent=2))
    else:
        print(format_summary(result.summary, result.out_dir))
    return 0


def run(args: argparse.Namespace) -> int:
    """``ipi-mav run``."""
    return execute(spec_from_args(args, depth_steps=args.depth_steps), args)
