"""The autopilot's control side, sans-IO: sensor messages in, actuator messages out.

:class:`AutopilotCore` speaks PX4's simulator MAVLink API from the autopilot's
seat (``mavlink-conventions.md`` §1): it takes ``HIL_SENSOR`` (and the ground
truth ``HIL_STATE_QUATERNION``) from the simulator and answers **exactly one**
``HIL_ACTUATOR_CONTROLS`` per ``HIL_SENSOR`` of sensor instance 0, echoing that
sensor message's ``time_usec`` (so the simulator can measure the round trip)
and setting ``flags`` bit 0 (``HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP``) in
lockstep. It has no socket and no clock: **sim time is the ``time_usec`` of the
sensor messages** (PX4's rule: the simulator's time *is* the autopilot's clock).

Loops (all run at the control rate, in sim time)
-------------------------------------------------
Depth (stern plane)
    Kadam's I + PI (:class:`ipi_mav.control.ipi.IpiController`, paper Fig. 1 and
    eq. (13)): ``δs = (Kc/Ti) ∫(r − y) dt − Kc y`` with ``y`` the depth computed
    from ``HIL_SENSOR.abs_pressure`` (:func:`ipi_mav.mavlink.pressure.pressure_to_depth_m`),
    tuned by eq. (10) from the identified IPDT model (``Kc = 2ζωn/Kp``,
    ``Ti = 2ζ/ωn``), saturated at ±20° with anti-windup. A positive stern plane
    pitches the NPS AUV II nose down (``M'δs < 0``), so it dives: Kp > 0.
Heading (rudder)
    A PD heading hold, ``δr = s (kψ wrap(ψ − ψref) + kr r)``, clipped at ±20°,
    with ``s = +1`` because a positive rudder gives the NPS AUV II a negative
    yaw moment (``N'δr < 0``, Healey & Lienard 1993). ψref is the heading at
    the first control update unless ``VehicleState.heading_target_rad`` is set.
    A pure depth manoeuvre does not excite yaw, so in a depth test this loop
    only holds the vehicle straight against noise and asymmetries.
Surge (propeller)
    ``n = n_ff(u_ref) + kp (u_ref − u) + ki ∫(u_ref − u) dt`` [rpm], clipped at
    ±1500 rpm, with the feedforward ``n_ff = u_ref / 0.012`` rad/s (the NPS AUV
    II's straight-and-level self-propulsion relation ``u = 0.012 n``,
    ``npsauv-model.md`` §2.5) and conditional integration; kp = 3000 rpm per
    m/s, ki = 100 rpm per m (the speed comes from ``HIL_STATE_QUATERNION`` in
    1 cm/s steps, which bounds kp before the propeller chatters). In free surge
    a 10 m dive at fixed rpm sags from 0.8 to 0.71 m/s; with this loop to
    0.76 m/s, back to 0.80 m/s at the end. When the simulator holds surge speed
    itself (``--surge hold``, the paper's case) the propeller command is ignored.

Between control updates the core repeats the last actuator output (one
message per sensor message, always). The **control rate** defaults to 10 Hz
of sim time: the paper's loop (ωn = 0.03 rad/s) has a bandwidth of a few
hundredths of a rad/s, so a 0.1 s period (an added average delay of 0.05 s,
half a sample) is negligible against the plant's identified dead time of
about 11 s and costs about 0.1° of phase at crossover; the actuators' 0.1 s lag
smooths the staircase; and a tenth of the 100 Hz sensor rate keeps the
controller's cost off the lockstep exchange. Faster rates are an option
(``DepthLoopConfig.rate_hz``, up to the sensor rate).

Attitude and velocity come from the simulator's ground truth
(``HIL_STATE_QUATERNION``: a perfect AHRS and DVL); depth from pressure, as on
the real vehicle. Pitch rate is ``HIL_SENSOR.ygyro``.

The seam with the ground-station side
--------------------------------------
The core takes the intent (mode, armed, targets) as an immutable snapshot from the
commander of a shared :class:`ipi_mav.autopilot.vehicle_state.VehicleState` at each
control update (``state.commander.advance``; it never writes the intent), reads the
manual inputs and parameters, and writes a
:class:`~ipi_mav.autopilot.vehicle_state.Telemetry` snapshot after every control update
(see :mod:`ipi_mav.autopilot.vehicle_state` for the contract). A scripted run (no ground
station) starts with ``VehicleState(mode=Mode.ALT_HOLD, armed=True)`` and a
:class:`~ipi_mav.autopilot.schedule.DepthSchedule`, which the commander then applies
to the depth target at each control update.

Open-loop surfacing (``ControlKind.OPEN_LOOP_SURFACE``): when the depth sensor
has failed and ``FS_PRESS_ACTION`` = 2 (:mod:`ipi_mav.autopilot.failsafe`), the depth
loop is off, the stern plane holds ``FS_SURF_PITCH`` nose up from the attitude
and pitch rate, the heading and surge loops keep running, and the climb ends on
a budget estimated from the last good depth (:meth:`AutopilotCore._open_loop_surface`).

Bumpless engage: on entering depth hold the controller starts from the stern
plane currently commanded (``IpiController.enable(last_output=...)``); on
leaving it, it is disabled and tracks the held output. With no depth target
yet, entering depth hold targets the depth measured then (as ArduSub's
ALT_HOLD does).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from ipi_mav.autopilot.failsafe import SensorGate, param_value
from ipi_mav.autopilot.modes import Mode
from ipi_mav.autopilot.param_table import NPSAUV_DEAD_TIME_S, NPSAUV_KP_M_S_PER_RAD
from ipi_mav.autopilot.runlog import LogRecord
from ipi_mav.autopilot.schedule import DepthSchedule
from ipi_mav.autopilot.vehicle_state import ControlKind, Telemetry, VehicleState
from ipi_mav.control.ipdt import IpdtModel
from ipi_mav.control.ipi import IpiConfig, IpiController, IpiStep
from ipi_mav.control.tuning import IpiTuning, tune_ipi
from ipi_mav.errors import ConfigError, LocalProtocolError
from ipi_mav.mavlink import hil
from ipi_mav.mavlink.pressure import (
    ATMOSPHERE_HPA,
    GRAVITY_M_S2,
    SEAWATER_DENSITY_KG_M3,
    pressure_to_depth_m,
)

__all__ = [
    "NPSAUV_DEAD_TIME_S",
    "NPSAUV_KP_M_S_PER_RAD",
    "PLANE_LIMIT_RAD",
    "PROP_LIMIT_RPM",
    "AutopilotConfig",
    "AutopilotCore",
    "AutopilotStats",
    "DepthLoopConfig",
    "HeadingLoopConfig",
    "SurgeLoopConfig",
]

#: Control-surface deflection limit of the NPS AUV II [rad] (±20°, Healey & Lienard 1993).
PLANE_LIMIT_RAD = math.radians(20.0)
#: Propeller speed limit [rpm] (MSS ``npsauv.m``).
PROP_LIMIT_RPM = 1500.0

#: NPSAUV_KP_M_S_PER_RAD, NPSAUV_DEAD_TIME_S: the identified IPDT depth model of the NPS AUV II
#: (:mod:`ipi_mav.autopilot.param_table`, the defaults of ``IPI_KP`` / ``IPI_DEAD_T``).

_ABS_PRESSURE_UPDATED = mavlink2.HIL_SENSOR_UPDATED_ABS_PRESSURE
#: A sensor time earlier than the last one is a simulator restart if it is below this [µs]
#: (a new run starts at t = 0) or jumps back by more than _RESTART_JUMP_US; otherwise it is
#: a sample reordered by the link, dropped (issue 7: loss and reordering on the sim link).
#: In the first second a step back is a restart only if it goes back by a second or more: a
#: real-time sim that catches up after a slow start sends many periods at once, and the link
#: may reorder those by many periods of sim time. In lockstep nothing is reordered (the sim
#: waits for each answer): there every step back in the first second is a restart.
_RESTART_BELOW_US = 1_000_000
_RESTART_JUMP_US = 5_000_000
_TWO_PI = 2.0 * math.pi
#: Straight-and-level NPS AUV II self-propulsion: u = 0.012 n with n in rad/s, as rpm per m/s.
_RPM_PER_M_S = 60.0 / (_TWO_PI * 0.012)

#: Open-loop surfacing pitch hold (see :meth:`AutopilotCore._open_loop_surface`):
#: ``δs = kθ (θ − θref) + kq q + ki ∫(θ − θref) dt`` [rad], θref ramped at 2°/s.
_SURF_K_THETA = 3.0
_SURF_K_Q_S = 8.0
_SURF_K_I_PER_S = 0.1
_SURF_RAMP_RAD_S = math.radians(2.0)


def _finite(name: str, value: float, lo: float = -math.inf, hi: float = math.inf,
            *, open_lo: bool = False) -> None:
    ok = isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)
    if ok:
        ok = (value > lo if open_lo else value >= lo) and value <= hi
    if not ok:
        lo_txt = "(" if open_lo else "["
        raise ConfigError(f"{name}={value!r} is invalid: valid range is {lo_txt}{lo:g}, {hi:g}]")


@dataclass(frozen=True)
class DepthLoopConfig:
    """The I + PI depth loop (stern plane).

    Parameters
    ----------
    kp_m_s_per_rad
        Identified IPDT gain Kp [m/s of depth rate per rad of stern plane] (paper eq. (1));
        non-zero, finite.
    dead_time_s
        Identified dead time d [s], >= 0 (used by the ``k`` form of eq. (11)).
    zeta
        Damping factor ζ (eq. (8)), > 0.
    wn_rad_s
        Natural frequency ωn [rad/s] (eq. (8)); give exactly one of ``wn_rad_s`` and ``k``.
    k
        Aggressiveness factor of eq. (11), ωn = 4k/(ζ(Ts + d)).
    rate_hz
        Control rate in sim time [Hz], (0, 1000].
    stern_limit_rad
        Stern-plane saturation [rad], (0, 20°].
    stern_rate_limit_rad_s
        Optional slew limit of the command [rad/s]; None for none.
    """

    kp_m_s_per_rad: float = NPSAUV_KP_M_S_PER_RAD
    dead_time_s: float = NPSAUV_DEAD_TIME_S
    zeta: float = 0.7
    wn_rad_s: float | None = 0.03
    k: float | None = None
    rate_hz: float = 10.0
    stern_limit_rad: float = PLANE_LIMIT_RAD
    stern_rate_limit_rad_s: float | None = None

    def __post_init__(self) -> None:
        _finite("kp_m_s_per_rad", self.kp_m_s_per_rad)
        if self.kp_m_s_per_rad == 0.0:
            raise ConfigError("kp_m_s_per_rad=0.0 is invalid: the process gain must be non-zero")
        _finite("dead_time_s", self.dead_time_s, 0.0, 1e4)
        _finite("rate_hz", self.rate_hz, 0.0, 1000.0, open_lo=True)
        _finite("stern_limit_rad", self.stern_limit_rad, 0.0, PLANE_LIMIT_RAD, open_lo=True)
        if self.stern_rate_limit_rad_s is not None:
            _finite("stern_rate_limit_rad_s", self.stern_rate_limit_rad_s, 0.0, 1e3,
                    open_lo=True)
        self.tuning()  # validates zeta, wn_rad_s / k

    @property
    def period_us(self) -> int:
        """Control period [µs], rounded to the microsecond grid of ``time_usec``."""
        return max(1, round(1e6 / self.rate_hz))

    def model(self) -> IpdtModel:
        """The IPDT model ``Kp e^{-ds}/s`` the loop is tuned for."""
        return IpdtModel(kp=self.kp_m_s_per_rad, dead_time_s=self.dead_time_s)

    def tuning(self) -> IpiTuning:
        """Kc and Ti by Kadam's rule (eq. (10)-(12), :func:`ipi_mav.control.tuning.tune_ipi`)."""
        return tune_ipi(self.model(), zeta=self.zeta, wn_rad_s=self.wn_rad_s, k=self.k)

    def ipi_config(self) -> IpiConfig:
        """Controller settings: the tuning, ±``stern_limit_rad`` saturation, anti-windup."""
        return IpiConfig.from_tuning(self.tuning(), u_limit=self.stern_limit_rad,
                                     rate_limit_per_s=self.stern_rate_limit_rad_s)


