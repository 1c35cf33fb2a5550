"""The autopilot's control side, sans-IO: sensor messages in, actuator messages out.

:class:`AutopilotCore` speaks PX4's simulator MAVLink API from the autopilot's
seat (``mavlink-conventions.md`` §1): it takes ``HIL_SENSOR`` (and the ground
truth ``HIL_STATE_QUATERNION``) from the simulator and answers **exactly one**
``HIL_ACTUATOR_CONTROLS`` per ``HIL_SENSOR`` of sensor instance 0, echoing that
sensor message's ``time_usec`` (so the simulator can measure the round trip)
and setting ``flags`` bit 0 (``HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP``) in
lockstep. It has no socket and no clock: **sim time is the ``time_usec`` of the
sensor messages** (PX4's rule: the simulator's time *is* the autopilot's clock).

Loops (at the control rate, default 10 Hz of sim time; between updates the last output
is repeated): :class:`ipi_mav.autopilot.control_law.ControlLaw` (depth through any
:class:`~ipi_mav.control.ipi.Controller`, Kadam's I + PI by default; heading; surge), set
up by :mod:`ipi_mav.autopilot.config`. Vehicle facts (plane limit, wire scaling,
channel map) come from its profile (:mod:`ipi_mav.vehicles`).

Attitude and velocity come from the simulator's ground truth
(``HIL_STATE_QUATERNION``, :class:`ipi_mav.autopilot.truth.Truth`: a perfect AHRS
and DVL); depth from pressure, as on the real vehicle. Pitch rate is
``HIL_SENSOR.ygyro``.

The seam with the ground-station side
--------------------------------------
The core takes the intent (mode, armed, targets) as an immutable snapshot from the
commander of a shared :class:`ipi_mav.autopilot.vehicle_state.VehicleState` at each
control update (``state.commander.advance``; it never writes the intent), hands it to
the control law, reads the manual inputs and parameters, and writes a
:class:`~ipi_mav.autopilot.vehicle_state.Telemetry` snapshot after every control update
(see :mod:`ipi_mav.autopilot.vehicle_state` for the contract). A scripted run (no ground
station) starts with ``VehicleState(mode=Mode.ALT_HOLD, armed=True)`` and a
:class:`~ipi_mav.autopilot.schedule.DepthSchedule`, which the commander then applies
to the depth target at each control update.

Open-loop surfacing and the bumpless engage of the depth loop: see
:mod:`ipi_mav.autopilot.control_law`. The configs (:class:`AutopilotConfig` and the
loops') live in :mod:`ipi_mav.autopilot.config` and are importable from here too.
"""

from __future__ import annotations

import math
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from ipi_mav.autopilot.config import (
    NPSAUV_DEAD_TIME_S,
    NPSAUV_KP_M_S_PER_RAD,
    PLANE_LIMIT_RAD,
    PROP_LIMIT_RPM,
    AutopilotConfig,
    DepthLoopConfig,
    HeadingLoopConfig,
    SurgeLoopConfig,
)
from ipi_mav.autopilot.control_law import ControlLaw
from ipi_mav.autopilot.modes import Mode
from ipi_mav.autopilot.reports import AutopilotStats, Measurements, log_record, telemetry
from ipi_mav.autopilot.runlog import LogRecord
from ipi_mav.autopilot.schedule import DepthSchedule, SpeedSchedule
from ipi_mav.autopilot.sensor_gate import SensorGate
from ipi_mav.autopilot.simtime import classify_sensor_time
from ipi_mav.autopilot.truth import Truth
from ipi_mav.autopilot.vehicle_state import ControlKind, VehicleState
from ipi_mav.control.ipi import Controller, ControllerStep
from ipi_mav.errors import LocalProtocolError
from ipi_mav.mavlink import hil
from ipi_mav.mavlink.pressure import GRAVITY_M_S2, pressure_to_depth_m

__all__ = [  # the configs and the vehicle constants are re-exported from autopilot.config
    "NPSAUV_DEAD_TIME_S", "NPSAUV_KP_M_S_PER_RAD", "PLANE_LIMIT_RAD", "PROP_LIMIT_RPM",
    "AutopilotConfig", "AutopilotCore", "AutopilotStats", "DepthLoopConfig",
    "HeadingLoopConfig", "SurgeLoopConfig",
]

_ABS_PRESSURE_UPDATED = mavlink2.HIL_SENSOR_UPDATED_ABS_PRESSURE


