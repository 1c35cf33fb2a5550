"""When an auto-tune (issue 18) may start and when it must stop, sans IO.

:func:`start_refusal` is the rule for ``MAV_CMD_DO_AUTOTUNE_ENABLE`` param1 = 1 (armed, in
ALT_HOLD, a depth, no failsafe; the ground-station side asks it);
:func:`stop_reason` the rule the experiment checks at every control update
(:meth:`ipi_mav.autopilot.autotune.AutotuneSession.update`): disarmed, a mode other
than ALT_HOLD, a failsafe latch, no depth, or **pilot input**.

Pilot input: fresh input (younger than ``FS_PILOT_TIMEOUT``) out of its dead zone on a
stick that ALT_HOLD flies: yaw (a turn), forward (the speed target, and Kp scales with
the speed), throttle (the depth target), by the rules the control side flies them
(:func:`ipi_mav.autopilot.pilot.held_stick`). Each changes what the experiment measures
under it, so the identified Kp and d would be wrong. ArduCopter's auto-tune
(libraries/AC_AutoTune/AC_AutoTune.cpp, ``AC_AutoTune::run``) counts the same sticks
(roll/pitch, yaw rate, climb rate, each after its dead zone), flies the pilot with the
original gains while they are out, and 500 ms (``AUTOTUNE_PILOT_OVERRIDE_TIMEOUT_MS``)
after they are centred restarts the test in progress from its beginning
(``step = WAITING_FOR_LEVEL``), keeping only the tests already completed; once the tune
has succeeded (``mode == SUCCESS``) the sticks change nothing. This experiment is one
test (trim + doublet or relay, minutes long) with nothing completed before the fit, so
restarting it is starting over: here the input ends it (``Autotune: failed: pilot
input: yaw +0.50``) and the gains stay exactly as they were (they are only
written when a result is applied); a stick moved after ``done`` changes nothing.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

from ipi_mav.autopilot.intent import ControlKind, Intent
from ipi_mav.autopilot.modes import Mode
from ipi_mav.autopilot.pilot import Sticks, held_stick

__all__ = ["start_refusal", "stop_reason"]


def start_refusal(intent: Intent, failsafes: Mapping[str, str], depth_ok: bool,
                  manual: Sticks | None = None, now_s: float = math.nan) -> str:
    """Why an auto-tune cannot start now ("" if it can): armed, ALT_HOLD, a depth, no
    failsafe, and no stick held by the pilot (``manual`` at sim time ``now_s`` [s]; the
    rule that would end the experiment at its first update, :func:`stop_reason`, refuses
    it up front instead)."""
    if not intent.armed:
        return "not armed"
    if intent.mode != Mode.ALT_HOLD:
        return f"ALT_HOLD only (mode {intent.mode.name})"
    if failsafes:
        return f"failsafe {next(iter(failsafes))} active"
    if not depth_ok or intent.depth_target_m is None:
        return "no depth"
    stick = "" if manual is None else held_stick(manual, intent.mode, now_s)
    return f"pilot input: {stick}" if stick else ""


def stop_reason(intent: Intent, failsafes: Mapping[str, str], depth_m: float,
                manual: Sticks | None, now_s: float) -> str:
    """Why the experiment cannot go on under this intent, depth [m] and the pilot's
    ``manual`` inputs (None: no pilot) at sim time ``now_s`` [s] ("" if it can)."""
    if not intent.armed:
        return "disarmed"
    if intent.mode != Mode.ALT_HOLD:
        return f"mode changed to {intent.mode.name}"
    if failsafes:
        name, text = next(iter(failsafes.items()))
        return f"failsafe {name}: {text}"
    if intent.control_kind() is not ControlKind.DEPTH_HOLD or not math.isfinite(depth_m):
        return "no depth to hold"
    stick = "" if manual is None else held_stick(manual, intent.mode, now_s)
    return f"pilot input: {stick}" if stick else ""
