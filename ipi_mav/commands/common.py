"""What the program commands (``sim``, ``autopilot``, ``link``) share: ``--cpu``,
``--config FILE.json`` (a setup dataclass, :mod:`ipi_mav.configfile`) and the hint of a
port in use that names the option holding it (:func:`port_option_hint`)."""

from __future__ import annotations

import argparse
import contextlib
import errno
import re
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

__all__ = ["add_config_argument", "add_cpu_argument", "port_option_hint", "setup_of"]

_BIND_ADDRESS = re.compile(r"cannot bind UDP \S+?:(\d+): port in use")


@contextlib.contextmanager
def port_option_hint(options: Mapping[int, str]) -> Iterator[None]:
    """A "port in use" error names the option that asked for that port (``--gcs``,
    ``--listen``; :mod:`ipi_mav.mavlink.udp` says ``--port``, the simulator's)."""
    from ipi_mav.errors import LinkError

    try:
        yield
    except LinkError as exc:
        cause = exc.__cause__
        m = _BIND_ADDRESS.search(str(exc))
        if (isinstance(cause, OSError) and cause.errno == errno.EADDRINUSE and m is not None
                and int(m[1]) in options and "with --port" in str(exc)):
            raise LinkError(str(exc).replace("with --port", f"with {options[int(m[1])]}")
                            ) from cause
        raise


def add_cpu_argument(p: Any) -> None:
    """``--cpu N``: run the process on CPU N only (``sched_setaffinity``)."""
    p.add_argument("--cpu", type=int, default=None, metavar="N",
                   help="run on CPU N only (Linux affinity; e.g. the sim and the autopilot "
                        "of one lockstep pair on one CPU, another pair on another)")


def add_config_argument(p: argparse.ArgumentParser, setup: str) -> None:
    """``--config FILE.json``: the process's setup as a file (what ``ipi-mav run`` passes)."""
    p.add_argument("--config", type=Path, default=None, metavar="FILE.json",
                   help=f"start from this {setup} (JSON, ipi_mav.configfile; the runner "
                        "writes one per process); options given beside it override the "
                        "fields they set")


def setup_of(args: argparse.Namespace, add_arguments: Callable[[argparse.ArgumentParser], None],
             from_args: Callable[[argparse.Namespace], Any], cls: type,
             required: Sequence[str] = ()) -> Any:
    """The setup of a program's options: :func:`from_args` of them, or with ``--config``
    the file's setup overlaid with what the options change from their defaults
    (:func:`ipi_mav.configfile.overlay`). ``required``: the options a plain parse needs."""
    if args.config is None:
        return from_args(args)
    from ipi_mav import configfile

    q = argparse.ArgumentParser(add_help=False)
    add_arguments(q)
    defaults = q.parse_args(list(required))
    for name, value in vars(defaults).items():  # options the file stands in for
        if getattr(args, name, None) is None and value is not None:
            setattr(args, name, value)
    return configfile.overlay(configfile.read(cls, args.config), from_args(defaults),
                              from_args(args))
