"""Pilot input as ArduSub takes it (issue 15 items 1 and 3), in memory on the NPS AUV II.

Item 1, the pitch sign. ArduSub/joystick.cpp (``transform_manual_control_to_rc_override``)
overrides RC channel 1 (pitch) with ``s + pitchTrim + rpyCenter``, so MANUAL_CONTROL
``s`` > 0 is channel 1 above trim, and ArduSub/mode_stabilize.cpp turns channel 1 above
trim into a positive target pitch: nose up. The line that fixes the convention here is
``PILOT_PITCH_TO_STERN = -1.0`` in ipi_mav/autopilot/control_law.py (a positive stern
plane pitches the NPS AUV II nose down, sim/actuators.py), so pitch up -> theta grows.

Item 3, who may fly the vehicle. ArduSub/GCS_MAVLink_Sub.cpp (``handle_message``,
MANUAL_CONTROL): ``if (msg.sysid != gcs().sysid_gcs()) break;`` and ``if (packet.target
!= gcs().sysid_this_mav()) break;``; RC_CHANNELS_OVERRIDE in the same switch: ``if
(msg.sysid != gcs().sysid_gcs()) break;``. Commands (COMMAND_LONG arm/disarm) carry no
such check: libraries/GCS_MAVLink/GCS_Common.cpp ``accept_packet`` drops other system
ids only when GCS sysid enforcement is on (4.5: SYSID_ENFORCE, 0 by default), so a
disarm from sys 77 is obeyed by ArduSub too, and here.
"""

from __future__ import annotations

from typing import Any

import pytest
from gcs_harness import M, of_type
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from ipi_mav.autopilot.control_law import PILOT_PITCH_TO_STERN
from ipi_mav.autopilot.core import PLANE_LIMIT_RAD, AutopilotCore
from ipi_mav.autopilot.modes import Mode
from ipi_mav.autopilot.vehicle_state import VehicleState
from ipi_mav.gcs.core import GcsCore
from ipi_mav.mavlink.codec import MavCodec
from ipi_mav.mavlink.pressure import depth_to_pressure_hpa
from sim.actuators import ActuatorCommand
from sim.core import SimConfig, SimCore

DT_S = 0.05
MYGCS = 255  # SYSID_MYGCS's default


class NpsRig:
    """SimCore (NPS AUV II, surge held at 0.8 m/s) <-> AutopilotCore <-> GcsCore."""

    def __init__(self) -> None:
        self.state = VehicleState()
        self.ap = AutopilotCore(state=self.state)
        self.gcs = GcsCore(self.state)
        self.sim = SimCore(SimConfig(initial_depth_m=20.0))
        self.ap_codec = MavCodec(system_id=1, component_id=1)
        self.sterns: list[float] = []
        self.t_us = 0

    def send(self, msg: Any, sysid: int = MYGCS) -> list[Any]:
        gcs = MavCodec(system_id=sysid, component_id=190)
        out: list[Any] = []
        for m in self.ap_codec.feed(gcs.encode(msg)):
            for reply in self.gcs.handle(m, self.t_us / 1e6):
                out.extend(gcs.feed(self.ap_codec.encode(reply)))
        return out

    def command(self, cmd: int, *p: float, sysid: int = MYGCS) -> int:
        params = list(p) + [0.0] * (7 - len(p))
        (ack,) = of_type(self.send(M.MAVLink_command_long_message(1, 1, cmd, 0, *params),
                                   sysid), "COMMAND_ACK")
        return int(ack.result)

    def fly(self, duration_s: float) -> None:
        for _ in range(round(duration_s / DT_S)):
            depth = self.sim.truth().position_ned_m[2]
            sensor = mavlink2.MAVLink_hil_sensor_message(
                self.t_us, 0.0, 0.0, -9.8, 0.0, 0.0, 0.0, 0.2, 0.0, 0.45,
                depth_to_pressure_hpa(depth), 0.0, 0.0, 10.0, 0x1FFF, 0)
            (act,) = self.ap.handle(sensor)
            stern = act.controls[0] * PLANE_LIMIT_RAD
            self.sterns.append(stern)
            self.sim.set_command(ActuatorCommand(stern_rad=stern))
            self.gcs.tick(self.t_us / 1e6)
            self.sim.advance(DT_S)
            self.t_us += round(DT_S * 1e6)

    @property
    def theta_rad(self) -> float:
        return float(self.sim.truth().euler_rad[1])

    @property
    def depth_m(self) -> float:
        return float(self.sim.truth().position_ned_m[2])


