"""Issue 17: depth gains scheduled on speed, and the low-speed guard (fast, sans-IO).

The schedule file (validation, interpolation), the design rule (bit-identical to the fixed
tuning at the design speed, the phase margin at every table speed), the scheduler (filter,
retunes, reports, guard), and the autopilot core flying it: bumpless retunes while the
speed changes, the guard's neutral plane, STATUSTEXT and SYS_STATUS, ``IPI_SCHED`` and
``IPI_GUARD_U`` through the parameter protocol, ``--speed-steps`` through the commander.
"""

from __future__ import annotations

import itertools
import json
import math
from pathlib import Path
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from ipi_mav.autopilot.config import AutopilotConfig, DepthLoopConfig
from ipi_mav.autopilot.core import AutopilotCore
from ipi_mav.autopilot.modes import Mode
from ipi_mav.autopilot.params import ParamStore
from ipi_mav.autopilot.schedule import SpeedSchedule, parse_speed_steps
from ipi_mav.autopilot.vehicle_state import VehicleState
from ipi_mav.control.analysis import loop_margins
from ipi_mav.control.ipdt import IpdtModel
from ipi_mav.control.ipi import IpiConfig, IpiController
from ipi_mav.control.schedule import IpdtSchedule, vehicle_schedule
from ipi_mav.control.schedule_gains import GainScheduler, ScheduleConfig
from ipi_mav.control.schedule_rule import schedule_margins, scheduled_gains
from ipi_mav.errors import ConfigError
from ipi_mav.gcs.core import GcsCore
from ipi_mav.gcs.port import params_from_depth_loop
from ipi_mav.mavlink import hil
from ipi_mav.mavlink.pressure import depth_to_pressure_hpa

M = mavlink2
SCHED = vehicle_schedule("npsauv")
DESIGN = DepthLoopConfig().design_point()


def _table(**changes: Any) -> dict[str, Any]:
    data = {"speeds_m_s": [0.5, 1.0, 2.0], "kp_m_s_per_rad": [0.1, 1.0, 10.0],
            "dead_time_s": [2.0, 10.0, 20.0], "design_speed_m_s": 1.0,
            "reversal_speed_m_s": 0.4, "source": "test"}
    data.update(changes)
    return data


# ------------------------------------------------------------------ the schedule file
def test_the_shipped_schedule_is_valid_and_names_its_source() -> None:
    assert SCHED is not None
    assert SCHED.speeds_m_s[0] == 0.5 and SCHED.speeds_m_s[-1] == 2.0
    assert SCHED.design_speed_m_s == 0.8
    assert 0.39 < SCHED.reversal_speed_m_s < 0.41  # Kp(u) = 1.530 u^3 - 0.243 u = 0 at 0.399
    assert "ipi-mav identify --speeds" in SCHED.source
    # the identified table agrees with the vehicle's hand-derived Kp(u) (docs/identify.md)
    for u, kp in zip(SCHED.speeds_m_s, SCHED.kp_m_s_per_rad, strict=True):
        assert kp == pytest.approx(1.5303 * u**3 - 0.2433 * u, rel=0.01)
    assert vehicle_schedule("ipdt") is None


@pytest.mark.parametrize(("changes", "words"), [
    ({"speeds_m_s": [0.5, 0.5, 2.0]}, "increase strictly"),
    ({"speeds_m_s": [1.0, 0.5, 2.0]}, "increase strictly"),
    ({"kp_m_s_per_rad": [0.1, -1.0, 10.0]}, "kp_m_s_per_rad[1]"),
    ({"dead_time_s": [2.0, math.nan, 20.0]}, "dead_time_s[1]"),
    ({"dead_time_s": [2.0, 10.0]}, "one Kp and one d per speed"),
    ({"design_speed_m_s": 3.0}, "outside the table"),
    ({"reversal_speed_m_s": 0.6}, "below the table's first speed"),
])
def test_a_bad_schedule_is_refused_with_the_entry_named(changes: dict[str, Any],
                                                        words: str) -> None:
    with pytest.raises(ConfigError, match=None) as err:
        IpdtSchedule.from_data(_table(**changes))
    assert words in str(err.value)


