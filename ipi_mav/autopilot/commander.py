"""The one writer of the vehicle's intent: mode, arming, targets and failsafe latches.

Everything that *decides* what the vehicle should do goes through a
:class:`Commander`: the ground-station core (mode changes, arming, setpoints,
missions, the pilot's heave stick), the failsafes (a mode to fly, a disarm, a
latch), the scripted depth schedule (``--depth-steps``). Nobody else assigns
the mode, the arming state, a target or a latch.

* **Decisions.** Each request returns a :class:`ipi_mav.autopilot.modes.Decision`
  (allowed, the MAV_RESULT to ACK with, and why) or, for a target, the refusal
  reason (``""`` = accepted). The rules themselves are the tables of
  :mod:`ipi_mav.autopilot.modes`; this module only applies them.
* **Events** (:mod:`ipi_mav.autopilot.intent`). Each change is announced to the
  listeners (:meth:`Commander.subscribe`) as a small frozen event:
  :class:`ModeChanged`, :class:`ModeRefused`, :class:`ArmingChanged`,
  :class:`ArmRefused`, :class:`TargetChanged`, :class:`FailsafeLatched`,
  :class:`FailsafeCleared`, :class:`StatusText`. The ground-station core turns them
  into STATUSTEXT and mission actions instead of polling for changes.
* **The snapshot.** :meth:`Commander.intent` returns a frozen :class:`Intent`;
  the control side (:class:`ipi_mav.autopilot.core.AutopilotCore`) receives one per
  control update from :meth:`Commander.advance` and never writes it.

Entry into a depth-holding mode holds the current depth (ArduSub's ALT_HOLD),
and that rule lives in one place, ``Commander._hold`` (used on mode entry, on arming,
on the first depth of a scripted run and on a mission start). SURFACE
holds ``SURFACE_DEPTH``; the modes that hold no depth drop the target.

**A failsafe-commanded mode holds** (as ArduSub): a mode a failsafe asked for
(:meth:`Commander.request_mode`, :meth:`Commander.begin_open_loop_surface`) keeps
its depth target against the scripted schedule, missions, setpoints and the
pilot's heave stick until a ground station changes the mode
(:meth:`Commander.set_mode`), which clears the hold (:attr:`Commander.held_by`).

Sans-IO: no sockets, no clocks; times are sim-time seconds passed in.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import replace
from types import MappingProxyType

from ipi_mav.autopilot.intent import (
    DEPTH_HOLD_MODES,
    ArmingChanged,
    ArmRefused,
    ControlKind,
    Event,
    FailsafeCleared,
    FailsafeLatched,
    Intent,
    ModeChanged,
    ModeRefused,
    StatusText,
    TargetChanged,
)
from ipi_mav.autopilot.modes import (
    MODE_SPECS,
    Decision,
    Mode,
    VehicleFacts,
    check_arm,
    check_disarm,
    check_mode_change,
)
from ipi_mav.autopilot.schedule import DepthSchedule, SpeedSchedule

__all__ = [
    "DEPTH_HOLD_MODES",
    "ArmRefused",
    "ArmingChanged",
    "Commander",
    "ControlKind",
    "Event",
    "FailsafeCleared",
    "FailsafeLatched",
    "Intent",
    "ModeChanged",
    "ModeRefused",
    "StatusText",
    "TargetChanged",
]

#: Modes where arming engages a depth hold on the current depth (GUIDED only without a target).
_ARM_HOLDS = frozenset({Mode.ALT_HOLD, Mode.POSHOLD, Mode.CIRCLE, Mode.AUTO})


class Commander:
    """The single writer of mode, arming, targets and failsafe latches (module docstring).

    Parameters
    ----------
    mode, armed, depth_target_m, heading_target_rad, speed_target_m_s
        The initial intent (ArduSub's power-on default: MANUAL, disarmed, no targets).
    param
        ``param(name) -> value`` of a parameter (``FS_DEPTH_MAX``, ``SURFACE_DEPTH``),
        defaults included (:func:`ipi_mav.autopilot.params.param_or_default`).
    """

    def __init__(self, *, mode: Mode = Mode.MANUAL, armed: bool = False,
                 depth_target_m: float | None = None,
                 heading_target_rad: float | None = None,
                 speed_target_m_s: float | None = None,
                 param: Callable[[str], float]) -> None:
        self._param = param
        self._intent = Intent(mode=Mode(mode), armed=bool(armed), depth_target_m=depth_target_m,
                              heading_target_rad=heading_target_rad,
                              speed_target_m_s=speed_target_m_s)
        self._latches: dict[str, str] = {}
        self._listeners: list[Callable[[Event], None]] = []
        self._schedule: DepthSchedule | None = None
        self._speed_schedule: SpeedSchedule | None = None
        self._held_by = ""
        #: Read-only view of the active failsafes (name -> reason).
        self.failsafes: Mapping[str, str] = MappingProxyType(self._latches)

    # ------------------------------------------------------------------ reading
    def intent(self) -> Intent:
        """The current intent (immutable; a new object after every change)."""
        return self._intent

    @property
    def mode(self) -> Mode:
        """Current mode."""
        return self._intent.mode

    @property
    def armed(self) -> bool:
        """Motors armed."""
        return self._intent.armed

    def subscribe(self, listener: Callable[[Event], None]) -> None:
        """Call ``listener(event)`` for every event from now on."""
        self._listeners.append(listener)

    # ------------------------------------------------------------------ modes
    @property
    def held_by(self) -> str:
        """The failsafe whose commanded mode holds the targets ("" if none; module docstring)."""
        return self._held_by

    def set_mode(self, target: int, facts: VehicleFacts, *, reason: str = "") -> Decision:
        """Switch to mode number ``target`` if the rules allow it (:func:`check_mode_change`).

        A ground station's mode change: an allowed one also clears a failsafe's hold.
        ``facts.depth_m`` is the current depth, held when the new mode holds depth.
        Emits :class:`ModeChanged` (only if the mode changes) or :class:`ModeRefused`.
        """
        decision = self._change_mode(target, facts, reason)
        if decision.allowed:
            self._held_by = ""
        return decision

    def _change_mode(self, target: int, facts: VehicleFacts, reason: str) -> Decision:
        decision = check_mode_change(target, facts)
        if not decision.allowed:
            self._emit(ModeRefused(int(target), decision))
            return decision
        self._enter(Mode(target), facts.depth_m, reason)
        return decision

    def request_mode(self, mode: Mode, reason: str, *, depth_m: float,
                     depth_sensor_ok: bool) -> Decision:
        """A mode asked for by the control side (a failsafe), under the same rules.

        The rules for the modes a failsafe asks for (ALT_HOLD, SURFACE, MANUAL) need
        only the depth sensor; ``depth_m`` is the current depth (NaN if unknown).
        An allowed request holds the mode's target until a ground station changes
        the mode (:attr:`held_by`).
        """
        facts = VehicleFacts(mode=int(self._intent.mode), armed=self._intent.armed,
                             depth_sensor_ok=depth_sensor_ok, depth_m=depth_m)
        decision = self._change_mode(int(mode), facts, reason)
        if decision.allowed:
            self._held_by = reason or "failsafe"
        return decision

    def force_mode(self, mode: Mode, *, depth_m: float = math.nan, reason: str = "") -> None:
        """Switch to ``mode`` without the rules (a failsafe's emergency action, tests)."""
        self._enter(Mode(mode), depth_m, reason)

    def begin_open_loop_surface(self) -> None:
        """The depth-sensor failsafe (``FS_PRESS_ACTION`` = 2): SURFACE, flown open loop.

        SURFACE needs a depth sensor when a pilot asks for it; the failsafe sets it
        directly (announced like any mode change) and sets ``open_loop_surface``.
        """
        self._replace(open_loop_surface=True)
        self._enter(Mode.SURFACE, math.nan, "")
        self._held_by = "depth sensor failsafe"

    def end_open_loop_surface(self) -> None:
        """The depth sensor is plausible again: SURFACE (if still in it) continues closed loop."""
        self._replace(open_loop_surface=False)

    def _enter(self, mode: Mode, depth_m: float, reason: str) -> None:
        previous = self._intent.mode
        if mode == previous:
            return
        if mode == Mode.SURFACE:
            target: float | None = self.surface_depth_m()
        elif MODE_SPECS[mode].holds_depth:
            target = self._hold(depth_m)
        else:
            target = None
        self._replace(mode=mode, depth_target_m=target)
        self._emit(ModeChanged(mode, previous, reason))

    # ------------------------------------------------------------------ arming
    def arm(self, facts: VehicleFacts, *, force: bool = False) -> Decision:
        """Arm if the pre-arm checks pass (``force``: skip them); a depth hold engages.

        Emits :class:`ArmingChanged` ("Arming motors") or :class:`ArmRefused`.
        """
        decision = check_arm(facts, force=force)
        if not decision.allowed:
            self._emit(ArmRefused(decision))
            return decision
        if not self._intent.armed:
            mode = self._intent.mode
            target = self._intent.depth_target_m
            if mode in _ARM_HOLDS or (mode == Mode.GUIDED and target is None):
                target = self._hold(facts.depth_m)
            self._replace(armed=True, depth_target_m=target)
            self._emit(ArmingChanged(True, "Arming motors" + (" (forced)" if force else "")))
        return decision

    def disarm(self, facts: VehicleFacts, *, force: bool = False) -> Decision:
        """Disarm (always allowed on ArduSub); emits :class:`ArmingChanged` ("Disarming motors")."""
        decision = check_disarm(facts, force=force)
        if decision.allowed and self._intent.armed:
            self._replace(armed=False)
            self._emit(ArmingChanged(False, "Disarming motors"))
        return decision

    def force_armed(self, armed: bool) -> None:
        """Arm or disarm without the rules (the GCS failsafe's disarm): "Armed" / "Disarmed"."""
        if bool(armed) != self._intent.armed:
            self._replace(armed=bool(armed))
            self._emit(ArmingChanged(bool(armed), "Armed" if armed else "Disarmed"))

    # ------------------------------------------------------------------ targets
    def depth_refusal(self, depth_m: float) -> str:
        """Empty if ``depth_m`` [m, down] may be flown, else why not (finite, 0..FS_DEPTH_MAX)."""
        if not math.isfinite(depth_m):
            return "depth not finite"
        limit = self._param("FS_DEPTH_MAX")
        if depth_m < 0.0:
            return f"{-depth_m:.1f} m above surface"
        if depth_m > limit:
            return f"{depth_m:.1f} m > FS_DEPTH_MAX {limit:g}"
        return ""

    def set_depth_target(self, depth_m: float) -> str:
        """Hold ``depth_m`` [m, down] if it may be flown; return "" or the refusal reason.

        Refused while a failsafe holds its mode (:attr:`held_by`)."""
        if self._held_by:
            return f"{self._held_by} holds {self._intent.mode.name}: change mode to clear"
        why = self.depth_refusal(depth_m)
        if not why:
            self._target(depth_m)
        return why

    def move_depth_target(self, delta_m: float) -> None:
        """Move the depth target by ``delta_m`` [m, + = deeper], kept within 0..FS_DEPTH_MAX."""
        target = self._intent.depth_target_m
        if target is not None and not self._held_by:
            self._target(min(max(target + delta_m, 0.0), self._param("FS_DEPTH_MAX")))

    def hold_depth_target(self, depth_m: float) -> None:
        """Hold the current depth ``depth_m`` [m] (a mission start): the mode-entry rule.

        While a failsafe holds its mode, only a missing target is set (the entry rule)."""
        if self._held_by and self._intent.depth_target_m is not None:
            return
        self._target(self._hold(depth_m))

    def set_heading_target(self, heading_rad: float | None) -> None:
        """Heading target [rad] of the heading loop (None: hold the heading at engagement)."""
        if heading_rad != self._intent.heading_target_rad:
            self._replace(heading_target_rad=heading_rad)
            self._emit(TargetChanged("heading_target_rad", heading_rad))

    def set_speed_target(self, speed_m_s: float | None) -> None:
        """Speed target [m/s] of the surge loop (None: the configured cruise speed)."""
        if speed_m_s != self._intent.speed_target_m_s:
            self._replace(speed_target_m_s=speed_m_s)
            self._emit(TargetChanged("speed_target_m_s", speed_m_s))

    def set_schedule(self, schedule: DepthSchedule | None) -> None:
        """A scripted depth schedule (``--depth-steps``) that sets the target in sim time."""
        self._schedule = schedule

    def set_speed_schedule(self, schedule: SpeedSchedule | None) -> None:
        """A scripted speed schedule (``--speed-steps``) that sets the surge target in sim
        time, as DO_CHANGE_SPEED would."""
        self._speed_schedule = schedule

    def advance(self, now_s: float, depth_m: float) -> Intent:
        """The intent for the control update at sim time ``now_s`` [s], depth ``depth_m`` [m].

        Applies the time-driven rules first: the schedule's target (if any, and no
        failsafe holds its mode), the speed schedule's surge target, and the
        mode-entry rule for an armed depth-hold mode that has no target yet (a
        scripted start, or a mode entered before the first depth).
        """
        schedule = self._schedule
        if schedule is not None and not self._held_by:
            target = schedule.target_at(now_s)
            if target is not None:
                self._target(target)
        speeds = self._speed_schedule
        if speeds is not None:
            speed = speeds.target_at(now_s)
            if speed is not None:
                self.set_speed_target(speed)
        it = self._intent
        if (it.armed and it.depth_target_m is None and math.isfinite(depth_m)
                and it.mode in DEPTH_HOLD_MODES):
            self.hold_depth_target(depth_m)
        return self._intent

    def surface_depth_m(self) -> float:
        """The depth SURFACE holds [m, down]: ``-SURFACE_DEPTH`` [cm] / 100, at least 0."""
        return max(0.0, -self._param("SURFACE_DEPTH") / 100.0)

    # ------------------------------------------------------------------ failsafe latches
    def latch_failsafe(self, name: str, text: str, severity: int) -> None:
        """Failsafe ``name`` is active (``text`` says why); emits :class:`FailsafeLatched`."""
        self._latches[name] = text
        self._emit(FailsafeLatched(name, text, severity))

    def clear_failsafe(self, name: str, text: str) -> None:
        """Failsafe ``name`` cleared; emits :class:`FailsafeCleared` (``text``, INFO)."""
        self._latches.pop(name, None)
        self._emit(FailsafeCleared(name, text))

    def post_status(self, severity: int, text: str) -> None:
        """A message for the ground stations (:class:`StatusText`)."""
        self._emit(StatusText(severity, text))

    # ------------------------------------------------------------------ internals
    def _hold(self, depth_m: float) -> float | None:
        """The one "hold the current depth" rule: ``depth_m`` in 0..FS_DEPTH_MAX (None: unknown)."""
        if not math.isfinite(depth_m):
            return None
        return min(max(depth_m, 0.0), self._param("FS_DEPTH_MAX"))

    def _target(self, depth_m: float | None) -> None:
        if depth_m != self._intent.depth_target_m:
            self._replace(depth_target_m=depth_m)
            self._emit(TargetChanged("depth_target_m", depth_m))

    def _replace(self, **changes: object) -> None:
        self._intent = replace(self._intent, **changes)  # type: ignore[arg-type]

    def _emit(self, event: Event) -> None:
        for listener in self._listeners:
            listener(event)
