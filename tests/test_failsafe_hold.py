"""Issue 14, item 4: a failsafe-commanded mode holds against the schedule, missions and
setpoints until a ground station changes the mode; schedules beyond the depth limit are
refused up front."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2
from test_commander import facts, make
from test_failsafe import Rig

from ipi_mav.autopilot.modes import Mode
from ipi_mav.autopilot.schedule import DepthSchedule, parse_depth_steps
from ipi_mav.errors import ConfigError
from ipi_mav.experiments.specs import RunSpec

M = mavlink2
ROOT = Path(__file__).resolve().parents[1]


def test_a_failsafe_mode_holds_against_schedule_and_setpoints_until_a_gcs_mode_change() -> None:
    cmd, _ = make()
    cmd.set_mode(int(Mode.ALT_HOLD), facts(cmd, depth_m=50.0))
    cmd.arm(facts(cmd, depth_m=50.0))
    cmd.set_schedule(DepthSchedule.constant(90.0))
    assert cmd.advance(1.0, 50.0).depth_target_m == 90.0
    assert cmd.request_mode(Mode.SURFACE, "depth limit", depth_m=101.0,
                            depth_sensor_ok=True).allowed
    surface = cmd.surface_depth_m()
    assert cmd.held_by == "depth limit"
    for t in (2.0, 3.0, 100.0):
        assert cmd.advance(t, 99.0).depth_target_m == surface
    assert "depth limit holds SURFACE" in cmd.set_depth_target(10.0)
    cmd.move_depth_target(5.0)
    cmd.hold_depth_target(40.0)  # a mission start
    assert cmd.intent().depth_target_m == surface
    # A ground station's mode change clears the hold; the schedule applies again.
    assert cmd.set_mode(int(Mode.ALT_HOLD), facts(cmd, depth_m=30.0)).allowed
    assert cmd.held_by == ""
    assert cmd.advance(200.0, 30.0).depth_target_m == 90.0


def test_a_schedule_beyond_the_limit_in_flight_stays_surfaced_while_the_failsafe_holds() -> None:
    rig = Rig(depth_m=19.0, target_m=19.0, FS_DEPTH_MAX=20.0)
    commander = rig.state.commander
    commander.set_schedule(DepthSchedule.constant(60.0))  # refused up front; forced here
    surface = commander.surface_depth_m()
    deepest, latched = 0.0, False
    for _ in range(round(150.0 / 0.05)):
        rig.step()
        deepest = max(deepest, rig.depth_m)
        if rig.state.mode == Mode.SURFACE:
            latched = True
        if latched:
            assert rig.state.mode == Mode.SURFACE
            assert commander.intent().depth_target_m == surface
    assert latched and any(t.startswith("Depth limit") for t in rig.texts())
    assert deepest < 25.0 and rig.depth_m < 15.0, (deepest, rig.depth_m)  # up, not to 60 m
    # The ground station takes over: the schedule drives the target again.
    rig.gcs.handle(M.MAVLink_set_mode_message(1, 1, int(Mode.ALT_HOLD)), rig.t_us / 1e6)
    rig.step()
    assert commander.intent().depth_target_m == 60.0


def test_runspec_refuses_a_schedule_beyond_the_depth_limit(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="FS_DEPTH_MAX 100"):
        RunSpec(schedule=parse_depth_steps("0:10,30:101"), duration_s=10.0)
    RunSpec(schedule=parse_depth_steps("0:10,30:100"), duration_s=10.0)
    params = tmp_path / "v.parm"
    params.write_text("FS_DEPTH_MAX 50\n")
    with pytest.raises(ConfigError, match="FS_DEPTH_MAX 50"):
        RunSpec(schedule=parse_depth_steps("0:60"), duration_s=None, lockstep=False,
                autopilot_args=("--params", str(params)))
    params.write_text("FS_DEPTH_MAX 600\n")
    RunSpec(schedule=parse_depth_steps("0:500"), duration_s=None, lockstep=False,
            autopilot_args=("--params", str(params)))


@pytest.mark.parametrize("argv", [
    ["run", "--depth-steps", "0:20,10:500", "--duration-s", "5"],
    ["up", "--depth-steps", "0:500"],
    ["autopilot", "--depth-steps", "0:101"],
    ["autopilot", "--depth-steps", "0:60", "--params", "{params}"],
])
def test_cli_refuses_depth_steps_beyond_the_limit(tmp_path: Path, argv: list[str]) -> None:
    params = tmp_path / "v.parm"
    params.write_text("FS_DEPTH_MAX 50\n")
    argv = [a.replace("{params}", str(params)) for a in argv]
    out = tmp_path / "out"
    if argv[0] in ("run", "up"):
        argv += ["--out", str(out)]
    proc = subprocess.run([sys.executable, "-m", "ipi_mav", *argv], capture_output=True,
                          text=True, timeout=60, cwd=ROOT)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "FS_DEPTH_MAX" in lines[0]
    assert not out.exists()