class AutopilotCore:
    """Sans-IO autopilot control side (see the module docstring).

    Parameters
    ----------
    config
        Loops and constants.
    state
        The shared vehicle state; default ``VehicleState(mode=Mode.ALT_HOLD, armed=True)``
        (a scripted run: armed, holding depth).
    schedule
        Optional depth schedule in sim time; when given, the commander sets the depth
        target from it at each control update from its first step on.
    controller
        The depth controller (depth [m] in, stern plane [rad] out): any
        :class:`~ipi_mav.control.ipi.Controller`. Default: the I + PI of
        ``config.depth`` (:meth:`DepthLoopConfig.ipi_config`). :meth:`retune` and
        the ``IPI_*`` parameters apply only to an :class:`IpiController`.
    speed_schedule
        Optional surge-speed targets in sim time, set through the commander.

    Examples
    --------
    >>> core = AutopilotCore(AutopilotConfig())
    >>> [m.get_type() for m in core.hello()]
    ['HEARTBEAT']
    """

    def __init__(self, config: AutopilotConfig | None = None, *,
                 state: VehicleState | None = None,
                 schedule: DepthSchedule | None = None,
                 controller: Controller | None = None,
                 speed_schedule: SpeedSchedule | None = None) -> None:
        self.config = config if config is not None else AutopilotConfig()
        self.state = state if state is not None else VehicleState(mode=Mode.ALT_HOLD, armed=True)
        self._commander = self.state.commander  # (the arming, read at every answer)
        self.schedule = schedule
        if schedule is not None:  # the schedule sets targets through the commander
            self.state.commander.set_schedule(schedule)
        if speed_schedule is not None:  # surge targets in sim time (``--speed-steps``)
            self.state.commander.set_speed_schedule(speed_schedule)
        self.stats = AutopilotStats()
        #: the wire scaling and channel map of HIL_ACTUATOR_CONTROLS (one object: hil caches
        #: the controls of a repeated command by identity)
        self._scaling = hil.HilScaling.for_profile(self.config.profile)
        self._law = ControlLaw(self.config, controller)
        self._seen_params_revision = self.state.params_revision
        self._records: list[LogRecord] = []
        self._truth = Truth()
        #: Depth-sample plausibility check (issue 7; :mod:`ipi_mav.autopilot.failsafe`).
        self.gate = SensorGate()
        # the conversion's constants, validated once (pressure_to_depth_m raises if bad)
        pressure_to_depth_m(self.config.atmosphere_hpa, atmosphere_hpa=self.config.atmosphere_hpa,
                            density_kg_m3=self.config.density_kg_m3)
        self._atm_hpa = self.config.atmosphere_hpa
        self._rho_g = self.config.density_kg_m3 * GRAVITY_M_S2
        self._blind = False
        self._held: tuple[hil.HilCommand, list[float]] | None = None
        self._cmd: hil.HilCommand = hil.HilCommand()
        self._controls: list[float] = []
        #: the answer built by :meth:`answer_ahead`: (message, its time, command, armed)
        self._ahead: tuple[Any, int, hil.HilCommand, bool] | None = None
        self._reset_run()

    # ------------------------------------------------------------------ public views
    @property
    def controller(self) -> Controller:
        """The depth controller (read its state; change an I + PI's gains with :meth:`retune`)."""
        return self._law.depth.controller

    @property
    def depth_config(self) -> DepthLoopConfig:
        """The depth loop's current configuration (after any :meth:`retune`)."""
        return self._law.depth_config

    @property
    def sim_time_s(self) -> float:
        """Sim time of the last sensor message [s] (0 before the first)."""
        return 0.0 if self._last_t_us is None else self._last_t_us / 1e6

    @property
    def sim_time_us(self) -> int | None:
        """Sim time of the last sensor message [µs], None before the first."""
        return self._last_t_us

    @property
    def command(self) -> hil.HilCommand:
        """The actuator command currently sent (physical units; :mod:`ipi_mav.mavlink.hil` maps
        it)."""
        return self._cmd

    @property
    def records_pending(self) -> bool:
        """True if control updates have made log records since the last :meth:`drain_records`."""
        return bool(self._records)

    def drain_records(self) -> list[LogRecord]:
        """Return and clear the log records of the control updates since the last call."""
        out = self._records
        self._records = []
        return out

    def answer_ahead(self, time_usec: int) -> Any:
        """The HIL_ACTUATOR_CONTROLS this core will answer a HIL_SENSOR stamped ``time_usec``
        [µs] with if it holds its output until then; None if a control update is due by
        then (the output will probably change).

        For a shell that packs its next answer while it waits (:meth:`MavCodec.encode_ahead`):
        if, when that sensor message comes, no control update ran, the command is the same
        object and the arming unchanged, :meth:`handle` returns *this very message object*
        (so the shell can tell by identity that the frame packed ahead is the answer);
        otherwise it builds a new one, as without the call. Nothing else changes.
        """
        nxt = self._next_update_us
        if nxt is None or time_usec >= nxt:
            self._ahead = None
            return None
        armed = self._commander.armed
        msg = hil.actuator_command_to_msg(self._cmd, time_usec=time_usec,
                                          lockstep=self.config.lockstep, armed=armed,
                                          scaling=self._scaling)
        self._ahead = (msg, time_usec, self._cmd, armed)
        return msg

    # ------------------------------------------------------------------ messages
    def hello(self) -> list[Any]:
        """What the autopilot sends first, to start the simulator (PX4: one HEARTBEAT)."""
        return [self.heartbeat()]

    def heartbeat(self) -> Any:
        """A HEARTBEAT describing this autopilot (ArduSub identity, current mode and arming)."""
        st = self.state
        base = mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if st.armed:
            base |= mavlink2.MAV_MODE_FLAG_SAFETY_ARMED
        status = mavlink2.MAV_STATE_ACTIVE if st.armed else mavlink2.MAV_STATE_STANDBY
        return mavlink2.MAVLink_heartbeat_message(
            mavlink2.MAV_TYPE_SUBMARINE, mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA, base,
            int(st.mode), status, 3)

    def handle(self, msg: Any) -> list[Any]:
        """Process one message from the simulator; return the messages to send back.

        ``HIL_SENSOR`` (id 0) returns exactly one ``HIL_ACTUATOR_CONTROLS``;
        ``HIL_STATE_QUATERNION`` updates the ground truth; everything else is
        counted and ignored.
        """
        mtype = msg.get_type()
        if mtype == "HIL_SENSOR" and getattr(msg, "id", 0) == 0:
            return self.on_sensor(msg)
        if mtype == "HIL_STATE_QUATERNION":
            self.stats.state_messages += 1
            self._truth.update(msg)
            return []
        if mtype == "HEARTBEAT":
            self.stats.sim_heartbeats += 1
            return []
        self.stats.other_messages += 1  # (a HIL_SENSOR of another instance too)
        return []

    def retune(self, **changes: Any) -> None:
        """Change depth-loop settings live (bumpless), e.g. ``retune(zeta=0.8, wn_rad_s=0.04)``;
        :class:`ConfigError` for a bad one or a non-I + PI controller (nothing changes).
        See :meth:`ipi_mav.autopilot.control_law.ControlLaw.retune`."""
        self._law.retune(**changes)

    @property
    def sim_link_lost(self) -> bool:
        """True while the simulator-link failsafe holds the core blind."""
        return self._blind

    def set_sim_link_lost(self, lost: bool) -> None:
        """The simulator-link failsafe (:class:`ipi_mav.autopilot.failsafe.FailsafeMonitor`) calls
        this.

        ``True``: the command goes to neutral planes (propeller held) and the
        depth controller is frozen: it does not integrate while blind (no
        sensor message means no control update), so nothing winds up; the
        telemetry shows ``sim_link_ok=False``. ``False`` is a no-op: recovery
        happens at the next sensor message, by its sim time:

        * sim time moved on by at most one control period (lockstep: the
          simulator was paused or slow and no simulated time passed), so
          nothing happened to the vehicle: the command from before the loss
          is restored and the controller continues exactly where it was, so a
          lockstep run stays bit-reproducible across a SIGSTOP/SIGCONT;
        * more sim time passed (real time: messages were lost): the
          controller re-engages bumplessly from the neutral command
          (``IpiController.enable``), with a control update at once and the
          nominal period as its ``dt`` (no integrator jump over the gap).
        """
        if not lost or self._blind:
            return
        self._blind = True
        self._held = (self._cmd, self._controls)
        self._cmd = hil.HilCommand(prop_rpm=self._cmd.prop_rpm)
        self._controls = hil.controls_from_command(self._cmd, self._scaling)
        tel = self.state.telemetry
        self.state.telemetry = tel._replace(
            sim_link_ok=False, stern_plane_rad=0.0, bow_plane_rad=0.0, rudder_rad=0.0,
            controls=tuple(self._controls), output=0.0)

    # ------------------------------------------------------------------ internals
    def _reset_run(self) -> None:
        self._ahead = None
        self._last_t_us: int | None = None
        self._next_update_us: int | None = None
        self._last_update_us: int | None = None
        self._m = Measurements()
        self._cmd = hil.HilCommand()
        self._controls = hil.controls_from_command(self._cmd, self._scaling)
        self._law.reset()
        self.gate.reset()

    def _end_blind(self, t_us: int) -> None:
        self._blind = False
        held, self._held = self._held, None
        last = self._last_t_us
        period = self._law.depth_config.period_us
        if held is not None and last is not None and 0 <= t_us - last <= period:
            self._cmd, controls = held
            self._controls = list(controls)
            return
        if self._law.depth.engaged:
            self._law.depth.disengage()
        self._last_update_us = None
        self._next_update_us = None
        self._m.last_depth_for_rate_m = None

    def on_sensor(self, msg: Any) -> list[Any]:
        """:meth:`handle` of a ``HIL_SENSOR`` of instance 0 (the program, which told the
        message apart already, calls it directly): its ``HIL_ACTUATOR_CONTROLS``."""
        self.stats.sensor_messages += 1
        t_us = int(msg.time_usec)
        if self._blind:
            self._end_blind(t_us)
        last = self._last_t_us
        if last is not None and t_us < last:  # back in time: reordered, or a restart
            if classify_sensor_time(last, t_us, lockstep=self.config.lockstep) == "stale":
                self.stats.stale_sensors += 1  # nothing new: an answer would be stale
                return []
            self.stats.sim_resets += 1  # the simulator restarted: start over
            self._reset_run()
        self._last_t_us = t_us
        m = self._m
        m.gyro = (float(msg.xgyro), float(msg.ygyro), float(msg.zgyro))
        if int(msg.fields_updated) & _ABS_PRESSURE_UPDATED:
            tr = self._truth  # (positional arguments: this runs for every sensor message)
            if not m.accept_pressure(t_us / 1e6, float(msg.abs_pressure),
                                     float(msg.temperature), self._atm_hpa, self._rho_g,
                                     self.gate, self.state.params,
                                     tr.v_ned_m_s[2] if tr.valid else math.nan):
                self.stats.rejected_samples += 1  # implausible: the last good depth is kept
        if self._next_update_us is None or t_us >= self._next_update_us:
            self._control_update(t_us)
            period = self._law.depth_config.period_us
            nxt = (self._next_update_us if self._next_update_us is not None else t_us) + period
            if nxt <= t_us:  # fell behind (sparse sensor messages): next deadline from now
                nxt = t_us + period
            self._next_update_us = nxt
        self.stats.actuator_messages += 1
        armed = self._commander.armed
        ahead = self._ahead
        if ahead is not None:
            self._ahead = None
            if ahead[1] == t_us and ahead[2] is self._cmd and ahead[3] == armed:
                return [ahead[0]]  # what answer_ahead promised: the same fields, same object
        return [hil.actuator_command_to_msg(self._cmd, time_usec=t_us,
                                            lockstep=self.config.lockstep, armed=armed,
                                            scaling=self._scaling)]

    def _check_params(self) -> None:
        st = self.state
        if st.params_revision == self._seen_params_revision:
            return
        self._seen_params_revision = st.params_revision
        self._law.apply_params(st)

    def _control_update(self, t_us: int) -> None:
        self.stats.control_updates += 1
        self._check_params()
        dt_s = (self._law.depth_config.period_us if self._last_update_us is None
                else t_us - self._last_update_us) / 1e6
        self._last_update_us = t_us
        now_s = t_us / 1e6
        st = self.state
        depth = self._m.depth_m
        self._m.update_rate(dt_s)

        # the commander's intent for this update (schedule and hold-on-entry applied there)
        intent = st.commander.advance(now_s, depth)
        kind = intent.control_kind()
        prev = self._cmd
        cmd, step = self._law.update(kind, intent, st, self._truth, gyro=self._m.gyro,
                                     depth_m=depth, start_depth_m=self.gate.dead_reckoned_depth_m,
                                     now_s=now_s, dt_s=dt_s, prev=prev)
        if st.autotune.active:  # issue 18: the auto-tune's plane replaces the depth loop's
            plane = st.autotune.update(now_s, depth, intent, st.failsafes, cmd.stern_rad, st.manual)
            cmd, step = self._law.take_stern(cmd, step, plane)
        try:
            self._controls = hil.controls_from_command(cmd, self._scaling)
            self._cmd = cmd
        except LocalProtocolError:  # a non-finite input reached a loop: keep the last command
            self.stats.rejected_samples += 1
            cmd = prev
        setpoint = (float(intent.depth_target_m) if kind is ControlKind.DEPTH_HOLD
                    and intent.depth_target_m is not None else math.nan)
        self._records.append(log_record(now_s, setpoint, self._m, self._truth, cmd, step,
                                        self._law.heading_target(intent)))
        self._publish(now_s, dt_s, step, setpoint)

    def _publish(self, now_s: float, dt_s: float, step: ControllerStep | None,
                 setpoint: float) -> None:
        m = self._m
        self.state.telemetry = telemetry(
            now_s, dt_s, m, self._truth, self._cmd, self._controls,
            prop_channel=self._scaling.channels.prop, step=step, setpoint_m=setpoint,
            sim_link_ok=not self._blind, gains=self._law.gains,
            depth_ctl_ok=not self._law.scheduler.guarded,
            sensor_ok=(math.isfinite(m.depth_m) and self.gate.consecutive == 0
                       and "depth_sensor" not in self.state.failsafes))
