"""``ipi-mav link``: the link emulator, a UDP relay with delay, jitter, loss, duplication,
reordering and a bandwidth cap, in real time or in lockstep (see ``docs/link.md``).

Options without a direction prefix set both directions; ``--up-*`` / ``--down-*``
override one (``up`` = listen -> forward, ``down`` = the replies).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from ipi_mav.commands.common import add_config_argument, setup_of

__all__ = ["add_parser", "build_link_config", "run", "setup", "setup_from_args"]

# (option stem, DirectionConfig field, type, scale to SI, help)
_DIRECTION_OPTIONS: tuple[tuple[str, str, type, float, str], ...] = (
    ("delay-ms", "delay_s", float, 1e-3, "constant one-way delay [ms]"),
    ("jitter-ms", "jitter_s", float, 1e-3, "standard deviation of the delay variation [ms]"),
    ("loss", "loss", float, 1.0, "Bernoulli loss probability, 0..1"),
    ("ge-p", "ge_p", float, 1.0, "Gilbert-Elliott P(good->bad) per datagram, 0..1 (0: off)"),
    ("ge-r", "ge_r", float, 1.0, "Gilbert-Elliott P(bad->good) per datagram, 0..1"),
    ("ge-loss-good", "ge_loss_good", float, 1.0, "loss probability in the good state"),
    ("ge-loss-bad", "ge_loss_bad", float, 1.0, "loss probability in the bad state"),
    ("dup", "duplicate", float, 1.0, "duplication probability, 0..1"),
    ("reorder", "reorder", float, 1.0, "reordering probability, 0..1"),
    ("reorder-delay-ms", "reorder_delay_s", float, 1e-3,
     "extra hold of a reordered datagram [ms]"),
    ("bandwidth-bytes-s", "bandwidth_bytes_s", float, 1.0, "bandwidth cap [bytes/s]"),
    ("bandwidth-bps", "bandwidth_bytes_s", float, 1.0 / 8.0,
     "bandwidth cap [bits/s] (alternative to --bandwidth-bytes-s)"),
    ("queue-bytes", "queue_bytes", int, 1.0, "drop-tail queue before the serializer [bytes]"),
    ("overhead-bytes", "overhead_bytes", int, 1.0,
     "bytes added per datagram for serialization (28 = IPv4+UDP)"),
)


def _dest(prefix: str, stem: str) -> str:
    return (prefix + stem).replace("-", "_")


def add_parser(subparsers: Any) -> None:
    """Register ``ipi-mav link``."""
    p = subparsers.add_parser(
        "link", help="UDP link emulator: delay, jitter, loss, duplication, reordering",
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    _add_arguments(p)
    p.set_defaults(func=run)


def _add_arguments(p: argparse.ArgumentParser) -> None:
    add_config_argument(p, "ipi_mav.link.setup.LinkSetup")
    p.add_argument("--listen", default=None, metavar="udpin:HOST:PORT",
                   help="where the client sends (port 0: a free port, see --ready-file); "
                        "required without --config")
    p.add_argument("--forward", default=None, metavar="udpout:HOST:PORT",
                   help="the server the link forwards to; required without --config")
    p.add_argument("--mode", choices=("realtime", "lockstep"), default="realtime",
                   help="realtime: hold packets to the wall clock; lockstep: delay PX4 HIL "
                        "actuator commands by whole sim steps (default realtime)")
    p.add_argument("--step-s", type=float, default=None,
                   help="sim step [s] (lockstep; k = round(total delay / step))")
    p.add_argument("--lockstep-initial", choices=("hold", "first", "neutral"), default="hold",
                   help="lockstep: answer for the first k steps: hold = NaN controls, the "
                        "ipi-mav sim keeps its own initial command (default); first = the "
                        "autopilot's first command; neutral = all controls 0")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--jitter-dist", choices=("normal", "uniform", "exponential"),
                   default=None, help="jitter distribution, both directions (default normal)")
    p.add_argument("--jitter-reorders", action="store_true",
                   help="let jitter reorder datagrams (default: FIFO delivery)")
    g = p.add_argument_group("impairments (both directions; --up-X / --down-X override one)")
    for stem, _field, typ, _scale, help_text in _DIRECTION_OPTIONS:
        g.add_argument(f"--{stem}", type=typ, default=None, dest=_dest("", stem), help=help_text)
    for prefix in ("up", "down"):
        for stem, _field, typ, _scale, _help in _DIRECTION_OPTIONS:
            g.add_argument(f"--{prefix}-{stem}", type=typ, default=None,
                           dest=_dest(prefix + "_", stem), help=argparse.SUPPRESS)
        g.add_argument(f"--{prefix}-jitter-dist", choices=("normal", "uniform", "exponential"),
                       default=None, dest=f"{prefix}_jitter_dist", help=argparse.SUPPRESS)
    p.add_argument("--spin-us", type=float, default=1000.0,
                   help="busy-wait before each real-time delivery [us], 0..5000 "
                        "(0: select only; default 1000)")
    p.add_argument("--spin-after-us", type=float, default=0.0,
                   help="busy-poll this long after each received datagram [us], 0..10000 "
                        "(default 0; a few hundred speeds lockstep up when a core is free)")
    p.add_argument("--no-kernel-timestamps", dest="kernel_timestamps", action="store_false",
                   help="real time: start each hold when the link reads the datagram, not at "
                        "the kernel's receive timestamp (the default where Linux provides it)")
    p.add_argument("--duration-s", type=float, default=None,
                   help="stop after this many seconds (default: run until SIGTERM/SIGINT)")
    p.add_argument("--stats-json", type=Path, default=None,
                   help="write statistics here on exit (atomically)")
    p.add_argument("--ready-file", type=Path, default=None,
                   help="write {listen_port, forward_local_port, pid} here once bound")
    p.add_argument("--quiet", action="store_true", help="no summary lines on exit")


def build_link_config(args: argparse.Namespace) -> Any:
    """The :class:`~ipi_mav.link.core.LinkConfig` the parsed options describe."""
    from ipi_mav.errors import ConfigError
    from ipi_mav.link.core import DirectionConfig, LinkConfig

    def direction(prefix: str) -> DirectionConfig:
        kwargs: dict[str, Any] = {}
        for stem, field, _typ, scale, _help in _DIRECTION_OPTIONS:
            value = getattr(args, _dest(prefix + "_", stem))
            if value is None:
                value = getattr(args, _dest("", stem))
            if value is None:
                continue
            if field in kwargs:
                raise ConfigError(
                    f"--bandwidth-bytes-s and --bandwidth-bps both set the {prefix} bandwidth; "
                    "give one of them"
                )
            kwargs[field] = value * scale if scale != 1.0 else value
        dist = getattr(args, f"{prefix}_jitter_dist") or args.jitter_dist
        if dist is not None:
            kwargs["jitter_distribution"] = dist
        kwargs["jitter_reorders"] = bool(args.jitter_reorders)
        return DirectionConfig(**kwargs)

    return LinkConfig(up=direction("up"), down=direction("down"), seed=args.seed,
                      mode=args.mode, step_s=args.step_s)


def _check_out(path: Path | None, option: str) -> None:
    from ipi_mav.pathcheck import check_output_file

    if path is not None:
        check_output_file(path, option)


def setup_from_args(args: argparse.Namespace) -> Any:
    """The :class:`ipi_mav.link.setup.LinkSetup` the options describe (without ``--config``)."""
    from ipi_mav.errors import ConfigError
    from ipi_mav.link.setup import LinkSetup
    from ipi_mav.link.shell import LinkProcessConfig
    from ipi_mav.mavlink.endpoint import parse_endpoint

    missing = [f"--{n}" for n in ("listen", "forward") if getattr(args, n) is None]
    if missing:
        raise ConfigError(f"the following arguments are required: {', '.join(missing)} "
                          "(or --config FILE.json)")
    listen = parse_endpoint(args.listen)
    forward = parse_endpoint(args.forward)
    if args.mode == "lockstep" and args.step_s is None:
        raise ConfigError("--mode lockstep needs --step-s, the sim step in seconds "
                          "(e.g. --step-s 0.01 for a 100 Hz sim)")
    if not 0.0 <= args.spin_us <= 5000.0:
        raise ConfigError(f"--spin-us {args.spin_us} is out of range; use 0..5000")
    spin_after_us = args.spin_after_us
    if not 0.0 <= spin_after_us <= 10000.0:
        raise ConfigError(f"--spin-after-us {spin_after_us} is out of range; use 0..10000")
    if args.duration_s is not None and not args.duration_s > 0.0:
        raise ConfigError(f"--duration-s {args.duration_s} is out of range; use > 0")
    return LinkSetup(process=LinkProcessConfig(
        listen=listen, forward=forward, link=build_link_config(args),
        spin_s=args.spin_us * 1e-6, duration_s=args.duration_s,
        stats_json=args.stats_json, ready_file=args.ready_file,
        lockstep_initial=args.lockstep_initial, spin_after_s=spin_after_us * 1e-6,
        kernel_timestamps=args.kernel_timestamps,
    ), quiet=args.quiet)


def setup(args: argparse.Namespace) -> Any:
    """The setup the process runs: the options', or ``--config``'s overlaid with them."""
    from ipi_mav.link.setup import LinkSetup

    return setup_of(args, _add_arguments, setup_from_args, LinkSetup,
                    required=("--listen", "udpin:127.0.0.1:0", "--forward",
                              "udpout:127.0.0.1:1"))


def run(args: argparse.Namespace) -> int:
    """Run the link emulator until SIGTERM/SIGINT or ``--duration-s``; one line per direction."""
    from ipi_mav.commands.common import port_option_hint
    from ipi_mav.link.shell import run_link

    chosen = setup(args)
    _check_out(chosen.process.stats_json, "--stats-json")
    _check_out(chosen.process.ready_file, "--ready-file")
    with port_option_hint({chosen.process.listen.port: "--listen"}):
        result = run_link(chosen.process)
    if not chosen.quiet:
        for line in result.stats.summary_lines():
            print(f"ipi-mav link: {line}", file=sys.stdout)
        if result.no_peer_drops:
            print(f"ipi-mav link: down: {result.no_peer_drops} datagrams dropped before any "
                  "client spoke to the listen endpoint", file=sys.stdout)
        sys.stdout.flush()
    return 0
