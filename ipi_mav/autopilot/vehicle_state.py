"""The seam between the ground-station side and the control side of the autopilot.

Two sans-IO cores live in the autopilot process and share **one** mutable
:class:`VehicleState` object:

* :class:`ipi_mav.gcs.core.GcsCore` (the ground-station side: modes, arming,
  parameters, missions, setpoints, telemetry) **writes** the *commanded*
  fields: ``mode``, ``armed``, ``depth_target_m``, ``heading_target_rad``,
  ``speed_target_m_s``, ``manual``, ``params`` / ``params_revision`` and the
  mission progress. It **reads** ``telemetry``.
* :class:`ipi_mav.autopilot.core.AutopilotCore` (the control side: depth from
  pressure, the I + PI depth loop, actuator messages to the simulator)
  **reads** the commanded fields and **writes** ``telemetry``: after every
  control step it assigns a fresh immutable :class:`Telemetry` snapshot
  (``state.telemetry = Telemetry(...)``). It may append to ``status_events``
  (e.g. a failsafe message) and add/remove entries of ``failsafes``; the
  GcsCore turns both into STATUSTEXT / SYS_STATUS / HEARTBEAT.system_status.

Neither core imports the other; both import this module. Nothing here does
I/O or reads a clock: times are sim-time seconds passed in by the shell.

What the control side must do with the commanded fields (the contract)
----------------------------------------------------------------------
Call :meth:`VehicleState.control_kind` once per control step:

``ControlKind.NEUTRAL``
    Disarmed: every actuator to neutral (planes 0, propeller 0), the depth
    controller disabled (its integrators frozen / reset for a bumpless
    re-engage). This is ArduSub's "motors off when disarmed".
``ControlKind.MANUAL``
    MANUAL (and ACRO): actuators straight from the pilot, ``state.manual``
    (:class:`ManualInputs`, each axis normalised to -1..1):
    stern plane <- ``pitch``, bow planes <- ``heave``, rudder <- ``yaw``,
    propeller <- ``forward``. Stale input (older than
    ``ManualInputs.stale_after_s`` at ``now_s``) counts as neutral.
``ControlKind.STABILIZE``
    STABILIZE: heading and surge speed held by the autopilot's simple loops;
    the depth axis is open loop, the stern plane from ``manual.pitch``.
``ControlKind.DEPTH_HOLD``
    ALT_HOLD, GUIDED, AUTO, POSHOLD, CIRCLE, SURFACE: the I + PI depth loop
    holds ``state.depth_target_m`` (metres, positive down, always finite when
    this kind is returned; the GcsCore keeps it within the depth limits).
    ``heading_target_rad`` / ``speed_target_m_s`` are the targets of the
    heading and surge loops; ``None`` means "the autopilot's own default".
``ControlKind.OPEN_LOOP_SURFACE``
    SURFACE while ``open_loop_surface`` is set (the depth-sensor failsafe
    with ``FS_PRESS_ACTION`` = 2, :mod:`ipi_mav.autopilot.failsafe`): no depth is
    trusted, so the depth loop is off; the stern plane holds a nose-up pitch
    (``FS_SURF_PITCH``) from the attitude, heading and surge loops run, and
    the climb ends on a time/distance budget estimated from the last good
    depth (:class:`ipi_mav.autopilot.core.AutopilotCore`).

Tuning parameters: when ``state.params_revision`` differs from the value the
control side saw last, re-read the values it needs from ``state.params``
(names as in :mod:`ipi_mav.autopilot.params`, e.g. ``IPI_ZETA``, ``IPI_WN``, ``IPI_K``,
``IPI_KP``, ``IPI_DEAD_T``, ``IPI_RATE_HZ``, ``IPI_LIM_DEG``) and apply them
bumplessly (``IpiController.set_gains``). ``state.param(name)`` is the
convenient accessor.

Initial state for a scripted run (``ipi-mav run``, no ground station):
``VehicleState(mode=Mode.ALT_HOLD, armed=True, depth_target_m=20.0)``.
The ArduSub default (what ``ipi-mav up`` starts with) is ``VehicleState()``:
MANUAL, disarmed.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from enum import Enum
from typing import NamedTuple

from ipi_mav.autopilot.modes import MODE_SPECS, Mode

__all__ = [
    "DEPTH_HOLD_MODES",
    "ControlKind",
    "ManualInputs",
    "StatusEvent",
    "Telemetry",
    "VehicleState",
]

#: Modes in which the I + PI loop holds ``depth_target_m`` (when armed).
DEPTH_HOLD_MODES: frozenset[Mode] = frozenset(m for m, s in MODE_SPECS.items() if s.holds_depth)


class ControlKind(Enum):
    """What the control side does this step (see the module docstring)."""

    NEUTRAL = "neutral"
    MANUAL = "manual"
    STABILIZE = "stabilize"
    DEPTH_HOLD = "depth_hold"
    OPEN_LOOP_SURFACE = "open_loop_surface"


@dataclass(frozen=True)
class ManualInputs:
    """Pilot inputs from MANUAL_CONTROL or RC_CHANNELS_OVERRIDE, normalised.

    Every axis is dimensionless in [-1, 1], 0 = neutral. Signs follow the
    pilot's stick: ``pitch`` +1 = nose down (push), ``heave`` +1 = up,
    ``yaw`` +1 = turn right, ``forward`` +1 = full ahead, ``roll`` and
    ``lateral`` +1 = right. ArduSub's MANUAL_CONTROL ``z`` (0..1000, 500
    neutral) and RC PWM (1100..1900 us, 1500 neutral) are converted by the
    GcsCore before they land here.

    Attributes
    ----------
    time_s : float
        Sim time [s] at which the input arrived; ``-inf`` = never.
    source : str
        ``"manual_control"``, ``"rc_override"`` or ``"none"``.
    stale_after_s : float
        Input older than this [s] counts as neutral (ArduSub's pilot-input
        timeout, parameter ``FS_PILOT_TIMEOUT``).
    """

    pitch: float = 0.0
    roll: float = 0.0
    heave: float = 0.0
    yaw: float = 0.0
    forward: float = 0.0
    lateral: float = 0.0
    buttons: int = 0
    time_s: float = -math.inf
    source: str = "none"
    stale_after_s: float = 3.0

    def is_fresh(self, now_s: float) -> bool:
        """True if the input is younger than ``stale_after_s`` at sim time ``now_s`` [s]."""
        return now_s - self.time_s <= self.stale_after_s

    def effective(self, now_s: float) -> ManualInputs:
        """These inputs, or neutral ones if they are stale at ``now_s`` [s]."""
        if self.is_fresh(now_s):
            return self
        return ManualInputs(time_s=self.time_s, source=self.source,
                            stale_after_s=self.stale_after_s)


class Telemetry(NamedTuple):
    """One snapshot of what the control side knows, written after each control step.

    Immutable (a named tuple: the control side builds one per control update, about
    3x faster than a frozen dataclass of 33 fields; ``tel._replace(...)`` for a copy
    with some fields changed).

    Frame conventions: NED, z positive down, depth positive down; attitude as
    ZYX Euler angles (Fossen 2021, eq. 2.18); body rates p, q, r about the
    body x (forward), y (starboard), z (down) axes. Unknown values are NaN
    (the GcsCore sends them as the message's "unknown" encoding or 0).

    Attributes
    ----------
    valid : bool
        False until the first sensor message has been processed.
    time_s : float
        Sim time [s] of the sensor message behind this snapshot (HIL_SENSOR
        ``time_usec`` / 1e6).
    depth_m : float
        Depth computed from pressure [m], positive down.
    depth_rate_m_s : float
        d(depth)/dt [m/s], positive = descending.
    pressure_abs_pa, temperature_c : float
        Depth-sensor absolute pressure [Pa] and water temperature [degC].
    roll_rad, pitch_rad, yaw_rad : float
        Attitude [rad].
    p_rad_s, q_rad_s, r_rad_s : float
        Body angular rates [rad/s].
    north_m, east_m : float
        Horizontal position relative to home [m] (NED); NaN if unknown.
    vn_m_s, ve_m_s, vd_m_s : float
        NED velocity [m/s].
    surge_m_s : float
        Body-x speed through the water [m/s].
    stern_plane_rad, bow_plane_rad, rudder_rad : float
        Commanded control-surface deflections [rad] sent to the simulator.
    propeller : float
        Commanded propeller, normalised -1..1.
    controls : tuple[float, ...]
        The ``HIL_ACTUATOR_CONTROLS.controls`` sent (normalised -1..1), for
        SERVO_OUTPUT_RAW (1500 + 500 * control us).
    setpoint_m, measurement_m : float
        Depth controller setpoint and measurement [m].
    ff_i, fb_p, fb_i, output : float
        I + PI terms: feedforward I on the setpoint, feedback P and feedback I
        on the measurement, and the (saturated) output, in the controller's
        output unit (stern-plane angle [rad]); Kadam's eqs. for the I + PI
        structure.
    saturated : bool
        True when the controller output hit its limit this step.
    sim_link_ok : bool
        False when the simulator link is lost (failsafe; issue 7).
    sensor_ok : bool
        False when the last pressure sample was rejected as implausible.
    loop_rate_hz : float
        Measured control-loop rate [Hz] in sim time.
    """

    valid: bool = False
    time_s: float = 0.0
    depth_m: float = math.nan
    depth_rate_m_s: float = math.nan
    pressure_abs_pa: float = math.nan
    temperature_c: float = math.nan
    roll_rad: float = 0.0
    pitch_rad: float = 0.0
    yaw_rad: float = 0.0
    p_rad_s: float = 0.0
    q_rad_s: float = 0.0
    r_rad_s: float = 0.0
    north_m: float = math.nan
    east_m: float = math.nan
    vn_m_s: float = 0.0
    ve_m_s: float = 0.0
    vd_m_s: float = 0.0
    surge_m_s: float = 0.0
    stern_plane_rad: float = 0.0
    bow_plane_rad: float = 0.0
    rudder_rad: float = 0.0
    propeller: float = 0.0
    controls: tuple[float, ...] = ()
    setpoint_m: float = math.nan
    measurement_m: float = math.nan
    ff_i: float = 0.0
    fb_p: float = 0.0
    fb_i: float = 0.0
    output: float = 0.0
    saturated: bool = False
    sim_link_ok: bool = True
    sensor_ok: bool = True
    loop_rate_hz: float = math.nan


@dataclass(frozen=True)
class StatusEvent:
    """A message for the ground station (becomes a STATUSTEXT).

    ``severity`` is a MAV_SEVERITY value (0 EMERGENCY .. 7 DEBUG; 2 CRITICAL,
    4 WARNING, 6 INFO). ``text`` is truncated/chunked by the GcsCore.
    """

    severity: int
    text: str


@dataclass
class VehicleState:
    """The mutable state shared by the GcsCore (writer of commands) and the AutopilotCore.

    Attributes
    ----------
    mode : Mode
        Current ArduSub flight mode (HEARTBEAT.custom_mode).
    armed : bool
        Motors armed (HEARTBEAT.base_mode SAFETY_ARMED).
    depth_target_m : float | None
        Depth the I + PI loop holds in the depth-hold modes [m, positive
        down]; ``None`` = no target yet (the GcsCore sets it to the current
        depth on entering a depth-hold mode, as ArduSub's ALT_HOLD does).
    heading_target_rad, speed_target_m_s : float | None
        Targets for the heading and surge loops; ``None`` = autopilot default.
    manual : ManualInputs
        Latest pilot input.
    params : Mapping[str, float]
        Current parameter values by name (a read-only view kept up to date
        by the GcsCore's parameter store).
    params_revision : int
        Incremented on every accepted parameter change.
    mission_seq : int
        Current mission item (MISSION_CURRENT.seq); -1 = no mission.
    mission_total : int
        Number of mission items.
    failsafes : dict[str, str]
        Active failsafes: short name -> human reason. Non-empty makes
        HEARTBEAT.system_status CRITICAL.
    status_events : list[StatusEvent]
        Outbox of STATUSTEXT messages; the GcsCore drains it on ``tick``.
    mode_requests : list[tuple[Mode, str]]
        Mode changes asked for by the control side (e.g. a failsafe asking
        for SURFACE), with a reason; the GcsCore applies them on ``tick``
        with the mode's entry actions (depth target) and a STATUSTEXT. Use
        :meth:`request_mode` rather than assigning ``mode`` directly.
    gcs_heartbeat_s : dict[int, float]
        Sim time [s] of the last HEARTBEAT from each ground-station system
        id (written by the GcsCore; read by the GCS failsafe).
    telemetry : Telemetry
        Latest snapshot from the control side.
    open_loop_surface : bool
        Set by the depth-sensor failsafe (``FS_PRESS_ACTION`` = 2) together
        with ``mode = SURFACE``: the control side surfaces open loop (no depth)
        while the mode stays SURFACE. Cleared when the sensor is plausible
        again (SURFACE then continues closed loop). The GcsCore reports
        ``MAV_STATE_EMERGENCY`` while it is set.
    """

    mode: Mode = Mode.MANUAL
    armed: bool = False
    depth_target_m: float | None = None
    heading_target_rad: float | None = None
    speed_target_m_s: float | None = None
    manual: ManualInputs = field(default_factory=ManualInputs)
    params: Mapping[str, float] = field(default_factory=dict)
    params_revision: int = 0
    mission_seq: int = -1
    mission_total: int = 0
    failsafes: dict[str, str] = field(default_factory=dict)
    status_events: list[StatusEvent] = field(default_factory=list)
    mode_requests: list[tuple[Mode, str]] = field(default_factory=list)
    gcs_heartbeat_s: dict[int, float] = field(default_factory=dict)
    telemetry: Telemetry = field(default_factory=Telemetry)
    open_loop_surface: bool = False

    def control_kind(self) -> ControlKind:
        """What the control side must do this step (the contract in the module docstring)."""
        if not self.armed:
            return ControlKind.NEUTRAL
        if self.open_loop_surface and self.mode == Mode.SURFACE:
            return ControlKind.OPEN_LOOP_SURFACE
        if self.mode in DEPTH_HOLD_MODES:
            if self.depth_target_m is None or not math.isfinite(self.depth_target_m):
                # Should not happen (the GcsCore sets a target on mode entry); hold
                # the current depth rather than fly a non-finite target.
                return ControlKind.STABILIZE
            return ControlKind.DEPTH_HOLD
        if self.mode in (Mode.MANUAL, Mode.ACRO):
            return ControlKind.MANUAL
        return ControlKind.STABILIZE

    def param(self, name: str, default: float | None = None) -> float:
        """Value of parameter ``name``; ``default`` if absent (KeyError if no default)."""
        value = self.params.get(name)
        if value is None:
            if default is None:
                raise KeyError(f"no parameter {name!r}; known: {', '.join(sorted(self.params))}")
            return default
        return float(value)

    def request_mode(self, mode: Mode, reason: str) -> None:
        """Ask the GcsCore to switch to ``mode`` (applied at its next ``tick``)."""
        self.mode_requests.append((mode, reason))

    def post_status(self, severity: int, text: str) -> None:
        """Queue a STATUSTEXT for the ground stations."""
        self.status_events.append(StatusEvent(severity=severity, text=text))
