"""The link emulator's sans-IO cores: impairments of a datagram link, no sockets, no clocks.

A link has two independent directions (:class:`Direction`): ``up`` carries what
arrives on the emulator's *listen* endpoint towards its *forward* endpoint,
``down`` carries the replies back. Each direction has its own
:class:`DirectionConfig` and its own random generator
(``numpy.random.default_rng([seed, 0])`` for up, ``[seed, 1]`` for down), so
the two directions never share a random stream and a run is reproducible for
a seed.

Two cores share one interface (``push``, ``pop_due``, ``next_due_s``,
``stats``); :func:`make_core` picks the one ``LinkConfig.mode`` names:

* :class:`LinkCore` (real time, :mod:`ipi_mav.link.realtime`, which has the
  pipeline: bandwidth, loss, delay and jitter, FIFO, reordering, duplication):
  every datagram gets a delivery time in the caller's clock (seconds); the
  shell holds it until then.
* :class:`LockstepLinkCore` (lockstep, :mod:`ipi_mav.link.lockstep`): decodes
  the PX4 simulator messages (HIL_SENSOR, HIL_ACTUATOR_CONTROLS) and delays the
  actuator commands by a whole number of sim steps, answering every sensor
  message with exactly one actuator message, so the sim's lockstep contract
  holds and the result is a dead time in *sim* time, independent of the wall
  clock.

The pieces live in :mod:`ipi_mav.link.config` (the configs),
:mod:`ipi_mav.link.stages` (the random stages both cores share),
:mod:`ipi_mav.link.stats` (counters and snapshots); this module gathers the
public names (``docs/link.md`` has the full rationale). The per-datagram rules
of the process (client latch, routing, drops) are in
:mod:`ipi_mav.link.program`.
"""

from __future__ import annotations

from ipi_mav.link.config import (
    Direction,
    DirectionConfig,
    JitterDistribution,
    LinkConfig,
    LinkMode,
    LockstepInitial,
)
from ipi_mav.link.lockstep import LockstepLinkCore
from ipi_mav.link.realtime import LinkCore
from ipi_mav.link.stats import DelayStats, DirectionStats, LinkStats, LockstepStats

__all__ = [
    "DelayStats",
    "Direction",
    "DirectionConfig",
    "DirectionStats",
    "JitterDistribution",
    "LinkConfig",
    "LinkCore",
    "LinkMode",
    "LinkStats",
    "LockstepInitial",
    "LockstepLinkCore",
    "LockstepStats",
    "make_core",
]


def make_core(config: LinkConfig, *, initial: LockstepInitial = "hold"
              ) -> LinkCore | LockstepLinkCore:
    """The core for ``config.mode``: :class:`LinkCore` or :class:`LockstepLinkCore`.

    ``initial`` is passed to :class:`LockstepLinkCore` (ignored in real time).
    """
    if config.mode == "lockstep":
        return LockstepLinkCore(config, initial=initial)
    return LinkCore(config)
