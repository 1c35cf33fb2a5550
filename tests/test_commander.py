"""The commander, pure: decisions, events, the one hold-depth rule, latches, the snapshot."""

from __future__ import annotations

import dataclasses
import math

import pytest

from ipi_mav.autopilot.commander import (
    ArmingChanged,
    ArmRefused,
    Commander,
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
from ipi_mav.autopilot.modes import Mode, VehicleFacts
from ipi_mav.autopilot.param_table import param_or_default
from ipi_mav.autopilot.schedule import parse_depth_steps

MAV_RESULT_ACCEPTED, MAV_RESULT_DENIED, MAV_RESULT_FAILED = 0, 2, 4


def make(params: dict[str, float] | None = None, **kw: object) -> tuple[Commander, list[Event]]:
    values = dict(params or {})
    cmd = Commander(param=lambda name: param_or_default(values, name),
                    **kw)  # type: ignore[arg-type]
    events: list[Event] = []
    cmd.subscribe(events.append)
    return cmd, events


def facts(cmd: Commander, depth_m: float = 12.0, **kw: object) -> VehicleFacts:
    base: dict[str, object] = dict(mode=int(cmd.mode), armed=cmd.armed, depth_sensor_ok=True,
                                   depth_m=depth_m, mission_items=0)
    base.update(kw)
    return VehicleFacts(**base)  # type: ignore[arg-type]


def test_mode_change_decisions_and_events() -> None:
    cmd, events = make()
    d = cmd.set_mode(int(Mode.GUIDED), facts(cmd))
    assert d.allowed and d.result == MAV_RESULT_ACCEPTED
    assert events == [ModeChanged(Mode.GUIDED, Mode.MANUAL, "")]
    assert cmd.intent().depth_target_m == 12.0
    events.clear()
    assert cmd.set_mode(int(Mode.GUIDED), facts(cmd)).allowed and events == []  # no change
    unknown = cmd.set_mode(5, facts(cmd))
    assert not unknown.allowed and unknown.result == MAV_RESULT_FAILED  # GCS_Common.cpp
    no_sensor = cmd.set_mode(int(Mode.ALT_HOLD), facts(cmd, depth_sensor_ok=False))
    assert no_sensor.result == MAV_RESULT_FAILED and "depth sensor" in no_sensor.reason
    no_mission = cmd.set_mode(int(Mode.AUTO), facts(cmd))
    assert no_mission.result == MAV_RESULT_FAILED
    assert [type(e) for e in events] == [ModeRefused, ModeRefused, ModeRefused]
    assert cmd.mode == Mode.GUIDED  # a refusal changes nothing


def test_arm_refused_then_accepted_and_disarm_events() -> None:
    cmd, events = make(mode=Mode.ALT_HOLD)
    refused = cmd.arm(facts(cmd, failsafes=("gcs",)))
    assert not refused.allowed and refused.reason.startswith("PreArm:")
    assert events == [ArmRefused(refused)] and not cmd.armed
    forced = cmd.arm(facts(cmd, failsafes=("gcs",)), force=True)
    assert forced.allowed and cmd.armed
    assert ArmingChanged(True, "Arming motors (forced)") in events
    events.clear()
    assert cmd.disarm(facts(cmd)).allowed and not cmd.armed
    assert events == [ArmingChanged(False, "Disarming motors")]


@pytest.mark.parametrize("how", ["mode entry", "arming", "first depth", "mission start"])
def test_the_one_hold_depth_rule(how: str) -> None:
    """Every path that holds the current depth holds it alike: clamped to 0..FS_DEPTH_MAX."""
    for depth, held in ((12.5, 12.5), (-0.3, 0.0), (150.0, 100.0), (math.nan, None)):
        if how == "mode entry":
            cmd, _ = make()
            cmd.force_mode(Mode.ALT_HOLD, depth_m=depth)
        elif how == "arming":
            cmd, _ = make(mode=Mode.POSHOLD)
            cmd.arm(facts(cmd, depth_m=depth), force=True)
        elif how == "first depth":
            cmd, _ = make(mode=Mode.ALT_HOLD, armed=True)
            cmd.advance(0.0, depth)
        else:
            cmd, _ = make(mode=Mode.AUTO, armed=True, depth_target_m=3.0)
            cmd.hold_depth_target(depth)
        assert cmd.intent().depth_target_m == held, (how, depth)


def test_surface_and_non_holding_modes_and_the_schedule() -> None:
    cmd, _ = make({"SURFACE_DEPTH": -50.0}, mode=Mode.ALT_HOLD, armed=True, depth_target_m=8.0)
    cmd.force_mode(Mode.SURFACE, depth_m=8.0)
    assert cmd.intent().depth_target_m == 0.5
    cmd.force_mode(Mode.MANUAL)
    assert cmd.intent().depth_target_m is None
    cmd.force_mode(Mode.ALT_HOLD, depth_m=4.0)
    cmd.set_schedule(parse_depth_steps("10:20,20:30"))
    assert cmd.advance(5.0, 4.0).depth_target_m == 4.0  # before the first step: held
    assert cmd.advance(12.0, 4.0).depth_target_m == 20.0
    assert cmd.advance(25.0, 4.0).depth_target_m == 30.0


def test_targets_are_checked_and_moved_within_limits() -> None:
    cmd, events = make({"FS_DEPTH_MAX": 50.0}, mode=Mode.GUIDED, armed=True, depth_target_m=10.0)
    assert cmd.set_depth_target(60.0) == "60.0 m > FS_DEPTH_MAX 50"
    assert cmd.set_depth_target(-1.0) == "1.0 m above surface"
    assert cmd.set_depth_target(math.inf) == "depth not finite"
    assert cmd.intent().depth_target_m == 10.0 and events == []
    assert cmd.set_depth_target(20.0) == ""
    cmd.move_depth_target(45.0)
    assert cmd.intent().depth_target_m == 50.0
    cmd.set_heading_target(1.0)
    cmd.set_speed_target(0.5)
    assert events == [TargetChanged("depth_target_m", 20.0), TargetChanged("depth_target_m", 50.0),
                      TargetChanged("heading_target_rad", 1.0),
                      TargetChanged("speed_target_m_s", 0.5)]


def test_a_failsafe_latch_and_the_open_loop_surfacing() -> None:
    cmd, events = make(mode=Mode.ALT_HOLD, armed=True, depth_target_m=30.0)
    cmd.latch_failsafe("depth_sensor", "Depth sensor error!", 0)
    assert dict(cmd.failsafes) == {"depth_sensor": "Depth sensor error!"}
    with pytest.raises(TypeError):
        cmd.failsafes["x"] = "y"  # type: ignore[index]  # read-only: only the commander writes
    cmd.begin_open_loop_surface()
    it = cmd.intent()
    assert it.mode == Mode.SURFACE and it.open_loop_surface
    assert it.control_kind() is ControlKind.OPEN_LOOP_SURFACE
    cmd.end_open_loop_surface()
    cmd.clear_failsafe("depth_sensor", "Depth sensor plausible again")
    assert not cmd.failsafes and cmd.intent().control_kind() is ControlKind.DEPTH_HOLD
    assert [type(e) for e in events] == [FailsafeLatched, ModeChanged, FailsafeCleared]
    cmd.post_status(4, "hello")
    assert events[-1] == StatusText(4, "hello")


def test_a_failsafe_mode_request_obeys_the_rules() -> None:
    cmd, events = make(mode=Mode.GUIDED, armed=True, depth_target_m=10.0)
    d = cmd.request_mode(Mode.ALT_HOLD, "GCS failsafe", depth_m=math.nan, depth_sensor_ok=False)
    assert not d.allowed and cmd.mode == Mode.GUIDED and isinstance(events[-1], ModeRefused)
    d = cmd.request_mode(Mode.SURFACE, "depth limit", depth_m=101.0, depth_sensor_ok=True)
    assert d.allowed and events[-1:] == [ModeChanged(Mode.SURFACE, Mode.GUIDED, "depth limit")]


def test_the_snapshot_is_immutable_and_new_after_a_change() -> None:
    cmd, _ = make(mode=Mode.ALT_HOLD, armed=True, depth_target_m=5.0)
    before = cmd.intent()
    assert cmd.intent() is before  # nothing changed: the same object
    with pytest.raises(dataclasses.FrozenInstanceError):
        before.depth_target_m = 7.0  # type: ignore[misc]
    cmd.set_depth_target(7.0)
    after = cmd.intent()
    assert after is not before and before.depth_target_m == 5.0 and after.depth_target_m == 7.0
    assert isinstance(after, Intent) and after == dataclasses.replace(before, depth_target_m=7.0)
