"""ArduSub flight modes and the arming / mode-change rules, as tables.

This module owns the mode *numbers* (``HEARTBEAT.custom_mode``, ArduSub's
``enum class Mode::Number`` in ``ArduSub/mode.h``), their names (as
pymavlink's ``mode_mapping_sub`` and MAVProxy spell them), and the pure rules
deciding whether a mode change, an arm or a disarm is allowed. The rules are
functions of a :class:`VehicleFacts` snapshot and return a :class:`Decision`
carrying the MAVLink result and a human reason; they change nothing. The
ground-station core (:mod:`ipi_mav.gcs.core`) applies accepted decisions to the
shared :class:`ipi_mav.autopilot.vehicle_state.VehicleState` and turns refusals into a
COMMAND_ACK plus a STATUSTEXT.

Mode semantics on this vehicle (an AUV with control planes and a propeller,
no vertical thrusters), for the depth axis:

========== ==== ============================================================
mode       no.  depth axis
========== ==== ============================================================
STABILIZE  0    open loop; stern plane from the pilot's pitch stick (the yaw
                stick a yaw rate on the rudder, forward the speed target)
ACRO       1    as MANUAL
ALT_HOLD   2    I + PI holds the depth target (current depth on entry);
                setpoints accepted; the pilot's heave stick moves the target,
                yaw and forward as in STABILIZE (ipi_mav/autopilot/pilot.py)
AUTO       3    flies the uploaded depth-profile mission (needs >= 1 item
                after the home item 0)
GUIDED     4    I + PI holds the depth target from setpoints
CIRCLE     7    I + PI holds the depth (heave stick as in ALT_HOLD); the rudder
                turns at CIRCLE_RATE, no tighter than CIRCLE_RADIUS at the speed
                (no centre, no position: ipi_mav/autopilot/circle.py); the yaw
                stick overrides until the mode is entered again
SURFACE    9    depth hold at the surface (SURFACE_DEPTH); yaw, forward: pilot
POSHOLD    16   depth hold, heading hold; heave, yaw, forward as in ALT_HOLD
MANUAL     19   planes and propeller straight from the pilot (ArduSub's
                default mode)
MOTOR_DETECT 20 refused: it probes thruster directions; this vehicle has none
========== ==== ============================================================

Result codes follow ArduPilot: a mode change that cannot be made is FAILED,
an unknown mode number included (``libraries/GCS_MAVLink/GCS_Common.cpp``,
``_set_mode_common``: whatever ``set_mode`` refuses is MAV_RESULT_FAILED; ArduSub's
``Sub::set_mode`` refuses an unknown number with ``notify_no_such_mode``); an arm
refused by a pre-arm check is FAILED with a ``PreArm: ...`` reason (ArduPilot's ``AP_Arming``).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from enum import IntEnum

from ipi_mav.errors import ConfigError

__all__ = [
    "ARMING_CHECK_ALL",
    "ARM_FORCE_MAGIC",
    "MODE_SPECS",
    "PREARM_CHECKS",
    "Decision",
    "Mode",
    "ModeSpec",
    "PrearmCheck",
    "VehicleFacts",
    "check_arm",
    "check_disarm",
    "check_mode_change",
    "mode_from_name",
    "prearm_failures",
]

# MAV_RESULT values (common.xml); kept local so this module needs no pymavlink import.
_ACCEPTED = 0
_FAILED = 4


class Mode(IntEnum):
    """ArduSub flight-mode numbers (HEARTBEAT.custom_mode)."""

    STABILIZE = 0
    ACRO = 1
    ALT_HOLD = 2
    AUTO = 3
    GUIDED = 4
    CIRCLE = 7
    SURFACE = 9
    POSHOLD = 16
    MANUAL = 19
    MOTOR_DETECT = 20


@dataclass(frozen=True)
class ModeSpec:
    """Static properties of one flight mode.

    Attributes
    ----------
    holds_depth : bool
        The I + PI loop holds a depth target in this mode (when armed).
    needs_depth_sensor : bool
        Entering the mode needs a healthy depth (pressure) sensor.
    needs_mission : bool
        Entering the mode needs a mission with at least one item after home.
    guided : bool
        HEARTBEAT.base_mode gets MAV_MODE_FLAG_GUIDED_ENABLED (ArduSub sets it
        in AUTO, GUIDED, CIRCLE and POSHOLD).
    accepts_setpoints : bool
        SET_POSITION_TARGET_GLOBAL_INT depth targets are taken in this mode
        (ArduSub: GUIDED, AUTO's guided sub-mode, ALT_HOLD).
    unavailable : str
        Empty if the mode can be entered; otherwise why it never can.
    """

    number: int
    name: str
    holds_depth: bool
    needs_depth_sensor: bool = False
    needs_mission: bool = False
    guided: bool = False
    accepts_setpoints: bool = False
    unavailable: str = ""


MODE_SPECS: dict[Mode, ModeSpec] = {
    Mode.STABILIZE: ModeSpec(0, "STABILIZE", holds_depth=False),
    Mode.ACRO: ModeSpec(1, "ACRO", holds_depth=False),
    Mode.ALT_HOLD: ModeSpec(2, "ALT_HOLD", holds_depth=True, needs_depth_sensor=True,
                            accepts_setpoints=True),
    Mode.AUTO: ModeSpec(3, "AUTO", holds_depth=True, needs_depth_sensor=True,
                        needs_mission=True, guided=True),
    Mode.GUIDED: ModeSpec(4, "GUIDED", holds_depth=True, needs_depth_sensor=True,
                          guided=True, accepts_setpoints=True),
    Mode.CIRCLE: ModeSpec(7, "CIRCLE", holds_depth=True, needs_depth_sensor=True, guided=True),
    Mode.SURFACE: ModeSpec(9, "SURFACE", holds_depth=True, needs_depth_sensor=True),
    Mode.POSHOLD: ModeSpec(16, "POSHOLD", holds_depth=True, needs_depth_sensor=True,
                           guided=True),
    Mode.MANUAL: ModeSpec(19, "MANUAL", holds_depth=False),
    Mode.MOTOR_DETECT: ModeSpec(
        20, "MOTOR_DETECT", holds_depth=False,
        unavailable="it probes thruster directions; this vehicle has planes, no thrusters",
    ),
}

#: ArduPilot's "force" magic for COMMAND_LONG 400 param2 (arm: 2989, disarm: 21196).
ARM_FORCE_MAGIC: frozenset[int] = frozenset({2989, 21196})

#: ARMING_CHECK bit meaning "every check" (ArduPilot ``AP_Arming::ARMING_CHECK_ALL``).
ARMING_CHECK_ALL = 1


def mode_from_name(name: str) -> Mode:
    """Parse an ArduSub mode name (case-insensitive) or number into a :class:`Mode`.

    Raises
    ------
    ConfigError
        If ``name`` is neither a known mode name nor a known mode number.
    """
    text = name.strip().upper()
    try:
        return Mode[text]
    except KeyError:
        pass
    try:
        return Mode(int(text))
    except ValueError:
        valid = ", ".join(f"{m.name} ({m.value})" for m in Mode)
        raise ConfigError(f"unknown ArduSub mode {name!r}; valid: {valid}") from None


@dataclass(frozen=True)
class VehicleFacts:
    """What the rules need to know about the vehicle at the moment of a request.

    Attributes
    ----------
    mode : int
        Current mode number.
    armed : bool
        Currently armed.
    depth_sensor_ok : bool
        A valid, plausible depth measurement exists.
    depth_m : float
        Current depth [m, positive down] (NaN if unknown).
    sim_link_ok : bool
        Sensor messages from the simulator are arriving.
    mission_items : int
        Mission items stored, home item 0 included.
    failsafes : tuple[str, ...]
        Names of active failsafes.
    arming_check : int
        ARMING_CHECK bitmask (0 = none, 1 = all; other bits as in ArduPilot:
        2 baro/depth, 16 INS/simulator, 32 parameters, 64 RC/pilot input).
    max_depth_m : float
        Depth limit [m] (parameter); arming below it is refused.
    pilot_neutral : bool
        The pilot's forward and heave inputs are centred (or stale).
    params_error : str
        Empty if the controller parameters are consistent, else why not.
    """

    mode: int
    armed: bool
    depth_sensor_ok: bool
    depth_m: float
    sim_link_ok: bool = True
    mission_items: int = 0
    failsafes: tuple[str, ...] = ()
    arming_check: int = ARMING_CHECK_ALL
    max_depth_m: float = math.inf
    pilot_neutral: bool = True
    params_error: str = ""


@dataclass(frozen=True)
class Decision:
    """Outcome of a request: ``allowed``, the MAV_RESULT to ACK with, and why."""

    allowed: bool
    result: int
    reason: str = ""


@dataclass(frozen=True)
class PrearmCheck:
    """One pre-arm check: its ARMING_CHECK bit, a predicate and a reason builder.

    ``bit`` 0 means "enabled whenever ARMING_CHECK is non-zero".
    """

    name: str
    bit: int
    passes: Callable[[VehicleFacts], bool]
    reason: Callable[[VehicleFacts], str]


PREARM_CHECKS: tuple[PrearmCheck, ...] = (
    PrearmCheck("depth_sensor", 2, lambda f: f.depth_sensor_ok and math.isfinite(f.depth_m),
                lambda f: "Depth sensor not healthy"),
    PrearmCheck("simulator", 16, lambda f: f.sim_link_ok,
                lambda f: "No data from simulator link"),
    PrearmCheck("depth_limit", 2,
                lambda f: not math.isfinite(f.depth_m) or f.depth_m <= f.max_depth_m,
                lambda f: f"Depth {f.depth_m:.1f} m beyond limit {f.max_depth_m:.1f} m"),
    PrearmCheck("parameters", 32, lambda f: not f.params_error,
                lambda f: f"Parameters: {f.params_error}"),
    PrearmCheck("pilot_input", 64, lambda f: f.pilot_neutral,
                lambda f: "Pilot throttle/heave not neutral"),
    PrearmCheck("failsafe", 0, lambda f: not f.failsafes,
                lambda f: "Failsafe active: " + ", ".join(f.failsafes)),
)


def prearm_failures(facts: VehicleFacts) -> list[str]:
    """Reasons (``"PreArm: ..."``) of every enabled pre-arm check that fails; empty if ready."""
    mask = facts.arming_check
    out: list[str] = []
    for check in PREARM_CHECKS:
        enabled = mask != 0 and (check.bit == 0 or bool(mask & (ARMING_CHECK_ALL | check.bit)))
        if enabled and not check.passes(facts):
            out.append("PreArm: " + check.reason(facts))
    return out


def check_arm(facts: VehicleFacts, *, force: bool = False) -> Decision:
    """May the vehicle arm? ``force`` (param2 = 2989) skips the pre-arm checks.

    Already armed -> ACCEPTED (ArduPilot answers a repeated arm the same way).
    """
    if facts.armed:
        return Decision(True, _ACCEPTED, "already armed")
    current = _as_mode(facts.mode)
    spec = MODE_SPECS[current] if current is not None else None
    if spec is not None and spec.unavailable:
        return Decision(False, _FAILED, f"Arm: mode {spec.name} unavailable")
    if not force:
        failures = prearm_failures(facts)
        if failures:
            return Decision(False, _FAILED, failures[0])
    return Decision(True, _ACCEPTED, "Arming motors")


def check_disarm(facts: VehicleFacts, *, force: bool = False) -> Decision:
    """May the vehicle disarm? Always yes on ArduSub (a sub can always stop its motors)."""
    del force
    if not facts.armed:
        return Decision(True, _ACCEPTED, "already disarmed")
    return Decision(True, _ACCEPTED, "Disarming motors")


def check_mode_change(target: int, facts: VehicleFacts) -> Decision:
    """May the vehicle switch to mode number ``target``?

    Returns FAILED for an unknown number, a mode this vehicle can never enter
    and a requirement (depth sensor, mission) not met, as ArduPilot's
    ``_set_mode_common`` (GCS_Common.cpp) answers every refused mode change; and
    ACCEPTED otherwise (also when already in ``target``).
    """
    mode = _as_mode(target)
    if mode is None:
        valid = ", ".join(f"{m.value} {m.name}" for m in Mode if not MODE_SPECS[m].unavailable)
        return Decision(False, _FAILED, f"Unknown mode {target}; valid: {valid}")
    spec = MODE_SPECS[mode]
    if spec.unavailable:
        return Decision(False, _FAILED, f"Mode {spec.name} refused: {spec.unavailable}")
    if spec.needs_depth_sensor and not (facts.depth_sensor_ok and math.isfinite(facts.depth_m)):
        return Decision(False, _FAILED,
                        f"Mode change to {spec.name} failed: depth sensor not ready")
    if spec.needs_mission and facts.mission_items < 2:
        return Decision(False, _FAILED,
                        f"Mode change to {spec.name} failed: no mission (need items after home)")
    return Decision(True, _ACCEPTED, f"Mode {spec.name}")


def _as_mode(number: int | float) -> Mode | None:
    try:
        as_int = int(number)
    except (ValueError, OverflowError):
        return None
    if as_int != number:
        return None
    try:
        return Mode(as_int)
    except ValueError:
        return None
