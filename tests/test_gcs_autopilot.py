"""The seam, in memory: GcsCore and AutopilotCore sharing one VehicleState, flying an IPDT plant.

As the autopilot process wires them (``gcs_port.build_gcs_ports``), minus the
sockets: ground-station messages go to the GcsCore, sensor messages to the
AutopilotCore, time is the plant's sim time. Shows that a depth target set
over MAVLink is flown, that a live retune through PARAM_SET is bumpless, that
a refused target changes nothing, and that the telemetry reports the control
side's own numbers.
"""

from __future__ import annotations

import math
from typing import Any

import pytest
from gcs_harness import IpdtRig, M, of_type

from ipi_mav.autopilot.core import (
    NPSAUV_DEAD_TIME_S,
    NPSAUV_KP_M_S_PER_RAD,
    PLANE_LIMIT_RAD,
)
from ipi_mav.autopilot.modes import Mode

# The plant the loop is designed for (the identified NPS AUV II IPDT model).
KP = NPSAUV_KP_M_S_PER_RAD
DEAD_TIME_S = NPSAUV_DEAD_TIME_S


class Rig(IpdtRig):
    """IPDT plant <-> AutopilotCore <-> VehicleState <-> GcsCore <-> a GCS codec."""

    def __init__(self, depth_m: float = 10.0) -> None:
        super().__init__(kp=KP, dead_s=DEAD_TIME_S, depth_m=depth_m)

    def target(self, alt_m: float) -> list[Any]:
        return self.send(M.MAVLink_set_position_target_global_int_message(
            0, 1, 1, 5, 3579, 0, 0, alt_m, 0, 0, 0, 0, 0, 0, 0, 0))


@pytest.fixture
def rig() -> Rig:
    r = Rig()
    r.fly(1.0)
    assert r.command(M.MAV_CMD_DO_SET_MODE, 1, 2).result == 0
    assert r.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == 0
    return r


def test_depth_target_over_mavlink_is_flown(rig: Rig) -> None:
    assert rig.state.depth_target_m == pytest.approx(10.0, abs=0.01)  # held on entry
    rig.target(-12.0)
    rig.fly(300.0)  # wn = 0.03 rad/s: a few time constants
    assert rig.depth_m == pytest.approx(12.0, abs=0.1)
    gpi = of_type(rig.sent, "GLOBAL_POSITION_INT")[-1]
    assert gpi.relative_alt == pytest.approx(-1000 * rig.depth_m, abs=60)  # 0.5 s of lag
    nvf = {m.name: m.value for m in of_type(rig.sent, "NAMED_VALUE_FLOAT")[-11:]}  # one burst
    assert nvf["DEP_SP"] == pytest.approx(12.0)
    assert nvf["DEP_Y"] == pytest.approx(rig.depth_m, abs=0.05)
    assert nvf["DEP_U"] == pytest.approx(nvf["DEP_FFI"] + nvf["DEP_FBP"] + nvf["DEP_FBI"],
                                         abs=1e-6)
    srv = of_type(rig.sent, "SERVO_OUTPUT_RAW")[-1]
    assert srv.servo1_raw == round(1500 + 500 * rig.sterns[-1] / PLANE_LIMIT_RAD)


def test_live_retune_through_param_set_is_bumpless(rig: Rig) -> None:
    rig.target(-14.0)
    rig.fly(40.0)  # mid-transient: the stern plane is working
    steps = [abs(b - a) for a, b in zip(rig.sterns[-200:], rig.sterns[-199:], strict=False)]
    typical = max(steps)
    before = len(rig.sterns)
    for name, value in ((b"IPI_WN", 0.05), (b"IPI_ZETA", 0.9)):
        (echo,) = of_type(rig.send(M.MAVLink_param_set_message(1, 1, name, value, 9)),
                          "PARAM_VALUE")
        assert echo.param_value == pytest.approx(value)
    rig.fly(2.0)
    jump = max(abs(b - a) for a, b in zip(rig.sterns[before - 1:], rig.sterns[before:],
                                           strict=False))
    new_kc = 2 * 0.9 * 0.05 / KP
    assert rig.ap.controller.kc == pytest.approx(new_kc, rel=1e-6)  # the retune took effect
    # No bump: the first steps after the change are as small as before it (a non-bumpless
    # change of Kc would jump by (Kc' - Kc) * depth, about 0.8 rad here).
    assert jump <= 2.0 * typical + 1e-4
    rig.fly(300.0)
    assert rig.depth_m == pytest.approx(14.0, abs=0.15)


def test_refused_targets_are_never_flown(rig: Rig) -> None:
    rig.target(-11.0)
    rig.fly(5.0)
    for bad in (math.nan, -500.0, 3.0):
        rig.target(bad)
        assert rig.state.depth_target_m == 11.0
    rig.fly(300.0)
    assert rig.depth_m == pytest.approx(11.0, abs=0.1)


def test_manual_control_drives_the_planes_and_disarm_is_neutral(rig: Rig) -> None:
    assert rig.command(M.MAV_CMD_DO_SET_MODE, 1, 19).result == 0
    rig.send(M.MAVLink_manual_control_message(1, 0, 0, 500, 0, 0, 0, 1, 500, 0))  # pitch 0.5
    rig.fly(0.5)
    assert rig.state.mode == Mode.MANUAL
    # Nose up (issue 15 item 1): a negative stern plane on the NPS AUV II.
    assert rig.sterns[-1] == pytest.approx(-0.5 * PLANE_LIMIT_RAD, rel=1e-3)
    assert rig.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0).result == 0
    rig.fly(0.5)
    assert rig.sterns[-1] == 0.0