def test_schedule_file_round_trip_and_bad_files(tmp_path: Path) -> None:
    path = tmp_path / "s.json"
    sch = IpdtSchedule.from_data(_table())
    sch.write(path)
    assert IpdtSchedule.read(path) == sch
    path.write_text(json.dumps({**_table(), "extra": 1}))
    with pytest.raises(ConfigError, match="unknown"):
        IpdtSchedule.read(path)
    path.write_text("{not json")
    with pytest.raises(ConfigError, match=str(path)):
        IpdtSchedule.read(path)


def test_interpolation_is_exact_at_the_rows_linear_between_held_outside() -> None:
    sch = IpdtSchedule.from_data(_table())
    assert sch.model_at(1.0) == IpdtModel(kp=1.0, dead_time_s=10.0)
    mid = sch.model_at(1.5)
    assert mid.kp == pytest.approx(5.5) and mid.dead_time_s == pytest.approx(15.0)
    q = sch.model_at(0.625)  # a quarter of the way from 0.5 to 1.0
    assert q.kp == pytest.approx(0.325) and q.dead_time_s == pytest.approx(4.0)
    assert sch.model_at(0.1) == IpdtModel(kp=0.1, dead_time_s=2.0)
    assert sch.model_at(9.0) == IpdtModel(kp=10.0, dead_time_s=20.0)
    with pytest.raises(ConfigError):
        sch.model_at(math.nan)


# ------------------------------------------------------------------ the design rule
@pytest.mark.parametrize("depth", [DepthLoopConfig(), DepthLoopConfig(wn_rad_s=None, k=1.0),
                                   DepthLoopConfig(kp_m_s_per_rad=0.7918, zeta=0.9)])
def test_at_the_design_speed_the_scheduled_gains_are_the_fixed_ones_bit_for_bit(
        depth: DepthLoopConfig) -> None:
    g = scheduled_gains(SCHED, depth.design_point(), 0.8)
    t = depth.tuning()
    assert (g.kc, g.ti_s, g.wn_rad_s) == (t.kc, t.ti_s, t.wn_rad_s)


def test_the_phase_margin_is_kept_at_every_schedule_speed() -> None:
    assert SCHED is not None
    t = DepthLoopConfig().tuning()
    pm0 = loop_margins(DESIGN.model, kc=t.kc, ti_s=t.ti_s).phase_margin_deg
    assert 30.0 < pm0 < 40.0  # the default design: 34.7 deg
    margins = dict(schedule_margins(SCHED, DESIGN))
    assert set(margins) == set(SCHED.speeds_m_s)
    for u, pm in margins.items():
        assert pm >= pm0 - 1e-9, (u, pm)
        if u >= 0.8:  # d(u) >= d0: omega_n d held, the margin is the design's exactly
            assert pm == pytest.approx(pm0, abs=1e-9)
    # what the schedule is for: the fixed gains on the 2 m/s model have almost no margin
    fixed_at_2 = loop_margins(IpdtModel(SCHED.kp_m_s_per_rad[-1], SCHED.dead_time_s[-1]),
                              kc=t.kc, ti_s=t.ti_s)
    assert fixed_at_2.phase_margin_deg < 5.0


# ------------------------------------------------------------------ the scheduler
def test_the_speed_filter_has_the_documented_time_constant() -> None:
    s = GainScheduler(SCHED, DESIGN, ScheduleConfig(tau_s=5.0))
    s.update(0.0, 0.1, measured_m_s=1.0, commanded_m_s=1.0, holding_depth=True)
    for k in range(50):  # 5 s of a step from 1.0 to 2.0 m/s
        s.update(0.1 * (k + 1), 0.1, measured_m_s=2.0, commanded_m_s=2.0, holding_depth=True)
    # 63 % of the step after tau (backward Euler: 62.9 %), within one retune step
    assert s.gains.speed_m_s == pytest.approx(1.0 + (1.0 - math.exp(-1.0)), abs=0.015)


