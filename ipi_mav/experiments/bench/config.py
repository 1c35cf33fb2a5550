"""What ``ipi-mav bench`` measures and how much: :class:`BenchConfig`, the required keys."""

from __future__ import annotations

import math
from dataclasses import dataclass

from ipi_mav.errors import ConfigError

__all__ = ["PERIOD_S", "RATE_HZ", "REQUIRED_KEYS", "BenchConfig"]

#: Keys ``ipi-mav bench --json`` always reports (each with a ``median``).
REQUIRED_KEYS: tuple[str, ...] = (
    "raw_rtt_us", "lockstep_cycle_us", "lockstep_rtf", "lockstep_cycle_over_raw",
    "inprocess_rtf", "inprocess_direct_rtf", "inprocess_cpu_rtf", "inprocess_direct_cpu_rtf",
    "model_step_us", "model_step_reference_us",
)

#: The exchange rate of every lockstep and real-time loop the bench flies [Hz].
RATE_HZ = 100.0
#: Its period [s].
PERIOD_S = 1.0 / RATE_HZ


@dataclass(frozen=True)
class BenchConfig:
    """How much to measure.

    Parameters
    ----------
    quick
        The short variant (for the test): fewer trials, shorter runs (< 40 s).
    trials
        Repeated trials of the raw/lockstep/in-process/micro figures (>= 2).
    lockstep_sim_s
        Sim time flown per lockstep trial [s] (> 0). 60 s: the shortest flight whose
        sim takes numba by default (``NUMBA_DEFAULT_MIN_S``), so the trial flies what
        ``ipi-mav run`` and the demo fly.
    raw_round_trips
        Round trips per raw trial (>= 100).
    realtime_s
        Wall (= sim) time of each real-time pacing run [s] (> 0).
    realtime_trials
        Real-time pacing runs with the sim's default spin window (1..20), pooled.
    link_count
        Datagrams per link-emulator delay (>= 10).
    sweep_points
        Experiments per sweep measurement (>= 2, even numbers suit 2 workers).
    sweep_sim_s
        Sim time of each sweep experiment [s] (> 0).
    inprocess_sim_s
        Sim time flown per in-process trial [s] (> 0).
    """

    quick: bool = False
    trials: int = 5
    lockstep_sim_s: float = 60.0
    raw_round_trips: int = 2000
    realtime_s: float = 5.0
    realtime_trials: int = 3
    link_count: int = 250
    sweep_points: int = 4
    sweep_sim_s: float = 200.0
    inprocess_sim_s: float = 20.0

    def __post_init__(self) -> None:
        if not 2 <= self.trials <= 50:
            raise ConfigError(f"trials={self.trials} is out of range: use 2..50")
        for name in ("lockstep_sim_s", "realtime_s", "sweep_sim_s", "inprocess_sim_s"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and 0.0 < v <= 3600.0):
                raise ConfigError(f"{name}={v!r} is out of range: use (0, 3600] s")
        if not 100 <= self.raw_round_trips <= 10**6:
            raise ConfigError(f"raw_round_trips={self.raw_round_trips} is out of range: "
                              "use 100..1000000")
        if not 1 <= self.realtime_trials <= 20:
            raise ConfigError(f"realtime_trials={self.realtime_trials} is out of range: "
                              "use 1..20")
        if not 10 <= self.link_count <= 10**5:
            raise ConfigError(f"link_count={self.link_count} is out of range: use 10..100000")
        if not 2 <= self.sweep_points <= 100:
            raise ConfigError(f"sweep_points={self.sweep_points} is out of range: use 2..100")

    @classmethod
    def quick_config(cls) -> BenchConfig:
        """The ``--quick`` settings (about half a minute on this machine)."""
        return cls(quick=True, trials=2, lockstep_sim_s=5.0, raw_round_trips=500,
                   realtime_s=1.0, realtime_trials=1, link_count=30, sweep_points=2,
                   sweep_sim_s=5.0, inprocess_sim_s=3.0)

