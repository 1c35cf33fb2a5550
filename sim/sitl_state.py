"""The state of one SITL run, shared by its lockstep and real-time rules.

:class:`SitlState` holds what :class:`sim.sitl_core.SitlCore` (its subclass, the
rules) works on: the plant and the exchange's configuration, the run's phase
(waiting, starting, running, finished), the outstanding HIL_SENSOR, the step itself
(advance one exchange period, emit its messages, end the run at its duration), the
actuator delay line, the diagnostics and the read-only views. Sans-IO: ``now_s`` is
the shell's wall clock and never reaches the plant.
"""

from __future__ import annotations

import math
from collections import deque
from typing import Literal, cast

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from sim.actuators import ActuatorCommand
from sim.sitl_config import SitlConfig, SitlStats
from sim.sitl_messages import Plant, SnapshotPlant, StepMessages
from sim.sitl_speculation import Speculation, Speculator

__all__ = ["SitlState"]

_US_PER_S = 1_000_000
_MAX_EVENTS = 200


class SitlState:
    """The state of one SITL run (see the module docstring); use :class:`sim.sitl_core.SitlCore`.

    Parameters
    ----------
    plant
        The simulator (a :class:`sim.core.SimCore`), at its initial state.
    config
        Exchange configuration.
    """

    def __init__(self, plant: Plant, config: SitlConfig | None = None) -> None:
        cfg = config if config is not None else SitlConfig()
        self._plant = plant
        self._cfg = cfg
        self._lockstep = cfg.mode == "lockstep"
        self._period_us = cfg.period_usec
        self._dt_s = self._period_us / _US_PER_S
        self._t0_us = plant.time_usec
        self._end_us = (None if cfg.duration_s is None
                        else self._t0_us + round(cfg.duration_s * _US_PER_S))
        start = plant.command
        self._delay: deque[ActuatorCommand] = deque(
            [start] * cfg.actuator_delay_steps, maxlen=cfg.actuator_delay_steps + 1
        )
        self._applied: ActuatorCommand = start
        self._latest: ActuatorCommand = start  # lockstep: the newest answer (what "hold" holds)
        self.stats = stats = SitlStats()
        self._msgs = StepMessages(plant, cfg, stats)
        self._events: deque[str] = deque(maxlen=_MAX_EVENTS)
        self._state: Literal["waiting", "starting", "running", "finished"] = "waiting"
        self._awaiting_us: int | None = None
        self._sensor_msg: mavlink2.MAVLink_message | None = None
        self._last_send_s = 0.0  # wall time of the last (re-)send of the outstanding sensor
        self._wait_start_s = 0.0  # wall time the current wait began
        self._next_timeout_s = math.inf
        self._rt_t0_s = 0.0  # real time: wall time of sim t0 (moves on overruns)
        self._rt_last_echo_us = -1
        self._rt_last_answer_s = 0.0
        self._pending: ActuatorCommand | None = None  # real time: newest answer, next step
        self._failed = False
        self._stop_reason: str | None = None
        self._spec: Speculation | None = None
        self._speculator = (
            Speculator(cast(SnapshotPlant, plant), self._msgs, self._dt_s, stats)
            if cfg.speculate and self._lockstep and cfg.actuator_delay_steps == 0
            and callable(getattr(plant, "snapshot", None))
            and callable(getattr(plant, "restore", None)) else None)

    # -- read-only views --------------------------------------------------------------
    @property
    def config(self) -> SitlConfig:
        """The exchange configuration."""
        return self._cfg

    @property
    def state(self) -> str:
        """``"waiting"`` (for the autopilot), ``"starting"``, ``"running"`` or ``"finished"``."""
        return self._state

    @property
    def finished(self) -> bool:
        """True once the run has ended (duration reached, :meth:`stop`, or an error)."""
        return self._state == "finished"

    @property
    def failed(self) -> bool:
        """True if the run ended on an error (``stop_reason`` says which)."""
        return self._failed

    @property
    def stop_reason(self) -> str | None:
        """Why the run ended, or None while it runs."""
        return self._stop_reason

    @property
    def sim_time_usec(self) -> int:
        """Sim time, µs (of the last step taken; a speculative step does not count)."""
        spec = self._spec
        return self._plant.time_usec if spec is None else spec.t0_us

    @property
    def applied_command(self) -> ActuatorCommand:
        """The actuator command used by the last step."""
        return self._applied

    @property
    def has_events(self) -> bool:
        """True if :meth:`drain_events` would return something."""
        return bool(self._events)

    @property
    def unsettled(self) -> bool:
        """True if there are events to drain or the run has ended (one look instead of
        :attr:`has_events` and :attr:`finished`, on the shell's every datagram)."""
        return bool(self._events) or self._state == "finished"

    def drain_events(self) -> list[str]:
        """Diagnostics since the last call (timeouts, start, end), oldest first."""
        out = list(self._events)
        self._events.clear()
        return out

    def stop(self, reason: str = "stopped") -> None:
        """End the run (not an error)."""
        self._finish(reason, failed=False)

    @property
    def speculating(self) -> bool:
        """True while a step taken ahead (:meth:`speculate`) awaits its answer."""
        return self._spec is not None

    # -- internals --------------------------------------------------------------------
    def _finish(self, reason: str, *, failed: bool) -> None:
        self._unspeculate()
        if self._state != "finished":
            self._state = "finished"
            self._failed = failed
            self._stop_reason = reason
            self._events.append(reason)
            self._next_timeout_s = math.inf

    def _t_s(self) -> float:
        return (self._plant.time_usec - self._t0_us) / _US_PER_S

    def _emit_step(self, out: list[mavlink2.MAVLink_message]) -> None:
        """Append truth/heartbeat (if due) and the HIL_SENSOR of the current sim time."""
        m = self._msgs
        msgs, m.next_hb_us, m.next_truth_us = m.step()
        self._sent_step(msgs[-1])
        out += msgs

    def _sent_step(self, sensor: mavlink2.MAVLink_message) -> None:
        self._sensor_msg = sensor
        self._awaiting_us = sensor.time_usec  # the plant's time: the step's own stamp
        self.stats.sensors_sent += 1

    def _step(self, cmd: ActuatorCommand) -> bool:
        """Advance one exchange period under ``cmd``; False if the run has ended."""
        plant = self._plant
        plant.set_command(cmd)
        plant.advance(self._dt_s)
        self._applied = cmd
        self.stats.steps += 1
        if self._end_us is not None and plant.time_usec >= self._end_us:
            self._finish(f"duration reached: {self._t_s():.3f} s of sim time", failed=False)
            return False
        return True

    def _unspeculate(self) -> None:
        spec = self._spec
        if spec is not None:
            self._spec = None
            cast(Speculator, self._speculator).undo(spec)

    def _through_delay(self, cmd: ActuatorCommand) -> ActuatorCommand:
        """The command for this step: ``cmd`` itself, or the one k steps old."""
        delay = self._delay
        if delay.maxlen == 1:
            return cmd
        delay.append(cmd)
        return delay.popleft()
