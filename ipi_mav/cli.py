"""The ``ipi-mav`` command line.

Every subcommand lives in its own module under :mod:`ipi_mav.commands`; this
module only wires them together and maps errors to exit codes:

* 0: success;
* 1: the job ran but its result is a failure (e.g. an unstable run when asked to check);
* 2: bad usage or bad input (argparse's convention), one line on stderr;
* 3: a link or runtime problem (port in use, peer gone, timeout) or a file-system error
  (a path that cannot be read or written: the path and the cause), one line on stderr;
* 130 / 143: stopped by SIGINT (Ctrl-C) / SIGTERM, after the same clean-up.

A child process of ``run``, ``up``, ``sweep`` ... ends with its parent
(:func:`ipi_mav.lifeline.die_with_parent`, the first thing :func:`main` does).
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence
from typing import Any, NoReturn

from ipi_mav import __version__
from ipi_mav.errors import ConfigError, IpiMavError
from ipi_mav.lifeline import Terminated, die_with_parent, sigterm_as_interrupt

__all__ = ["COMMAND_MODULES", "build_parser", "main"]

#: Subcommand modules, in the order ``--help`` lists them.
COMMAND_MODULES: tuple[str, ...] = (
    "ipi_mav.commands.tune",
    "ipi_mav.commands.link",
    "ipi_mav.commands.identify",
    "ipi_mav.commands.paper",
    "ipi_mav.commands.sim",
    "ipi_mav.commands.autopilot",
    "ipi_mav.commands.run",
    "ipi_mav.commands.demo",
    "ipi_mav.commands.up",
    "ipi_mav.commands.sweep",
    "ipi_mav.commands.bench",
)


class _OneLineParser(argparse.ArgumentParser):
    """argparse, but a usage error is one line on stderr (what is wrong, where to look), exit 2.

    Subparsers inherit the class (``add_subparsers`` uses ``type(self)``).
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        #: The subcommands' parsers by name (filled on the top-level one by :func:`build_parser`).
        self.subcommands: dict[str, argparse.ArgumentParser] = {}

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    """Build the top-level parser with every registered subcommand."""
    parser = _OneLineParser(
        prog="ipi-mav",
        description=(
            "MAVLink autopilot emulator for underwater vehicles: I + PI depth control "
            "(Kadam), an NPS AUV II SITL, a link emulator and latency experiments."
        ),
    )
    parser.add_argument("--version", action="version", version=f"ipi-mav {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        module = importlib.import_module(name)
        module.add_parser(sub)
    parser.subcommands = dict(sub.choices)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; return the process exit code."""
    die_with_parent()
    parser = build_parser()
    args, extra = parser.parse_known_args(argv)
    if extra:  # an unknown option is the subcommand's usage error: "ipi-mav run: error: ..."
        subcommands = getattr(parser, "subcommands", {})
        subcommands.get(getattr(args, "command", None) or "", parser).error(
            f"unrecognized arguments: {' '.join(extra)}")
    func = getattr(args, "func", None)
    if func is None:
        parser.print_help(sys.stderr)
        return 2
    try:
        with sigterm_as_interrupt():
            code: int = func(args)
    except ConfigError as exc:
        print(f"ipi-mav {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except IpiMavError as exc:
        print(f"ipi-mav {args.command}: error: {exc}", file=sys.stderr)
        return 3
    except OSError as exc:  # a file-system error no check caught up front: path and cause
        from ipi_mav.pathcheck import describe_os_error

        print(f"ipi-mav {args.command}: error: {describe_os_error(exc)}", file=sys.stderr)
        return 3
    except Terminated:
        return 143
    except KeyboardInterrupt:
        return 130
    return code