@dataclass(frozen=True)
class HeadingLoopConfig:
    """PD heading hold on the rudder: ``δr = s (kψ wrap(ψ − ψref) + kr r)``.

    Parameters
    ----------
    enabled
        False: rudder neutral.
    k_psi
        Heading gain [rad of rudder per rad of heading error], >= 0.
    k_r_s
        Yaw-rate gain [rad of rudder per rad/s], >= 0.
    rudder_limit_rad
        Rudder saturation [rad], (0, 20°].
    sign
        +1 if a positive rudder gives a negative yaw moment (NPS AUV II, ``N'δr < 0``), else −1.
    """

    enabled: bool = True
    k_psi: float = 1.0
    k_r_s: float = 3.0
    rudder_limit_rad: float = PLANE_LIMIT_RAD
    sign: int = 1

    def __post_init__(self) -> None:
        _finite("k_psi", self.k_psi, 0.0, 100.0)
        _finite("k_r_s", self.k_r_s, 0.0, 1000.0)
        _finite("rudder_limit_rad", self.rudder_limit_rad, 0.0, PLANE_LIMIT_RAD, open_lo=True)
        if self.sign not in (1, -1):
            raise ConfigError(f"heading sign={self.sign!r} is invalid: use +1 or -1")


@dataclass(frozen=True)
class SurgeLoopConfig:
    """PI speed hold on the propeller with the self-propulsion feedforward.

    Parameters
    ----------
    enabled
        False: the propeller runs at the feedforward only.
    speed_m_s
        Default surge-speed target [m/s], [0, 3].
    rpm_per_m_s
        Feedforward [rpm per m/s]; default ``60/(2π·0.012)`` ≈ 795.8 (``u = 0.012 n``).
    kp_rpm_s_m
        Proportional gain [rpm per m/s of speed error], >= 0.
    ki_rpm_per_m
        Integral gain [rpm per m of integrated speed error], >= 0.
    rpm_limit
        Propeller limit [rpm], (0, 1500].
    """

    enabled: bool = True
    speed_m_s: float = 0.8
    rpm_per_m_s: float = _RPM_PER_M_S
    kp_rpm_s_m: float = 3000.0
    ki_rpm_per_m: float = 100.0
    rpm_limit: float = PROP_LIMIT_RPM

    def __post_init__(self) -> None:
        _finite("speed_m_s", self.speed_m_s, 0.0, 3.0)
        _finite("rpm_per_m_s", self.rpm_per_m_s, 0.0, 1e5)
        _finite("kp_rpm_s_m", self.kp_rpm_s_m, 0.0, 1e5)
        _finite("ki_rpm_per_m", self.ki_rpm_per_m, 0.0, 1e5)
        _finite("rpm_limit", self.rpm_limit, 0.0, PROP_LIMIT_RPM, open_lo=True)


