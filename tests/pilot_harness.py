"""The control law flying the NPS AUV II in memory (ControlLaw <-> SimCore), for the tests
of the pilot's sticks (tests/test_stabilize_pilot.py, tests/test_althold_pilot.py).

Lockstep and noise-free: the law gets the sim's truth (attitude, surge, rates) and its
depth, ``DT_S`` apart, so every run is reproducible to the bit.
"""

from __future__ import annotations

from ipi_mav.autopilot.config import AutopilotConfig
from ipi_mav.autopilot.control_law import ControlLaw
from ipi_mav.autopilot.intent import Intent
from ipi_mav.autopilot.modes import Mode
from ipi_mav.autopilot.truth import Truth
from ipi_mav.autopilot.vehicle_state import ManualInputs, VehicleState
from ipi_mav.mavlink.hil import HilCommand
from sim.actuators import ActuatorCommand
from sim.core import SimConfig, SimCore

#: Control period [s] (the depth loop's default 10 Hz).
DT_S = 0.1
#: Where every run starts [m].
START_DEPTH_M = 20.0


class Loop:
    """The control law flying the NPS AUV II (free surge: the propeller drives the speed).

    ``depth_target_m`` None: no depth target (STABILIZE's kind in every mode); else the
    depth-holding modes hold it. ``cmds`` and ``depths`` record every command and depth.
    """

    def __init__(self, mode: Mode = Mode.STABILIZE, *,
                 depth_target_m: float | None = None) -> None:
        self.cfg = AutopilotConfig()
        self.law = ControlLaw(self.cfg)
        self.sim = SimCore(SimConfig(initial_depth_m=START_DEPTH_M, surge="free"))
        self.state = VehicleState(mode=mode, armed=True, depth_target_m=depth_target_m)
        self.intent = Intent(mode=mode, armed=True, depth_target_m=depth_target_m)
        self.t_s = 0.0
        self.cmd = HilCommand()
        self.cmds: list[HilCommand] = []
        self.depths: list[float] = []

    def stick(self, *, yaw: float = 0.0, forward: float = 0.0,
              stale_after_s: float = 1e9) -> None:
        """The pilot's sticks from now on (fresh until ``stale_after_s`` [s] from now)."""
        self.state.manual = ManualInputs(yaw=yaw, forward=forward, time_s=self.t_s,
                                         source="manual_control", stale_after_s=stale_after_s)

    def truth(self) -> Truth:
        tr = self.sim.truth()
        t = Truth()
        t.roll_rad, t.pitch_rad, t.yaw_rad = (float(a) for a in tr.euler_rad)
        t.surge_m_s = float(tr.velocity_body_m_s[0])
        t.valid = True
        return t

    @property
    def r_rad_s(self) -> float:
        """Yaw rate r [rad/s], + = clockwise seen from above (NED)."""
        return float(self.sim.truth().rates_body_rad_s[2])

    @property
    def yaw_rad(self) -> float:
        return float(self.sim.truth().euler_rad[2])

    @property
    def u_m_s(self) -> float:
        return float(self.sim.truth().velocity_body_m_s[0])

    @property
    def depth_m(self) -> float:
        return float(self.sim.truth().depth_m)

    def max_depth_error_m(self, since: int = 0) -> float:
        """The largest |depth - target| [m] flown since update number ``since``."""
        target = self.intent.depth_target_m
        assert target is not None
        return max(abs(d - target) for d in self.depths[since:])

    def fly(self, duration_s: float) -> None:
        for _ in range(round(duration_s / DT_S)):
            truth = self.sim.truth()
            gyro = (float(truth.rates_body_rad_s[0]), float(truth.rates_body_rad_s[1]),
                    float(truth.rates_body_rad_s[2]))
            depth = float(truth.depth_m)
            kind = self.intent.control_kind()
            self.cmd, _ = self.law.update(
                kind, self.intent, self.state, self.truth(), gyro=gyro,
                depth_m=depth, start_depth_m=depth, now_s=self.t_s, dt_s=DT_S, prev=self.cmd)
            self.cmds.append(self.cmd)
            self.depths.append(depth)
            c = self.cmd
            self.sim.set_command(ActuatorCommand(rudder_rad=c.rudder_rad, stern_rad=c.stern_rad,
                                                 bow_port_rad=c.bow_port_rad,
                                                 bow_stbd_rad=c.bow_stbd_rad,
                                                 prop_rpm=c.prop_rpm))
            self.sim.advance(DT_S)
            self.t_s += DT_S
