"""ArduSub mode table, mode-change and arming rules (ipi_mav.autopilot.modes) and the seam's
control kinds."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest
from pymavlink import mavutil

from ipi_mav.autopilot.commander import ModeChanged, StatusText
from ipi_mav.autopilot.modes import (
    MODE_SPECS,
    PREARM_CHECKS,
    Mode,
    VehicleFacts,
    check_arm,
    check_disarm,
    check_mode_change,
    mode_from_name,
    prearm_failures,
)
from ipi_mav.autopilot.vehicle_state import (
    DEPTH_HOLD_MODES,
    ControlKind,
    ManualInputs,
    VehicleState,
)
from ipi_mav.errors import ConfigError

ACCEPTED, DENIED, FAILED = 0, 2, 4


def ready(**changes: object) -> VehicleFacts:
    base: dict[str, object] = dict(mode=int(Mode.MANUAL), armed=False, depth_sensor_ok=True,
                                   depth_m=3.0, mission_items=0, max_depth_m=100.0)
    base.update(changes)
    return VehicleFacts(**base)  # type: ignore[arg-type]


def test_mode_numbers_are_the_ones_pymavlink_and_mavproxy_know() -> None:
    # pymavlink's ArduSub table drives MAVProxy's `mode NAME` and dronekit's VehicleMode.
    assert dict(mavutil.mode_mapping_sub) == {
        m.value: m.name for m in Mode if m is not Mode.MOTOR_DETECT}
    assert Mode.MOTOR_DETECT == 20
    for mode, spec in MODE_SPECS.items():
        assert spec.number == mode.value and spec.name == mode.name


def test_mode_from_name_accepts_names_and_numbers_and_refuses_the_rest() -> None:
    assert mode_from_name("alt_hold") is Mode.ALT_HOLD
    assert mode_from_name(" 19 ") is Mode.MANUAL
    with pytest.raises(ConfigError, match=r"unknown ArduSub mode 'LOITER'.*ALT_HOLD \(2\)"):
        mode_from_name("LOITER")
    with pytest.raises(ConfigError):
        mode_from_name("5")


def test_unknown_mode_number_is_failed_with_the_valid_list() -> None:
    # ArduPilot's _set_mode_common (libraries/GCS_MAVLink/GCS_Common.cpp) answers FAILED
    # whenever set_mode refuses, an unknown mode number included.
    for bad in (5, 6, 99, -1, 2.5):
        d = check_mode_change(bad, ready())  # type: ignore[arg-type]
        assert (d.allowed, d.result) == (False, FAILED)
        assert "Unknown mode" in d.reason and "2 ALT_HOLD" in d.reason


def test_motor_detect_is_failed_with_the_reason() -> None:
    d = check_mode_change(20, ready())
    assert (d.allowed, d.result) == (False, FAILED)
    assert "thruster" in d.reason


@pytest.mark.parametrize("mode", [m for m in Mode if MODE_SPECS[m].needs_depth_sensor])
def test_depth_modes_fail_without_a_depth_sensor(mode: Mode) -> None:
    d = check_mode_change(int(mode), ready(depth_sensor_ok=False, mission_items=3))
    assert (d.allowed, d.result) == (False, FAILED)
    assert "depth sensor" in d.reason
    d = check_mode_change(int(mode), ready(depth_m=math.nan, mission_items=3))
    assert not d.allowed


def test_auto_needs_a_waypoint_after_home() -> None:
    assert check_mode_change(int(Mode.AUTO), ready(mission_items=1)).result == FAILED
    assert check_mode_change(int(Mode.AUTO), ready(mission_items=2)).allowed


@pytest.mark.parametrize("mode", [Mode.MANUAL, Mode.STABILIZE, Mode.ACRO])
def test_manual_modes_need_nothing(mode: Mode) -> None:
    d = check_mode_change(int(mode), ready(depth_sensor_ok=False, depth_m=math.nan))
    assert (d.allowed, d.result) == (True, ACCEPTED)


CASES = {
    "depth_sensor": dict(depth_sensor_ok=False),
    "simulator": dict(sim_link_ok=False),
    "depth_limit": dict(depth_m=120.0),
    "parameters": dict(params_error="IPI_KP must be non-zero"),
    "pilot_input": dict(pilot_neutral=False),
    "failsafe": dict(failsafes=("gcs",)),
}


def test_every_prearm_check_has_a_case() -> None:
    assert {c.name for c in PREARM_CHECKS} == set(CASES)


@pytest.mark.parametrize("name", sorted(CASES))
def test_each_prearm_check_refuses_arming_and_says_why(name: str) -> None:
    facts = ready(**CASES[name])
    d = check_arm(facts)
    assert (d.allowed, d.result) == (False, FAILED)
    assert d.reason.startswith("PreArm: ")
    assert len(d.reason) <= 50 or name == "parameters"  # one STATUSTEXT chunk
    assert check_arm(facts, force=True).allowed  # force skips the checks
    assert check_arm(ready(arming_check=0, **CASES[name])).allowed  # ARMING_CHECK=0: none


def test_arming_check_bits_select_checks() -> None:
    pilot = ready(pilot_neutral=False, arming_check=2)  # only depth checks
    assert check_arm(pilot).allowed
    assert not check_arm(ready(pilot_neutral=False, arming_check=64)).allowed
    assert not check_arm(ready(depth_sensor_ok=False, arming_check=2)).allowed
    # The failsafe check runs whenever any check is enabled.
    assert not check_arm(ready(failsafes=("sim",), arming_check=64)).allowed
    assert prearm_failures(ready()) == []
    assert len(prearm_failures(ready(pilot_neutral=False, sim_link_ok=False))) == 2


def test_arm_and_disarm_when_already_there_are_accepted() -> None:
    assert check_arm(ready(armed=True, depth_sensor_ok=False)).result == ACCEPTED
    assert check_disarm(ready(armed=False)).result == ACCEPTED
    assert check_disarm(ready(armed=True, failsafes=("x",))).allowed


def test_depth_hold_modes_and_control_kind() -> None:
    assert {m.name for m in DEPTH_HOLD_MODES} == {
        "ALT_HOLD", "AUTO", "GUIDED", "CIRCLE", "SURFACE", "POSHOLD"}
    st = VehicleState()
    assert (st.mode, st.armed) == (Mode.MANUAL, False)  # ArduSub's power-on state
    assert st.control_kind() is ControlKind.NEUTRAL
    it = st.intent()  # the intent is an immutable snapshot; its kind is a pure function
    it = replace(it, armed=True)
    assert it.control_kind() is ControlKind.MANUAL
    it = replace(it, mode=Mode.ACRO)
    assert it.control_kind() is ControlKind.MANUAL
    it = replace(it, mode=Mode.STABILIZE)
    assert it.control_kind() is ControlKind.STABILIZE
    it = replace(it, mode=Mode.ALT_HOLD)
    assert it.control_kind() is ControlKind.STABILIZE  # no target yet: never fly None
    it = replace(it, depth_target_m=math.nan)
    assert it.control_kind() is ControlKind.STABILIZE
    it = replace(it, depth_target_m=4.0)
    assert it.control_kind() is ControlKind.DEPTH_HOLD
    it = replace(it, armed=False)
    assert it.control_kind() is ControlKind.NEUTRAL
    st.commander.force_armed(True)  # and the state's kind is its commander's intent's
    assert st.control_kind() is ControlKind.MANUAL


def test_manual_inputs_go_neutral_when_stale() -> None:
    m = ManualInputs(forward=0.5, heave=-0.2, time_s=10.0, stale_after_s=3.0)
    assert m.effective(12.9).forward == 0.5
    late = m.effective(13.5)
    assert (late.forward, late.heave, late.time_s) == (0.0, 0.0, 10.0)
    assert not ManualInputs().is_fresh(0.0)


def test_state_param_accessor_and_outboxes() -> None:
    st = VehicleState(params={"IPI_ZETA": 0.7})
    assert st.param("IPI_ZETA") == 0.7
    assert st.param("NOPE", 1.5) == 1.5
    with pytest.raises(KeyError, match="IPI_ZETA"):
        st.param("NOPE")
    events: list[object] = []
    st.commander.subscribe(events.append)
    st.post_status(4, "hello")
    st.commander.request_mode(Mode.SURFACE, "failsafe", depth_m=5.0, depth_sensor_ok=True)
    assert events[0] == StatusText(4, "hello")
    assert events[1] == ModeChanged(Mode.SURFACE, Mode.MANUAL, "failsafe")
    assert st.mode == Mode.SURFACE
