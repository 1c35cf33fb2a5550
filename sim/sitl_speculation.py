"""Lockstep speculation: the next step taken ahead while the autopilot works.

An autopilot holds its output between control updates (9 of 10 answers repeat the
controls at a 10 Hz controller and a 100 Hz exchange). So, once the outstanding
HIL_SENSOR is out, :class:`Speculator` takes the next step under the last command
(the plant's state saved first); if the answer repeats that command the step is kept
(:meth:`sim.sitl_core.SitlCore.handle`), else the plant is put back and the step taken
as usual. Every output is bit-identical to a run without speculation: the speculative
step is the step the answer would give.

It also follows the rhythm of the autopilot's control changes: when the controls
changed at a steady period of sim time (the same gap twice in a row), the answer due
one period after the last change is expected to change them again, and speculating
on it would only cost a step and its undoing.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from ipi_mav.errors import ConfigError, SimulationError
from sim.actuators import ActuatorCommand
from sim.sitl_config import SitlStats
from sim.sitl_messages import SnapshotPlant, StepMessages

__all__ = ["Speculation", "SpeculationChooser", "Speculator"]

_SWITCH_MARGIN = 0.95  # a probed speculation mode must be 5 % faster to be chosen


@dataclass(slots=True)
class Speculation:
    """One step taken ahead under the last command, waiting for the answer to confirm it."""

    snapshot: object  # the plant before the step
    key: tuple[float, ...]  # controls[:5] the answer must repeat
    t0_us: int  # sim time before the step (the outstanding HIL_SENSOR's)
    cmd: ActuatorCommand
    msgs: list[mavlink2.MAVLink_message]  # what the step emits (truth, heartbeat, sensor)
    next_hb_us: int
    next_truth_us: int


class Speculator:
    """Takes lockstep steps ahead and learns when the controls are due to change.

    Parameters
    ----------
    plant
        The simulator (it must offer ``snapshot`` / ``restore``).
    messages
        The step's messages (their schedules are read, not advanced).
    dt_s
        The exchange period [s of sim time].
    stats
        The run's counters (``speculated``, ``speculation_skips``).
    """

    __slots__ = ("_change_gap_us", "_change_us", "_dt_s", "_gap_repeats", "_messages",
                 "_plant", "_stats")

    def __init__(self, plant: SnapshotPlant, messages: StepMessages, dt_s: float,
                 stats: SitlStats) -> None:
        self._plant = plant
        self._messages = messages
        self._dt_s = dt_s
        self._stats = stats
        # the sim time of the sensor whose answer last changed the controls, the gap
        # to the change before, and how many gaps in a row had that length
        self._change_us: int | None = None
        self._change_gap_us = 0
        self._gap_repeats = 0

    def note_change(self, t_us: int) -> None:
        """The answer to the sensor stamped ``t_us`` [µs] changed the controls."""
        last = self._change_us
        if last is not None:
            gap = t_us - last
            if gap == self._change_gap_us:
                self._gap_repeats += 1
            else:
                self._change_gap_us, self._gap_repeats = gap, 0
        self._change_us = t_us

    def change_due(self, t_us: int) -> bool:
        """Whether the answer to the sensor stamped ``t_us`` [µs] is expected to change the
        controls: the changes came at a steady period, and it is one period after the last."""
        change_us = self._change_us
        return bool(self._gap_repeats) and change_us is not None and (
            t_us == change_us + self._change_gap_us)

    def take(self, cmd: ActuatorCommand, key: tuple[float, ...]) -> Speculation | None:
        """Step the plant ahead under ``cmd`` (the answer must repeat ``key`` to keep it).

        None, with the plant untouched, when the answer to the outstanding sensor is
        expected to change the controls (counted in ``speculation_skips``) or the
        step raises :class:`~ipi_mav.errors.SimulationError` (the real step will raise
        it again, in its place).
        """
        plant = self._plant
        t0 = plant.time_usec
        if self.change_due(t0):
            self._stats.speculation_skips += 1
            return None
        snap = plant.snapshot()
        try:
            plant.set_command(cmd)
            plant.advance(self._dt_s)
            msgs, next_hb, next_truth = self._messages.step()
        except SimulationError:
            plant.restore(snap)
            return None
        self._stats.speculated += 1
        return Speculation(snap, key, t0, cmd, msgs, next_hb, next_truth)

    def undo(self, spec: Speculation) -> None:
        """Put the plant back to its state before ``spec``'s step."""
        self._plant.restore(spec.snapshot)


