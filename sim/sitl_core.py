"""Sans-IO SITL logic: PX4's simulator API, lockstep or real time, around a ``SimCore``.

:class:`SitlCore` takes MAVLink messages from the autopilot and the shell's wall
time as arguments and returns the messages to send; it owns no socket, no clock
and no thread (``sim/sitl.py`` is the process shell). Wall time (``now_s``) is
used only for timeouts, pacing and statistics, never for the simulated state.

Lockstep (default; PX4's rule, bit-reproducible)
------------------------------------------------
1. The sim waits for the autopilot to speak (any message; PX4 sends a HEARTBEAT
   first), then sends HIL_SENSOR at t = 0.
2. **Start-up ("free-wheel") phase**: until the first HIL_ACTUATOR_CONTROLS
   arrives the sim does not wait for it: it re-sends the same t = 0 sample every
   ``freewheel_resend_s`` of wall time, so neither side can deadlock at start.
   Unlike PX4's gazebo plugin the physics does **not** run during this phase:
   advancing it at a wall-clock pace would make the run depend on how fast the
   autopilot starts. Up to ``give_up_s`` of wall time, then the run stops.
3. Each step: the HIL_ACTUATOR_CONTROLS whose ``time_usec`` echoes the
   outstanding HIL_SENSOR is applied, physics advances one exchange period
   (``1 / rate_hz``), the next HIL_SENSOR goes out. Exactly one sensor message per
   accepted actuator message. Answers with another ``time_usec`` (duplicates,
   late answers to re-sent sensors) are ignored and counted as ``stale``.
4. A late autopilot: after ``lockstep_timeout_s`` of wall time without the
   answer a **timeout** is counted and reported (an event string naming the sim
   time and the wait), then ``on_timeout`` decides:

   * ``"wait"`` (default): re-send the same HIL_SENSOR (it may have been lost) and
     keep waiting, reporting again every ``lockstep_timeout_s``; after
     ``give_up_s`` in all the run stops with an error. Deterministic: a paused
     (SIGSTOP) autopilot only costs wall time. The autopilot must answer a
     repeated HIL_SENSOR (same ``time_usec``) by repeating its answer, without
     stepping its controller again.
   * ``"hold"`` (PX4 gazebo-classic): hold the last actuator values (the newest
     answer, still passed through the actuator delay line), advance and continue.
     Not deterministic (the result depends on wall-clock timing).
   * ``"stop"``: stop the run with an error at the first timeout.

Optional **actuator delay** of ``actuator_delay_steps`` = k (lockstep only): the
command applied during step n is the answer to HIL_SENSOR n − k (the first k steps
use the command the vehicle started with) — a deterministic dead time of
k / rate_hz seconds for latency experiments.

Real time
---------
Sim time follows the wall clock × ``speedup`` from the autopilot's first message;
each exchange period one HIL_SENSOR goes out whether or not the autopilot has
answered; each HIL_ACTUATOR_CONTROLS is applied as soon as it arrives (the
newest wins; older ``time_usec`` than one already applied are ignored), so the
link latency is dead time. If the shell falls behind by more than
``max_catchup_steps`` the sim skips ahead on the wall clock (counted as
``overruns``) instead of bursting. Silence longer than ``lockstep_timeout_s`` is
counted and reported as a timeout (the last command is held); only
``on_timeout="stop"`` stops the run.

Rates
-----
HIL_SENSOR at the exchange rate ``rate_hz`` (default 100 Hz, the rate of issue
8's benchmark); the autopilot runs its controller on a subdivision of it (its
default 10 Hz: every 10th sensor message) but answers every one. Ground truth
(HIL_STATE_QUATERNION) at ``truth_rate_hz`` of sim time (default 25 Hz;
MAV_CMD_SET_MESSAGE_INTERVAL for message 115 changes it, as PX4 requests),
HEARTBEAT at ``heartbeat_rate_hz`` of sim time (default 1 Hz). Truth and
heartbeat go out *before* the HIL_SENSOR of the same step.

:class:`SitlCore` holds the rules; the options and counters live in
:mod:`sim.sitl_config`, the run's state and the step itself in :mod:`sim.sitl_state`
(its base class), the messages of a step and the decoding of answers in
:mod:`sim.sitl_messages`, the steps taken ahead in :mod:`sim.sitl_speculation`. The
public names of the first two are importable from here too.
"""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from sim.actuators import ActuatorCommand
from sim.sitl_config import OnTimeout, SitlConfig, SitlMode, SitlStats
from sim.sitl_messages import Plant, SnapshotPlant
from sim.sitl_speculation import Speculation
from sim.sitl_state import SitlState