def test_retunes_follow_the_speed_in_steps_and_are_reported_rate_limited() -> None:
    s = GainScheduler(SCHED, DESIGN, ScheduleConfig(tau_s=1.0, report_interval_s=10.0))
    p = s.update(0.0, 0.1, measured_m_s=0.8, commanded_m_s=0.8, holding_depth=True)
    assert not p.retuned and p.reports == ()  # the design speed: the fixed gains
    retunes, reports = 0, []
    for k in range(1, 401):  # 40 s at 1.5 m/s
        p = s.update(0.1 * k, 0.1, measured_m_s=1.5, commanded_m_s=0.8, holding_depth=True)
        retunes += p.retuned
        reports += [(0.1 * k, text) for _sev, text in p.reports]
        if p.retuned:
            assert abs(p.gains.speed_m_s - 1.5) < 0.7
    assert retunes >= 10  # in 0.01 m/s steps, not one jump
    assert s.gains.speed_m_s == pytest.approx(1.5, abs=0.01)
    assert s.gains.kc == pytest.approx(scheduled_gains(SCHED, DESIGN, 1.5).kc, rel=0.02)
    times = [t for t, _ in reports]
    assert all(b - a >= 10.0 - 1e-9 for a, b in itertools.pairwise(times))
    assert "1.50 m/s" in reports[-1][1] and "Kc" in reports[-1][1]
    assert all(len(text) <= 50 for _t, text in reports)  # one STATUSTEXT each


def test_commanded_mode_follows_the_command_and_off_keeps_the_fixed_gains() -> None:
    fixed = DepthLoopConfig().tuning()
    for mode, expect in ((2, 1.5), (0, None)):
        s = GainScheduler(SCHED, DESIGN, ScheduleConfig(mode=mode, tau_s=0.5))
        for k in range(100):
            s.update(0.1 * k, 0.1, measured_m_s=0.8, commanded_m_s=1.5, holding_depth=True)
        if expect is None:
            assert (s.gains.kc, s.gains.ti_s) == (fixed.kc, fixed.ti_s)
        else:
            assert s.gains.speed_m_s == pytest.approx(expect, abs=0.01)


def test_the_guard_trips_below_its_speed_and_clears_with_hysteresis() -> None:
    s = GainScheduler(SCHED, DESIGN, ScheduleConfig(tau_s=0.1))
    texts: list[tuple[int, str]] = []

    def fly(u: float, seconds: float, t0: float) -> bool:
        p = None
        for k in range(round(seconds / 0.1)):
            p = s.update(t0 + 0.1 * k, 0.1, measured_m_s=u, commanded_m_s=0.8,
                         holding_depth=True)
            texts.extend(p.reports)
        assert p is not None
        return p.guarded

    assert not fly(0.8, 5.0, 0.0)
    assert fly(0.45, 5.0, 5.0)
    assert any(sev == 4 and "speed up" in t for sev, t in texts)
    assert fly(0.52, 5.0, 10.0)  # above 0.50 but below 0.55: still guarded
    assert not fly(0.6, 5.0, 15.0)
    assert any("resumed" in t for _s, t in texts)
    off = GainScheduler(SCHED, DESIGN, ScheduleConfig(guard_speed_m_s=0.0))
    assert not off.update(0.0, 0.1, measured_m_s=0.2, commanded_m_s=0.2,
                          holding_depth=True).guarded
    with pytest.raises(ConfigError, match="reversal"):
        GainScheduler(SCHED, DESIGN, ScheduleConfig(guard_speed_m_s=0.3))
    assert not GainScheduler(None, DESIGN).update(0.0, 0.1, measured_m_s=0.1, commanded_m_s=0.1,
                                                   holding_depth=True).guarded


def test_set_gains_while_flying_keeps_the_output() -> None:
    ctl = IpiController(IpiConfig(kc=0.07, ti_s=46.7, u_min=-0.35, u_max=0.35))
    ctl.reset(output=0.05, measurement=12.0)
    for _ in range(50):
        ctl.step(measurement=12.0, setpoint=15.0, dt_s=0.1)
    u = ctl.output
    g = scheduled_gains(SCHED, DESIGN, 1.5)
    ctl.set_gains(g.kc, g.ti_s)
    assert ctl.state().integral - g.kc * 12.0 == pytest.approx(u, abs=1e-12)
    s = ctl.step(measurement=12.0, setpoint=15.0, dt_s=0.1)
    assert s.u - u == pytest.approx(g.kc / g.ti_s * 3.0 * 0.1, rel=1e-9)