def armed_rig(mode: Mode) -> NpsRig:
    rig = NpsRig()
    rig.fly(1.0)
    assert rig.command(M.MAV_CMD_DO_SET_MODE, 1, int(mode)) == 0
    assert rig.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0
    return rig


def rc_pitch(pwm: int) -> Any:
    return M.MAVLink_rc_channels_override_message(1, 1, pwm, *([65535] * 7))


def manual_pitch(s: int, target: int = 1) -> Any:
    # x, y, r = 0, z = 500 (neutral), extension bit 0: the pitch axis s.
    return M.MAVLink_manual_control_message(target, 0, 0, 500, 0, 0, 0, 1, s, 0)


def test_the_convention_constant() -> None:
    assert PILOT_PITCH_TO_STERN == -1.0  # pilot nose up -> stern plane trailing edge up


@pytest.mark.parametrize("how", ["rc", "manual_control"])
def test_pitch_up_input_pitches_the_nps_auv_nose_up_in_manual(how: str) -> None:
    rig = armed_rig(Mode.MANUAL)
    theta0, depth0 = rig.theta_rad, rig.depth_m
    for _ in range(20):  # 10 s, input refreshed every 0.5 s (FS_PILOT_TIMEOUT is 3 s)
        rig.send(rc_pitch(1900) if how == "rc" else manual_pitch(1000))
        rig.fly(0.5)
    assert rig.sterns[-1] == pytest.approx(-PLANE_LIMIT_RAD)
    assert rig.theta_rad > theta0 + 0.1  # nose up by several degrees
    assert rig.depth_m < depth0  # and it climbs, as a pilot asking to climb expects


def test_pitch_down_input_dives_and_stabilize_has_the_same_sign() -> None:
    rig = armed_rig(Mode.MANUAL)
    theta0 = rig.theta_rad
    rig.send(rc_pitch(1100))
    rig.fly(3.0)
    assert rig.sterns[-1] == pytest.approx(PLANE_LIMIT_RAD) and rig.theta_rad < theta0
    rig = armed_rig(Mode.STABILIZE)
    rig.send(manual_pitch(500))
    rig.fly(1.0)
    assert rig.sterns[-1] == pytest.approx(-0.5 * PLANE_LIMIT_RAD)


def test_manual_control_only_from_sysid_mygcs_and_aimed_at_us() -> None:
    rig = armed_rig(Mode.MANUAL)
    for sysid in (254, 77):
        rig.send(M.MAVLink_manual_control_message(1, 1000, 0, 1000, 0, 0), sysid=sysid)
        assert rig.state.manual.source == "none" and sysid not in rig.state.gcs_heartbeat_s
    rig.send(manual_pitch(1000, target=0))  # not addressed to sys 1: dropped (ArduSub)
    assert rig.state.manual.source == "none"
    rig.send(M.MAVLink_manual_control_message(1, 1000, 0, 1000, 0, 0))
    assert rig.state.manual.forward == 1.0 and rig.state.manual.heave == 1.0


def test_rc_override_only_from_sysid_mygcs() -> None:
    rig = armed_rig(Mode.MANUAL)
    rig.send(rc_pitch(1900), sysid=77)
    rig.fly(0.5)
    assert rig.state.manual.source == "none" and rig.sterns[-1] == 0.0
    rig.send(rc_pitch(1900))
    rig.fly(0.5)
    assert rig.state.manual.source == "rc_override" and rig.sterns[-1] < 0.0


def test_arm_and_disarm_from_another_sysid_are_obeyed_as_in_ardupilot() -> None:
    rig = armed_rig(Mode.MANUAL)
    assert rig.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0, sysid=77) == 0
    assert not rig.state.armed
    assert rig.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, sysid=77) == 0
    assert rig.state.armed
