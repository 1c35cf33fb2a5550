"""The autopilot's failsafes, sans-IO (issue 7; ``mavlink-conventions.md`` §6.1, §6.2).

Two pieces, both free of sockets and clocks (times are arguments):

:class:`~ipi_mav.autopilot.sensor_gate.SensorGate`
    The plausibility check of the depth sensor (:mod:`ipi_mav.autopilot.sensor_gate`;
    re-exported here), run by :class:`ipi_mav.autopilot.core.AutopilotCore` on every
    pressure sample.

:class:`FailsafeMonitor`
    Watches the shared :class:`~ipi_mav.autopilot.vehicle_state.VehicleState` and acts.
    It has the :class:`ipi_mav.autopilot.side_port.SidePort` shape
    (``service(sim_time_s=, wall_s=)``), so the autopilot process shell
    services it after every simulator datagram with a sensor message and at least
    every ``idle_poll_s`` of wall time, whether or not the simulator talks.

Every failsafe is a parameter-configured action and a latch in the commander
(``state.commander.latch_failsafe``: an entry in ``state.failsafes`` and an event the
GcsCore announces as a STATUSTEXT and turns
turns into ``HEARTBEAT.system_status = MAV_STATE_CRITICAL`` and SYS_STATUS
health bits), and it clears (STATUSTEXT "... cleared", entry removed) when
its cause goes away:

``sim_link`` -- simulator link lost (``FS_SIM_ENABLE``, ``FS_SIM_TIMEOUT``)
    No sensor message for ``FS_SIM_TIMEOUT`` seconds of **wall** time. It
    has to be wall time: the simulator is the time master, so when it falls
    silent the autopilot's sim time stops too and a sim-time timeout could
    never expire. False triggers at high speed-up cannot happen: at speed-up
    S the sensor messages come S times *more* often in wall time, so a wall
    silence of ``FS_SIM_TIMEOUT`` is a real silence at any S; a lockstep run
    slower than real time still exchanges a message per step (well under a
    second of wall time per step). Action (``FS_SIM_ENABLE`` = 1): the core's
    command goes to neutral planes (propeller held) and the depth controller
    is frozen (disabled: no integration while blind, so no wind-up); see
    :meth:`ipi_mav.autopilot.core.AutopilotCore.set_sim_link_lost` for the
    bumpless, lockstep-deterministic re-engage. The vehicle itself gets the
    neutral from the simulator's own actuator watchdog
    (:class:`sim.sitl_core.SitlConfig` ``silence_action``), since an
    autopilot that hears nothing has no sim time to stamp commands with.
``gcs`` -- ground-station heartbeat lost (``FS_GCS_ENABLE``, ``FS_GCS_TIMEOUT``)
    ArduSub's rule (``ArduSub/failsafe.cpp``): only once a HEARTBEAT from the
    ground station ``SYSID_MYGCS`` has been seen, and only while armed;
    action 0 off, 1 warn, 2 disarm, 3 depth hold (ALT_HOLD), 4 SURFACE;
    "GCS Failsafe Cleared" when heartbeats return. The timeout is evaluated
    in **wall** time: ground stations send heartbeats at 1 Hz of wall time,
    so at speed-up S the sim-time gap between two of them is S s, and a
    sim-time timeout of 5 s would fire falsely at any S > 5 (ArduSub's advice
    is to scale the GCS heartbeat rate with the speed-up, which real clients
    do not do). The monitor *consumes* ``state.gcs_heartbeat_s`` (written by
    the GcsCore per heartbeat) and stamps each arrival with the wall time,
    so a paused simulator (sim time frozen) does not look like a lost GCS.
``depth_limit`` -- depth deeper than ``FS_DEPTH_MAX`` (``FS_DEPTH_ENABLE``)
    Evaluated in sim time on the telemetry; 1 warn, 2 SURFACE; clears when
    the depth is back above 98 % of the limit.
``depth_sensor`` -- implausible sensor (``FS_BAD_SAMPLES``, ``FS_PRESS_ACTION``)
    ``FS_BAD_SAMPLES`` consecutive rejected samples: "Depth sensor error!" and
    the :class:`SensorGate` is latched (:meth:`SensorGate.latch`). The action:

    0 -- warning only (the depth loop flies on the last good depth);
    1 -- as ArduSub: the depth-holding modes are left for MANUAL; with no pilot
         input the planes go neutral and the propeller stops, and a positively
         buoyant vehicle rises (ArduSub autotest ``SurfaceSensorless``). A
         neutrally buoyant NPS AUV II does not;
    2 -- (default) **open-loop surfacing**: ``state.open_loop_surface`` is set
         and the mode set to SURFACE directly (a pilot's SURFACE needs a depth
         sensor); the control side holds ``FS_SURF_PITCH`` nose up from the
         attitude at cruise speed until a climb budget estimated from the last
         good depth is spent, then goes neutral
         (:meth:`ipi_mav.autopilot.surface.OpenLoopSurface.step`); the
         GcsCore reports ``MAV_STATE_EMERGENCY``.

    Not armed: warning only. Clears after :data:`SENSOR_RECOVERY_S` (2 s) of
    accepted samples in a row ("Depth sensor plausible again"); after option
    2 the mode stays SURFACE, now closed loop (the I + PI to SURFACE_DEPTH);
    after option 1 it stays MANUAL until the pilot changes it.

Every action goes through the commander (:mod:`ipi_mav.autopilot.commander`): a mode
change under the same rules as a pilot's (``request_mode``), the open-loop surfacing
(``begin_open_loop_surface``), the disarm (``force_armed``); the GcsCore announces
them from the commander's events.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from ipi_mav.autopilot.modes import Mode
from ipi_mav.autopilot.param_table import param_or_default
from ipi_mav.autopilot.sensor_gate import SensorGate
from ipi_mav.autopilot.vehicle_state import VehicleState

__all__ = ["SENSOR_RECOVERY_S", "FailsafeMonitor", "FailsafeStats", "SensorGate", "param_value"]

#: MAV_SEVERITY values.
_EMERGENCY = 0
_CRITICAL = 2
_WARNING = 4

#: The depth-sensor failsafe clears after this long [sim s] of plausible samples in a row
#: (a single good sample between bad ones must not flap the vehicle between open and
#: closed loop).
SENSOR_RECOVERY_S = 2.0

#: How often the monitor evaluates its timeouts [wall s] (cheap fast path in between).
_EVAL_INTERVAL_S = 0.02


def param_value(state: VehicleState, name: str) -> float:
    """Parameter ``name`` from ``state.params``, or its table default
    (:mod:`ipi_mav.autopilot.params`).

    A scripted run (no ground-station side) has no parameter store; the
    defaults then apply.
    """
    return param_or_default(state.params, name)


_param = param_value


@dataclass
class FailsafeStats:
    """Counts of failsafe triggers (mutable; read them)."""

    sim_link_losses: int = 0
    gcs_losses: int = 0
    depth_limit_trips: int = 0
    sensor_trips: int = 0


class FailsafeMonitor:
    """The autopilot failsafes (see the module docstring); a SidePort for the process shell.

    Parameters
    ----------
    state
        The shared vehicle state (parameters, arming, failsafes, status outbox).
    sensor_count
        Returns a counter that grows with every sensor message the control side
        processed (``lambda: core.stats.sensor_messages``); a change = the
        simulator link is alive.
    gate
        The control side's :class:`SensorGate` (for the implausible-sensor
        failsafe); None: that failsafe is off.
    on_sim_link
        Called with True when the simulator link is declared lost and with
        False when it is back (``core.set_sim_link_lost``).
    """

    def __init__(self, state: VehicleState, *, sensor_count: Callable[[], int],
                 gate: SensorGate | None = None,
                 on_sim_link: Callable[[bool], None] | None = None) -> None:
        self.state = state
        self.stats = FailsafeStats()
        self._sensor_count = sensor_count
        self._gate = gate
        self._on_sim_link = on_sim_link
        self._count = sensor_count()
        self._sensor_wall_s: float | None = None
        self._gcs_wall_s: float | None = None
        self._next_eval_s = -math.inf
        self._seen_telemetry: object = None
        #: the commander's read-only view of the latched failsafes (one object for good)
        self._latched = state.commander.failsafes

    @property
    def active(self) -> tuple[str, ...]:
        """Names of the active failsafes."""
        return tuple(self.state.failsafes)

    def service(self, *, sim_time_s: float, wall_s: float) -> None:
        """Evaluate the failsafes at sim time ``sim_time_s`` [s] and wall time ``wall_s`` [s]."""
        count = self._sensor_count()
        fresh = count != self._count  # a sensor message since the last call
        if fresh:
            self._count = count
            self._sensor_wall_s = wall_s
            if "sim_link" in self._latched:
                self._clear("sim_link", "Simulator link restored")
                if self._on_sim_link is not None:
                    self._on_sim_link(False)
        hb = self.state.gcs_heartbeat_s
        if hb:
            mygcs = int(_param(self.state, "SYSID_MYGCS"))
            if hb.pop(mygcs, None) is not None:
                self._gcs_wall_s = wall_s
                if "gcs" in self._latched:
                    self._clear("gcs", "GCS Failsafe Cleared")
        # Each check runs only when its inputs can have changed (this is called after
        # every sensor datagram from the simulator): the two wall-clock timeouts at most every
        # _EVAL_INTERVAL_S of wall time (the simulator link's not at a fresh sensor message:
        # 0 s of silence never exceeds FS_SIM_TIMEOUT, >= 0.05 s), the depth limit when the
        # control side published new telemetry (once per control update), the sensor
        # failsafe while samples are being rejected or it is active.
        if wall_s >= self._next_eval_s:
            self._next_eval_s = wall_s + _EVAL_INTERVAL_S
            if not fresh:
                self._check_sim_link(wall_s)
            self._check_gcs(wall_s)
        st = self.state
        tel = st.telemetry
        if tel is not self._seen_telemetry:
            self._seen_telemetry = tel
            self._check_depth()
        gate = self._gate
        if gate is not None and (gate.consecutive or "depth_sensor" in self._latched):
            self._check_sensor()

    def close(self) -> None:
        """Nothing to release (SidePort protocol)."""

    # ------------------------------------------------------------------ the checks
    def _check_sim_link(self, wall_s: float) -> None:
        st = self.state
        if self._sensor_wall_s is None or "sim_link" in self._latched:
            return
        if int(_param(st, "FS_SIM_ENABLE")) == 0:
            return
        timeout = _param(st, "FS_SIM_TIMEOUT")
        if wall_s - self._sensor_wall_s > timeout:
            self.stats.sim_link_losses += 1
            self._trigger("sim_link", f"Simulator link lost ({timeout:g} s): planes neutral, "
                          "depth control frozen", _CRITICAL)
            if self._on_sim_link is not None:
                self._on_sim_link(True)

    def _check_gcs(self, wall_s: float) -> None:
        st = self.state
        if self._gcs_wall_s is None or "gcs" in self._latched or not st.armed:
            return
        action = int(_param(st, "FS_GCS_ENABLE"))
        timeout = _param(st, "FS_GCS_TIMEOUT")
        if action == 0 or wall_s - self._gcs_wall_s <= timeout:
            return
        self.stats.gcs_losses += 1
        what = {1: "warning only", 2: "disarming", 3: "holding depth",
                4: "surfacing"}.get(action, "warning only")
        self._trigger("gcs", f"GCS Failsafe: no heartbeat for {timeout:g} s, {what}", _CRITICAL)
        if action == 2:
            st.commander.force_armed(False)
        elif action == 3:
            self._request_mode(Mode.ALT_HOLD, "GCS failsafe")
        elif action == 4:
            self._request_mode(Mode.SURFACE, "GCS failsafe")

    def _check_depth(self) -> None:
        st = self.state
        tel = st.telemetry
        if not tel.valid or not math.isfinite(tel.depth_m):
            return
        limit = _param(st, "FS_DEPTH_MAX")
        active = "depth_limit" in self._latched
        if not active and tel.depth_m > limit:
            action = int(_param(st, "FS_DEPTH_ENABLE"))
            if action == 0:
                return
            self.stats.depth_limit_trips += 1
            self._trigger("depth_limit", f"Depth limit: {tel.depth_m:.1f} m > FS_DEPTH_MAX "
                          f"{limit:g} m" + (", surfacing" if action == 2 else ""), _CRITICAL)
            if action == 2 and st.armed:
                self._request_mode(Mode.SURFACE, "depth limit")
        elif active and tel.depth_m < 0.98 * limit:
            self._clear("depth_limit", "Depth limit failsafe cleared")

    def _check_sensor(self) -> None:
        gate = self._gate
        if gate is None:
            return
        st = self.state
        active = "depth_sensor" in self._latched
        if not active and gate.consecutive >= int(_param(st, "FS_BAD_SAMPLES")):
            self.stats.sensor_trips += 1
            gate.latch()
            action = int(_param(st, "FS_PRESS_ACTION"))
            why = (f"Depth sensor error! {gate.consecutive} implausible samples "
                   f"({gate.last_reason}; {gate.rejected} in all)")
            if not st.armed or action == 0:
                self._trigger("depth_sensor", why + ", warning only", _CRITICAL)
            elif action == 1:
                self._trigger("depth_sensor", why + ", MANUAL: planes neutral, propeller off",
                              _CRITICAL)
                if st.mode not in (Mode.MANUAL, Mode.ACRO):
                    self._request_mode(Mode.MANUAL, "depth sensor failsafe")
            else:
                pitch = _param(st, "FS_SURF_PITCH")
                self._trigger("depth_sensor", why + f", surfacing open loop at {pitch:g} deg "
                              "nose up", _EMERGENCY)
                # SURFACE needs a depth sensor when a pilot asks for it; the failsafe sets it
                # directly (the commander applies its entry target, the GcsCore announces
                # it), and the control side flies it open loop while ``open_loop_surface``.
                st.commander.begin_open_loop_surface()
        elif (active and gate.consecutive == 0 and gate.good_since_s is not None
              and gate.last_time_s - gate.good_since_s >= SENSOR_RECOVERY_S):
            if st.open_loop_surface:
                st.commander.end_open_loop_surface()
                text = "Depth sensor plausible again" + (
                    ": SURFACE closed loop" if st.mode == Mode.SURFACE else "")
            else:
                text = "Depth sensor plausible again"
            gate.unlatch()
            self._clear("depth_sensor", text)

    def _request_mode(self, mode: Mode, reason: str) -> None:
        """A mode change under the pilot's rules (refused without a healthy depth sensor)."""
        tel = self.state.telemetry
        self.state.commander.request_mode(
            mode, reason, depth_m=tel.depth_m if tel.valid else math.nan,
            depth_sensor_ok=tel.valid and tel.sensor_ok and math.isfinite(tel.depth_m))

    def _trigger(self, name: str, text: str, severity: int) -> None:
        self.state.commander.latch_failsafe(name, text, severity)

    def _clear(self, name: str, text: str) -> None:
        self.state.commander.clear_failsafe(name, text)