@dataclass(frozen=True)
class AutopilotConfig:
    """Everything the control side needs.

    Parameters
    ----------
    depth, heading, surge
        The three loops.
    lockstep
        Set ``HIL_ACTUATOR_CONTROLS.flags`` bit 0 (the simulator waits for us).
    atmosphere_hpa, density_kg_m3
        Constants of the depth-from-pressure conversion (use the simulator's).
    system_id, component_id
        Our MAVLink identity (1, 1: ArduSub's autopilot).
    """

    depth: DepthLoopConfig = field(default_factory=DepthLoopConfig)
    heading: HeadingLoopConfig = field(default_factory=HeadingLoopConfig)
    surge: SurgeLoopConfig = field(default_factory=SurgeLoopConfig)
    lockstep: bool = True
    atmosphere_hpa: float = ATMOSPHERE_HPA
    density_kg_m3: float = SEAWATER_DENSITY_KG_M3
    system_id: int = 1
    component_id: int = 1

    def __post_init__(self) -> None:
        _finite("atmosphere_hpa", self.atmosphere_hpa, 0.0, 2e5)
        _finite("density_kg_m3", self.density_kg_m3, 0.0, 2e4, open_lo=True)
        _finite("system_id", self.system_id, 1, 255)
        _finite("component_id", self.component_id, 0, 255)