__all__ = ["OnTimeout", "Plant", "SitlConfig", "SitlCore", "SitlMode", "SitlStats",
           "SnapshotPlant"]

_ACTUATOR = mavlink2.MAVLink_hil_actuator_controls_message


class SitlCore(SitlState):
    """The SITL state machine: autopilot messages in, sim-link messages out.

    Parameters
    ----------
    plant
        The simulator (a :class:`sim.core.SimCore`), at its initial state.
    config
        Exchange configuration.

    Notes
    -----
    The shell calls :meth:`handle` for every message received, :meth:`poll` after
    each receive (or receive timeout) and waits at most until :meth:`next_poll_s`.
    ``now_s`` is the shell's monotonic wall clock in seconds; it never reaches the
    plant.
    """

    def _start(self, now_s: float, out: list[mavlink2.MAVLink_message]) -> None:
        self._emit_step(out)
        self._last_send_s = self._wait_start_s = now_s
        if self._lockstep:
            self._state = "starting"
            self._next_timeout_s = now_s + self._cfg.freewheel_resend_s
            self._events.append("autopilot connected: sending HIL_SENSOR at t = 0, "
                                "waiting for its first HIL_ACTUATOR_CONTROLS")
        else:
            self._state = "running"
            self._rt_t0_s = now_s
            self._rt_last_answer_s = now_s
            self._next_timeout_s = now_s + self._cfg.lockstep_timeout_s
            self._events.append(f"autopilot connected: real time ×{self._cfg.speedup:g}")

    # -- the interface ------------------------------------------------------------
    def handle(self, msg: mavlink2.MAVLink_message, now_s: float,
               ) -> list[mavlink2.MAVLink_message]:
        """Take one message from the autopilot; return the messages to send back.

        Parameters
        ----------
        msg
            A decoded MAVLink message.
        now_s
            The shell's wall clock, s (timeouts and statistics only).
        """
        out: list[mavlink2.MAVLink_message] = []
        state = self._state
        if state == "finished":
            return out
        if state == "waiting":
            self._start(now_s, out)
            state = self._state
        spec = self._spec
        if spec is not None:
            # (by class: the confirming answer takes no get_msgId() call)
            if isinstance(msg, _ACTUATOR) and int(msg.time_usec) == spec.t0_us:
                c = msg.controls
                if (c[0], c[1], c[2], c[3], c[4]) == spec.key:
                    return self._adopt(spec, now_s)
            self._unspeculate()
        mid = msg.get_msgId()
        if mid == mavlink2.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS:
            self.stats.actuators_received += 1
            if self._lockstep:
                self._lockstep_answer(msg, now_s, out)
            else:
                self._realtime_answer(msg, now_s)
        elif mid == mavlink2.MAVLINK_MSG_ID_COMMAND_LONG:
            self._msgs.command_long(msg, out)
        else:
            self.stats.ignored_messages += 1
        return out

    def _lockstep_answer(self, msg: mavlink2.MAVLink_message, now_s: float,
                         out: list[mavlink2.MAVLink_message]) -> None:
        stats = self.stats
        if self._awaiting_us is None or int(msg.time_usec) != self._awaiting_us:
            stats.stale_actuators += 1
            return
        m = self._msgs
        prev = m.last_cmd
        cmd, echo = m.decode(msg)
        if cmd is not prev and self._speculator is not None:
            # not the repeat path of decode: the controls changed
            self._speculator.note_change(echo)
        if self._state == "starting":
            self._state = "running"
            self._events.append("lockstep running: first HIL_ACTUATOR_CONTROLS received")
        self._latest = cmd
        stats.actuators_applied += 1
        stats.age_usec.append(self._plant.time_usec - echo)
        self._awaiting_us = None
        if not self._step(self._through_delay(cmd)):
            return
        self._emit_step(out)
        self._last_send_s = self._wait_start_s = now_s
        self._next_timeout_s = now_s + self._cfg.lockstep_timeout_s

    # -- speculation (lockstep) -------------------------------------------------------
    def speculate(self) -> list[mavlink2.MAVLink_message]:
        """Take the next lockstep step ahead, under the command the last answer gave.

        Call it after sending the outstanding HIL_SENSOR (and after reading the
        plant for anything else), while the autopilot computes its answer. If that
        answer repeats the last controls (an autopilot holds its output between
        control updates: 9 of 10 answers at a 10 Hz controller and a 100 Hz
        exchange), :meth:`handle` returns the messages computed here (the same list
        objects, so a shell may encode them ahead) without stepping again;
        otherwise, or on any other message, timeout or stop, the plant is put back
        first and the step taken as usual. Every output is bit-identical to a run
        without speculation: the speculative step is the step the answer would give.

        A step the answer is expected to undo is not taken: when the controls changed
        at a steady period of sim time (the same gap twice in a row: an autopilot's
        control updates, e.g. every 10th sensor at 10 Hz), the answer due one period
        after the last change is expected to change them again, and speculating on it
        would only cost a step and its undoing (counted in ``stats.speculation_skips``;
        should that answer repeat the controls after all, it is stepped when it comes).

        Returns
        -------
        list of MAVLink_message
            The messages the step would send if confirmed (empty: no speculation,
            because it is off, not lockstep, not running, or the last answer's
            controls were rejected or clipped, or the next step would end the run,
            or the answer is expected to change the controls).
        """
        speculator, m = self._speculator, self._msgs
        key = m.last_key
        if (speculator is None or self._spec is not None or self._state != "running"
                or self._awaiting_us is None or key is None):
            return []
        # (the outstanding sensor's time is the plant's: no step ahead is out)
        if self._end_us is not None and self._awaiting_us + self._period_us >= self._end_us:
            return []
        spec = speculator.take(m.last_cmd, key)
        if spec is None:
            return []
        self._spec = spec
        return spec.msgs

    @property
    def answer_change_due(self) -> bool:
        """Whether the answer to the outstanding HIL_SENSOR is expected to change the
        controls (the rhythm :meth:`speculate` skips on; False without speculation)."""
        speculator, t_us = self._speculator, self._awaiting_us
        return speculator is not None and t_us is not None and speculator.change_due(t_us)

    def _adopt(self, spec: Speculation, now_s: float) -> list[mavlink2.MAVLink_message]:
        """The answer confirmed the speculative step: the bookkeeping of
        :meth:`_lockstep_answer` (through ``decode``'s repeat path), nothing else."""
        self._spec = None
        stats = self.stats
        stats.actuators_received += 1
        stats.speculation_hits += 1
        cmd = spec.cmd
        self._latest = cmd
        stats.actuators_applied += 1
        stats.age_usec.append(0)  # the echo is the outstanding sensor's time
        self._applied = cmd
        stats.steps += 1
        m = self._msgs
        m.next_hb_us, m.next_truth_us = spec.next_hb_us, spec.next_truth_us
        msgs = spec.msgs
        self._sent_step(msgs[-1])
        self._last_send_s = self._wait_start_s = now_s
        self._next_timeout_s = now_s + self._cfg.lockstep_timeout_s
        return msgs

    def _realtime_answer(self, msg: mavlink2.MAVLink_message, now_s: float) -> None:
        stats = self.stats
        echo = int(msg.time_usec)
        if echo <= self._rt_last_echo_us or echo > self._plant.time_usec:
            stats.stale_actuators += 1
            return
        cmd, _ = self._msgs.decode(msg)
        self._rt_last_echo_us = echo
        self._rt_last_answer_s = now_s
        self._next_timeout_s = now_s + self._cfg.lockstep_timeout_s
        self._pending = cmd
        stats.actuators_applied += 1
        stats.age_usec.append(self._plant.time_usec - echo)

    def poll(self, now_s: float) -> list[mavlink2.MAVLink_message]:
        """Let wall time pass: re-sends, timeouts, and (real time) the paced steps.

        Parameters
        ----------
        now_s
            The shell's wall clock, s.
        """
        out: list[mavlink2.MAVLink_message] = []
        state = self._state
        if state in ("waiting", "finished"):
            return out
        if not self._lockstep:
            self._realtime_poll(now_s, out)
            return out
        if now_s < self._next_timeout_s:
            return out
        self._unspeculate()
        cfg = self._cfg
        waited = now_s - self._wait_start_s
        if state == "starting":
            if waited >= cfg.give_up_s:
                self._finish(
                    f"the autopilot never answered the first HIL_SENSOR within {waited:.1f} s "
                    "(wall); is it running and pointed at this port?", failed=True)
                return out
            self._resend(now_s, out)
            self._next_timeout_s = now_s + cfg.freewheel_resend_s
            return out
        # running, an answer is outstanding
        self.stats.timeouts += 1
        t = self._t_s()
        note = (f"lockstep timeout #{self.stats.timeouts}: no HIL_ACTUATOR_CONTROLS for "
                f"HIL_SENSOR t = {t:.3f} s after {waited:.2f} s (wall)")
        if cfg.on_timeout == "stop":
            self._finish(note + "; stopping (on_timeout=stop)", failed=True)
        elif cfg.on_timeout == "hold":
            self._events.append(note + "; holding the last actuator values (on_timeout=hold)")
            self._awaiting_us = None
            if self._step(self._through_delay(self._latest)):
                self._emit_step(out)
                self._last_send_s = self._wait_start_s = now_s
                self._next_timeout_s = now_s + cfg.lockstep_timeout_s
        elif waited >= cfg.give_up_s:
            self._finish(note + f"; giving up after {cfg.give_up_s:g} s (give_up_s)",
                         failed=True)
        else:
            self._events.append(note + "; re-sending it and waiting (on_timeout=wait)")
            self._resend(now_s, out)
            self._next_timeout_s = now_s + cfg.lockstep_timeout_s
        return out

    def _resend(self, now_s: float, out: list[mavlink2.MAVLink_message]) -> None:
        if self._sensor_msg is not None:
            out.append(self._sensor_msg)
            self.stats.sensors_sent += 1
            self.stats.resends += 1
            self._last_send_s = now_s

    def _realtime_poll(self, now_s: float, out: list[mavlink2.MAVLink_message]) -> None:
        cfg = self._cfg
        wall_period = self._dt_s / cfg.speedup
        due = int((now_s - self._rt_t0_s) / wall_period) - self.stats.steps
        if due > cfg.max_catchup_steps:
            skipped = due - 1
            self.stats.overruns += 1
            self._rt_t0_s += skipped * wall_period
            self._events.append(f"real time overrun: {skipped} steps behind the wall clock at "
                                f"t = {self._t_s():.3f} s; skipping ahead")
            due = 1
        for _ in range(max(due, 0)):
            if self._pending is not None:
                self._applied = self._pending
                self._pending = None
            if not self._step(self._applied):
                return
            self._emit_step(out)
        if now_s >= self._next_timeout_s:
            self.stats.timeouts += 1
            silent = now_s - self._rt_last_answer_s
            note = (f"real time: no HIL_ACTUATOR_CONTROLS for {silent:.2f} s (wall) at "
                    f"t = {self._t_s():.3f} s")
            if cfg.on_timeout == "stop":
                self._finish(note + "; stopping (on_timeout=stop)", failed=True)
                return
            action = cfg.silence_action
            if action == "hold":
                self._events.append(note + "; holding the last actuator values")
            else:
                prop = self._applied.prop_rpm if action == "neutral" else 0.0
                self._applied = ActuatorCommand(prop_rpm=prop)
                self._events.append(note + f"; actuators to {action} (silence_action) "
                                    "until commands return")
            self._next_timeout_s = now_s + cfg.lockstep_timeout_s

    def next_poll_s(self) -> float:
        """Wall time (s) by which :meth:`poll` must be called next (``inf``: only messages)."""
        if self._state in ("waiting", "finished"):
            return math.inf
        if self._lockstep:
            return self._next_timeout_s
        wall_period = self._dt_s / self._cfg.speedup
        next_step = self._rt_t0_s + (self.stats.steps + 1) * wall_period
        return min(next_step, self._next_timeout_s)
