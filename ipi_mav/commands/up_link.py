"""``ipi-mav up --gcs-link-*``: the options of the bad ground-station link and its config.

The link emulator's real-time core (:class:`~ipi_mav.link.realtime.LinkCore`) between
the vehicle and its ground stations (:mod:`ipi_mav.link.gcs_shell`), in **wall time**
(a ground station lives in wall time, whatever ``--speedup`` is). Both directions get
the same impairments and their own random streams (seed ``--gcs-link-seed``).
"""

from __future__ import annotations

import argparse
from typing import Any

from ipi_mav.errors import ConfigError
from ipi_mav.validate import in_range

__all__ = ["add_gcs_link_arguments", "describe", "gcs_link_config"]

#: Extra hold of a reordered datagram when ``--gcs-link-reorder-delay-ms`` is not given [ms]:
#: long enough for the next few telemetry messages (tens per second) to overtake it.
DEFAULT_REORDER_DELAY_MS = 100.0


def add_gcs_link_arguments(p: argparse.ArgumentParser) -> None:
    """Register the ``--gcs-link-*`` options on ``ipi-mav up``."""
    g = p.add_argument_group(
        "bad ground-station link", "put the link emulator between the vehicle and its ground "
        "stations (wall time, both directions; ground stations use the endpoints printed)")
    g.add_argument("--gcs-link-delay-ms", type=float, default=None, metavar="MS",
                   help="one-way delay [ms]")
    g.add_argument("--gcs-link-jitter-ms", type=float, default=None, metavar="MS",
                   help="standard deviation of the delay [ms] (truncated normal, FIFO)")
    g.add_argument("--gcs-link-loss", type=float, default=None, metavar="P",
                   help="loss probability per datagram, 0..1")
    g.add_argument("--gcs-link-reorder", type=float, default=None, metavar="P",
                   help="probability that a datagram is held back and overtaken, 0..1")
    g.add_argument("--gcs-link-reorder-delay-ms", type=float, default=None, metavar="MS",
                   help=f"extra hold of a reordered datagram [ms] (default "
                        f"{DEFAULT_REORDER_DELAY_MS:g})")
    g.add_argument("--gcs-link-duplicate", type=float, default=None, metavar="P",
                   help="probability that a datagram is delivered twice, 0..1")
    g.add_argument("--gcs-link-bandwidth-bps", type=float, default=None, metavar="B",
                   help="serialization rate [bit/s] (e.g. 57600 for a SiK radio), with a "
                        "drop-tail queue of one second of it")
    g.add_argument("--gcs-link-seed", type=int, default=0, metavar="N",
                   help="seed of the link's random draws (default 0)")


def gcs_link_config(args: argparse.Namespace) -> Any:
    """The :class:`~ipi_mav.link.config.LinkConfig` the ``--gcs-link-*`` options ask for, or
    None when none of them is given (the ground stations talk to the autopilot directly).

    Raises
    ------
    ConfigError
        A value out of range (the message names the option).
    """
    from ipi_mav.link.config import DirectionConfig, LinkConfig

    names = ("delay_ms", "jitter_ms", "loss", "reorder", "reorder_delay_ms", "duplicate",
             "bandwidth_bps")
    given = {n: getattr(args, f"gcs_link_{n}") for n in names}
    if all(v is None for v in given.values()):
        return None
    v = {n: (0.0 if x is None else float(x)) for n, x in given.items()}
    for n in ("delay_ms", "jitter_ms", "reorder_delay_ms"):
        in_range(f"--gcs-link-{n.replace('_', '-')}", v[n], 0.0, 3_600_000.0, "ms")
    for n in ("loss", "reorder", "duplicate"):
        in_range(f"--gcs-link-{n}", v[n], 0.0, 1.0)
    bw = given["bandwidth_bps"]
    if bw is not None:
        in_range("--gcs-link-bandwidth-bps", float(bw), 1.0, 1e10, "bit/s")
    if args.gcs_link_seed < 0:
        raise ConfigError(f"--gcs-link-seed {args.gcs_link_seed} is invalid: use an integer >= 0")
    reorder_ms = (given["reorder_delay_ms"] if given["reorder_delay_ms"] is not None
                  else DEFAULT_REORDER_DELAY_MS)
    bytes_s = None if bw is None else float(bw) / 8.0
    direction = DirectionConfig(
        delay_s=v["delay_ms"] / 1000.0, jitter_s=v["jitter_ms"] / 1000.0, loss=v["loss"],
        duplicate=v["duplicate"], reorder=v["reorder"],
        reorder_delay_s=float(reorder_ms) / 1000.0 if v["reorder"] > 0.0 else 0.0,
        bandwidth_bytes_s=bytes_s,
        queue_bytes=65536 if bytes_s is None else max(2048, int(bytes_s)))
    return LinkConfig(up=direction, down=direction, seed=args.gcs_link_seed, mode="realtime")


def describe(config: Any) -> str:
    """One line for ``up`` to print: what the bad link does."""
    d = config.up
    parts = [f"delay {d.delay_s * 1e3:g} ms", f"jitter {d.jitter_s * 1e3:g} ms",
             f"loss {d.loss:g}", f"reorder {d.reorder:g}"]
    if d.duplicate:
        parts.append(f"duplicate {d.duplicate:g}")
    if d.bandwidth_bytes_s is not None:
        parts.append(f"{d.bandwidth_bytes_s * 8:g} bit/s")
    return ", ".join(parts) + f" each way, seed {config.seed}"