class SpeculationChooser:
    """Whether the sim speculates (:meth:`sim.sitl_core.SitlCore.speculate`), by measurement.

    Speculating overlaps the sim's next step with the autopilot's work: faster when a
    second CPU is free, slower when other jobs keep both busy (the busy sim then
    denies the autopilot a CPU). So the program measures wall time per lockstep step
    over epochs of ``epoch_steps`` steps (the first one, start-up, is not counted):
    it first tries both modes, then keeps the
    faster one (its figure smoothed over its epochs) and now and then **probes** the
    other for a short epoch (a quarter as long, measured afresh; it must beat the
    choice by 5 % to replace it, so that noise does not flip it): after
    ``probe_every`` epochs, and, each time a probe confirms the choice, twice as many
    up to 4 × ``probe_every``, so that a wrong mode costs little when the load is
    steady; a probe that wins switches at once and resets the interval. The results
    of the run do not depend on the choice (speculation changes no output), only its
    speed does. No clock of its own: the program passes the shell's wall time.
    """

    __slots__ = ("_choice", "_cost", "_epoch_steps", "_epochs", "_interval", "_len", "_n0",
                 "_probe_every", "_probing", "_since_probe", "_t0", "_warm_up", "epochs_on",
                 "on")

    def __init__(self, *, epoch_steps: int = 200, probe_every: int = 8) -> None:
        if epoch_steps < 1 or probe_every < 2:
            raise ConfigError(f"epoch_steps={epoch_steps}, probe_every={probe_every} are "
                              "invalid: need epoch_steps >= 1 and probe_every >= 2")
        self._epoch_steps = epoch_steps
        self._probe_every = probe_every
        self._interval = probe_every
        self._since_probe = 0
        self._probing = False
        self._len = epoch_steps
        self._choice: bool | None = None
        self._warm_up = True
        self._cost: dict[bool, float] = {}
        self._epochs = 0
        self._t0 = math.nan
        self._n0 = 0
        #: speculate during the current epoch
        self.on = True
        #: epochs spent speculating (of all epochs measured)
        self.epochs_on = 0

    @property
    def epochs(self) -> int:
        """Epochs measured so far."""
        return self._epochs

    def update(self, steps: int, now_s: float) -> bool:
        """Report the step count and wall time after a sensor went out; speculate now?"""
        n = steps - self._n0
        if not n >= self._len:
            if self._t0 != self._t0:  # NaN: the first call starts the first epoch
                self._t0, self._n0 = now_s, steps
            return self.on
        per_step = (now_s - self._t0) / n
        if self._warm_up:  # the first epoch: start-up (the model's JIT compile), not a figure
            self._warm_up = False
            self._t0, self._n0 = now_s, steps
            return self.on
        mode = self.on
        old = self._cost.get(mode)
        self._cost[mode] = per_step if old is None or self._probing else 0.5 * (old + per_step)
        self._epochs += 1
        self.epochs_on += mode
        self._t0, self._n0 = now_s, steps
        on, off = self._cost.get(True), self._cost.get(False)
        if on is None or off is None:
            self.on = on is None  # try the mode not measured yet
            return self.on
        if self._choice is None:  # both explored: start with the faster
            self._choice = on <= off
        elif self._probing:  # a probe of the other mode just ended: switch if it won
            self._probing = False
            if self._cost[mode] < _SWITCH_MARGIN * self._cost[self._choice]:
                self._choice = mode
                self._interval = self._probe_every
            else:
                self._interval = min(2 * self._interval, 4 * self._probe_every)
        best = self._choice
        self._since_probe += 1
        if self._since_probe >= self._interval:
            self._since_probe = 0
            self._probing = True
            self.on = not best
            self._len = max(1, self._epoch_steps // 4)
        else:
            self.on = best
            self._len = self._epoch_steps
        return self.on
