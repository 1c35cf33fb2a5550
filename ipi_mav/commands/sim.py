"""``ipi-mav sim``: the vehicle simulator process on the sim link (PX4's simulator API over UDP).

Binds ``udpin:HOST:PORT`` (default ``127.0.0.1:4560``, loopback; a warning if not),
waits for the autopilot to speak first, then exchanges HIL_SENSOR /
HIL_STATE_QUATERNION / HEARTBEAT for HIL_ACTUATOR_CONTROLS, in lockstep (default,
bit-reproducible for a seed) or in real time (``--realtime [--speedup S]``).
Runs until ``--duration-s`` of sim time or SIGINT/SIGTERM and prints one summary
line (steps, timeouts, round-trip median). Angles are degrees here, radians inside.

Example::

    ipi-mav sim --port 0 --ready-file /tmp/sim.json --duration-s 120 &
    ipi-mav autopilot --sim udpout:127.0.0.1:$(jq .port /tmp/sim.json) --depth-steps 0:30
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import signal
import sys
from pathlib import Path
from types import FrameType
from typing import Any

from ipi_mav.commands.common import add_config_argument, add_cpu_argument, setup_of
from ipi_mav.vehicles import vehicle_names

__all__ = ["add_parser", "run", "setup", "setup_from_args"]


def add_parser(subparsers: Any) -> None:
    """Register ``ipi-mav sim``."""
    p = subparsers.add_parser(
        "sim", help="the vehicle simulator process (NPS AUV II or IPDT) on the sim link",
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    _add_arguments(p)
    p.set_defaults(func=run)


def _add_arguments(p: argparse.ArgumentParser) -> None:
    add_config_argument(p, "sim.setup.SimSetup")
    _add_link_arguments(p)
    _add_vehicle_arguments(p)
    _add_run_arguments(p)


def _add_link_arguments(p: argparse.ArgumentParser) -> None:
    link = p.add_argument_group("sim link")
    link.add_argument("--host", default="127.0.0.1",
                      help="address to bind (default 127.0.0.1; others are warned about)")
    link.add_argument("--port", type=int, default=4560,
                      help="UDP port to bind (default 4560, PX4's; 0 = a free port, see "
                           "--ready-file)")
    mode = link.add_mutually_exclusive_group()
    mode.add_argument("--lockstep", dest="realtime", action="store_false", default=False,
                      help="lockstep with the autopilot (default; reproducible)")
    mode.add_argument("--realtime", dest="realtime", action="store_true", default=False,
                      help="pace by the wall clock; link latency becomes dead time")
    link.add_argument("--speedup", type=float, default=1.0,
                      help="real time: sim seconds per wall second (default 1)")
    link.add_argument("--rate-hz", type=float, default=100.0,
                      help="HIL_SENSOR / exchange rate in sim time [Hz] (default 100)")
    link.add_argument("--truth-rate-hz", type=float, default=25.0,
                      help="HIL_STATE_QUATERNION rate in sim time [Hz] (default 25; 0 = off)")
    link.add_argument("--lockstep-timeout-s", type=float, default=1.0,
                      help="wall-clock wait for an answer before reporting a timeout "
                           "(default 1)")
    link.add_argument("--on-timeout", choices=("wait", "hold", "stop"), default="wait",
                      help="after a timeout: wait (re-send, keep waiting; default, "
                           "deterministic), hold (last values, continue), stop")
    link.add_argument("--on-silence", choices=("neutral", "stop", "hold"), default="neutral",
                      help="real time: when the autopilot's commands stop for "
                           "--lockstep-timeout-s: neutral (planes 0, propeller held; default), "
                           "stop (all 0), hold (last values); resumes when commands return")
    link.add_argument("--give-up-s", type=float, default=30.0,
                      help="wall-clock bound on one wait before the run stops (default 30)")
    link.add_argument("--connect-timeout-s", type=float, default=60.0,
                      help="wait this long for the autopilot's first message; 0 = forever "
                           "(default 60)")
    link.add_argument("--actuator-delay-steps", type=int, default=0,
                      help="lockstep: delay actuator commands by this many exchange steps")
    link.add_argument("--speculate", choices=("auto", "on", "off"), default="auto",
                      help="lockstep: step the physics ahead while the autopilot works, kept "
                           "when its answer repeats the last command (same results either "
                           "way; it pays only with a second CPU free). auto (default): with "
                           "2+ usable CPUs, measured as it runs and used while it pays; on: "
                           "always; off: never")
    link.add_argument("--spin-us", type=float, default=0.0,
                      help="busy-poll this long before sleeping when waiting [µs] (default 0; "
                           "~200 shortens the lockstep cycle, burns a core)")
    link.add_argument("--lockstep-spin-max-us", type=float, default=400.0,
                      help="lockstep (with --spin-us 0): bound of the adaptive busy-poll "
                           "before sleeping for the answer [µs, 0..10000] (default 400; the "
                           "window is learned from the measured waits and dropped while "
                           "spinning does not pay; 0: never spin)")
    link.add_argument("--realtime-spin-us", type=_spin_us, default=None, metavar="US|auto",
                      help="real time: sleep until this long before each step, then busy-poll "
                           "[µs, 0..5000] (default auto: just longer than the recent wake-up "
                           "lateness, 200..5000 µs; 0 = sleep only, for crowded machines)")
    link.add_argument("--realtime-step-lead-us", type=_lead_us, default=None, metavar="US|auto",
                      help="real time: compute each step this long before it is due and send "
                           "it when due [µs, 0..2000] (default auto: just longer than the "
                           "recent compute time of a step; 0 = compute at the due time); a "
                           "command arriving inside the lead takes effect one step later")


def _add_vehicle_arguments(p: argparse.ArgumentParser) -> None:
    veh = p.add_argument_group("vehicle")
    veh.add_argument("--vehicle", choices=vehicle_names(), default="npsauv",
                     help="NPS AUV II 6-DOF model (default) or the IPDT plant")
    veh.add_argument("--kp", type=float, default=0.0506,
                     help="IPDT gain [m/s of depth rate per rad of stern plane] (default 0.0506)")
    veh.add_argument("--dead-time", type=float, default=6.0, dest="dead_time_s",
                     help="IPDT dead time [s] (default 6)")
    veh.add_argument("--speed", type=float, default=0.8,
                     help="surge speed through the water [m/s] (default 0.8)")
    veh.add_argument("--surge", choices=("hold", "free"), default="hold",
                     help="surge held at --speed (default) or driven by the propeller")
    veh.add_argument("--initial-depth", type=float, default=20.0,
                     help="depth at t = 0 [m] (default 20)")
    veh.add_argument("--heading-deg", type=float, default=0.0,
                     help="initial heading [deg] (default 0, north)")
    veh.add_argument("--physics-dt-s", type=float, default=0.01,
                     help="physics step [s] (default 0.01)")
    veh.add_argument("--noiseless", action="store_true", help="exact sensors (no noise)")
    veh.add_argument("--seed", type=int, default=0, help="sensor-noise seed (default 0)")
    veh.add_argument("--model-backend", choices=("python", "numba", "auto"), default=None,
                     help="NPS AUV II step: python, numba (in lockstep the sim is the "
                          "busier process, and numba makes a run about 1.4x faster for "
                          "~0.6 CPU s of start-up and ~110 MB), auto (IPI_MAV_MODEL, else "
                          "numba when installed); default: numba for a lockstep flight of "
                          "--duration-s 60 or more, else python (IPI_MAV_MODEL decides when "
                          "set); all give bit-identical runs")


def _add_run_arguments(p: argparse.ArgumentParser) -> None:
    run_g = p.add_argument_group("run")
    run_g.add_argument("--duration-s", type=float, default=None,
                       help="stop after this much sim time [s] (default: until stopped)")
    run_g.add_argument("--ready-file", type=Path, default=None,
                       help="once bound, write {host, port, pid, endpoint} JSON here "
                            "(atomically)")
    run_g.add_argument("--truth-csv", type=Path, default=None,
                       help="write ground truth (one row per truth message) here")
    run_g.add_argument("--summary-json", type=Path, default=None,
                       help="write the summary as JSON here at the end")
    run_g.add_argument("-v", "--verbose", action="store_true", help="log start-up events too")
    add_cpu_argument(run_g)


def _us_or_auto(text: str, bound_us: float) -> float | None:
    if text.strip().lower() == "auto":
        return None
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number of µs or 'auto'") from None
    if not (math.isfinite(value) and 0.0 <= value <= bound_us):
        raise argparse.ArgumentTypeError(
            f"{text} is out of range: use 0..{bound_us:g} µs or 'auto'")
    return value


def _spin_us(text: str) -> float | None:
    return _us_or_auto(text, 5000.0)


def _lead_us(text: str) -> float | None:
    return _us_or_auto(text, 2000.0)


def _write_json(path: Path, payload: dict[str, Any]) -> None:
    from ipi_mav.fileio import atomic_write_text

    clean = {k: (None if isinstance(v, float) and not math.isfinite(v) else v)
             for k, v in payload.items()}
    atomic_write_text(path, json.dumps(clean, indent=1) + "\n")


def setup_from_args(args: argparse.Namespace) -> Any:
    """The :class:`sim.setup.SimSetup` the options describe (without ``--config``)."""
    from ipi_mav.errors import ConfigError
    from sim.core import SimConfig
    from sim.sensors import SensorConfig
    from sim.setup import SimSetup
    from sim.sitl import SimProcessConfig
    from sim.sitl_core import SitlConfig
    from sim.vehicles.npsauv.model_backend import default_process_backend

    if not math.isfinite(args.heading_deg):
        raise ConfigError(f"--heading-deg {args.heading_deg} is invalid: must be finite")
    if not (math.isfinite(args.spin_us) and args.spin_us >= 0.0):
        raise ConfigError(f"--spin-us {args.spin_us} is invalid: use 0..10000 µs")
    sim_cfg = SimConfig(
        vehicle=args.vehicle, physics_dt_s=args.physics_dt_s,
        initial_depth_m=args.initial_depth, heading_rad=math.radians(args.heading_deg),
        surge=args.surge, u_m_s=args.speed, ipdt_kp=args.kp, ipdt_dead_time_s=args.dead_time_s,
        sensors=SensorConfig.noiseless() if args.noiseless else SensorConfig(), seed=args.seed,
        model_backend=(args.model_backend if args.model_backend is not None
                       else default_process_backend(lockstep=not args.realtime,
                                                    duration_s=args.duration_s)),
    )
    sitl_cfg = SitlConfig(
        mode="realtime" if args.realtime else "lockstep", rate_hz=args.rate_hz,
        truth_rate_hz=args.truth_rate_hz, speedup=args.speedup,
        lockstep_timeout_s=args.lockstep_timeout_s, on_timeout=args.on_timeout,
        silence_action=args.on_silence,
        give_up_s=args.give_up_s, actuator_delay_steps=args.actuator_delay_steps,
        duration_s=args.duration_s,
    )
    process = SimProcessConfig(
        host=args.host, port=args.port, sim=sim_cfg, sitl=sitl_cfg, spin_s=args.spin_us * 1e-6,
        connect_timeout_s=None if args.connect_timeout_s == 0 else args.connect_timeout_s,
        ready_file=args.ready_file, truth_csv=args.truth_csv,
        lockstep_spin_max_s=args.lockstep_spin_max_us * 1e-6,
        realtime_spin_s=(None if args.realtime_spin_us is None
                         else args.realtime_spin_us * 1e-6),
        realtime_step_lead_s=(None if args.realtime_step_lead_us is None
                              else args.realtime_step_lead_us * 1e-6),
    )
    return SimSetup(process=process, speculate=args.speculate, summary_json=args.summary_json,
                    cpu=args.cpu, verbose=args.verbose)


def setup(args: argparse.Namespace) -> Any:
    """The setup the process runs: the options', or ``--config``'s overlaid with them."""
    from sim.setup import SimSetup

    return setup_of(args, _add_arguments, setup_from_args, SimSetup)


def _check_host(host: str) -> None:
    """``--host``: an IPv4 address or a name that resolves to one (ConfigError, one line)."""
    import ipaddress
    import socket

    from ipi_mav.errors import ConfigError

    try:
        ipaddress.IPv4Address(host)
        return
    except ValueError:
        pass
    if host.replace(".", "").isdigit():  # 999.1.1.1: a malformed address, not a name
        raise ConfigError(f"--host {host}: not an IPv4 address (each of the four numbers "
                          "0..255); use 127.0.0.1 or one of this machine's addresses")
    try:
        socket.getaddrinfo(host, None, socket.AF_INET, socket.SOCK_DGRAM)
    except (OSError, UnicodeError) as exc:
        raise ConfigError(f"--host {host}: not an IPv4 address or a known host name "
                          f"({getattr(exc, 'strerror', None) or exc}); use 127.0.0.1") from None


def run(args: argparse.Namespace) -> int:
    """Run the sim process; 0 on a clean end, raises LinkTimeout (exit 3) on a failed run."""
    from ipi_mav.affinity import pin_self
    from ipi_mav.errors import LinkTimeout
    from ipi_mav.fileio import remove_stale_temps
    from ipi_mav.pathcheck import check_output_file
    from sim.setup import process_config
    from sim.sitl import SimProcess

    chosen = setup(args)
    _check_host(chosen.process.host)
    for name, path in (("ready-file", chosen.process.ready_file),
                       ("truth-csv", chosen.process.truth_csv),
                       ("summary-json", chosen.summary_json)):
        if path is not None:
            check_output_file(path, f"--{name}")
            remove_stale_temps(Path(path).parent)
    pin_self(chosen.cpu)
    cfg = process_config(chosen)
    logger = logging.getLogger("ipi_mav")
    if not logger.handlers:
        handler = logging.StreamHandler(sys.stderr)
        handler.setFormatter(logging.Formatter("ipi-mav sim: %(message)s"))
        logger.addHandler(handler)
        logger.propagate = False
    logger.setLevel(logging.INFO if chosen.verbose else logging.WARNING)

    stop_requested: list[int] = []

    def _on_signal(signum: int, frame: FrameType | None) -> None:
        stop_requested.append(signum)

    proc = SimProcess(cfg)
    old = {s: signal.signal(s, _on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        host, port = proc.local_address
        sitl = cfg.sitl
        mode = (f"real time x{sitl.speedup:g}" if sitl.mode == "realtime" else "lockstep")
        print(f"ipi-mav sim: listening on udpin:{host}:{port} ({mode}, {sitl.rate_hz:g} Hz, "
              f"{cfg.sim.vehicle}); autopilot: --sim {proc.endpoint}", flush=True)
        summary = proc.run(should_stop=lambda: bool(stop_requested))
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        proc.close()
    print(f"ipi-mav sim: {summary.line()}", flush=True)
    if chosen.summary_json is not None:
        _write_json(chosen.summary_json, summary.as_dict())
    if summary.failed:
        raise LinkTimeout(summary.stop_reason)
    return 0