# ------------------------------------------------------------------ the core flying it
class SpeedRig:
    """AutopilotCore + GcsCore on an IPDT plant whose Kp follows the schedule at the speed the
    ground truth reports (HIL_STATE_QUATERNION, level, heading north: surge = vx)."""

    def __init__(self, **params: float) -> None:
        self.state = VehicleState(mode=Mode.ALT_HOLD, armed=True, depth_target_m=20.0)
        self.ap = AutopilotCore(AutopilotConfig(), state=self.state)
        overrides = dict(params_from_depth_loop(self.ap.depth_config))
        overrides.update(params)
        self.gcs = GcsCore(self.state, ParamStore(overrides=overrides))
        self.state.params_revision += 1
        self.depth_m, self.t_us, self.u = 20.0, 0, 0.8
        self.texts: list[str] = []

    def step(self) -> float:
        t = self.t_us
        cm = round(self.u * 100.0)
        self.ap.handle(M.MAVLink_hil_state_quaternion_message(
            t, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, 0, 0, -round(self.depth_m * 1000), cm, 0,
            0, cm, cm, 0, 0, 0))
        (act,) = self.ap.handle(M.MAVLink_hil_sensor_message(
            t, 0.0, 0.0, -9.8, 0.0, 0.0, 0.0, 0.2, 0.0, 0.45, depth_to_pressure_hpa(self.depth_m),
            0.0, 0.0, 10.0, 0x1FFF, 0))
        stern = float(hil.msg_to_actuator_command(act).command.stern_rad)
        assert SCHED is not None
        self.depth_m += SCHED.model_at(self.u).kp * stern * 0.01
        self.t_us += 10_000
        for msg in self.gcs.tick(self.t_us / 1e6):
            if msg.get_type() == "STATUSTEXT":
                self.texts.append(msg.text)
        return stern

    def fly(self, seconds: float) -> list[float]:
        return [self.step() for _ in range(round(seconds / 0.01))]

    def z_control_healthy(self) -> bool:
        st = self.gcs._sys_status(self.t_us / 1e6)
        return bool(st.onboard_control_sensors_health & M.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL)


def test_retunes_while_flying_are_bumpless_and_reported() -> None:
    rig = SpeedRig()
    rig.state.commander.set_depth_target(21.0)
    before = rig.fly(30.0)
    kc0 = rig.state.telemetry.kc
    # 0.8 m/s: the fixed tuning (of the float32 parameters)
    assert kc0 == pytest.approx(DepthLoopConfig().tuning().kc, rel=1e-6)
    sterns: list[float] = []
    for k in range(70):  # accelerate 0.8 -> 1.5 m/s in 7 s, gains follow
        rig.u = 0.8 + 0.01 * (k + 1)
        sterns += rig.fly(0.1)
    sterns += rig.fly(30.0)
    tel = rig.state.telemetry
    assert tel.kc < 0.2 * kc0 and tel.sched_speed_m_s == pytest.approx(1.5, abs=0.01)
    assert tel.sched_kp_m_s_per_rad == pytest.approx(4.80, rel=0.01)
    jumps = [abs(b - a) for a, b in zip([before[-1], *sterns], sterns, strict=False)]
    assert max(jumps) < 2e-3  # no step in the plane when the gains change (< 0.11 deg)
    assert any(t.startswith(("Gains @1.4", "Gains @1.5")) for t in rig.texts), rig.texts
    assert rig.z_control_healthy()
    names = {m.name for m in rig.gcs._build("NAMED_VALUE_FLOAT", rig.t_us / 1e6, forced=True)}
    assert {"SCH_U", "SCH_KP", "SCH_D", "SCH_KC", "SCH_TI"} <= names


def test_the_guard_holds_the_plane_neutral_and_reports_it() -> None:
    rig = SpeedRig()
    rig.state.commander.set_depth_target(25.0)
    rig.fly(10.0)
    assert abs(rig.ap.command.stern_rad) > 1e-3
    rig.u = 0.3  # below the reversal: the plane would drive the wrong way
    sterns = rig.fly(10.0)
    assert sterns[-1] == 0.0 and not rig.state.telemetry.depth_ctl_ok
    assert not rig.z_control_healthy()
    assert any("Depth hold off" in t and "speed up" in t for t in rig.texts)
    rig.u = 0.8
    back = rig.fly(10.0)
    assert rig.state.telemetry.depth_ctl_ok and rig.z_control_healthy()
    assert abs(back[0]) < 2e-3  # re-engaged bumplessly from the neutral plane
    assert any("resumed" in t for t in rig.texts)


