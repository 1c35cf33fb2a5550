"""The sim link: how ipi-mav's sim and autopilot map physics onto PX4's simulator MAVLink API.

Shared by ``ipi-mav sim`` (``sim/sitl.py``) and ``ipi-mav autopilot`` so that the
two sides cannot disagree. Pure functions and frozen dataclasses; no sockets, no
clocks. Messages are pymavlink ``ardupilotmega`` (MAVLink 2) objects, turned into
bytes by :class:`ipi_mav.mavlink.codec.MavCodec`.

Who speaks first
----------------
The sim binds UDP (default ``127.0.0.1:4560``, PX4's simulator port) and waits;
the autopilot sends first (a HEARTBEAT, as PX4 does), the sim replies to it.

Messages
--------
``HIL_SENSOR`` (107), sim -> autopilot, one per exchange step:
    ``time_usec`` = **sim time** (µs since the start of the run; in lockstep it
    is the autopilot's clock); ``abs_pressure`` hPa (absolute: atmosphere +
    ρ g depth, see :mod:`ipi_mav.mavlink.pressure`; the autopilot inverts it to depth);
    ``xacc, yacc, zacc`` m/s² specific force in body axes (x fwd, y stbd, z
    down; (0, 0, −g) at rest); ``xgyro..zgyro`` rad/s body rates; ``xmag..zmag``
    gauss (0 and bits clear without a magnetometer); ``temperature`` °C;
    ``diff_pressure`` and ``pressure_alt`` unused (0, bits clear);
    ``fields_updated`` = :data:`SENSOR_FIELDS_IMU` | ABS_PRESSURE (512) |
    TEMPERATURE (4096) [| MAG bits 64..256]; ``id`` = 0 (instance 0 drives
    lockstep in PX4).
``HIL_ACTUATOR_CONTROLS`` (93), autopilot -> sim, **exactly one per HIL_SENSOR**:
    ``time_usec`` = the ``time_usec`` of the HIL_SENSOR it answers (an echo: the
    sim matches the answer to its question and measures the round trip and the
    sensor-to-actuator age); ``controls[16]`` normalised to [−1, 1]:

    ======  ==========================  =========================================
    index   channel                     physical value
    ======  ==========================  =========================================
    0       stern planes δs             controls[0] × δ_max (+1 = +20°, trailing
                                        edge down: nose down, the vehicle dives)
    1       rudder δr                   controls[1] × δ_max (+ turns to port)
    2       port bow plane δbp          controls[2] × δ_max (+ nose up)
    3       starboard bow plane δbs     controls[3] × δ_max (+ nose up)
    4       propeller shaft speed n     controls[4] × 1500 rpm (− = astern)
    5..15   unused                      sent as 0, ignored
    ======  ==========================  =========================================

    δ_max = 20° by default (:class:`HilScaling`). For the IPDT vehicle,
    ``controls[0] × input_scale`` is the plant input (the sim's concern).
    Values are clipped to [−1, 1] on both sides; a non-finite value (NaN, ±inf)
    is rejected: that channel keeps its previous value, and the rejection is
    counted. ``mode`` = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED (1) + SAFETY_ARMED
    (128) when armed, as PX4 sends (the sim ignores it); ``flags`` bit 0 =
    :data:`LOCKSTEP_FLAG` (HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP) when the
    autopilot runs in lockstep.
``HIL_STATE_QUATERNION`` (115), sim -> autopilot, ground truth at its own rate
    (default 25 Hz of sim time; for logging and checks, never for control):
    ``attitude_quaternion`` (w, x, y, z) body to NED; ``rollspeed..yawspeed``
    rad/s body; ``lat, lon`` degE7 from the NED position by a flat-earth
    projection around :class:`HilOrigin` (default Monterey Bay, 36.8° N,
    121.9° W, home of the NPS AUV II); ``alt`` mm **up**, = −depth (the
    origin is at the sea surface, alt 0 = MSL); ``vx, vy, vz`` cm/s NED
    ground velocity; ``true_airspeed`` = ``ind_airspeed`` = the vehicle's speed
    (norm of its body velocity; the speed through the water when there is no
    current), cm/s; ``xacc..zacc`` mG specific force, body axes.
``HEARTBEAT`` (0), sim -> autopilot, 1 Hz of sim time:
    ``type`` MAV_TYPE_ONBOARD_CONTROLLER, ``autopilot`` MAV_AUTOPILOT_INVALID,
    from system 1, component :data:`SIM_COMPONENT_ID` (25, MAV_COMP_ID_USER1):
    pymavlink's ``probably_vehicle_heartbeat`` and ground stations do not take
    it for a vehicle. (PX4's simulators send none; it lets tools see the sim.)

Lockstep and real time are the sim's business: see ``sim/sitl_core.py`` and
``docs/sim-link.md``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from ipi_mav.errors import ConfigError, LocalProtocolError
from ipi_mav.mavlink.hil_state import (
    SENSOR_FIELDS_IMU,
    SENSOR_FIELDS_MAG,
    HilOrigin,
    HilSensorReading,
    HilTruth,
    SensorLike,
    msg_to_sensor,
    msg_to_truth,
    sensor_to_msg,
    truth_to_msg,
)
from ipi_mav.validate import positive
from ipi_mav.vehicles import NPSAUV_II, ChannelMap, VehicleProfile

__all__ = [
    "CONTROL_BOW_PORT",
    "CONTROL_BOW_STBD",
    "CONTROL_PROP",
    "CONTROL_RUDDER",
    "CONTROL_STERN",
    "DEFAULT_SIM_PORT",
    "LOCKSTEP_FLAG",
    "SENSOR_FIELDS_IMU",
    "SENSOR_FIELDS_MAG",
    "SIM_COMPONENT_ID",
    "SIM_SYSTEM_ID",
    "ActuatorDecode",
    "HilCommand",
    "HilOrigin",
    "HilScaling",
    "HilSensorReading",
    "HilTruth",
    "SensorLike",
    "actuator_command_to_msg",
    "command_from_controls",
    "controls_from_command",
    "controls_to_msg",
    "msg_to_actuator_command",
    "msg_to_sensor",
    "msg_to_truth",
    "repeat_actuator_msg",
    "sensor_to_msg",
    "sim_heartbeat_msg",
    "truth_to_msg",
]

#: PX4's simulator port (PX4 uses TCP 4560; ipi-mav speaks UDP on it).
DEFAULT_SIM_PORT = 4560
#: The sim's MAVLink identity on the sim link.
SIM_SYSTEM_ID = 1
SIM_COMPONENT_ID = mavlink2.MAV_COMP_ID_USER1  # 25
#: HIL_ACTUATOR_CONTROLS.flags bit 0.
LOCKSTEP_FLAG = mavlink2.HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP  # 1

#: Indices into HIL_ACTUATOR_CONTROLS.controls[]: the NPS AUV II's channel map (its
#: profile, :data:`ipi_mav.vehicles.NPSAUV_II`; another vehicle's is in ``HilScaling.channels``).
_NPS_CHANNELS = NPSAUV_II.channels
CONTROL_STERN = _NPS_CHANNELS.stern
CONTROL_RUDDER = _NPS_CHANNELS.rudder
CONTROL_BOW_PORT = _NPS_CHANNELS.bow_port
CONTROL_BOW_STBD = _NPS_CHANNELS.bow_stbd
CONTROL_PROP = _NPS_CHANNELS.prop
_N_CONTROLS = _NPS_CHANNELS.count

_MODE_ARMED = (mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink2.MAV_MODE_FLAG_SAFETY_ARMED)



@dataclass(frozen=True, slots=True)
class HilScaling:
    """Full-scale values and channel map of the normalised controls[] (controls = value /
    full scale). The defaults are the NPS AUV II's profile; :meth:`for_profile` gives a
    vehicle's.

    Parameters
    ----------
    deflection_max_rad
        Plane and rudder deflection at controls = ±1, rad (default 20°, the NPS
        AUV II limit).
    prop_max_rpm
        Propeller speed at controls[prop] = ±1, rpm (default 1500, the model limit).
    channels
        Where each actuator sits in controls[] (default: stern 0, rudder 1, bow port 2,
        bow starboard 3, propeller 4 of 16).
    """

    deflection_max_rad: float = NPSAUV_II.plane_limit_rad
    prop_max_rpm: float = NPSAUV_II.prop_max_rpm
    channels: ChannelMap = NPSAUV_II.channels

    def __post_init__(self) -> None:
        positive("deflection_max_rad", self.deflection_max_rad, "rad")
        positive("prop_max_rpm", self.prop_max_rpm, "rpm")
        if not isinstance(self.channels, ChannelMap):
            raise ConfigError(f"channels must be a ChannelMap, got {self.channels!r}")

    @classmethod
    def for_profile(cls, profile: VehicleProfile) -> HilScaling:
        """The scaling of a vehicle: its plane and propeller limits, its channel map."""
        return cls(deflection_max_rad=profile.plane_limit_rad,
                   prop_max_rpm=profile.prop_max_rpm, channels=profile.channels)


@dataclass(frozen=True, slots=True)
class HilCommand:
    """Actuator command in physical units, as carried by HIL_ACTUATOR_CONTROLS.

    Same field names (and sign conventions) as ``sim.actuators.ActuatorCommand``,
    so the sim converts with ``ActuatorCommand(**cmd.as_dict())``.

    Attributes
    ----------
    rudder_rad, stern_rad, bow_port_rad, bow_stbd_rad : float
        Deflections, rad (stern > 0: trailing edge down, dives).
    prop_rpm : float
        Propeller shaft speed, rpm.
    """

    rudder_rad: float = 0.0
    stern_rad: float = 0.0
    bow_port_rad: float = 0.0
    bow_stbd_rad: float = 0.0
    prop_rpm: float = 0.0

    def as_dict(self) -> dict[str, float]:
        """The five fields by name."""
        return {"rudder_rad": self.rudder_rad, "stern_rad": self.stern_rad,
                "bow_port_rad": self.bow_port_rad, "bow_stbd_rad": self.bow_stbd_rad,
                "prop_rpm": self.prop_rpm}


@dataclass(frozen=True, slots=True)
class ActuatorDecode:
    """Result of :func:`msg_to_actuator_command`.

    Attributes
    ----------
    command : HilCommand
        The decoded command (rejected channels keep the previous value).
    time_usec : int
        The echoed HIL_SENSOR time, µs of sim time.
    lockstep : bool
        ``flags`` bit 0.
    armed : bool
        ``mode`` has MAV_MODE_FLAG_SAFETY_ARMED.
    rejected : int
        Channels rejected as non-finite (0..5).
    clipped : int
        Channels clipped to [−1, 1] (0..5).
    """

    command: HilCommand
    time_usec: int
    lockstep: bool
    armed: bool
    rejected: int
    clipped: int


# -- actuators -----------------------------------------------------------------

_COMMAND_FIELDS = ("stern_rad", "rudder_rad", "bow_port_rad", "bow_stbd_rad", "prop_rpm")
_UNUSED_CONTROLS = [0.0] * (_N_CONTROLS - 5)


def _clip_unit(x: float) -> float:
    return -1.0 if x < -1.0 else (1.0 if x > 1.0 else x)


def controls_from_command(cmd: HilCommand, scaling: HilScaling = HilScaling()) -> list[float]:
    """Normalise a physical command into the 16 controls[] of HIL_ACTUATOR_CONTROLS.

    Each channel is value / full scale, clipped to [−1, 1], at its index of
    ``scaling.channels``; unused channels 0.

    Raises
    ------
    LocalProtocolError
        If a value is not finite (we never send NaN).
    """
    d = scaling.deflection_max_rad
    values = (cmd.stern_rad / d, cmd.rudder_rad / d, cmd.bow_port_rad / d,
              cmd.bow_stbd_rad / d, cmd.prop_rpm / scaling.prop_max_rpm)
    if not math.isfinite(values[0] + values[1] + values[2] + values[3] + values[4]):
        for name, v in zip(_COMMAND_FIELDS, values, strict=True):
            if not math.isfinite(v):
                raise LocalProtocolError(
                    f"actuator command {name}={v!r} is not finite; refusing to send it"
                )
    ch = scaling.channels
    if ch is _NPS_CHANNELS:  # the standard map: stern, rudder, bow port, bow stbd, prop
        return [_clip_unit(v) for v in values] + _UNUSED_CONTROLS
    out = [0.0] * ch.count
    for i, v in zip(ch.order, values, strict=True):
        out[i] = _clip_unit(v)
    return out


def command_from_controls(controls: Sequence[float], *, previous: HilCommand = HilCommand(),
                          scaling: HilScaling = HilScaling()) -> tuple[HilCommand, int, int]:
    """Turn controls[] back into a physical command.

    Parameters
    ----------
    controls
        The normalised values (HIL_ACTUATOR_CONTROLS.controls); a channel beyond its
        end reads 0.
    previous
        The command in force; a non-finite channel keeps its value from here.
    scaling
        Full-scale values and channel map.

    Returns
    -------
    (HilCommand, int, int)
        The command, the number of rejected (non-finite) channels and the number
        of clipped channels.
    """
    prev = (previous.stern_rad, previous.rudder_rad, previous.bow_port_rad,
            previous.bow_stbd_rad, previous.prop_rpm)
    full = (scaling.deflection_max_rad,) * 4 + (scaling.prop_max_rpm,)
    vals = [0.0] * 5
    rejected = clipped = 0
    n = len(controls)
    for i, k in enumerate(scaling.channels.order):
        c = float(controls[k]) if k < n else 0.0
        if not math.isfinite(c):
            rejected += 1
            vals[i] = prev[i]
            continue
        if c < -1.0 or c > 1.0:
            clipped += 1
            c = _clip_unit(c)
        vals[i] = c * full[i]
    cmd = HilCommand(stern_rad=vals[0], rudder_rad=vals[1], bow_port_rad=vals[2],
                     bow_stbd_rad=vals[3], prop_rpm=vals[4])
    return cmd, rejected, clipped


#: The last (command, scaling, controls) of :func:`actuator_command_to_msg`: an autopilot
#: holding its output between control updates passes the same command object again.
#: One tuple, rebound whole: a thread never sees one call's command with another's controls.
_last_controls: tuple[HilCommand, HilScaling, list[float]] | None = None
_DEFAULT_SCALING = HilScaling()


def actuator_command_to_msg(cmd: HilCommand, *, time_usec: int, lockstep: bool = True,
                            armed: bool = True, scaling: HilScaling = _DEFAULT_SCALING,
                            ) -> mavlink2.MAVLink_hil_actuator_controls_message:
    """Build the HIL_ACTUATOR_CONTROLS answering the HIL_SENSOR stamped ``time_usec``.

    Called again with the very same ``cmd`` (and ``scaling``) object, it reuses the
    controls list it built last time (the same list object: do not mutate a message's
    ``controls``); a process shell can then tell a repeated output by identity.

    Parameters
    ----------
    cmd
        Physical command (clipped to the full scale on the wire).
    time_usec
        The ``time_usec`` of the HIL_SENSOR this message answers (echo), µs.
    lockstep
        Set ``flags`` bit 0.
    armed
        ``mode`` = CUSTOM_MODE_ENABLED | SAFETY_ARMED if True, else 0.
    """
    global _last_controls
    last = _last_controls
    if last is not None and last[0] is cmd and last[1] is scaling:
        controls = last[2]
    else:
        controls = controls_from_command(cmd, scaling)
        _last_controls = (cmd, scaling, controls)
    return mavlink2.MAVLink_hil_actuator_controls_message(
        int(time_usec), controls, _MODE_ARMED if armed else 0, LOCKSTEP_FLAG if lockstep else 0,
    )


def controls_to_msg(controls: list[float], *, time_usec: int, lockstep: bool = True,
                    armed: bool = True) -> mavlink2.MAVLink_hil_actuator_controls_message:
    """Build HIL_ACTUATOR_CONTROLS from controls[] already normalised by
    :func:`controls_from_command` (the cheap path for an autopilot that repeats its
    output between control updates: normalise once, stamp each answer)."""
    return mavlink2.MAVLink_hil_actuator_controls_message(
        int(time_usec), controls, _MODE_ARMED if armed else 0, LOCKSTEP_FLAG if lockstep else 0,
    )


def repeat_actuator_msg(msg: mavlink2.MAVLink_hil_actuator_controls_message, *,
                        time_usec: int) -> mavlink2.MAVLink_hil_actuator_controls_message:
    """The HIL_ACTUATOR_CONTROLS with ``msg``'s controls, mode and flags answering the
    HIL_SENSOR stamped ``time_usec``: what an autopilot holding its output sends next
    (the sim predicts it, :meth:`ipi_mav.mavlink.codec.MavCodec.expect`)."""
    return mavlink2.MAVLink_hil_actuator_controls_message(
        int(time_usec), list(msg.controls), int(msg.mode), int(msg.flags))


def msg_to_actuator_command(msg: mavlink2.MAVLink_hil_actuator_controls_message, *,
                            previous: HilCommand = HilCommand(),
                            scaling: HilScaling = HilScaling()) -> ActuatorDecode:
    """Decode a HIL_ACTUATOR_CONTROLS (see :func:`command_from_controls` for NaN/clip rules)."""
    cmd, rejected, clipped = command_from_controls(msg.controls, previous=previous,
                                                   scaling=scaling)
    return ActuatorDecode(
        command=cmd, time_usec=int(msg.time_usec), lockstep=bool(int(msg.flags) & LOCKSTEP_FLAG),
        armed=bool(int(msg.mode) & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED),
        rejected=rejected, clipped=clipped,
    )


def sim_heartbeat_msg() -> mavlink2.MAVLink_heartbeat_message:
    """The sim's HEARTBEAT: an onboard controller, not a vehicle (see the module docstring)."""
    return mavlink2.MAVLink_heartbeat_message(
        mavlink2.MAV_TYPE_ONBOARD_CONTROLLER, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0,
        mavlink2.MAV_STATE_ACTIVE, 3,
    )
