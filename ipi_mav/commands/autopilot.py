"""``ipi-mav autopilot``: the I + PI depth autopilot process on the simulator link.

Connects to ``ipi-mav sim`` (``--sim udpout:127.0.0.1:PORT``), speaks first
(HEARTBEAT), then answers every HIL_SENSOR with one HIL_ACTUATOR_CONTROLS.
Depth comes from the sensor's absolute pressure; the depth target from
``--depth-steps`` (a schedule in sim time) or, with ``--gcs``, from a ground
station. Angles are degrees on the command line, radians inside.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import Any

from ipi_mav.commands.common import add_config_argument, add_cpu_argument, setup_of

__all__ = ["add_depth_loop_arguments", "add_parser", "add_signing_arguments",
           "depth_loop_from_args", "run", "setup", "setup_from_args"]


def add_depth_loop_arguments(p: argparse.ArgumentParser) -> None:
    """The depth-loop tuning options shared by ``autopilot``, ``run``, ``demo`` and ``up``."""
    from ipi_mav.autopilot.core import NPSAUV_DEAD_TIME_S, NPSAUV_KP_M_S_PER_RAD

    g = p.add_argument_group("depth loop (I + PI, Kadam's tuning)")
    g.add_argument("--rate-hz", type=float, default=10.0,
                   help="control rate in sim time [Hz] (default 10)")
    g.add_argument("--kp", type=float, default=NPSAUV_KP_M_S_PER_RAD,
                   help="IPDT model gain Kp [m/s per rad of stern plane] "
                        f"(default {NPSAUV_KP_M_S_PER_RAD}, NPS AUV II at 0.8 m/s)")
    g.add_argument("--dead-time", type=float, default=NPSAUV_DEAD_TIME_S,
                   help=f"IPDT model dead time d [s] (default {NPSAUV_DEAD_TIME_S})")
    g.add_argument("--zeta", type=float, default=0.7, help="damping factor (default 0.7)")
    wk = g.add_mutually_exclusive_group()
    wk.add_argument("--wn", type=float, default=None,
                    help="natural frequency [rad/s] (default 0.03, the paper's)")
    wk.add_argument("--k", type=float, default=None,
                    help="aggressiveness k of eq. (11) instead of --wn")
    g.add_argument("--stern-limit-deg", type=float, default=20.0,
                   help="stern-plane saturation [deg] (default 20)")
    g.add_argument("--speed", type=float, default=0.8,
                   help="surge-speed target of the propeller loop [m/s] (default 0.8)")
    g.add_argument("--gain-schedule", choices=("on", "off", "commanded"), default="on",
                   help="IPI_SCHED: Kc, Ti re-derived from the vehicle's IPDT schedule at the "
                        "measured speed (on, default), at the commanded speed, or fixed (off); "
                        "docs/gain-scheduling.md")


def depth_loop_from_args(args: argparse.Namespace) -> Any:
    """A :class:`ipi_mav.autopilot.core.DepthLoopConfig` from the options above."""
    from ipi_mav.autopilot.core import DepthLoopConfig

    wn = args.wn if args.wn is not None or args.k is not None else 0.03
    return DepthLoopConfig(
        kp_m_s_per_rad=args.kp, dead_time_s=args.dead_time, zeta=args.zeta,
        wn_rad_s=wn, k=args.k, rate_hz=args.rate_hz,
        stern_limit_rad=math.radians(args.stern_limit_deg),
        gain_schedule={"off": 0, "on": 1, "commanded": 2}[getattr(args, "gain_schedule", "on")])


def add_signing_arguments(p: argparse.ArgumentParser) -> None:
    """``--signing-passphrase`` / ``--signing-key-file`` (``autopilot`` and ``up``)."""
    g = p.add_mutually_exclusive_group()
    g.add_argument("--signing-passphrase", default=None, metavar="PHRASE",
                   help="sign the ground-station links with SHA-256(PHRASE), as MAVProxy's "
                        "`signing setup PHRASE`; unsigned frames are then refused "
                        "(RADIO_STATUS, RADIO excepted, as ArduPilot). On `autopilot` the "
                        "phrase is visible in ps: prefer --signing-key-file there")
    g.add_argument("--signing-key-file", type=Path, default=None, metavar="FILE",
                   help="the same with the key from FILE: 64 hex digits or 32 raw bytes "
                        "(chmod 600 it)")


def add_parser(subparsers: Any) -> None:
    """Register ``ipi-mav autopilot``."""
    p = subparsers.add_parser(
        "autopilot", help="the I + PI depth autopilot process (talks to `ipi-mav sim`)",
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    _add_arguments(p)
    p.set_defaults(func=run)


def _add_arguments(p: argparse.ArgumentParser) -> None:
    add_config_argument(p, "ipi_mav.autopilot.setup.AutopilotSetup")
    p.add_argument("--sim", default="udpout:127.0.0.1:4560", metavar="udpout:HOST:PORT",
                   help="the simulator's endpoint (default udpout:127.0.0.1:4560)")
    p.add_argument("--depth-steps", default=None, metavar="T:D,...",
                   help="depth schedule in sim time, e.g. 0:20,60:30 (t = 0 s: 20 m, "
                        "t = 60 s: 30 m); default: hold the depth found at the start")
    p.add_argument("--heading-deg", type=float, default=None,
                   help="heading to hold [deg] (default: the heading at engage)")
    add_depth_loop_arguments(p)
    add_cpu_argument(p)
    p.add_argument("--spin-us", type=float, default=0.0,
                   help="busy-poll the simulator socket this long before sleeping [µs, "
                        "0..10000] (default 0; shortens lockstep wake-ups only when a CPU "
                        "is free for it, and keeps it busy)")
    p.add_argument("--spin-max-us", type=float, default=400.0,
                   help="with --spin-us 0: bound of the adaptive busy-poll before sleeping "
                        "for the next sensor message [µs, 0..10000] (default 400; learned "
                        "from the measured waits, dropped while it does not pay; 0: never)")
    p.add_argument("--realtime", action="store_true",
                   help="the simulator runs in real time: clear the LOCKSTEP flag")
    p.add_argument("--mode", default="ALT_HOLD",
                   help="initial ArduSub mode (default ALT_HOLD: hold depth)")
    p.add_argument("--disarmed", action="store_true", help="start disarmed (planes neutral)")
    p.add_argument("--gcs", action="append", default=[], metavar="ENDPOINT",
                   help="ground-station endpoint (udpin:/udpout:), repeatable")
    p.add_argument("--params", type=Path, default=None, metavar="FILE",
                   help="ground-station parameter file: loaded if it exists, rewritten "
                        "atomically on every accepted change (default: not persisted)")
    add_signing_arguments(p)
    p.add_argument("--duration-s", type=float, default=None,
                   help="stop at this sim time [s] (default: until SIGINT/SIGTERM)")
    p.add_argument("--start-timeout-s", type=float, default=30.0,
                   help="give up if the simulator sends nothing for this long at start [s]")
    p.add_argument("--sim-timeout-s", type=float, default=30.0,
                   help="give up if the simulator goes quiet for this long [wall s]")
    p.add_argument("--csv", type=Path, default=None, help="write the run CSV here (streamed)")
    p.add_argument("--tlog", type=Path, default=None,
                   help="write the simulator link's .tlog here (sim-time stamps)")
    p.add_argument("--gcs-tlog", type=Path, default=None, metavar="FILE",
                   help="write both directions of every ground-station link here (a "
                        "MAVProxy-style .tlog, wall-clock stamps)")
    p.add_argument("--stats-json", type=Path, default=None,
                   help="write link and timing statistics here on exit")
    p.add_argument("--ready-file", type=Path, default=None,
                   help="write {pid, local_port} here once the first HEARTBEAT is out")


def setup_from_args(args: argparse.Namespace) -> Any:
    """The :class:`ipi_mav.autopilot.setup.AutopilotSetup` the options describe (without
    ``--config``)."""
    from ipi_mav.autopilot.core import AutopilotConfig, SurgeLoopConfig
    from ipi_mav.autopilot.modes import mode_from_name
    from ipi_mav.autopilot.schedule import parse_depth_steps
    from ipi_mav.autopilot.setup import AutopilotSetup
    from ipi_mav.autopilot.shell import AutopilotProcConfig
    from ipi_mav.mavlink.endpoint import parse_endpoint

    heading = args.heading_deg
    if args.depth_steps:
        from ipi_mav.autopilot.depth_limit import check_schedule_depth

        check_schedule_depth((s.depth_m for s in parse_depth_steps(args.depth_steps).steps),
                             args.params)
    return AutopilotSetup(
        config=AutopilotConfig(depth=depth_loop_from_args(args),
                               surge=SurgeLoopConfig(speed_m_s=args.speed),
                               lockstep=not args.realtime),
        mode=mode_from_name(args.mode), armed=not args.disarmed,
        heading_target_rad=None if heading is None else math.radians(heading),
        schedule=parse_depth_steps(args.depth_steps) if args.depth_steps else None,
        process=AutopilotProcConfig(
            sim=parse_endpoint(args.sim), duration_s=args.duration_s,
            start_timeout_s=args.start_timeout_s, sim_timeout_s=args.sim_timeout_s,
            spin_s=args.spin_us * 1e-6, spin_max_s=args.spin_max_us * 1e-6,
            csv_path=args.csv, tlog_path=args.tlog,
            stats_path=args.stats_json, ready_path=args.ready_file),
        gcs=tuple(args.gcs), params_path=args.params, cpu=args.cpu,
        gcs_tlog_path=args.gcs_tlog,
        signing_key_file=args.signing_key_file, signing_passphrase=args.signing_passphrase)


def setup(args: argparse.Namespace) -> Any:
    """The setup the process runs: the options', or ``--config``'s overlaid with them."""
    from ipi_mav.autopilot.setup import AutopilotSetup

    return setup_of(args, _add_arguments, setup_from_args, AutopilotSetup)


def check_files(chosen: Any) -> None:
    """Refuse up front (one line) what the autopilot could not fly or write: a mode it never
    enters (MOTOR_DETECT: DENIED, as over MAVLink), a ``--params`` file that is not UTF-8
    text or whose directory cannot be written (it is saved there), an output it cannot
    write. Removes the temporary files dead processes left beside the parameter file."""
    from ipi_mav.autopilot.modes import MODE_SPECS
    from ipi_mav.errors import ConfigError
    from ipi_mav.fileio import remove_stale_temps
    from ipi_mav.pathcheck import check_output_file, check_text_file

    why = MODE_SPECS[chosen.mode].unavailable
    if why:
        raise ConfigError(f"--mode {chosen.mode.name}: refused (DENIED over MAVLink): {why}; "
                          "use ALT_HOLD, GUIDED, MANUAL, ...")
    if chosen.params_path is not None:
        check_text_file(chosen.params_path, "--params", expected="a text file of NAME VALUE lines")
        check_output_file(chosen.params_path, "--params")
        remove_stale_temps(Path(chosen.params_path).parent)
    proc = chosen.process
    for option, path in (("--csv", proc.csv_path), ("--tlog", proc.tlog_path),
                         ("--stats-json", proc.stats_path), ("--ready-file", proc.ready_path)):
        if path is not None:
            check_output_file(path, option)


def run(args: argparse.Namespace) -> int:
    """Run the autopilot until the duration, a signal, or a link timeout."""
    from ipi_mav.autopilot.setup import run_autopilot
    from ipi_mav.commands.common import port_option_hint
    from ipi_mav.mavlink.endpoint import parse_endpoint

    if args.params is not None:  # read by the setup (the depth limit): checked before
        from ipi_mav.pathcheck import check_text_file

        check_text_file(args.params, "--params", expected="a text file of NAME VALUE lines")
    chosen = setup(args)
    check_files(chosen)
    with port_option_hint({parse_endpoint(e).port: "--gcs" for e in chosen.gcs}):
        run_autopilot(chosen)
    return 0
