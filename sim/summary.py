"""The outcome of one sim run: :class:`SimSummary` (the sim's ``summary.json``)."""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["SimSummary", "percentile"]


@dataclass(frozen=True, slots=True)
class SimSummary:
    """The outcome of one sim process run.

    Attributes
    ----------
    steps : int
        Exchange steps simulated.
    sim_time_s, wall_time_s : float
        Simulated time and wall time from the autopilot's first message to the end, s.
    timeouts, resends, stale_actuators, overruns, rejected_values : int
        See :class:`sim.sitl_core.SitlStats`.
    foreign_datagrams : int
        Datagrams from other addresses than the autopilot's (ignored).
    peers_adopted : int
        Autopilot addresses adopted: 1, plus restarted autopilots taken on after their
        silence (:mod:`ipi_mav.mavlink.peer`).
    stalls : int
        Gaps of more than :data:`sim.program.PEER_STALL_S` between two looks at the socket
        (the sim stopped or starved): not counted as the autopilot's silence.
    rtt_median_us, rtt_p90_us, rtt_p99_us : float
        Sensor sent -> matching actuator received, wall µs (NaN without samples).
    age_median_us : float
        Sim-time age of the applied actuator messages, µs (dead time in real time).
    stop_reason : str
        Why the run ended.
    failed : bool
        True if it ended on an error (no autopilot, give-up, stop on timeout).
    speculated, speculation_hits : int
        Lockstep steps taken ahead while the autopilot worked, and those its answer
        confirmed (:meth:`sim.sitl_core.SitlCore.speculate`).
    speculation_skips : int
        Lockstep steps not taken ahead because the answer was expected to change the
        controls (a control update of the autopilot).
    cpu_s : float
        CPU time of this process (user + system) from the autopilot's first message to
        the end, s: the exchange's cost without start-up.
    model_backend : str
        The vehicle model's backend (``"python"`` or ``"numba"``; ``""`` for the IPDT plant).
    speculation_epochs, speculation_epochs_on : int
        Lockstep: epochs measured by the
        :class:`sim.sitl_speculation.SpeculationChooser`, and those spent speculating.
    spin_window_us : float
        Real time: the busy-poll window before each step at the end of the run, µs
        (:class:`sim.pacing.SpinWindow`; NaN in lockstep).
    predicted_answers : int
        Autopilot answers recognised by their bytes as predicted, not decoded
        (:meth:`ipi_mav.mavlink.codec.MavCodec.expect`).
    receive_spin : dict or None
        Lockstep: the adaptive busy-poll before sleeping for the answer
        (:meth:`ipi_mav.mavlink.spin.AdaptiveSpin.report`: window and bound [µs],
        decisions, time spent spinning [s]); None when it is off.
    cpus : list of int or None
        The CPUs this process may run on at the end (its placement; None: unknown).
    spin_preemptions : int
        Real time: steps that came late although the sim woke in time (it lost the CPU
        while busy-polling: other jobs wanted it).
    step_lead_us : float
        Real time: how long before its due time a step was computed at the end of the
        run, µs (:class:`sim.pacing.StepLead`; NaN in lockstep).
    """

    steps: int
    sim_time_s: float
    wall_time_s: float
    timeouts: int
    resends: int
    stale_actuators: int
    overruns: int
    rejected_values: int
    foreign_datagrams: int
    rtt_median_us: float
    rtt_p90_us: float
    rtt_p99_us: float
    age_median_us: float
    stop_reason: str
    failed: bool
    speculated: int = 0
    speculation_hits: int = 0
    speculation_skips: int = 0
    spin_window_us: float = math.nan
    spin_preemptions: int = 0
    step_lead_us: float = math.nan
    predicted_answers: int = 0
    speculation_epochs: int = 0
    speculation_epochs_on: int = 0
    cpu_s: float = math.nan
    model_backend: str = ""
    peers_adopted: int = 0
    stalls: int = 0
    receive_spin: dict[str, float | int] | None = None
    cpus: list[int] | None = None

    @property
    def real_time_factor(self) -> float:
        """Simulated seconds per wall second (NaN before any wall time)."""
        return self.sim_time_s / self.wall_time_s if self.wall_time_s > 0.0 else math.nan

    def line(self) -> str:
        """The one-line summary the CLI prints."""
        rtf = self.real_time_factor
        rtf_text = f"{rtf:.1f}x" if math.isfinite(rtf) else "no exchange"
        rtt_text = (f"RTT median {self.rtt_median_us:.0f} us (p90 {self.rtt_p90_us:.0f} us)"
                    if math.isfinite(self.rtt_median_us) else "no RTT samples")
        peers = ""
        if self.foreign_datagrams or self.peers_adopted > 1:
            peers = (f", foreign datagrams {self.foreign_datagrams} refused, autopilots "
                     f"adopted {self.peers_adopted}")
        return (
            f"{self.steps} steps, {self.sim_time_s:.2f} s sim in {self.wall_time_s:.2f} s wall "
            f"({rtf_text}), timeouts {self.timeouts}, resends {self.resends}, "
            f"stale {self.stale_actuators}{peers}, {rtt_text}; {self.stop_reason}"
        )

    def as_dict(self) -> dict[str, object]:
        """JSON-ready fields, plus ``real_time_factor``."""
        out: dict[str, object] = {name: getattr(self, name) for name in self.__slots__}
        out["real_time_factor"] = self.real_time_factor
        return out


def percentile(sorted_values: list[float], q: float) -> float:
    """The ``q`` quantile (0..1) of ascending ``sorted_values`` (nearest rank; NaN if empty)."""
    if not sorted_values:
        return math.nan
    i = min(len(sorted_values) - 1, max(0, round(q * (len(sorted_values) - 1))))
    return sorted_values[i]
