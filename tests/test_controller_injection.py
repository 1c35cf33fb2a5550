"""The autopilot core flies any injected Controller, not only the I + PI (issue 13).

A recording test double shows the seam: HIL_SENSOR datagrams in, the controller's
known output out in HIL_ACTUATOR_CONTROLS, with the depth from pressure, the schedule's
target and the control period as its arguments. A plain PI (``PidController``) then
flies the IPDT model to its target through the same core.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from ipi_mav.autopilot.config import PLANE_LIMIT_RAD, AutopilotConfig
from ipi_mav.autopilot.core import AutopilotCore
from ipi_mav.autopilot.schedule import parse_depth_steps
from ipi_mav.control.ipi import Controller, IpiController
from ipi_mav.control.loops import BumplessController
from ipi_mav.control.peers import PidController, PidSettings
from ipi_mav.errors import ConfigError
from ipi_mav.mavlink.codec import MavCodec
from ipi_mav.mavlink.pressure import depth_to_pressure_hpa


@dataclass(frozen=True)
class _Step:
    u: float


class RecordingController:
    """A Controller that records its calls and answers a fixed stern plane."""

    def __init__(self, u: float) -> None:
        self.u = u
        self.steps: list[tuple[float, float, float]] = []
        self.resets: list[tuple[float, float]] = []

    def step(self, measurement: float, setpoint: float, dt_s: float) -> _Step:
        self.steps.append((measurement, setpoint, dt_s))
        return _Step(self.u)

    def reset(self, output: float = 0.0, measurement: float = 0.0) -> None:
        self.resets.append((output, measurement))


def _sensor(t_us: int, depth_m: float) -> mavlink2.MAVLink_message:
    return mavlink2.MAVLink_hil_sensor_message(
        t_us, 0.0, 0.0, -9.8, 0.0, 0.0, 0.0, 0.2, 0.0, 0.45, depth_to_pressure_hpa(depth_m),
        0.0, 0.0, 10.0, 0x1FFF, 0)


class _Wire:
    """Sensor messages to the core and its answers back, as MAVLink 2 bytes both ways."""

    def __init__(self, core: AutopilotCore) -> None:
        self.core = core
        self.sim = MavCodec(system_id=1, component_id=25)
        self.ap = MavCodec(system_id=1, component_id=1)

    def exchange(self, t_us: int, depth_m: float) -> mavlink2.MAVLink_message:
        (msg,) = self.ap.feed(self.sim.encode(_sensor(t_us, depth_m)))
        (answer,) = self.core.handle(msg)
        (back,) = self.sim.feed(self.ap.encode(answer))
        assert back.get_type() == "HIL_ACTUATOR_CONTROLS"
        assert back.time_usec == t_us
        return back


def test_a_recording_controller_drives_the_stern_plane() -> None:
    ctl = RecordingController(u=0.1)
    as_controller: Controller = ctl  # structural: no base class needed (mypy checks it)
    assert not isinstance(as_controller, BumplessController)
    core = AutopilotCore(AutopilotConfig(), schedule=parse_depth_steps("0:12"), controller=ctl)
    assert core.controller is ctl
    wire = _Wire(core)
    answers = [wire.exchange(10_000 * k, 10.0) for k in range(25)]  # 100 Hz, 0.25 s
    # Control updates at 10 Hz of sim time: t = 0, 0.1, 0.2 s.
    assert len(ctl.steps) == 3
    assert len(ctl.resets) == 1  # engaged once, bumplessly
    assert ctl.resets[0][0] == 0.0 and ctl.resets[0][1] == pytest.approx(10.0, abs=1e-5)
    for depth, target, dt in ctl.steps:
        # the depth from HIL_SENSOR.abs_pressure (float32 on the wire)
        assert depth == pytest.approx(10.0, abs=1e-5)
        assert target == 12.0
        assert dt == pytest.approx(0.1)
    # Its output is what the autopilot sends, normalised by the vehicle's plane limit.
    for a in answers:
        assert a.controls[0] == pytest.approx(0.1 / PLANE_LIMIT_RAD, rel=1e-6)
    assert core.command.stern_rad == 0.1
    rec = core.drain_records()[-1]
    assert rec.stern_rad == 0.1 and rec.stern_unsat_rad == 0.1 and rec.engaged_flag == 1.0
    assert rec.ff_i_rad == rec.fb_p_rad == rec.fb_i_rad == 0.0  # terms it does not report
    assert core.state.telemetry.output == 0.1


def test_a_refused_step_holds_the_last_output() -> None:
    class Refusing(RecordingController):
        def step(self, measurement: float, setpoint: float, dt_s: float) -> _Step:
            if len(self.steps) >= 2:
                raise ConfigError("refused")
            return super().step(measurement, setpoint, dt_s)

    ctl = Refusing(u=-0.05)
    core = AutopilotCore(AutopilotConfig(), schedule=parse_depth_steps("0:8"), controller=ctl)
    for k in range(5):
        core.handle(_sensor(100_000 * k, 10.0))
    assert core.command.stern_rad == -0.05
    assert core.drain_records()[-1].engaged_flag == 0.0  # no step this update


def test_leaving_depth_hold_disengages_and_reengaging_resets() -> None:
    ctl = RecordingController(u=0.02)
    core = AutopilotCore(AutopilotConfig(), schedule=parse_depth_steps("0:10"), controller=ctl)
    core.handle(_sensor(0, 10.0))
    core.state.commander.force_armed(False)  # the commander owns the arming
    core.handle(_sensor(100_000, 10.0))
    assert core.command.stern_rad == 0.0
    core.state.commander.force_armed(True)
    core.handle(_sensor(200_000, 10.0))
    assert [r[0] for r in ctl.resets] == [0.0, 0.0]  # engaged twice, from the plane in force
    assert len(ctl.steps) == 2


def test_retune_needs_the_ipi_controller() -> None:
    core = AutopilotCore(AutopilotConfig(), controller=RecordingController(u=0.0))
    with pytest.raises(ConfigError, match="no tuning"):
        core.retune(zeta=0.9)
    core.state.params = {"IPI_ZETA": 0.9}
    core.state.params_revision += 1
    core.handle(_sensor(0, 10.0))  # refused, said so, and the flight goes on
    assert core.depth_config.zeta == 0.7
    assert isinstance(AutopilotCore().controller, IpiController)


class _Ipdt:
    """depth' = kp * stern(t - d) (paper eq. (1))."""

    def __init__(self, *, kp: float, dead_time_s: float, dt_s: float, depth_m: float) -> None:
        self.kp, self.dt_s, self.depth_m = kp, dt_s, depth_m
        self.delay: deque[float] = deque([0.0] * round(dead_time_s / dt_s))

    def step(self, stern_rad: float) -> None:
        self.delay.append(stern_rad)
        self.depth_m += self.kp * self.delay.popleft() * self.dt_s


def test_a_plain_pi_flies_the_ipdt_model_to_its_target() -> None:
    kp, d = 0.5888, 11.47
    # A conservative PI for Kp e^{-ds}/s (Kc = 0.3/(Kp d), Ti = 8 d), limited to ±20°.
    pid = PidController(PidSettings(kc=0.3 / (kp * d), ti_s=8.0 * d),
                        u_min=-PLANE_LIMIT_RAD, u_max=PLANE_LIMIT_RAD)
    assert not isinstance(pid, IpiController)
    core = AutopilotCore(AutopilotConfig(), schedule=parse_depth_steps("0:12"), controller=pid)
    plant = _Ipdt(kp=kp, dead_time_s=d, dt_s=0.1, depth_m=10.0)
    wire = _Wire(core)
    for k in range(6000):  # 600 s
        out = wire.exchange(100_000 * k, plant.depth_m)
        plant.step(out.controls[0] * PLANE_LIMIT_RAD)
    assert plant.depth_m == pytest.approx(12.0, abs=0.05)
    assert math.isfinite(core.state.telemetry.depth_m)