@dataclass
class AutopilotStats:
    """Counters of one :class:`AutopilotCore` (mutable; read them)."""

    sensor_messages: int = 0
    actuator_messages: int = 0
    control_updates: int = 0
    state_messages: int = 0
    other_messages: int = 0
    rejected_samples: int = 0
    sim_resets: int = 0
    sim_heartbeats: int = 0
    stale_sensors: int = 0


@dataclass
class _Truth:
    quat: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    v_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    depth_m: float = math.nan
    roll_rad: float = 0.0
    pitch_rad: float = 0.0
    yaw_rad: float = 0.0
    surge_m_s: float = math.nan
    heave_m_s: float = math.nan
    valid: bool = False


@dataclass
class _SurfaceRun:
    """State of one open-loop surfacing climb (``ControlKind.OPEN_LOOP_SURFACE``)."""

    start_s: float
    start_depth_m: float
    budget_m: float
    tmax_s: float
    theta_ref_rad: float
    climbed_m: float = 0.0
    integral: float = 0.0
    done: bool = False


def _wrap_pi(angle_rad: float) -> float:
    """Wrap an angle to (−π, π]."""
    a = math.fmod(angle_rad + math.pi, _TWO_PI)
    if a <= 0.0:
        a += _TWO_PI
    return a - math.pi


def _quat_euler(q: Sequence[float]) -> tuple[float, float, float]:
    """ZYX Euler angles (φ, θ, ψ) of a unit quaternion (w, x, y, z), body to NED (Fossen 2.69)."""
    w, x, y, z = q
    phi = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    s = max(-1.0, min(1.0, 2.0 * (w * y - z * x)))
    theta = math.asin(s)
    psi = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return phi, theta, psi


