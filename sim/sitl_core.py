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
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import Literal, Protocol, cast

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from ipi_mav.errors import ConfigError, SimulationError
from ipi_mav.mavlink import hil
from sim.actuators import ActuatorCommand
from sim.core import TruthState
from sim.sensors import SensorSample

__all__ = ["OnTimeout", "Plant", "SitlConfig", "SitlCore", "SitlMode", "SitlStats",
           "SnapshotPlant"]

SitlMode = Literal["lockstep", "realtime"]
OnTimeout = Literal["wait", "hold", "stop"]
_MODES = ("lockstep", "realtime")
_ON_TIMEOUT = ("wait", "hold", "stop")
_US_PER_S = 1_000_000
_MAX_EVENTS = 200
_MAX_SAMPLES = 20_000


class Plant(Protocol):
    """What :class:`SitlCore` drives (:class:`sim.core.SimCore` satisfies it)."""

    @property
    def time_usec(self) -> int: ...
    @property
    def command(self) -> ActuatorCommand: ...
    def set_command(self, cmd: ActuatorCommand) -> None: ...
    def advance(self, dt_s: float) -> None: ...
    def sensors(self) -> SensorSample: ...
    def truth(self) -> TruthState: ...


class SnapshotPlant(Plant, Protocol):
    """A plant that can be put back to an earlier state (:class:`sim.core.SimCore` can)."""

    def snapshot(self) -> object: ...
    def restore(self, snapshot: object) -> None: ...


@dataclass(slots=True)
class _Speculation:
    """One step taken ahead under the last command, waiting for the answer to confirm it."""

    snapshot: object  # the plant before the step
    key: tuple[float, ...]  # controls[:5] the answer must repeat
    t0_us: int  # sim time before the step (the outstanding HIL_SENSOR's)
    cmd: ActuatorCommand
    msgs: list[mavlink2.MAVLink_message]  # what the step emits (truth, heartbeat, sensor)
    next_hb_us: int
    next_truth_us: int


def _check(name: str, value: float, lo: float, hi: float, unit: str, *,
           lo_open: bool = False) -> None:
    ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
    if ok:
        ok = (value > lo if lo_open else value >= lo) and value <= hi
    if not ok:
        lo_s = f"({lo}" if lo_open else f"[{lo}"
        raise ConfigError(f"{name}={value!r} is out of range: must be in {lo_s}, {hi}] {unit}")


