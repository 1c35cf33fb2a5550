"""The auto-tune and the pilot's sticks, in memory (GcsCore + AutopilotCore on an IPDT plant).

ALT_HOLD flies the pilot's yaw, forward and throttle sticks (ipi_mav/autopilot/pilot.py);
each changes what the auto-tune measures (a turn, the speed and so Kp, the depth target).
Fresh input out of its dead zone during the experiment ends it with ``Autotune: failed:
pilot input: ...`` and the gains exactly as they were; neutral, in-dead-zone or stale input
changes nothing, nor does a stick moved after ``done``. Why an abort and not ArduCopter's
pause-and-restart (libraries/AC_AutoTune/AC_AutoTune.cpp, ``AC_AutoTune::run``):
ipi_mav/autopilot/autotune_rules.py and docs/autotune.md, "The pilot's sticks".
"""

from __future__ import annotations

from typing import Any

import pytest
from gcs_harness import M, of_type
from test_autotune import ATUNE, Rig, gains, ready

from ipi_mav.autopilot.autotune import AutotunePhase
from ipi_mav.autopilot.modes import Mode
from ipi_mav.autopilot.pilot import PILOT_DEAD_ZONE, held_stick
from ipi_mav.autopilot.vehicle_state import ManualInputs


def manual(*, x: int = 0, z: int = 500, r: int = 0) -> Any:
    """MANUAL_CONTROL to system 1: ``x`` forward, ``r`` yaw (-1000..1000), ``z`` throttle
    (0..1000, 500 neutral)."""
    return M.MAVLink_manual_control_message(1, x, 0, z, r, 0)


def rc_yaw(pwm: int) -> Any:
    """RC_CHANNELS_OVERRIDE: channel 4 (yaw) at ``pwm`` us, the others released."""
    return M.MAVLink_rc_channels_override_message(1, 1, 0, 0, 0, pwm, 0, 0, 0, 0)


def phases(r: Rig) -> list[float]:
    return [m.value for m in of_type(r.sent, "NAMED_VALUE_FLOAT") if m.name == "ATUN_PH"]


@pytest.mark.parametrize(("after_s", "msg", "reason"), [
    (10.0, manual(r=500), "yaw +0.50"),  # in the trim
    (40.0, manual(r=500), "yaw +0.50"),  # in the doublet's first half
    (40.0, manual(x=600), "forward +0.60"),
    (40.0, manual(x=-300), "forward -0.30"),
    (40.0, manual(z=800), "throttle +0.60"),
    (40.0, rc_yaw(1300), "yaw -0.50"),
], ids=["yaw-trim", "yaw", "forward", "back", "throttle", "rc-yaw"])
def test_a_stick_during_the_experiment_aborts_it_and_keeps_the_gains_exactly(
        after_s: float, msg: Any, reason: str) -> None:
    r = ready(kp=0.40, dead_s=15.0)
    old, old_params = gains(r), dict(r.params.values)
    assert r.command(ATUNE, 1).result == M.MAV_RESULT_ACCEPTED
    r.fly(after_s)
    phase = r.state.autotune.phase
    assert phase is (AutotunePhase.TRIM if after_s < 20.0 else AutotunePhase.PULSE_UP)
    r.send(msg)
    r.fly(0.2)  # the next control update (10 Hz) ends it
    assert not r.state.autotune.active
    want = "Autotune: failed: pilot input: " + reason
    assert want in r.texts(), r.texts()
    assert phases(r)[-1] == AutotunePhase.FAILED
    assert r.state.autotune.report() == {"phase": "failed", "method": "pulse", "text": want}
    assert gains(r) == old  # Kc, Ti, IPI_KP, IPI_DEAD_T bit for bit
    assert dict(r.params.values) == old_params
    r.fly(5.0)  # still ALT_HOLD: the depth loop flies again, bumplessly
    assert r.ap.controller.enabled  # type: ignore[attr-defined]
    assert gains(r) == old