def _ned_to_body(q: Sequence[float], v: Sequence[float]) -> tuple[float, float, float]:
    """Rotate an NED vector into body axes: ``R(q)^T v`` (R body to NED)."""
    w, x, y, z = q
    vx, vy, vz = v
    r00 = 1 - 2 * (y * y + z * z)
    r01 = 2 * (x * y - w * z)
    r02 = 2 * (x * z + w * y)
    r10 = 2 * (x * y + w * z)
    r11 = 1 - 2 * (x * x + z * z)
    r12 = 2 * (y * z - w * x)
    r20 = 2 * (x * z - w * y)
    r21 = 2 * (y * z + w * x)
    r22 = 1 - 2 * (x * x + y * y)
    return (r00 * vx + r10 * vy + r20 * vz,
            r01 * vx + r11 * vy + r21 * vz,
            r02 * vx + r12 * vy + r22 * vz)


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

    Examples
    --------
    >>> core = AutopilotCore(AutopilotConfig())
    >>> [m.get_type() for m in core.hello()]
    ['HEARTBEAT']
    """

    def __init__(self, config: AutopilotConfig | None = None, *,
                 state: VehicleState | None = None,
                 schedule: DepthSchedule | None = None) -> None:
        self.config = config if config is not None else AutopilotConfig()
        self.state = state if state is not None else VehicleState(mode=Mode.ALT_HOLD, armed=True)
        self.schedule = schedule
        if schedule is not None:  # the schedule sets targets through the commander
            self.state.commander.set_schedule(schedule)
        self._intent = self.state.intent()
        self.stats = AutopilotStats()
        self._depth_cfg = self.config.depth
        self._ctl = IpiController(self._depth_cfg.ipi_config())
        self._ctl.disable()
        self._seen_params_revision = self.state.params_revision
        self._records: list[LogRecord] = []
        self._truth = _Truth()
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
    def controller(self) -> IpiController:
        """The depth controller (read its state; change gains with :meth:`retune`)."""
        return self._ctl

    @property
    def depth_config(self) -> DepthLoopConfig:
        """The depth loop's current configuration (after any :meth:`retune`)."""
        return self._depth_cfg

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
        armed = self.state.armed
        msg = hil.actuator_command_to_msg(self._cmd, time_usec=time_usec,
                                          lockstep=self.config.lockstep, armed=armed)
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
        if mtype == "HIL_SENSOR":
            return self._on_sensor(msg)
        if mtype == "HIL_STATE_QUATERNION":
            self._on_state(msg)
            return []
        if mtype == "HEARTBEAT":
            self.stats.sim_heartbeats += 1
            return []
        self.stats.other_messages += 1
        return []

    def retune(self, **changes: Any) -> None:
        """Change depth-loop settings live (bumpless), e.g. ``retune(zeta=0.8, wn_rad_s=0.04)``.

        Keywords are :class:`DepthLoopConfig` fields. Gains change by
        :meth:`IpiController.set_gains` (no output jump); a new rate takes
        effect at the next update; a new stern limit rebuilds the controller
        from the current output (bumpless).

        Raises
        ------
        ConfigError
            Unknown field or invalid value (nothing changes).
        """
        current = {f: getattr(self._depth_cfg, f) for f in self._depth_cfg.__dataclass_fields__}
        unknown = set(changes) - set(current)
        if unknown:
            raise ConfigError(
                f"unknown depth-loop setting(s) {sorted(unknown)}; valid: {sorted(current)}")
        if "wn_rad_s" in changes and changes["wn_rad_s"] is not None and "k" not in changes:
            changes["k"] = None
        if "k" in changes and changes["k"] is not None and "wn_rad_s" not in changes:
            changes["wn_rad_s"] = None
        current.update(changes)
        new = DepthLoopConfig(**current)
        old = self._depth_cfg
        self._depth_cfg = new
        # (a limit that went through degrees and back may differ by an ulp: not a change)
        limits_changed = (abs(new.stern_limit_rad - old.stern_limit_rad) > 1e-12
                          or new.stern_rate_limit_rad_s != old.stern_rate_limit_rad_s)
        if limits_changed:
            enabled = self._ctl.enabled
            y = self._ctl.state().last_measurement
            u = max(-new.stern_limit_rad, min(new.stern_limit_rad, self._ctl.output))
            self._ctl = IpiController(new.ipi_config())
            self._ctl.reset(output=u, measurement=y)
            if not enabled:
                self._ctl.disable()
        else:
            t = new.tuning()
            self._ctl.set_gains(t.kc, t.ti_s)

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
        self._controls = hil.controls_from_command(self._cmd)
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
        self._depth_m = math.nan
        self._last_depth_for_rate: float | None = None
        self._depth_rate = math.nan
        self._pressure_hpa = math.nan
        self._temperature_c = math.nan
        self._gyro = (0.0, 0.0, 0.0)
        self._cmd = hil.HilCommand()
        self._controls = hil.controls_from_command(self._cmd)
        self._kind: ControlKind | None = None
        self._heading_ref: float | None = None
        self._surge_integral = 0.0
        self._last_step: IpiStep | None = None
        self._surf: _SurfaceRun | None = None
        self._ctl.disable()
        self.gate.reset()

    def _end_blind(self, t_us: int) -> None:
        self._blind = False
        held, self._held = self._held, None
        last = self._last_t_us
        if held is not None and last is not None and 0 <= t_us - last <= self._depth_cfg.period_us:
            self._cmd, controls = held
            self._controls = list(controls)
            return
        if self._ctl.enabled:
            self._ctl.disable()
        self._last_update_us = None
        self._next_update_us = None
        self._last_depth_for_rate = None

    def _on_state(self, msg: Any) -> None:
        self.stats.state_messages += 1
        qw, qx, qy, qz = msg.attitude_quaternion
        qw, qx, qy, qz = float(qw), float(qx), float(qy), float(qz)
        norm = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
        if not math.isfinite(norm) or norm < 1e-6:
            return
        quat = (qw / norm, qx / norm, qy / norm, qz / norm)
        v_ned = (msg.vx / 100.0, msg.vy / 100.0, msg.vz / 100.0)
        tr = self._truth
        tr.quat = quat
        tr.v_ned_m_s = v_ned
        tr.depth_m = -msg.alt / 1000.0
        tr.roll_rad, tr.pitch_rad, tr.yaw_rad = _quat_euler(quat)
        u, _v, w = _ned_to_body(quat, v_ned)
        tr.surge_m_s, tr.heave_m_s = u, w
        tr.valid = True

    def _on_sensor(self, msg: Any) -> list[Any]:
        if int(getattr(msg, "id", 0)) != 0:
            self.stats.other_messages += 1
            return []
        self.stats.sensor_messages += 1
        t_us = int(msg.time_usec)
        if self._blind:
            self._end_blind(t_us)
        if self._last_t_us is not None and t_us < self._last_t_us:
            back_us = self._last_t_us - t_us
            if back_us < _RESTART_JUMP_US and (t_us > _RESTART_BELOW_US or (
                    not self.config.lockstep and back_us < _RESTART_BELOW_US)):
                # Reordered by the link (an older sample overtaken by a newer one): it
                # carries nothing new, and answering it would only be stale. Drop it.
                self.stats.stale_sensors += 1
                return []
            # The simulator restarted: start over (controller re-engages bumplessly).
            self.stats.sim_resets += 1
            self._reset_run()
        self._last_t_us = t_us
        self._gyro = (float(msg.xgyro), float(msg.ygyro), float(msg.zgyro))
        if int(msg.fields_updated) & _ABS_PRESSURE_UPDATED:
            p = float(msg.abs_pressure)
            # pressure_to_depth_m inlined (same operations, same bits; its constants were
            # checked in __init__): this runs for every sensor message
            depth = (100.0 * (p - self._atm_hpa) / self._rho_g
                     if math.isfinite(p) and p >= 0.0 else math.nan)
            params = self.state.params
            max_rate = params.get("FS_DRATE_MAX", 5.0)
            xtol = params.get("FS_PRESS_XTOL", 1.0)
            tr = self._truth
            vd = tr.v_ned_m_s[2] if tr.valid else math.nan
            if self.gate.accept(now_s=t_us / 1e6, depth_m=depth, max_rate_m_s=max_rate,
                                vd_m_s=vd, xtol_m=xtol):
                self._pressure_hpa = p
                self._depth_m = depth
                self._temperature_c = float(msg.temperature)
            else:  # implausible: keep the last good depth (counted; FS_BAD_SAMPLES surfaces)
                self.stats.rejected_samples += 1
        if self._next_update_us is None or t_us >= self._next_update_us:
            self._control_update(t_us)
            period = self._depth_cfg.period_us
            nxt = (self._next_update_us if self._next_update_us is not None else t_us) + period
            if nxt <= t_us:  # fell behind (sparse sensor messages): next deadline from now
                nxt = t_us + period
            self._next_update_us = nxt
        self.stats.actuator_messages += 1
        armed = self.state.armed
        ahead = self._ahead
        if ahead is not None:
            self._ahead = None
            if ahead[1] == t_us and ahead[2] is self._cmd and ahead[3] == armed:
                return [ahead[0]]  # what answer_ahead promised: the same fields, same object
        return [hil.actuator_command_to_msg(self._cmd, time_usec=t_us,
                                            lockstep=self.config.lockstep, armed=armed)]

    def _check_params(self) -> None:
        st = self.state
        if st.params_revision == self._seen_params_revision:
            return
        self._seen_params_revision = st.params_revision
        changes: dict[str, Any] = {}
        names = {"IPI_KP": "kp_m_s_per_rad", "IPI_DEAD_T": "dead_time_s", "IPI_ZETA": "zeta",
                 "IPI_RATE_HZ": "rate_hz"}
        for pname, fname in names.items():
            if pname in st.params:
                changes[fname] = float(st.params[pname])
        if "IPI_LIM_DEG" in st.params:
            changes["stern_limit_rad"] = math.radians(float(st.params["IPI_LIM_DEG"]))
        wn = st.params.get("IPI_WN")
        k = st.params.get("IPI_K")
        if wn is not None and float(wn) > 0.0:
            changes["wn_rad_s"], changes["k"] = float(wn), None
        elif k is not None and float(k) > 0.0:
            changes["wn_rad_s"], changes["k"] = None, float(k)
        try:
            self.retune(**changes)
        except ConfigError as exc:
            st.post_status(4, f"tuning rejected: {exc}"[:200])

    def _control_update(self, t_us: int) -> None:
        self.stats.control_updates += 1
        self._check_params()
        dt_s = (self._depth_cfg.period_us if self._last_update_us is None
                else t_us - self._last_update_us) / 1e6
        self._last_update_us = t_us
        now_s = t_us / 1e6
        st = self.state
        depth = self._depth_m
        depth_ok = math.isfinite(depth)
        if depth_ok and self._last_depth_for_rate is not None and dt_s > 0.0:
            self._depth_rate = (depth - self._last_depth_for_rate) / dt_s
        self._last_depth_for_rate = depth if depth_ok else None

        # the commander's intent for this update (schedule and hold-on-entry applied there)
        self._intent = intent = st.commander.advance(now_s, depth)
        kind = intent.control_kind()
        tr = self._truth
        heading = tr.yaw_rad if tr.valid else math.nan
        steering = kind in _STEERING
        was_steering = self._kind in _STEERING
        if tr.valid and (self._heading_ref is None or (steering and not was_steering)):
            self._heading_ref = heading  # hold the heading we have when the loop engages
        prev = self._cmd
        stern, rudder, bow, rpm = 0.0, 0.0, 0.0, 0.0
        step: IpiStep | None = None

        if kind is ControlKind.DEPTH_HOLD and depth_ok:
            target = float(intent.depth_target_m)  # type: ignore[arg-type]
            if not self._ctl.enabled:
                self._ctl.enable(measurement=depth, last_output=prev.stern_rad, setpoint=target)
            try:
                step = self._ctl.step(depth, target, dt_s)
                stern = step.u
            except ConfigError:
                stern = self._ctl.output
        else:
            if self._ctl.enabled:
                self._ctl.disable()
            if kind is ControlKind.DEPTH_HOLD:  # no depth yet: hold the last stern plane
                stern = prev.stern_rad
        if kind is ControlKind.MANUAL:
            man = st.manual.effective(now_s)
            lim = PLANE_LIMIT_RAD
            stern = _clip(man.pitch, 1.0) * lim
            bow = _clip(man.heave, 1.0) * lim
            rudder = -self.config.heading.sign * _clip(man.yaw, 1.0) * lim
            rpm = _clip(man.forward, 1.0) * self.config.surge.rpm_limit
        elif kind is ControlKind.STABILIZE:
            man = st.manual.effective(now_s)
            stern = _clip(man.pitch, 1.0) * PLANE_LIMIT_RAD
        if kind is ControlKind.OPEN_LOOP_SURFACE:
            stern_ol = self._open_loop_surface(now_s, dt_s)
            if stern_ol is None:  # climb over (or no attitude): everything neutral
                steering = False
            else:
                stern = stern_ol
        else:
            self._surf = None
        if steering:
            rudder = self._heading_loop(heading)
            rpm = self._surge_loop(dt_s)
        else:
            self._surge_integral = 0.0
        self._kind = kind

        cmd = hil.HilCommand(stern_rad=stern, rudder_rad=rudder, bow_port_rad=bow,
                             bow_stbd_rad=bow, prop_rpm=rpm)
        try:
            self._controls = hil.controls_from_command(cmd)
            self._cmd = cmd
        except LocalProtocolError:  # a non-finite input reached a loop: keep the last command
            self.stats.rejected_samples += 1
            stern, rudder, bow, rpm = (prev.stern_rad, prev.rudder_rad, prev.bow_port_rad,
                                       prev.prop_rpm)
        self._last_step = step
        setpoint = (float(intent.depth_target_m) if kind is ControlKind.DEPTH_HOLD
                    and intent.depth_target_m is not None else math.nan)
        heading_sp = self._heading_target()
        rec = LogRecord(
            time_s=now_s,
            setpoint_m=setpoint,
            depth_m=depth,
            true_depth_m=tr.depth_m,
            stern_rad=stern,
            stern_unsat_rad=step.u_unsat if step is not None else stern,
            ff_i_rad=step.ff_i if step is not None else 0.0,
            fb_p_rad=step.fb_p if step is not None else 0.0,
            fb_i_rad=step.fb_i if step is not None else 0.0,
            saturated_flag=1.0 if step is not None and step.saturated else 0.0,
            pitch_rad=tr.pitch_rad if tr.valid else math.nan,
            pitch_rate_rad_s=self._gyro[1],
            heave_m_s=tr.heave_m_s,
            surge_m_s=tr.surge_m_s,
            heading_rad=heading,
            heading_setpoint_rad=heading_sp if heading_sp is not None else math.nan,
            rudder_rad=rudder,
            prop_rpm=rpm,
            engaged_flag=1.0 if step is not None else 0.0,
        )
        self._records.append(rec)
        self._publish(now_s, dt_s, step, setpoint)

    def _open_loop_surface(self, now_s: float, dt_s: float) -> float | None:
        """The stern plane [rad] of the open-loop surfacing climb; None when it is over.

        No depth is used (the depth sensor failed). The stern plane holds the
        pitch ``θref`` = ``FS_SURF_PITCH`` nose up (ramped from the pitch at
        entry at 2°/s, so the planes do not slam over) from the attitude
        (``HIL_STATE_QUATERNION``) and the pitch rate q (``HIL_SENSOR.ygyro``)::

            δs = kθ (θ − θref) + kq q + ki ∫(θ − θref) dt,   |δs| <= 20°

        with kθ = 3, kq = 8 s, ki = 0.1 /s and conditional integration (no
        wind-up into the limit). Signs: θ > 0 nose up, q > 0 nose-up rate,
        δs > 0 pitches the NPS AUV II nose *down* (``M'δs < 0``,
        docs/npsauv.md §4), so a nose-up error is answered by a negative
        (trailing edge up) stern plane. The heading and surge loops keep
        running, so the propeller holds the cruise speed. At 0.8 m/s the NPS
        AUV II holds 15° with about −15° of stern plane (−19.7° at fixed rpm
        in free surge, where the speed sags to 0.69 m/s); a pitch the planes
        cannot hold saturates them and levels off below θref (30° gives
        19.9°): the integrator does not wind up, so the vehicle never loops.

        The climb ends on a budget: the estimated climb ``∫ u sin θ dt``
        (surge speed through the water times the pitch; the heave w is
        neglected, so it over-estimates the climb: at 15° and 0.8 m/s the
        true climb is 0.76 of it, the planes' lift pushing the hull down)
        reaching ``FS_SURF_MARGIN`` times the depth at the start (the last
        good depth dead-reckoned by the INS, or ``FS_DEPTH_MAX`` if none was
        ever good), or ``FS_SURF_TMAX`` of sim time. Then every actuator goes
        neutral, propeller off (a STATUSTEXT says so): a vehicle at the
        surface stays there on its reserve buoyancy, and a propeller turning
        at the surface with no depth information is a hazard.
        """
        st = self.state
        tr = self._truth
        run = self._surf
        if run is None:
            start = self.gate.dead_reckoned_depth_m
            if not math.isfinite(start):
                start = param_value(st, "FS_DEPTH_MAX")
            start = max(start, 0.0)
            run = _SurfaceRun(start_s=now_s, start_depth_m=start,
                              budget_m=param_value(st, "FS_SURF_MARGIN") * start,
                              tmax_s=param_value(st, "FS_SURF_TMAX"),
                              theta_ref_rad=tr.pitch_rad if tr.valid else 0.0)
            self._surf = run
        if run.done:
            return None
        if not tr.valid:  # no attitude either: nothing safe to hold
            return None
        u = tr.surge_m_s
        if not math.isfinite(u):
            tgt = self._intent.speed_target_m_s
            u = tgt if tgt is not None and math.isfinite(tgt) else self.config.surge.speed_m_s
        theta = tr.pitch_rad
        run.climbed_m += u * math.sin(theta) * dt_s
        elapsed = now_s - run.start_s
        if run.climbed_m >= run.budget_m or elapsed >= run.tmax_s:
            run.done = True
            why = "estimated climb reached" if run.climbed_m >= run.budget_m else "FS_SURF_TMAX"
            st.post_status(2, f"Open-loop surfacing over after {elapsed:.0f} s ({why}: "
                              f"{run.climbed_m:.1f} m for {run.start_depth_m:.1f} m): planes "
                              "neutral, propeller off")
            return None
        target = math.radians(param_value(st, "FS_SURF_PITCH"))
        ramp = _SURF_RAMP_RAD_S * dt_s
        ref = run.theta_ref_rad
        run.theta_ref_rad = ref = min(target, ref + ramp) if ref <= target else max(target,
                                                                                   ref - ramp)
        err = theta - ref
        lim = PLANE_LIMIT_RAD
        raw = (_SURF_K_THETA * err + _SURF_K_Q_S * self._gyro[1]
               + _SURF_K_I_PER_S * (run.integral + err * dt_s))
        if abs(raw) < lim or (raw > 0.0) != (err > 0.0):
            run.integral += err * dt_s
        return _clip(raw, lim)

    def _heading_target(self) -> float | None:
        tgt = self._intent.heading_target_rad
        if tgt is not None and math.isfinite(tgt):
            return tgt
        return self._heading_ref

    def _heading_loop(self, heading: float) -> float:
        cfg = self.config.heading
        ref = self._heading_target()
        if not cfg.enabled or ref is None or not math.isfinite(heading):
            return 0.0
        err = _wrap_pi(heading - ref)
        r = self._gyro[2]
        raw = cfg.sign * (cfg.k_psi * err + cfg.k_r_s * r)
        return _clip(raw, cfg.rudder_limit_rad)

    def _surge_loop(self, dt_s: float) -> float:
        cfg = self.config.surge
        tgt = self._intent.speed_target_m_s
        u_ref = tgt if tgt is not None and math.isfinite(tgt) else cfg.speed_m_s
        ff = cfg.rpm_per_m_s * u_ref
        u = self._truth.surge_m_s
        if not cfg.enabled or not math.isfinite(u):
            return _clip(ff, cfg.rpm_limit)
        err = u_ref - u
        raw = ff + cfg.kp_rpm_s_m * err + cfg.ki_rpm_per_m * (self._surge_integral + err * dt_s)
        # Conditional integration: do not integrate further into the limit.
        if abs(raw) < cfg.rpm_limit or (raw > 0) != (err > 0):
            self._surge_integral += err * dt_s
        return _clip(raw, cfg.rpm_limit)

    def _publish(self, now_s: float, dt_s: float, step: IpiStep | None, setpoint: float) -> None:
        tr = self._truth
        cmd = self._cmd
        v = tr.v_ned_m_s
        self.state.telemetry = Telemetry(
            valid=True,
            time_s=now_s,
            depth_m=self._depth_m,
            depth_rate_m_s=self._depth_rate,
            pressure_abs_pa=self._pressure_hpa * 100.0,
            temperature_c=self._temperature_c,
            roll_rad=tr.roll_rad,
            pitch_rad=tr.pitch_rad,
            yaw_rad=tr.yaw_rad,
            p_rad_s=self._gyro[0],
            q_rad_s=self._gyro[1],
            r_rad_s=self._gyro[2],
            vn_m_s=v[0],
            ve_m_s=v[1],
            vd_m_s=v[2],
            surge_m_s=tr.surge_m_s if math.isfinite(tr.surge_m_s) else 0.0,
            stern_plane_rad=cmd.stern_rad,
            bow_plane_rad=cmd.bow_port_rad,
            rudder_rad=cmd.rudder_rad,
            propeller=self._controls[4],
            controls=tuple(self._controls),
            setpoint_m=setpoint,
            measurement_m=self._depth_m,
            ff_i=step.ff_i if step is not None else 0.0,
            fb_p=step.fb_p if step is not None else 0.0,
            fb_i=step.fb_i if step is not None else 0.0,
            output=cmd.stern_rad,
            saturated=bool(step is not None and step.saturated),
            sim_link_ok=not self._blind,
            sensor_ok=(math.isfinite(self._depth_m) and self.gate.consecutive == 0
                       and "depth_sensor" not in self.state.failsafes),
            loop_rate_hz=1.0 / dt_s if dt_s > 0.0 else math.nan,
        )


_STEERING = frozenset({ControlKind.DEPTH_HOLD, ControlKind.STABILIZE,
                       ControlKind.OPEN_LOOP_SURFACE})


def _clip(value: float, limit: float) -> float:
    return min(limit, max(-limit, value))
