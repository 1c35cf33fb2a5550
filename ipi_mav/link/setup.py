"""What the link-emulator process is started with (:class:`LinkSetup`), shared by
``ipi-mav link`` (from its options or ``--config FILE.json``) and the in-process flight
(:mod:`ipi_mav.experiments.inprocess`, from a ``RunSpec``); both build the same
:class:`ipi_mav.link.program.LinkProgram` from its ``process`` config."""

from __future__ import annotations

from dataclasses import dataclass

from ipi_mav.errors import ConfigError
from ipi_mav.link.shell import LinkProcessConfig

__all__ = ["LinkSetup"]


@dataclass(frozen=True)
class LinkSetup:
    """Everything the link-emulator process needs.

    Parameters
    ----------
    process
        Listen and forward endpoints, the impairments (``process.link``), the shell's
        spin, duration, statistics and ready files.
    quiet
        No summary lines on exit.
    """

    process: LinkProcessConfig
    quiet: bool = False

    def __post_init__(self) -> None:
        if self.process.link.mode == "lockstep" and self.process.link.step_s is None:
            raise ConfigError("--mode lockstep needs --step-s, the sim step in seconds "
                              "(e.g. --step-s 0.01 for a 100 Hz sim)")