def test_ipi_sched_and_ipi_guard_u_through_the_parameter_protocol() -> None:
    rig = SpeedRig()
    rig.u = 1.5
    rig.fly(20.0)
    fixed = DepthLoopConfig().tuning()
    assert rig.state.telemetry.kc != fixed.kc
    rig.gcs.handle(M.MAVLink_param_set_message(1, 1, b"IPI_SCHED", 0.0, M.MAV_PARAM_TYPE_INT8),
                   rig.t_us / 1e6)
    rig.fly(0.2)
    t32 = rig.ap.depth_config.tuning()  # the fixed tuning of the (float32) parameters
    assert (rig.state.telemetry.kc, rig.state.telemetry.ti_s) == (t32.kc, t32.ti_s)
    assert t32.kc == pytest.approx(fixed.kc, rel=1e-6)
    replies = rig.gcs.handle(M.MAVLink_param_set_message(1, 1, b"IPI_GUARD_U", 0.3, 9),
                             rig.t_us / 1e6)
    (echo,) = [r for r in replies if r.get_type() == "PARAM_VALUE"]
    assert echo.param_value == pytest.approx(0.5)  # refused: the value unchanged
    assert any("refused" in r.text for r in replies if r.get_type() == "STATUSTEXT")
    rig.fly(0.2)
    assert rig.ap.depth_config.guard_speed_m_s == pytest.approx(0.5)  # the guard kept
    rig.gcs.handle(M.MAVLink_param_set_message(1, 1, b"IPI_GUARD_U", 0.0, 9), rig.t_us / 1e6)
    rig.u = 0.2
    rig.fly(2.0)
    assert rig.ap.depth_config.guard_speed_m_s == 0.0 and rig.state.telemetry.depth_ctl_ok


def test_speed_steps_parse_and_drive_the_commander() -> None:
    sch = parse_speed_steps("0:0.8, 100:1.5")
    assert sch.to_text() == "0.0:0.8,100.0:1.5" and sch.first_speed_m_s == 0.8
    assert isinstance(sch, SpeedSchedule)
    for bad in ("", "0:0.8,", "0-0.8", "0:x", "0:4", "10:1,5:1", "-1:1"):
        with pytest.raises(ConfigError):
            parse_speed_steps(bad)
    core = AutopilotCore(AutopilotConfig(), speed_schedule=sch)
    assert core.state.commander.advance(50.0, 20.0).speed_target_m_s == 0.8
    assert core.state.commander.advance(100.0, 20.0).speed_target_m_s == 1.5


def test_do_change_speed_drives_the_commanded_schedule() -> None:
    rig = SpeedRig(IPI_SCHED=2)  # scheduled on the commanded speed
    rig.fly(2.0)
    replies = rig.gcs.handle(M.MAVLink_command_long_message(
        1, 1, M.MAV_CMD_DO_CHANGE_SPEED, 0, 1.0, 1.5, -1.0, 0.0, 0.0, 0.0, 0.0), rig.t_us / 1e6)
    assert any(r.get_type() == "COMMAND_ACK" and r.result == M.MAV_RESULT_ACCEPTED
               for r in replies)
    rig.fly(40.0)  # the (held) measured speed stays 0.8: the command alone moves the gains
    tel = rig.state.telemetry
    assert tel.sched_speed_m_s == pytest.approx(1.5, abs=0.01)
    assert tel.kc == pytest.approx(scheduled_gains(SCHED, rig.ap.depth_config.design_point(),
                                                   tel.sched_speed_m_s).kc)


