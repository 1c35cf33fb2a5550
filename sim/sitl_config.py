"""The SITL's exchange options and counters: :class:`SitlConfig` and :class:`SitlStats`.

What each option means for the exchange (lockstep, real time, timeouts, rates) is
described in :mod:`sim.sitl_core`, the state machine that follows them.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
from typing import Literal

from ipi_mav.errors import ConfigError
from ipi_mav.mavlink import hil
from ipi_mav.validate import in_range

__all__ = ["OnTimeout", "SilenceAction", "SitlConfig", "SitlMode", "SitlStats"]

SitlMode = Literal["lockstep", "realtime"]
OnTimeout = Literal["wait", "hold", "stop"]
SilenceAction = Literal["neutral", "stop", "hold"]
_MODES = ("lockstep", "realtime")
_ON_TIMEOUT = ("wait", "hold", "stop")
_US_PER_S = 1_000_000
_MAX_SAMPLES = 20_000


@dataclass(frozen=True, slots=True)
class SitlConfig:
    """How the SITL exchanges with the autopilot (see :mod:`sim.sitl_core`).

    Parameters
    ----------
    mode
        ``"lockstep"`` (default) or ``"realtime"``.
    rate_hz
        Exchange (HIL_SENSOR) rate, Hz of sim time, in [1, 1000]; its period must
        be a whole multiple of the plant's physics step. Default 100.
    truth_rate_hz
        HIL_STATE_QUATERNION rate, Hz of sim time, in [0, rate_hz]; 0 = none. Default 25.
    heartbeat_rate_hz
        HEARTBEAT rate, Hz of sim time, in [0, 10]; 0 = none. Default 1.
    speedup
        Real time only: sim seconds per wall second, in (0, 1000]. Default 1.
    lockstep_timeout_s
        Wall-clock wait for an answer before a timeout is counted, s, in (0, 60]. Default 1
        (PX4 gazebo-classic's poll timeout).
    on_timeout
        ``"wait"`` (default), ``"hold"`` or ``"stop"``.
    give_up_s
        Wall-clock bound on waiting for one answer (and for the first one), s, in
        [lockstep_timeout_s, 3600]; then the run stops with an error. Default 30.
    freewheel_resend_s
        Start-up re-send interval of the t = 0 HIL_SENSOR, wall s, in (0, 10]. Default 0.05.
    actuator_delay_steps
        Lockstep only: deterministic actuator delay k, exchange steps, in [0, 10000].
    duration_s
        Stop after this much sim time, s (> 0), or None to run until stopped.
    max_catchup_steps
        Real time only: the most steps run back to back to catch up, in [1, 1000]. Default 10.
    scaling, origin
        The sim-link mapping (:mod:`ipi_mav.mavlink.hil`).
    silence_action
        Real time only: what the vehicle does when no HIL_ACTUATOR_CONTROLS has
        arrived for ``lockstep_timeout_s`` of wall time (the autopilot died or the
        link failed; issue 7): ``"neutral"`` (default) planes and rudder to 0,
        propeller held; ``"stop"`` everything 0; ``"hold"`` keep the last command.
        The autopilot's next command is applied as soon as it arrives.
    speculate
        Lockstep only: while the autopilot computes its answer, step the plant ahead
        under the last command (:meth:`sim.sitl_core.SitlCore.speculate`) and keep that
        step if the answer repeats the command, as a zero-order-hold autopilot does
        between its control updates. The results are bit-identical either way (the
        plant is put back when the answer differs); it moves the physics off the
        lockstep critical path when a second core is free. Needs a plant with
        ``snapshot``/``restore``. Default True.
    """

    mode: SitlMode = "lockstep"
    rate_hz: float = 100.0
    truth_rate_hz: float = 25.0
    heartbeat_rate_hz: float = 1.0
    speedup: float = 1.0
    lockstep_timeout_s: float = 1.0
    on_timeout: OnTimeout = "wait"
    give_up_s: float = 30.0
    freewheel_resend_s: float = 0.05
    actuator_delay_steps: int = 0
    duration_s: float | None = None
    max_catchup_steps: int = 10
    scaling: hil.HilScaling = field(default_factory=hil.HilScaling)
    origin: hil.HilOrigin = field(default_factory=hil.HilOrigin)
    silence_action: SilenceAction = "neutral"
    speculate: bool = True

    def __post_init__(self) -> None:
        if self.silence_action not in ("neutral", "stop", "hold"):
            raise ConfigError(f"silence_action={self.silence_action!r} is invalid: must be "
                              "one of ('neutral', 'stop', 'hold')")
        if not isinstance(self.speculate, bool):
            raise ConfigError(f"speculate={self.speculate!r} is invalid: must be True or False")
        if self.mode not in _MODES:
            raise ConfigError(f"mode={self.mode!r} is invalid: must be one of {_MODES}")
        if self.on_timeout not in _ON_TIMEOUT:
            raise ConfigError(f"on_timeout={self.on_timeout!r} is invalid: "
                              f"must be one of {_ON_TIMEOUT}")
        in_range("rate_hz", self.rate_hz, 1.0, 1000.0, "Hz")
        if abs(_US_PER_S / self.rate_hz - round(_US_PER_S / self.rate_hz)) > 1e-6:
            raise ConfigError(f"rate_hz={self.rate_hz!r} is invalid: its period must be a "
                              "whole number of µs (e.g. 50, 100, 200, 250, 500)")
        in_range("truth_rate_hz", self.truth_rate_hz, 0.0, self.rate_hz, "Hz")
        in_range("heartbeat_rate_hz", self.heartbeat_rate_hz, 0.0, 10.0, "Hz")
        in_range("speedup", self.speedup, 0.0, 1000.0, "(sim s per wall s)", lo_open=True)
        in_range("lockstep_timeout_s", self.lockstep_timeout_s, 0.0, 60.0, "s", lo_open=True)
        in_range("give_up_s", self.give_up_s, self.lockstep_timeout_s, 3600.0, "s")
        in_range("freewheel_resend_s", self.freewheel_resend_s, 0.0, 10.0, "s", lo_open=True)
        k = self.actuator_delay_steps
        if isinstance(k, bool) or not isinstance(k, int) or not 0 <= k <= 10_000:
            raise ConfigError(f"actuator_delay_steps={k!r} is out of range: must be an "
                              "integer in [0, 10000] steps")
        if k and self.mode != "lockstep":
            raise ConfigError("actuator_delay_steps is lockstep-only; in real time the link "
                              "latency is the delay (use the link emulator to add more)")
        if self.duration_s is not None:
            in_range("duration_s", self.duration_s, 0.0, 1e9, "s", lo_open=True)
        m = self.max_catchup_steps
        if isinstance(m, bool) or not isinstance(m, int) or not 1 <= m <= 1000:
            raise ConfigError(f"max_catchup_steps={m!r} is out of range: must be an "
                              "integer in [1, 1000]")

    @property
    def period_usec(self) -> int:
        """Exchange period, whole µs of sim time."""
        return round(_US_PER_S / self.rate_hz)


@dataclass
class SitlStats:
    """Counters of one run (mutable; read them).

    Attributes
    ----------
    steps : int
        Exchange steps simulated.
    sensors_sent : int
        HIL_SENSOR messages emitted (including ``resends``).
    resends : int
        HIL_SENSOR messages emitted again (start-up phase and ``"wait"`` timeouts).
    actuators_received, actuators_applied, stale_actuators : int
        HIL_ACTUATOR_CONTROLS received / applied / ignored (wrong ``time_usec``).
    timeouts : int
        Waits longer than ``lockstep_timeout_s``.
    rejected_values, clipped_values : int
        Non-finite / out-of-range controls (see :mod:`ipi_mav.mavlink.hil`).
    overruns : int
        Real time: skips ahead after falling behind.
    ignored_messages : int
        Other messages from the autopilot (HEARTBEAT etc.).
    speculated, speculation_hits : int
        Lockstep steps taken ahead (:meth:`sim.sitl_core.SitlCore.speculate`) and those
        the answer confirmed (the others were put back and stepped again).
    speculation_skips : int
        Lockstep steps not taken ahead because the answer was expected to change the
        controls (the autopilot's control updates come at a steady period of sim time;
        :meth:`sim.sitl_core.SitlCore.speculate`).
    age_usec : deque of int
        Per applied actuator message: sim time at application minus its echoed
        ``time_usec`` (0 in lockstep without delay; the dead time in real time).
    """

    steps: int = 0
    sensors_sent: int = 0
    resends: int = 0
    actuators_received: int = 0
    actuators_applied: int = 0
    stale_actuators: int = 0
    timeouts: int = 0
    rejected_values: int = 0
    clipped_values: int = 0
    overruns: int = 0
    ignored_messages: int = 0
    speculated: int = 0
    speculation_hits: int = 0
    speculation_skips: int = 0
    age_usec: deque[int] = field(default_factory=lambda: deque(maxlen=_MAX_SAMPLES))

