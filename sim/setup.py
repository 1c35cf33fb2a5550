"""What the simulator process is started with (:class:`SimSetup`) and the one builder of its
objects, shared by ``ipi-mav sim`` (from its options or ``--config FILE.json``) and the
in-process flight (:mod:`ipi_mav.experiments.inprocess`, from a ``RunSpec``).

:func:`process_config` is the :class:`~sim.sitl.SimProcessConfig` the process runs with
(speculation resolved in the process itself: ``auto`` depends on the CPUs *it* may use,
and the runner pins its children), :func:`build_cores` the plant and its exchange.
"""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from ipi_mav.errors import ConfigError
from sim.core import SimCore
from sim.sitl import SimProcessConfig
from sim.sitl_core import SitlCore

__all__ = ["SimSetup", "SpeculateChoice", "build_cores", "process_config", "speculate"]

SpeculateChoice = Literal["auto", "on", "off"]


@dataclass(frozen=True)
class SimSetup:
    """Everything the simulator process needs to build its objects.

    Parameters
    ----------
    process
        The plant (``process.sim``), its exchange (``process.sitl``) and the shell's
        settings (address, spin, ready and truth files). ``process.sitl.speculate`` and
        ``process.adaptive_speculation`` are set from ``speculate`` by :func:`process_config`.
    speculate
        Step the physics ahead while the autopilot works (lockstep): ``auto`` (with 2+
        usable CPUs, measured as it runs and used while it pays), ``on`` or ``off``.
    summary_json
        Write the summary here at the end (None: not written).
    cpu
        Run on this CPU only (Linux affinity); None: the scheduler's choice.
    verbose
        Log start-up events too.
    """

    process: SimProcessConfig = field(default_factory=SimProcessConfig)
    speculate: SpeculateChoice = "auto"
    summary_json: Path | None = None
    cpu: int | None = None
    verbose: bool = False

    def __post_init__(self) -> None:
        if self.cpu is not None and self.cpu < 0:
            raise ConfigError(f"cpu={self.cpu!r} is invalid: a CPU number >= 0")


def speculate(choice: SpeculateChoice) -> bool:
    """``--speculate``: auto = on when this process may run on 2 or more CPUs."""
    if choice != "auto":
        return choice == "on"
    try:
        return len(os.sched_getaffinity(0)) >= 2
    except AttributeError:  # no affinity API: count the machine's CPUs
        return (os.cpu_count() or 1) >= 2


def process_config(setup: SimSetup) -> SimProcessConfig:
    """``setup.process`` with speculation decided here and now (see :class:`SimSetup`)."""
    p = setup.process
    return dataclasses.replace(
        p, sitl=dataclasses.replace(p.sitl, speculate=speculate(setup.speculate)),
        adaptive_speculation=setup.speculate == "auto")


def build_cores(setup: SimSetup) -> tuple[SimCore, SitlCore]:
    """The plant and its lockstep or real-time exchange, as the sim process builds them."""
    cfg = process_config(setup)
    plant = SimCore(cfg.sim)
    return plant, SitlCore(plant, cfg.sitl)
