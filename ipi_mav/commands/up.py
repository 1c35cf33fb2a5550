"""``ipi-mav up``: the simulator and the autopilot in real time, until Ctrl-C.

What you start before opening MAVProxy, QGroundControl or a pymavlink script:
both processes on loopback (the simulator on a free port), the vehicle in
ALT_HOLD, armed, holding its initial depth (or flying ``--depth-steps``),
paced by the wall clock × ``--speedup``. The ground-station endpoint is
printed. Ctrl-C (SIGINT) or SIGTERM stops both processes cleanly, by PID; a
``kill -9`` of ``up`` stops them too (they end with their parent,
:mod:`ipi_mav.lifeline`). A child that dies ends ``up`` (exit 3, naming it);
with ``--out`` what it wrote stays there (a killed simulator's truth as
``truth.csv``).

``--gcs-link-*`` puts the link emulator (wall time) between the vehicle and its ground
stations, on the same endpoints; ``--out DIR`` keeps ``gcs.tlog`` (both directions of
every ground-station link, MAVProxy-style) beside ``run.tlog``.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from types import FrameType
from typing import Any

from ipi_mav.vehicles import vehicle_names

__all__ = ["DEFAULT_GCS", "add_parser", "run"]

#: Where the autopilot sends by default (ArduSub SITL / BlueOS: UDP 14550 on the GCS host).
DEFAULT_GCS = "udpout:127.0.0.1:14550"


def add_parser(subparsers: Any) -> None:
    """Register ``ipi-mav up``."""
    from ipi_mav.commands.autopilot import add_depth_loop_arguments, add_signing_arguments
    from ipi_mav.commands.run import add_link_arguments
    from ipi_mav.commands.up_link import add_gcs_link_arguments

    p = subparsers.add_parser(
        "up", help="sim + autopilot in real time until Ctrl-C; prints the GCS endpoint",
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--speedup", type=float, default=1.0,
                   help="sim seconds per wall second (default 1)")
    p.add_argument("--gcs", action="append", default=None, metavar="ENDPOINT",
                   help=f"ground-station endpoint, repeatable (default {DEFAULT_GCS})")
    p.add_argument("--params", type=Path, default=None, metavar="FILE",
                   help="ground-station parameter file (loaded if present, saved atomically "
                        "on every change)")
    p.add_argument("--vehicle", choices=vehicle_names(), default="npsauv")
    p.add_argument("--initial-depth", type=float, default=None,
                   help="depth the vehicle starts at [m] (default 20)")
    p.add_argument("--depth-steps", default=None, metavar="T:D,...",
                   help="optional depth schedule in sim time (default: hold the start depth)")
    p.add_argument("--seed", type=int, default=0, help="simulator noise seed")
    p.add_argument("--surge", choices=("hold", "free"), default="hold",
                   help="surge speed held at --speed (default), or driven by the propeller "
                        "(the pilot's forward stick then changes the speed)")
    p.add_argument("--out", type=Path, default=None,
                   help="keep the logs (run.csv, run.tlog, gcs.tlog: the ground-station "
                        "links, process logs) in this directory")
    add_signing_arguments(p)
    add_depth_loop_arguments(p)
    add_gcs_link_arguments(p)
    add_link_arguments(p)  # the simulator link (issue 18: watch the auto-tune absorb a delay)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Start both processes, print the endpoints, wait for Ctrl-C, stop both."""
    import shutil
    import tempfile

    from ipi_mav.errors import SimulationError
    from ipi_mav.experiments.processes import SitlProcesses

    _check_paths(args)
    plan = _plan(args)
    spec, endpoints, relays = plan.spec, plan.endpoints, plan.relays
    fresh_out = args.out is not None and not Path(args.out).exists()
    work = args.out if args.out is not None else Path(tempfile.mkdtemp(prefix="ipi-mav-up-"))
    stop: list[int] = []

    def _on_signal(signum: int, _frame: FrameType | None) -> None:
        stop.append(signum)

    old = {s: signal.signal(s, _on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    procs = SitlProcesses(spec, Path(work), duration_s=None)
    try:
        for relay in relays:
            relay.start()
        try:
            _write_keys(plan.passphrase_key)
            procs.start()
        except BaseException:
            procs.stop()
            if fresh_out:  # a refused start leaves no half-written output directory
                shutil.rmtree(work, ignore_errors=True)
            raise
        pids = procs.pids()
        print(f"ipi-mav up: sim pid {pids['sim']} on udpin:127.0.0.1:{procs.sim_port} "
              f"(real time x{args.speedup:g}), autopilot pid {pids['autopilot']}", flush=True)
        _print_link(spec, pids)
        _print_ground_stations(endpoints, plan.has_gcs, relays)
        print(f"ipi-mav up: logs in {work}; Ctrl-C stops both", flush=True)
        while not stop:
            dead = procs.first_dead()
            if dead is not None:
                raise SimulationError(f"stopped: {dead.failure()}")
            time.sleep(0.1)
        print("ipi-mav up: stopping both processes", file=sys.stderr, flush=True)
    finally:
        procs.stop()
        for relay in relays:
            relay.stop(Path(work) / "gcs-link.json" if args.out is not None else None)
        for s, h in old.items():
            signal.signal(s, h)
        _finish(procs, Path(work), keep=args.out is not None)
        _write_keys(plan.passphrase_key, remove=True)
    return 0


@dataclass(frozen=True)
class _Plan:
    """What ``up`` starts: the flight, the ground-station endpoints and their bad-link
    relays (bound, not started), signing keys to write once the clean-up is in place."""

    spec: Any  # RunSpec
    endpoints: list[str]
    relays: list[Any]
    passphrase_key: list[tuple[Path, bytes]]
    has_gcs: bool


def _plan(args: argparse.Namespace) -> _Plan:
    """Check the options and build :class:`_Plan` (raises ConfigError, one line)."""
    from ipi_mav.api import gcs_available
    from ipi_mav.autopilot.schedule import parse_depth_steps
    from ipi_mav.commands.autopilot import depth_loop_from_args
    from ipi_mav.experiments.specs import RunSpec
    from ipi_mav.mavlink.endpoint import parse_endpoint

    has_gcs = gcs_available()
    passphrase_key: list[tuple[Path, bytes]] = []  # written once the cleanup is in place
    endpoints = [str(parse_endpoint(e)) for e in (args.gcs or [DEFAULT_GCS])]
    if args.gcs and not has_gcs:
        from ipi_mav.errors import ConfigError

        raise ConfigError("--gcs is not available in this build (no ground-station side)")
    signing_args = _signing_args(args, passphrase_key) if has_gcs else []  # checked first
    relays = _gcs_link_relays(args, endpoints, has_gcs)
    ap_args: list[str] = []
    if has_gcs:
        for ep in [r.vehicle_endpoint for r in relays] or endpoints:
            ap_args += ["--gcs", ep]
        if args.params is not None:
            ap_args += ["--params", str(Path(args.params).resolve())]
        if args.out is not None:  # beside run.tlog (the simulator link's)
            ap_args += ["--gcs-tlog", str(Path(args.out).resolve() / "gcs.tlog")]
        ap_args += signing_args
    depth_loop = depth_loop_from_args(args)
    if has_gcs and args.params is not None:
        _warn_params_file(Path(args.params), depth_loop)
    spec = RunSpec(schedule=parse_depth_steps(args.depth_steps) if args.depth_steps else None,
                   duration_s=None, vehicle=args.vehicle, lockstep=False, speedup=args.speedup,
                   seed=args.seed, depth_loop=depth_loop,
                   surge_speed_m_s=args.speed, initial_depth_m=args.initial_depth,
                   autopilot_args=tuple(ap_args), link=_sim_link(args),
                   sim_args=("--surge", "free") if args.surge == "free" else ())
    return _Plan(spec=spec, endpoints=endpoints, relays=relays,
                 passphrase_key=passphrase_key, has_gcs=has_gcs)


def _gcs_link_relays(args: argparse.Namespace, endpoints: list[str], has_gcs: bool) -> list[Any]:
    """The bad link's relays, one per ground-station endpoint (none without
    ``--gcs-link-*``); their sockets are bound, their threads not started."""
    from ipi_mav.commands.up_link import gcs_link_config

    config = gcs_link_config(args)
    if config is None:
        return []
    from ipi_mav.errors import ConfigError
    from ipi_mav.link.gcs_shell import GcsLinkRelay
    from ipi_mav.mavlink.endpoint import parse_endpoint

    if not has_gcs:
        raise ConfigError("--gcs-link-* needs the ground-station side, which this build lacks")
    relays: list[Any] = []
    try:
        for ep in endpoints:
            relays.append(GcsLinkRelay(parse_endpoint(ep), config))
    except BaseException:
        for r in relays:
            r.stop()
        raise
    return relays


def _print_ground_stations(endpoints: list[str], has_gcs: bool, relays: list[Any]) -> None:
    """The lines telling the user where to connect a ground station."""
    from ipi_mav.mavlink.endpoint import parse_endpoint

    if not has_gcs:
        print("ipi-mav up: ground station: not available in this build (the ground-station "
              f"side would serve {endpoints[0]})", flush=True)
        return
    for ep in endpoints:
        peer = parse_endpoint(ep).peer_string()
        print(f"ipi-mav up: ground station: the autopilot serves {ep}; connect with "
              f"mavutil.mavlink_connection('{peer}') or "
              f"mavproxy.py --master={peer}", flush=True)
    if relays:
        from ipi_mav.commands.up_link import describe

        print(f"ipi-mav up: bad ground-station link on {', '.join(endpoints)}: "
              f"{describe(relays[0].program.config)} (wall time)", flush=True)


def _sim_link(args: argparse.Namespace) -> Any:
    """The simulator link's emulator (``--link-*``, as ``run`` has), None without."""
    from ipi_mav.commands.run import link_from_args

    return link_from_args(args)


def _print_link(spec: Any, pids: dict[str, int]) -> None:
    """The link emulator's line of the start-up report (``--link-*``; nothing without)."""
    if spec.link is not None:
        print(f"ipi-mav up: link emulator pid {pids.get('link')} on the simulator link "
              f"({1e3 * spec.link.delay_s:g} ms each way, jitter "
              f"{1e3 * spec.link.jitter_s:g} ms, loss {spec.link.loss:g})", flush=True)


def _check_paths(args: argparse.Namespace) -> None:
    """Up front, before any process: ``--out`` must be a directory we can write (or create),
    ``--params`` UTF-8 text in a directory we can write (it is saved there); the temporary
    files dead processes left there are removed (:func:`ipi_mav.fileio.remove_stale_temps`)."""
    from ipi_mav.fileio import remove_stale_temps
    from ipi_mav.pathcheck import check_output_dir, check_output_file, check_text_file

    if args.params is not None:
        check_text_file(args.params, "--params", expected="a text file of NAME VALUE lines")
        check_output_file(args.params, "--params")
        remove_stale_temps(Path(args.params).parent)
    if args.out is not None:
        check_output_dir(args.out, "--out")
        remove_stale_temps(args.out)


def _finish(procs: Any, work: Path, *, keep: bool) -> None:
    """Remove the temporary ``work`` directory, or (``--out``) keep it; a simulator killed
    before it could move its truth file into place leaves its rows as ``truth.csv``
    (:func:`ipi_mav.fileio.salvage_temp`), not as a hidden temporary file."""
    import shutil

    from ipi_mav.fileio import salvage_temp

    if not keep:
        shutil.rmtree(work, ignore_errors=True)
    elif procs.sim is not None and not (work / "truth.csv").exists():
        salvage_temp(work / "truth.csv", procs.sim.pid)


def _write_keys(keys: list[tuple[Path, bytes]], *, remove: bool = False) -> None:
    """Write each (path, key) as 64 hex digits, mode 0600, new files only; or remove them."""
    for path, key in keys:
        if remove:
            path.unlink(missing_ok=True)
            continue
        with os.fdopen(os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600), "w",
                       encoding="ascii") as fh:
            fh.write(key.hex() + "\n")


def _signing_args(args: argparse.Namespace, passphrase_key: list[tuple[Path, bytes]]
                  ) -> list[str]:
    """The autopilot's signing option: a key file, checked here (one-line error if bad).

    A passphrase's key (SHA-256, as MAVProxy derives it) goes to a mode-0600 temporary
    file (appended to ``passphrase_key`` for the caller to write and delete), so the
    passphrase never appears on the child's command line.
    """
    import secrets
    import tempfile

    from ipi_mav.mavlink.signing import SigningConfig

    if args.signing_key_file is not None:
        SigningConfig.from_key_file(args.signing_key_file)
        return ["--signing-key-file", str(Path(args.signing_key_file).resolve())]
    if args.signing_passphrase is None:
        return []
    key = SigningConfig.from_passphrase(args.signing_passphrase).secret_key
    path = Path(tempfile.gettempdir()) / f".ipi-mav-signing-{secrets.token_hex(8)}.key"
    passphrase_key.append((path, key))
    return ["--signing-key-file", str(path)]


def _warn_params_file(path: Path, depth_loop: Any) -> None:
    """The ``--params`` file's refused entries, one warning line each on stderr, up front.

    The autopilot refuses them too (and says so in its log and by STATUSTEXT) and starts
    with the rest; this is so the user of ``up`` sees it (issue 14).
    """
    import sys

    from ipi_mav.autopilot.params import ParamStore
    from ipi_mav.gcs.port import params_from_depth_loop

    if not path.is_file():
        return
    store = ParamStore(overrides=params_from_depth_loop(depth_loop), path=path)
    for text in store.refused:
        print(f"ipi-mav up: warning: parameter file {text}", file=sys.stderr)