def test_identify_schedule_out_writes_a_valid_table(tmp_path: Path) -> None:
    from types import SimpleNamespace

    from ipi_mav.commands.identify import write_schedule

    def res(u: float, kp: float, d: float) -> Any:
        return SimpleNamespace(config=SimpleNamespace(speed_m_s=u, step_rad=0.03491), kp=kp,
                               dead_time_s=d)

    path = tmp_path / "s.json"
    write_schedule([res(0.8, 0.59, 11.5), res(0.3, -0.03, 33.0), res(0.5, 0.07, 1.8),
                    res(1.5, 4.8, 18.8)], path)
    sch = IpdtSchedule.read(path)
    assert sch.speeds_m_s == (0.5, 0.8, 1.5) and sch.design_speed_m_s == 0.8
    assert sch.reversal_speed_m_s == pytest.approx(0.3 + 0.2 * 0.03 / 0.10)
    assert "--speeds 0.3,0.5,0.8,1.5" in sch.source
    with pytest.raises(ConfigError, match="at least two speeds"):
        write_schedule([res(0.8, 0.59, 11.5)], tmp_path / "one.json")


def test_the_sweep_axis_gain_schedule() -> None:
    from ipi_mav.experiments.sweep.axes import axis_named
    from ipi_mav.experiments.sweep.point import SweepPoint

    axis = axis_named("gain_schedule")
    assert axis.parse("off") == "off"
    with pytest.raises(ConfigError, match="gain_schedule"):
        axis.parse("maybe")
    assert SweepPoint(vehicle="npsauv").resolved().gain_schedule == "on"
    assert SweepPoint(vehicle="ipdt", gain_schedule="off").resolved().gain_schedule is None
    on, off = SweepPoint(vehicle="npsauv"), SweepPoint(vehicle="npsauv", gain_schedule="off")
    assert on.key() != off.key()  # different flights, different cache entries
    assert SweepPoint(vehicle="ipdt").key() == SweepPoint(vehicle="ipdt",
                                                          gain_schedule="on").key()


def test_a_short_lockstep_flight_retunes_on_a_speed_step(tmp_path: Path) -> None:
    """The one flight (in process, lockstep, full model): --speed-steps reaches the sim (free
    surge) and the autopilot, the flown Kc (-fb_p/y) falls as the vehicle speeds up, and the
    depth is held."""
    from ipi_mav.autopilot.runlog import RunLog
    from ipi_mav.autopilot.schedule import parse_depth_steps
    from ipi_mav.experiments.inprocess import run_inprocess
    from ipi_mav.experiments.schedule_plot import flown_kc
    from ipi_mav.experiments.specs import RunSpec

    spec = RunSpec(schedule=parse_depth_steps("0:20"), duration_s=60.0, sim_rate_hz=20.0,
                   speed_schedule=parse_speed_steps("0:0.8,5:1.2"))
    res = run_inprocess(spec, tmp_path / "run", plot=False)
    log = RunLog.from_csv(res.csv_path)
    kc = flown_kc(log)
    assert kc[10] == pytest.approx(DepthLoopConfig().tuning().kc)
    assert log.surge_m_s[-1] > 1.1 and kc[-1] < 0.5 * kc[10]
    assert max(abs(d - 20.0) for d in log.true_depth_m[5:]) < 0.5
    assert res.summary["speed_schedule"] == "0.0:0.8,5.0:1.2"


def test_a_speed_retune_keeps_the_commanded_depth_rate() -> None:
    """Mid-dive (plane deflected), the speed rises: the plane is scaled by Kp_old/Kp_new at
    each retune, so the depth rate the autopilot commands (scheduled Kp * plane) follows
    the flight that stayed at 0.8 m/s (unscaled it would grow with Kp)."""
    rates = []
    for accelerate in (False, True):
        rig = SpeedRig()
        rig.state.commander.set_depth_target(30.0)
        rig.fly(20.0)
        assert abs(rig.ap.command.stern_rad) > 0.05
        for k in range(10):  # 0.8 -> 0.9 m/s in 1 s
            rig.u = 0.8 + (0.01 * (k + 1) if accelerate else 0.0)
            rig.fly(0.1)
        rig.fly(1.0)
        tel = rig.state.telemetry
        assert (tel.sched_speed_m_s > 0.81) == accelerate  # retuned (the 5 s filter lags)
        rates.append(tel.sched_kp_m_s_per_rad * rig.ap.command.stern_rad)
    assert rates[1] == pytest.approx(rates[0], rel=0.03)