@dataclass(frozen=True, slots=True)
class SitlConfig:
    """How the SITL exchanges with the autopilot (see the module docstring).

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
        under the last command (:meth:`SitlCore.speculate`) and keep that step if the
        answer repeats the command, as a zero-order-hold autopilot does between its
        control updates. The results are bit-identical either way (the plant is put back
        when the answer differs); it moves the physics off the lockstep critical path
        when a second core is free. Needs a plant with ``snapshot``/``restore``.
        Default True.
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
    silence_action: Literal["neutral", "stop", "hold"] = "neutral"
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
        _check("rate_hz", self.rate_hz, 1.0, 1000.0, "Hz")
        if abs(_US_PER_S / self.rate_hz - round(_US_PER_S / self.rate_hz)) > 1e-6:
            raise ConfigError(f"rate_hz={self.rate_hz!r} is invalid: its period must be a "
                              "whole number of µs (e.g. 50, 100, 200, 250, 500)")
        _check("truth_rate_hz", self.truth_rate_hz, 0.0, self.rate_hz, "Hz")
        _check("heartbeat_rate_hz", self.heartbeat_rate_hz, 0.0, 10.0, "Hz")
        _check("speedup", self.speedup, 0.0, 1000.0, "(sim s per wall s)", lo_open=True)
        _check("lockstep_timeout_s", self.lockstep_timeout_s, 0.0, 60.0, "s", lo_open=True)
        _check("give_up_s", self.give_up_s, self.lockstep_timeout_s, 3600.0, "s")
        _check("freewheel_resend_s", self.freewheel_resend_s, 0.0, 10.0, "s", lo_open=True)
        k = self.actuator_delay_steps
        if isinstance(k, bool) or not isinstance(k, int) or not 0 <= k <= 10_000:
            raise ConfigError(f"actuator_delay_steps={k!r} is out of range: must be an "
                              "integer in [0, 10000] steps")
        if k and self.mode != "lockstep":
            raise ConfigError("actuator_delay_steps is lockstep-only; in real time the link "
                              "latency is the delay (use the link emulator to add more)")
        if self.duration_s is not None:
            _check("duration_s", self.duration_s, 0.0, 1e9, "s", lo_open=True)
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
        Lockstep steps taken ahead (:meth:`SitlCore.speculate`) and those the answer
        confirmed (the others were put back and stepped again).
    speculation_skips : int
        Lockstep steps not taken ahead because the answer was expected to change the
        controls (the autopilot's control updates come at a steady period of sim time;
        :meth:`SitlCore.speculate`).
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


class SitlCore:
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
        self._truth_us = (0 if cfg.truth_rate_hz == 0.0
                          else round(_US_PER_S / cfg.truth_rate_hz))
        self._hb_us = (0 if cfg.heartbeat_rate_hz == 0.0
                       else round(_US_PER_S / cfg.heartbeat_rate_hz))
        self._next_truth_us = self._t0_us
        self._next_hb_us = self._t0_us
        start = plant.command
        self._start_command = start
        self._hil_prev = hil.HilCommand(
            rudder_rad=start.rudder_rad, stern_rad=start.stern_rad,
            bow_port_rad=start.bow_port_rad, bow_stbd_rad=start.bow_stbd_rad,
            prop_rpm=start.prop_rpm,
        )
        self._delay: deque[ActuatorCommand] = deque(
            [start] * cfg.actuator_delay_steps, maxlen=cfg.actuator_delay_steps + 1
        )
        self._applied: ActuatorCommand = start
        self._last_key: tuple[float, ...] | None = None  # controls[:5] of the last decode
        self._last_cmd: ActuatorCommand = start
        self._latest: ActuatorCommand = start  # lockstep: the newest answer (what "hold" holds)
        self.stats = SitlStats()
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
        self._spec: _Speculation | None = None
        # lockstep: the sim time of the sensor whose answer last changed the controls,
        # the gap to the change before, and how many gaps in a row had that length
        self._change_us: int | None = None
        self._change_gap_us = 0
        self._gap_repeats = 0
        self._can_speculate = (
            cfg.speculate and self._lockstep and cfg.actuator_delay_steps == 0
            and callable(getattr(plant, "snapshot", None))
            and callable(getattr(plant, "restore", None)))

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

    def drain_events(self) -> list[str]:
        """Diagnostics since the last call (timeouts, start, end), oldest first."""
        out = list(self._events)
        self._events.clear()
        return out

    def stop(self, reason: str = "stopped") -> None:
        """End the run (not an error)."""
        self._finish(reason, failed=False)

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

    def _step_messages(self) -> tuple[list[mavlink2.MAVLink_message], int, int]:
        """Heartbeat and truth (if due) and the HIL_SENSOR of the current sim time, with
        the next heartbeat and truth times (not stored: :meth:`_emit_step` does that)."""
        plant = self._plant
        t_us = plant.time_usec
        out: list[mavlink2.MAVLink_message] = []
        next_hb, next_truth = self._next_hb_us, self._next_truth_us
        if self._hb_us and t_us >= next_hb:
            out.append(hil.sim_heartbeat_msg())
            next_hb += self._hb_us * (1 + (t_us - next_hb) // self._hb_us)
        if self._truth_us and t_us >= next_truth:
            out.append(self._truth_msg(plant.truth()))
            next_truth += self._truth_us * (1 + (t_us - next_truth) // self._truth_us)
        out.append(hil.sensor_to_msg(plant.sensors(), time_usec=t_us))
        return out, next_hb, next_truth

    def _emit_step(self, out: list[mavlink2.MAVLink_message]) -> None:
        """Append truth/heartbeat (if due) and the HIL_SENSOR of the current sim time."""
        msgs, self._next_hb_us, self._next_truth_us = self._step_messages()
        self._sent_step(msgs[-1])
        out += msgs

    def _sent_step(self, sensor: mavlink2.MAVLink_message) -> None:
        self._sensor_msg = sensor
        self._awaiting_us = self._plant.time_usec
        self.stats.sensors_sent += 1

    def _truth_msg(self, tr: TruthState) -> mavlink2.MAVLink_message:
        vb = tr.velocity_body_m_s
        return hil.truth_to_msg(
            time_usec=tr.time_usec, quaternion=tr.quaternion,
            rates_body_rad_s=tr.rates_body_rad_s, position_ned_m=tr.position_ned_m,
            velocity_ned_m_s=tr.velocity_ned_m_s,
            speed_m_s=math.sqrt(vb[0] * vb[0] + vb[1] * vb[1] + vb[2] * vb[2]),
            specific_force_body_m_s2=tr.specific_force_body_m_s2, origin=self._cfg.origin,
        )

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

    def _decode(self, msg: mavlink2.MAVLink_message) -> tuple[ActuatorCommand, int]:
        controls = msg.controls
        key = (controls[0], controls[1], controls[2], controls[3], controls[4])
        if key == self._last_key:
            # The autopilot repeats its output between control updates (e.g. 9 of 10
            # answers at a 10 Hz controller and a 100 Hz exchange): same controls, same
            # command. NaN never compares equal, so rejected values take the full path.
            return self._last_cmd, int(msg.time_usec)
        dec = hil.msg_to_actuator_command(msg, previous=self._hil_prev, scaling=self._cfg.scaling)
        stats = self.stats
        if dec.rejected:
            stats.rejected_values += dec.rejected
        if dec.clipped:
            stats.clipped_values += dec.clipped
        c = dec.command
        self._hil_prev = c
        cmd = ActuatorCommand(c.rudder_rad, c.stern_rad, c.bow_port_rad, c.bow_stbd_rad,
                              c.prop_rpm)
        if not dec.rejected and not dec.clipped:
            self._last_key, self._last_cmd = key, cmd
        else:
            self._last_key = None
        return cmd, dec.time_usec

    def _handle_command_long(self, msg: mavlink2.MAVLink_message,
                             out: list[mavlink2.MAVLink_message]) -> None:
        if msg.target_system not in (0, hil.SIM_SYSTEM_ID) or msg.target_component not in (
                0, hil.SIM_COMPONENT_ID):
            self.stats.ignored_messages += 1
            return
        result = mavlink2.MAV_RESULT_UNSUPPORTED
        if (msg.command == mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL
                and msg.param1 == mavlink2.MAVLINK_MSG_ID_HIL_STATE_QUATERNION):
            interval = float(msg.param2)
            if interval < 0.0:
                self._truth_us = 0
                result = mavlink2.MAV_RESULT_ACCEPTED
            elif interval == 0.0:
                self._truth_us = (0 if self._cfg.truth_rate_hz == 0.0
                                  else round(_US_PER_S / self._cfg.truth_rate_hz))
                result = mavlink2.MAV_RESULT_ACCEPTED
            elif math.isfinite(interval):
                # never faster than the exchange, whole exchange periods
                periods = max(1, round(interval / self._period_us))
                self._truth_us = periods * self._period_us
                result = mavlink2.MAV_RESULT_ACCEPTED
            else:
                result = mavlink2.MAV_RESULT_DENIED
            self._next_truth_us = min(self._next_truth_us,
                                      self._plant.time_usec + self._truth_us)
        out.append(mavlink2.MAVLink_command_ack_message(
            msg.command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()))

    # -- the interface ------------------------------------------------------------
    def handle(self, msg: mavlink2.MAVLink_message, *, now_s: float,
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
        mid = msg.get_msgId()
        spec = self._spec
        if spec is not None:
            if (mid == mavlink2.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS
                    and int(msg.time_usec) == spec.t0_us):
                c = msg.controls
                if (c[0], c[1], c[2], c[3], c[4]) == spec.key:
                    return self._adopt(spec, now_s)
            self._unspeculate()
        if mid == mavlink2.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS:
            self.stats.actuators_received += 1
            if self._lockstep:
                self._lockstep_answer(msg, now_s, out)
            else:
                self._realtime_answer(msg, now_s)
        elif mid == mavlink2.MAVLINK_MSG_ID_COMMAND_LONG:
            self._handle_command_long(msg, out)
        else:
            self.stats.ignored_messages += 1
        return out

    def _lockstep_answer(self, msg: mavlink2.MAVLink_message, now_s: float,
                         out: list[mavlink2.MAVLink_message]) -> None:
        stats = self.stats
        if self._awaiting_us is None or int(msg.time_usec) != self._awaiting_us:
            stats.stale_actuators += 1
            return
        prev = self._last_cmd
        cmd, echo = self._decode(msg)
        if cmd is not prev:  # not the repeat path of _decode: the controls changed
            self._note_change(echo)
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
    def _note_change(self, t_us: int) -> None:
        """The answer to the sensor stamped ``t_us`` changed the controls."""
        last = self._change_us
        if last is not None:
            gap = t_us - last
            if gap == self._change_gap_us:
                self._gap_repeats += 1
            else:
                self._change_gap_us, self._gap_repeats = gap, 0
        self._change_us = t_us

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
        if (not self._can_speculate or self._spec is not None or self._state != "running"
                or self._awaiting_us is None or self._last_key is None):
            return []
        plant = cast(SnapshotPlant, self._plant)
        t0 = plant.time_usec
        if self._end_us is not None and t0 + self._period_us >= self._end_us:
            return []
        if self._gap_repeats and t0 == cast(int, self._change_us) + self._change_gap_us:
            self.stats.speculation_skips += 1
            return []
        snap = plant.snapshot()
        cmd = self._last_cmd
        try:
            plant.set_command(cmd)
            plant.advance(self._dt_s)
            msgs, next_hb, next_truth = self._step_messages()
        except SimulationError:  # the real step will raise it again, in its place
            plant.restore(snap)
            return []
        self._spec = _Speculation(snap, self._last_key, t0, cmd, msgs, next_hb, next_truth)
        self.stats.speculated += 1
        return msgs

    def _unspeculate(self) -> None:
        spec = self._spec
        if spec is not None:
            self._spec = None
            cast(SnapshotPlant, self._plant).restore(spec.snapshot)

    def _adopt(self, spec: _Speculation, now_s: float) -> list[mavlink2.MAVLink_message]:
        """The answer confirmed the speculative step: the bookkeeping of
        :meth:`_lockstep_answer` (through :meth:`_decode`'s repeat path), nothing else."""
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
        self._next_hb_us, self._next_truth_us = spec.next_hb_us, spec.next_truth_us
        msgs = spec.msgs
        self._sent_step(msgs[-1])
        self._last_send_s = self._wait_start_s = now_s
        self._next_timeout_s = now_s + self._cfg.lockstep_timeout_s
        return msgs

    def _through_delay(self, cmd: ActuatorCommand) -> ActuatorCommand:
        """The command for this step: ``cmd`` itself, or the one k steps old."""
        delay = self._delay
        if delay.maxlen == 1:
            return cmd
        delay.append(cmd)
        return delay.popleft()

    def _realtime_answer(self, msg: mavlink2.MAVLink_message, now_s: float) -> None:
        stats = self.stats
        echo = int(msg.time_usec)
        if echo <= self._rt_last_echo_us or echo > self._plant.time_usec:
            stats.stale_actuators += 1
            return
        cmd, _ = self._decode(msg)
        self._rt_last_echo_us = echo
        self._rt_last_answer_s = now_s
        self._next_timeout_s = now_s + self._cfg.lockstep_timeout_s
        self._pending = cmd
        stats.actuators_applied += 1
        stats.age_usec.append(self._plant.time_usec - echo)

    def poll(self, *, now_s: float) -> list[mavlink2.MAVLink_message]:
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