def test_a_stick_held_when_the_start_is_commanded_refuses_it_with_the_reason() -> None:
    r = ready(kp=0.40, dead_s=15.0)
    old, old_params = gains(r), dict(r.params.values)
    r.send(manual(r=500))
    r.fly(0.2)
    assert r.command(ATUNE, 1).result == M.MAV_RESULT_FAILED
    assert "Autotune: refused: pilot input: yaw +0.50" in r.texts(), r.texts()
    assert not r.state.autotune.active
    assert gains(r) == old and dict(r.params.values) == old_params
    r.fly(5.0)  # the stick went stale (FS_PILOT_TIMEOUT 3 s): now it starts
    assert r.command(ATUNE, 1).result == M.MAV_RESULT_ACCEPTED
    assert r.state.autotune.active


def _tune(*, sticks: bool) -> Rig:
    """A whole auto-tune (3 deg doublet on an IPDT plant of Kp 0.40, d 15 s, while the
    parameters say 0.5888 / 11.47; about 190 s of sim time);
    ``sticks``: a full yaw stick that is stale when the tune starts, then a MANUAL_CONTROL a
    second inside the dead zones (5 % of full yaw/forward, 4 % of throttle) throughout."""
    r = ready(kp=0.40, dead_s=15.0, params={"ATUN_PLANE_DEG": 3.0})
    if sticks:
        r.send(manual(r=1000))
    r.fly(5.0)  # FS_PILOT_TIMEOUT is 3 s: that stick is stale now
    assert r.command(ATUNE, 1).result == M.MAV_RESULT_ACCEPTED
    for i in range(400):
        if sticks:
            r.send(manual(x=50 if i % 2 else -50, z=520 if i % 2 else 480,
                          r=-50 if i % 2 else 50))
        r.fly(1.0, until_idle=True)
        if not r.state.autotune.active:
            break
    assert r.state.autotune.phase is AutotunePhase.DONE, r.texts()
    r.fly(0.1)
    return r


def test_neutral_or_stale_sticks_change_nothing_nor_does_a_stick_after_done() -> None:
    quiet, steady = _tune(sticks=False), _tune(sticks=True)
    assert any(t.startswith("Autotune: done") for t in steady.texts())
    assert steady.sterns == quiet.sterns  # the same experiment, to the bit
    tuned = dict(steady.params.values)
    assert tuned == dict(quiet.params.values)
    assert tuned["IPI_KP"] == pytest.approx(0.40, rel=0.01)  # it did retune
    texts = len(steady.texts())
    steady.send(manual(x=1000, z=1000, r=1000))  # every stick full, after done
    steady.fly(2.0)
    assert dict(steady.params.values) == tuned
    assert not [t for t in steady.texts()[texts:] if t.startswith("Autotune")]
    assert steady.state.autotune.phase is AutotunePhase.DONE
    assert phases(steady)[-1] == AutotunePhase.DONE


def test_the_dead_zones_are_those_the_sticks_are_flown_by() -> None:
    def held(mode: Mode = Mode.ALT_HOLD, now_s: float = 1.0, *, yaw: float = 0.0,
             forward: float = 0.0, heave: float = 0.0) -> str:
        sticks = ManualInputs(yaw=yaw, forward=forward, heave=heave, time_s=0.0,
                              stale_after_s=3.0)
        return held_stick(sticks, mode, now_s)

    dz = PILOT_DEAD_ZONE
    # yaw and forward: flown from beyond the dead zone (pilot.PilotSteering.rudder, .speed)
    assert held(yaw=dz) == "" and held(forward=-dz) == ""
    assert held(yaw=0.06) == "yaw +0.06" and held(forward=-0.06) == "forward -0.06"
    # throttle: moves the depth target from the dead zone's edge on (gcs.setpoints)
    assert held(heave=0.04) == "" and held(heave=-dz) == "throttle -0.05"
    assert held(yaw=1.0, now_s=3.5) == ""  # stale: neutral
    assert held(Mode.SURFACE, heave=1.0) == ""  # SURFACE climbs whatever the throttle
    assert held(Mode.SURFACE, yaw=1.0) == "yaw +1.00"
    assert held(Mode.STABILIZE, yaw=1.0) == ""  # not a depth-holding mode
