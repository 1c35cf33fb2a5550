"""The configuration of the sim process: :class:`SimProcessConfig`."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

from ipi_mav.errors import ConfigError
from ipi_mav.mavlink import hil
from ipi_mav.mavlink.endpoint import LOOPBACK
from ipi_mav.mavlink.spin import DEFAULT_SPIN_MAX_S
from sim.core import SimConfig
from sim.pacing import LEAD_MAX_S, SPIN_MAX_S
from sim.sitl_config import SitlConfig

__all__ = ["SimProcessConfig"]


@dataclass(frozen=True, slots=True)
class SimProcessConfig:
    """Everything ``ipi-mav sim`` needs: its shell (:class:`sim.sitl.SimProcess`) and its
    program (:class:`sim.program.SimProgram`, which reads ``sim``, ``sitl``,
    ``connect_timeout_s``, ``adaptive_speculation`` and whether ``truth_csv`` is set).

    Parameters
    ----------
    host, port
        Address to bind (udpin); port 0 = a free port (see ``ready_file``).
        Default loopback, 4560 (PX4's simulator port).
    sim
        The vehicle simulation (seeded).
    sitl
        The exchange (lockstep / real time, rates, timeouts).
    spin_s
        Busy-poll this long before sleeping when waiting for a datagram, s (0..0.01);
        shortens the lockstep cycle at the cost of a busy core. Default 0.
    lockstep_spin_max_s
        Lockstep with ``spin_s`` 0: bound of the **adaptive** busy-poll before sleeping
        for the autopilot's answer (:class:`ipi_mav.mavlink.spin.AdaptiveSpin`: a window
        learned from the measured answer waits, dropped while spinning does not pay,
        e.g. both programs on one CPU), s in [0, 0.01]; 0 = never spin. Default 0.4 ms.
    connect_timeout_s
        Wall-clock bound on waiting for the autopilot's first message, s (> 0), or
        None to wait until stopped. Default 60.
    ready_file
        Write ``{"host", "port", "pid", "endpoint"}`` here (atomically) once bound.
    truth_csv
        Write ground truth here (one row per truth message, full precision), or None.
    realtime_spin_s
        Real time: sleep until this long before each step, then busy-poll to the
        deadline, s in [0, 0.005]; 0 = sleep only. Default None: **adaptive** (see
        :class:`sim.pacing.SpinWindow`): just longer than the recent wake-up lateness of the
        sleeps, between 0.2 and 5 ms. A sleep comes back late by the VM's and the
        scheduler's wake-up latency: about 0.1 ms with a free core, but now and then
        1–3 ms on this machine kind, which a fixed 1 ms window missed (period error
        p99 2.2 ms) and a fixed 5 ms window covers at the price of half a core. The
        adaptive window costs a few % of a core when wake-ups are prompt and widens
        only while they are not.
    realtime_step_lead_s
        Real time: compute each step this long before it is due and send its frames at
        the due time, s in [0, 0.002]; 0 = compute at the due time. Default None:
        **adaptive** (:class:`sim.pacing.StepLead`: just longer than the recent compute
        times of a step). A command arriving inside the lead takes effect one step later.
    adaptive_speculation
        Lockstep with ``sitl.speculate``: measure whether speculating pays right now
        and speculate only while it does
        (:class:`sim.sitl_speculation.SpeculationChooser`); it pays when a second CPU
        is free and costs when other jobs occupy both. False: always speculate.
        Outputs are the same either way. Default True.
    """

    host: str = LOOPBACK
    port: int = hil.DEFAULT_SIM_PORT
    sim: SimConfig = field(default_factory=SimConfig)
    sitl: SitlConfig = field(default_factory=SitlConfig)
    spin_s: float = 0.0
    connect_timeout_s: float | None = 60.0
    ready_file: Path | None = None
    truth_csv: Path | None = None
    realtime_spin_s: float | None = None
    realtime_step_lead_s: float | None = None
    adaptive_speculation: bool = True
    lockstep_spin_max_s: float = DEFAULT_SPIN_MAX_S

    def __post_init__(self) -> None:
        rs = self.realtime_spin_s
        if rs is not None and not (math.isfinite(rs) and 0.0 <= rs <= SPIN_MAX_S):
            raise ConfigError(f"realtime_spin_s={rs!r} is out of range: use 0..0.005 s "
                              "(or None: adaptive)")
        lead = self.realtime_step_lead_s
        if lead is not None and not (math.isfinite(lead) and 0.0 <= lead <= LEAD_MAX_S):
            raise ConfigError(f"realtime_step_lead_s={lead!r} is out of range: use 0..0.002 s "
                              "(or None: adaptive)")
        if not 0 <= self.port <= 65535:
            raise ConfigError(f"port={self.port} is out of range: use 0..65535 (0 = a free port)")
        if not (math.isfinite(self.spin_s) and 0.0 <= self.spin_s <= 0.01):
            raise ConfigError(f"spin_s={self.spin_s!r} is out of range: use 0..0.01 s")
        sm = self.lockstep_spin_max_s
        if not (math.isfinite(sm) and 0.0 <= sm <= 0.01):
            raise ConfigError(f"lockstep_spin_max_s={sm!r} is out of range: use 0..0.01 s "
                              "(0: never spin)")
        if self.connect_timeout_s is not None and not (
                math.isfinite(self.connect_timeout_s) and self.connect_timeout_s > 0.0):
            raise ConfigError(f"connect_timeout_s={self.connect_timeout_s!r} is invalid: "
                              "must be > 0 s (or None to wait until stopped)")
        period_us = self.sitl.period_usec
        if period_us % self.sim.physics_dt_us:
            raise ConfigError(
                f"rate_hz={self.sitl.rate_hz:g} does not fit physics_dt_s="
                f"{self.sim.physics_dt_s:g}: the exchange period must be a whole number of "
                "physics steps (e.g. 100 Hz with 0.01 s, 50 Hz with 0.01 s)"
            )
