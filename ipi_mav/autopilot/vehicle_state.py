"""The seam between the ground-station side and the control side of the autopilot.

Two sans-IO cores live in the autopilot process and share **one** mutable
:class:`VehicleState` object:

* :class:`ipi_mav.gcs.core.GcsCore` (the ground-station side: modes, arming,
  parameters, missions, setpoints, telemetry) writes ``manual``, ``params`` /
  ``params_revision`` and the mission progress, and asks ``state.commander``
  for mode changes, arming and targets. It **reads** ``telemetry``.
* :class:`ipi_mav.autopilot.core.AutopilotCore` (the control side: depth from
  pressure, the I + PI depth loop, actuator messages to the simulator)
  takes an immutable :class:`~ipi_mav.autopilot.commander.Intent` from
  ``state.commander.advance(...)`` each control update and **writes**
  ``telemetry``: after every control step it assigns a fresh immutable
  :class:`Telemetry` snapshot (``state.telemetry = Telemetry(...)``).

The *intent* -- ``mode``, ``armed``, ``depth_target_m``, ``heading_target_rad``,
``speed_target_m_s``, ``open_loop_surface`` and the failsafe latches
``failsafes`` -- has one writer, :class:`~ipi_mav.autopilot.commander.Commander`
(``state.commander``); here they are read-only properties. Its events (mode
changed, armed, failsafe latched, status texts) reach the GcsCore through
``commander.subscribe``.

Neither core imports the other; both import this module. Nothing here does
I/O or reads a clock: times are sim-time seconds passed in by the shell.

What the control side must do with the commanded fields (the contract)
----------------------------------------------------------------------
Call :meth:`~ipi_mav.autopilot.commander.Intent.control_kind` on the step's intent:

``ControlKind.NEUTRAL``
    Disarmed: every actuator to neutral (planes 0, propeller 0), the depth
    controller disabled (its integrators frozen / reset for a bumpless
    re-engage). This is ArduSub's "motors off when disarmed".
``ControlKind.MANUAL``
    MANUAL (and ACRO): actuators straight from the pilot, ``state.manual``
    (:class:`ManualInputs`, each axis normalised to -1..1):
    stern plane <- ``-pitch`` (nose up), bow planes <- ``heave``, rudder <- ``yaw``,
    propeller <- ``forward``. Stale input (older than
    ``ManualInputs.stale_after_s`` at ``now_s``) counts as neutral.
``ControlKind.STABILIZE``
    STABILIZE: heading and surge speed held by the autopilot's simple loops, the
    pilot's ``manual.yaw`` a yaw-rate target on the rudder and ``manual.forward``
    the surge-speed target (ArduSub/mode_stabilize.cpp; see
    :mod:`ipi_mav.autopilot.control_law`); the depth axis is open loop, the stern
    plane from ``manual.pitch``.
``ControlKind.DEPTH_HOLD``
    ALT_HOLD, GUIDED, AUTO, POSHOLD, CIRCLE, SURFACE: the I + PI depth loop
    holds ``intent.depth_target_m`` (metres, positive down, always finite when
    this kind is returned; the commander keeps it within the depth limits).
    ``heading_target_rad`` / ``speed_target_m_s`` are the targets of the
    heading and surge loops; ``None`` means "the autopilot's own default". In
    ALT_HOLD, POSHOLD and SURFACE the pilot's ``manual.yaw`` and ``manual.forward``
    steer as in STABILIZE (:mod:`ipi_mav.autopilot.pilot`).
``ControlKind.OPEN_LOOP_SURFACE``
    SURFACE while ``intent.open_loop_surface`` is set (the depth-sensor failsafe
    with ``FS_PRESS_ACTION`` = 2, :mod:`ipi_mav.autopilot.failsafe`): no depth is
    trusted, so the depth loop is off; the stern plane holds a nose-up pitch
    (``FS_SURF_PITCH``) from the attitude, heading and surge loops run, and
    the climb ends on a time/distance budget estimated from the last good
    depth (:class:`ipi_mav.autopilot.surface.OpenLoopSurface`).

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
from dataclasses import dataclass
from typing import NamedTuple

from ipi_mav.autopilot.autotune import AutotuneSession
from ipi_mav.autopilot.commander import DEPTH_HOLD_MODES, Commander, ControlKind, Intent
from ipi_mav.autopilot.modes import Mode
from ipi_mav.autopilot.param_table import param_or_default

__all__ = [
    "DEPTH_HOLD_MODES",
    "ControlKind",
    "Intent",
    "ManualInputs",
    "Telemetry",
    "VehicleState",
]

@dataclass(frozen=True)
class ManualInputs:
    """Pilot inputs from MANUAL_CONTROL or RC_CHANNELS_OVERRIDE, normalised.

    Every axis is dimensionless in [-1, 1], 0 = neutral. Signs follow the
    pilot's intent: ``pitch`` +1 = nose up (RC channel 1 above trim, MANUAL_CONTROL
    ``s`` > 0, as in ArduSub/joystick.cpp and mode_stabilize.cpp), ``heave`` +1 = up,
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
    sched_speed_m_s, sched_kp_m_s_per_rad, sched_dead_time_s, kc, ti_s : float
        The depth loop's active scheduling speed [m/s] (NaN: fixed gains), IPDT model
        ``Kp`` [m/s per rad], ``d`` [s] and gains ``Kc`` [rad/m], ``Ti`` [s]
        (:mod:`ipi_mav.control.schedule_gains`).
    depth_ctl_ok : bool
        False while the low-speed guard keeps depth hold off the stern plane.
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
    sched_speed_m_s: float = math.nan
    sched_kp_m_s_per_rad: float = math.nan
    sched_dead_time_s: float = math.nan
    kc: float = math.nan
    ti_s: float = math.nan
    depth_ctl_ok: bool = True


