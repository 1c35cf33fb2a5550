"""The depth-sensor failsafe surfaces the NPS AUV II without depth (issue 7), in process.

SimCore (full 6-DOF NPS AUV II, sensor noise on) + SitlCore (lockstep) + AutopilotCore +
FailsafeMonitor + GcsCore on one VehicleState, the messages handed over as objects (no
sockets); the ground station's view is what ``GcsCore.tick`` sends. A pressure fault is
injected into the HIL_SENSOR messages while the vehicle holds 30 m: NaN, a stuck reading, or
a reading jumping at random by up to +-20 m. The checks are on the simulator's **truth**:

* the fault trips the failsafe (STATUSTEXT "Depth sensor error!", HEARTBEAT
  ``MAV_STATE_EMERGENCY``, SYS_STATUS pressure-sensor health bit cleared, mode SURFACE);
* the open-loop climb holds its pitch (never beyond FS_SURF_PITCH + 3 deg, never nose down
  by more than 5 deg: no loop) and brings the true depth to the surface: the model has no
  free surface (the hull can fly above z = 0), so the climb must end on its own budget,
  and at its end the true depth is between -0.3 x 30 m (the margin's overshoot, in the
  model only) and +0.5 m;
* after the climb everything is neutral (planes 0, propeller 0);
* a sensor that becomes plausible again clears the failsafe after 2 s and SURFACE goes on
  closed loop to the surface depth (0.1 m) without a stern-plane bump;
* FS_PRESS_ACTION = 1 keeps ArduSub's behaviour (MANUAL, neutral, no climb).

The simulator exchanges at 50 Hz (sensors and truth) to keep each case to a few seconds.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
from numpy.typing import NDArray
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from ipi_mav.autopilot.core import PLANE_LIMIT_RAD, AutopilotCore
from ipi_mav.autopilot.failsafe import FailsafeMonitor
from ipi_mav.autopilot.modes import Mode
from ipi_mav.autopilot.params import ParamStore
from ipi_mav.autopilot.runlog import LogRecord
from ipi_mav.autopilot.vehicle_state import VehicleState
from ipi_mav.gcs.core import GcsCore
from ipi_mav.gcs.port import params_from_depth_loop
from ipi_mav.mavlink.pressure import depth_to_pressure_hpa
from sim.core import SimConfig, SimCore
from sim.sitl_core import SitlConfig, SitlCore

M = mavlink2
START_DEPTH_M = 30.0
#: A fault: (sim time [s], true pressure [hPa], rng) -> pressure sent [hPa].
Fault = Callable[[float, float, np.random.Generator], float]


class SimRig:
    """NPS AUV II simulator <-> autopilot (control + failsafes + ground-station core)."""

    def __init__(self, *, seed: int = 5, surge: str = "hold", **params: float) -> None:
        plant = SimCore(SimConfig(initial_depth_m=START_DEPTH_M, seed=seed,
                                  surge=surge))  # type: ignore[arg-type]
        self.plant = plant
        self.sitl = SitlCore(plant, SitlConfig(rate_hz=50.0, truth_rate_hz=50.0,
                                               heartbeat_rate_hz=0.0))
        self.state = VehicleState(mode=Mode.ALT_HOLD, armed=True, depth_target_m=START_DEPTH_M)
        self.ap = AutopilotCore(state=self.state)
        overrides = dict(params_from_depth_loop(self.ap.depth_config))
        overrides.update(params)
        self.gcs = GcsCore(self.state, ParamStore(overrides=overrides))
        self.fs = FailsafeMonitor(self.state, sensor_count=lambda: self.ap.stats.sensor_messages,
                                  gate=self.ap.gate, on_sim_link=self.ap.set_sim_link_lost)
        self.rng = np.random.default_rng(seed)
        self.fault: Fault | None = None
        self.records: list[LogRecord] = []
        self.sent: list[tuple[float, Any]] = []  # (sim time, message) the ground station got
        self._pending: list[Any] = list(self.ap.hello())
        self._stuck_hpa: float | None = None

    @property
    def t_s(self) -> float:
        return self.ap.sim_time_s

    def fly(self, duration_s: float) -> None:
        """Run the lockstep exchange for ``duration_s`` of sim time."""
        end_s = self.t_s + duration_s
        while self.t_s < end_s - 1e-9:
            replies: list[Any] = []
            for msg in self._pending:
                for m in self.sitl.handle(msg, now_s=0.0):
                    if m.get_type() == "HIL_SENSOR" and self.fault is not None:
                        m.abs_pressure = self.fault(int(m.time_usec) / 1e6, float(m.abs_pressure),
                                                    self.rng)
                    replies += self.ap.handle(m)
            assert replies, "the lockstep exchange stalled"
            self._pending = replies
            now = self.t_s
            self.fs.service(sim_time_s=now, wall_s=now / 10.0)  # wall time runs too
            self.sent += [(now, m) for m in self.gcs.tick(now)]
            self.records += self.ap.drain_records()

    # ------------------------------------------------------------------ what the GCS saw
    def texts(self) -> list[str]:
        return [m.text for _, m in self.sent if m.get_type() == "STATUSTEXT"]

    def statuses(self, t0_s: float = 0.0, t1_s: float = math.inf) -> set[int]:
        return {int(m.system_status) for t, m in self.sent
                if m.get_type() == "HEARTBEAT" and t0_s <= t <= t1_s}

    def pressure_healthy(self) -> bool:
        st = [m for _, m in self.sent if m.get_type() == "SYS_STATUS"][-1]
        health = int(st.onboard_control_sensors_health)
        return bool(health & M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE)

    def signal(self, name: str, t0_s: float = 0.0,
               t1_s: float = math.inf) -> NDArray[np.float64]:
        return np.array([getattr(r, name) for r in self.records if t0_s <= r.time_s <= t1_s])

    def text_time(self, prefix: str) -> float:
        for t, m in self.sent:
            if m.get_type() == "STATUSTEXT" and m.text.startswith(prefix):
                return t
        raise AssertionError(f"no STATUSTEXT starting {prefix!r}; got {self.texts()}")


def _nan(t: float, p: float, rng: np.random.Generator) -> float:
    return math.nan


def _jumping(t: float, p: float, rng: np.random.Generator) -> float:
    return p + float(rng.uniform(-1.0, 1.0)) * (depth_to_pressure_hpa(20.0) -
                                                 depth_to_pressure_hpa(0.0))


def _fly_fault(fault_name: str) -> tuple[SimRig, float]:
    """Hold 30 m, inject the fault at t = 20 s, fly on past the climb; return (rig, t_fault)."""
    rig = SimRig()
    rig.fly(20.0)
    t_fault = rig.t_s
    if fault_name == "stuck":
        stuck = depth_to_pressure_hpa(START_DEPTH_M)
        rig.fault = lambda t, p, rng: stuck
        # a stuck sensor on a vehicle at rest cannot be told from a good one; the ground
        # station then asks for 25 m: the controller, seeing 30 m for ever, pitches up
        # and the INS cross-check notices that the depth does not follow
        rig.state.commander.set_depth_target(25.0)
    else:
        rig.fault = {"nan": _nan, "jumping": _jumping}[fault_name]
    rig.fly(320.0)
    return rig, t_fault


@pytest.mark.parametrize("fault_name", ["nan", "stuck", "jumping"])
def test_persistent_pressure_fault_surfaces_open_loop(fault_name: str) -> None:
    rig, t_fault = _fly_fault(fault_name)
    t_trip = rig.text_time("Depth sensor error!")
    t_over = rig.text_time("Open-loop surfacing over")
    assert t_fault < t_trip < t_fault + (60.0 if fault_name == "stuck" else 1.0)
    assert "Mode SURFACE" in rig.texts()
    assert M.MAV_STATE_EMERGENCY in rig.statuses(t_trip + 1.0, t_over)
    assert not rig.pressure_healthy()
    # the climb: pitch held, no loop, planes not pinned at their limit
    pitch = np.degrees(rig.signal("pitch_rad", t_trip, t_over))
    stern = rig.signal("stern_rad", t_trip, t_over)
    assert pitch.max() < 15.0 + 3.0 and pitch.min() > -5.0
    assert np.mean(np.abs(stern) >= 0.999 * PLANE_LIMIT_RAD) < 0.05
    # the true depth at the end of the climb: at the surface (the model has no free surface)
    depth_end = rig.signal("true_depth_m", t_over - 0.5, t_over)[-1]
    assert -0.3 * START_DEPTH_M < depth_end < 0.5, depth_end
    print(f"\n{fault_name}: tripped {t_trip - t_fault:.2f} s after the fault, climb "
          f"{t_over - t_trip:.0f} s, true depth at its end {depth_end:.2f} m, pitch "
          f"{pitch.min():.1f}..{pitch.max():.1f} deg, stern {np.degrees(stern.min()):.1f}.."
          f"{np.degrees(stern.max()):.1f} deg")
    # afterwards: everything neutral, still SURFACE, still the failsafe
    after = [r for r in rig.records if r.time_s > t_over + 0.5]
    assert after and all(r.stern_rad == 0.0 and r.prop_rpm == 0.0 and r.rudder_rad == 0.0
                         for r in after)
    assert rig.state.mode == Mode.SURFACE and "depth_sensor" in rig.state.failsafes


def test_a_pitch_the_planes_cannot_hold_saturates_them_but_never_loops() -> None:
    """FS_SURF_PITCH = 30 deg needs more than the 20 deg of stern plane at 0.8 m/s."""
    rig = SimRig(FS_SURF_PITCH=30.0)
    rig.fly(20.0)
    rig.fault = _nan
    rig.fly(230.0)
    t_trip = rig.text_time("Depth sensor error!")
    t_over = rig.text_time("Open-loop surfacing over")
    pitch = np.degrees(rig.signal("pitch_rad", t_trip, t_over))
    stern = rig.signal("stern_rad", t_trip, t_over)
    assert np.mean(np.abs(stern) >= 0.999 * PLANE_LIMIT_RAD) > 0.5  # pinned at the limit
    assert pitch.max() < 22.0 and pitch.min() > -5.0  # levels off near 20 deg, no loop
    depth_end = rig.signal("true_depth_m", t_over - 0.5, t_over)[-1]
    assert -0.3 * START_DEPTH_M < depth_end < 0.5, depth_end
    print(f"\n30 deg asked: pitch {pitch.max():.1f} deg held, climb {t_over - t_trip:.0f} s, "
          f"true depth at its end {depth_end:.2f} m")


def test_sensor_recovery_mid_climb_continues_surface_closed_loop() -> None:
    rig = SimRig()
    rig.fly(20.0)
    rig.fault = _nan
    rig.fly(90.0)
    assert rig.state.open_loop_surface
    depth_at_recovery = rig.plant.truth().depth_m
    assert 5.0 < depth_at_recovery < START_DEPTH_M - 5.0  # well into the climb
    rig.fault = None
    t_back = rig.t_s
    rig.fly(1.5)
    assert "depth_sensor" in rig.state.failsafes  # not before SENSOR_RECOVERY_S
    rig.fly(1.0)
    assert "depth_sensor" not in rig.state.failsafes and not rig.state.open_loop_surface
    assert "Depth sensor plausible again: SURFACE closed loop" in rig.texts()
    assert rig.state.mode == Mode.SURFACE and rig.state.depth_target_m == pytest.approx(0.1)
    # bumpless handover from the pitch hold to the I + PI depth loop
    stern = np.degrees(rig.signal("stern_rad", t_back, t_back + 5.0))
    assert np.max(np.abs(np.diff(stern))) < 2.0
    rig.fly(200.0)
    # at the surface: the sensor reads 0 above z = 0 (the model has no free surface and the
    # hull can rise on above it, slowly); the loop holds the reading at the target
    measured = rig.signal("depth_m", rig.t_s - 30.0)
    assert np.all(np.abs(measured - 0.1) < 0.3), (measured.min(), measured.max())
    assert np.all(rig.signal("true_depth_m", rig.t_s - 30.0) < 0.5)
    assert rig.statuses(rig.t_s - 5.0) == {M.MAV_STATE_ACTIVE}
    assert rig.pressure_healthy()


def test_press_action_1_is_ardusubs_manual_neutral() -> None:
    rig = SimRig(FS_PRESS_ACTION=1)
    rig.fly(20.0)
    rig.fault = _nan
    rig.fly(30.0)
    assert "depth_sensor" in rig.state.failsafes and rig.state.mode == Mode.MANUAL
    assert not rig.state.open_loop_surface
    assert rig.ap.command.stern_rad == 0.0 and rig.ap.command.prop_rpm == 0.0
    assert M.MAV_STATE_CRITICAL in rig.statuses(rig.t_s - 5.0)
    assert M.MAV_STATE_EMERGENCY not in rig.statuses()
    # neutrally buoyant and unpowered: it does not surface (why option 2 is the default)
    assert rig.plant.truth().depth_m > START_DEPTH_M - 2.0


def test_press_action_0_only_warns() -> None:
    rig = SimRig(FS_PRESS_ACTION=0)
    rig.fly(10.0)
    rig.fault = _nan
    rig.fly(5.0)
    assert "depth_sensor" in rig.state.failsafes and rig.state.mode == Mode.ALT_HOLD
    assert any(t.endswith("warning only") for t in rig.texts())


def test_no_false_trip_over_a_clean_dive_and_climb() -> None:
    """The cross-check (FS_PRESS_XTOL) stays quiet on a healthy sensor while moving."""
    rig = SimRig()
    rig.fly(5.0)
    rig.state.commander.set_depth_target(40.0)
    rig.fly(100.0)
    rig.state.commander.set_depth_target(20.0)
    rig.fly(100.0)
    assert rig.ap.gate.rejected == 0 and not rig.state.failsafes