class VehicleState:
    """The state shared by the GcsCore, the failsafes and the AutopilotCore.

    The intent (mode, arming, targets, failsafe latches) is owned by
    :attr:`commander`; the properties below only read it.

    Parameters / attributes
    -----------------------
    mode, armed, depth_target_m, heading_target_rad, speed_target_m_s
        The initial intent, handed to the :class:`Commander` (ArduSub's power-on
        default: MANUAL, disarmed; ``depth_target_m`` None = the current depth is
        held on entering a depth-hold mode, as ArduSub's ALT_HOLD does).
    manual : ManualInputs
        Latest pilot input.
    params : Mapping[str, float]
        Current parameter values by name (a read-only view kept up to date
        by the GcsCore's parameter store; empty: the table's defaults).
    params_revision : int
        Incremented on every accepted parameter change.
    mission_seq : int
        Current mission item (MISSION_CURRENT.seq); -1 = no mission.
    mission_total : int
        Number of mission items.
    gcs_heartbeat_s : dict[int, float]
        Sim time [s] of the last HEARTBEAT from each ground-station system
        id (written by the GcsCore; consumed by the GCS failsafe).
    telemetry : Telemetry
        Latest snapshot from the control side.
    commander : Commander
        The one writer of the intent.
    autotune : AutotuneSession
        The auto-tune experiment (issue 18): started and aborted by the ground-station
        side, driven by the control side at each control update.
    """

    def __init__(self, *, mode: Mode = Mode.MANUAL, armed: bool = False,
                 depth_target_m: float | None = None,
                 heading_target_rad: float | None = None,
                 speed_target_m_s: float | None = None,
                 manual: ManualInputs | None = None,
                 params: Mapping[str, float] | None = None,
                 params_revision: int = 0, mission_seq: int = -1, mission_total: int = 0,
                 gcs_heartbeat_s: dict[int, float] | None = None,
                 telemetry: Telemetry | None = None) -> None:
        self.manual = manual if manual is not None else ManualInputs()
        self.params: Mapping[str, float] = params if params is not None else {}
        self.params_revision = params_revision
        self.mission_seq = mission_seq
        self.mission_total = mission_total
        self.gcs_heartbeat_s: dict[int, float] = (
            gcs_heartbeat_s if gcs_heartbeat_s is not None else {})
        self.telemetry = telemetry if telemetry is not None else Telemetry()
        self.commander = Commander(mode=mode, armed=armed, depth_target_m=depth_target_m,
                                   heading_target_rad=heading_target_rad,
                                   speed_target_m_s=speed_target_m_s, param=self.param)
        self.autotune = AutotuneSession()

    def __repr__(self) -> str:
        return f"VehicleState({self.commander.intent()!r}, telemetry.valid={self.telemetry.valid})"

    # ------------------------------------------------------------------ the intent, read-only
    def intent(self) -> Intent:
        """The commander's current intent (immutable)."""
        return self.commander.intent()

    @property
    def mode(self) -> Mode:
        """Current ArduSub flight mode (HEARTBEAT.custom_mode)."""
        return self.commander.intent().mode

    @property
    def armed(self) -> bool:
        """Motors armed (HEARTBEAT.base_mode SAFETY_ARMED)."""
        return self.commander.intent().armed

    @property
    def depth_target_m(self) -> float | None:
        """Depth the I + PI loop holds in the depth-hold modes [m, down]; None = none yet."""
        return self.commander.intent().depth_target_m

    @property
    def heading_target_rad(self) -> float | None:
        """Heading-loop target [rad]; None = the heading when the loop engaged."""
        return self.commander.intent().heading_target_rad

    @property
    def speed_target_m_s(self) -> float | None:
        """Surge-loop target [m/s]; None = the configured cruise speed."""
        return self.commander.intent().speed_target_m_s

    @property
    def open_loop_surface(self) -> bool:
        """The depth-sensor failsafe surfaces open loop (``FS_PRESS_ACTION`` = 2)."""
        return self.commander.intent().open_loop_surface

    @property
    def failsafes(self) -> Mapping[str, str]:
        """Active failsafes: short name -> human reason (non-empty: MAV_STATE_CRITICAL)."""
        return self.commander.failsafes

    def control_kind(self) -> ControlKind:
        """What the control side must do this step (the contract in the module docstring)."""
        return self.commander.intent().control_kind()

    # ------------------------------------------------------------------ helpers
    def param(self, name: str, default: float | None = None) -> float:
        """Value of parameter ``name``: ``params``, else ``default``, else the table's default."""
        value = self.params.get(name)
        if value is not None:
            return float(value)
        if default is not None:
            return default
        try:
            return param_or_default(self.params, name)
        except KeyError:
            known = ", ".join(sorted(self.params))
            raise KeyError(f"no parameter {name!r}; known: {known}") from None

    def post_status(self, severity: int, text: str) -> None:
        """A STATUSTEXT for the ground stations (through the commander's events)."""
        self.commander.post_status(severity, text)
