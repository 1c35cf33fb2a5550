"""The two sans-IO cores as an in-memory pair: AutopilotCore <-> SitlCore through codec bytes.

No sockets, no sleeps: the pair is the in-process router (:mod:`ipi_mav.router`) with each
core wrapped as a program (:class:`ipi_mav.router.CoreProgram`), so every message crosses as
bytes through two :class:`ipi_mav.mavlink.codec.MavCodec` instances, exactly as it would over
UDP, and the "wall clock" handed to the SITL core is a counter (1e-4 s per datagram).
"""

from __future__ import annotations

import hashlib
import itertools
import math

import pytest

from ipi_mav.autopilot.core import PLANE_LIMIT_RAD, AutopilotConfig, AutopilotCore, DepthLoopConfig
from ipi_mav.autopilot.runlog import RunLog
from ipi_mav.autopilot.schedule import parse_depth_steps
from ipi_mav.control.metrics import step_metrics
from ipi_mav.mavlink.codec import MavCodec
from ipi_mav.program import Address
from ipi_mav.router import CoreProgram, Router
from sim.core import SimConfig, SimCore
from sim.sitl_core import SitlConfig, SitlCore

# address labels of the router (no socket is opened)
_AP: Address = ("autopilot", 0)
_SIM: Address = ("sim", 0)


class LinkPair:
    """Autopilot and SITL cores wired through bytes by the router (h11's ConnectionPair idea)."""

    def __init__(self, ap: AutopilotCore, sitl: SitlCore) -> None:
        self.ap, self.sitl = ap, sitl
        self.ap_codec = MavCodec(system_id=1, component_id=1)
        self.sim_codec = MavCodec(system_id=1, component_id=25)
        wall = itertools.count(1e-4, 1e-4)
        self.router = Router(clock=lambda: next(wall))
        sim = CoreProgram(self.sim_codec, lambda msg, now_s: sitl.handle(msg, now_s=now_s),
                          poll=lambda now_s: sitl.poll(now_s=now_s),
                          finished=lambda: sitl.stop_reason if sitl.finished else None)
        self.router.add(sim, _SIM, peer=_AP)  # the sim's queue first, as in-process flights
        self.router.add(CoreProgram(self.ap_codec, lambda msg, now_s: ap.handle(msg)), _AP,
                        peer=_SIM)
        for msg in ap.hello():
            self.router.send(self.ap_codec.encode(msg), source=_AP, dest=_SIM)

    def pump(self, *, budget: int) -> int:
        """Deliver datagrams both ways until the SITL finishes (at most ``budget``); return
        how many were delivered."""
        result = self.router.run(budget=budget, until=lambda: self.sitl.finished, idle=True)
        if result.reason != "until":
            raise AssertionError(f"the pair did not finish: {result}")
        return result.delivered


def _budget(duration_s: float) -> int:
    """Datagrams for ``duration_s`` of a 100 Hz exchange, with room to spare."""
    return round(duration_s * 100) * 4 + 400


def _fly(*, vehicle: str, steps: str, duration_s: float, seed: int = 0,
         depth: DepthLoopConfig | None = None, initial_depth_m: float = 20.0,
         ) -> tuple[AutopilotCore, SitlCore, RunLog]:
    sim_cfg = SimConfig(vehicle=vehicle, seed=seed, initial_depth_m=initial_depth_m)
    sitl = SitlCore(SimCore(sim_cfg), SitlConfig(duration_s=duration_s))
    ap = AutopilotCore(AutopilotConfig(depth=depth or DepthLoopConfig(), vehicle=vehicle),
                       schedule=parse_depth_steps(steps))
    pair = LinkPair(ap, sitl)
    pair.pump(budget=_budget(duration_s))
    assert not sitl.failed, sitl.stop_reason
    return ap, sitl, RunLog.from_records(ap.drain_records())


def test_npsauv_depth_step_in_memory_reaches_target() -> None:
    """The paper's design (wn = 0.03, zeta = 0.7, identified Kp) on the 6-DOF model, 5 m step."""
    ap, sitl, log = _fly(vehicle="npsauv", steps="0:20,5:25", duration_s=200.0)
    # Lockstep: one actuator per sensor, every one applied, no timeouts, no resends.
    assert (ap.stats.sensor_messages == ap.stats.actuator_messages
            == sitl.stats.actuators_applied == sitl.stats.steps == 200 * 100)
    assert sitl.stats.timeouts == sitl.stats.stale_actuators == sitl.stats.resends == 0
    assert ap.stats.control_updates == 200 * 10  # 10 Hz of sim time
    m = step_metrics(log.time_s, log.true_depth_m, setpoint=25.0, step_time_s=5.0,
                     initial_value=20.0)
    assert m.steady_state_error == pytest.approx(0.0, abs=0.1)  # within 2 % of the step
    # zeta = 0.7 designs 4.6 % overshoot; the plant's 11 s dead time adds some.
    assert 2.0 < m.overshoot_pct < 15.0
    assert abs(log.depth_m[-1] - log.true_depth_m[-1]) < 0.05  # pressure depth tracks truth
    # A depth manoeuvre does not excite yaw: the heading loop keeps it straight.
    assert max(abs(h) for h in log.heading_rad[10:]) < math.radians(1.0)
    assert max(abs(s) for s in log.stern_rad) <= PLANE_LIMIT_RAD


def test_ipdt_vehicle_closed_loop_matches_the_design() -> None:
    depth = DepthLoopConfig(kp_m_s_per_rad=0.0506, dead_time_s=6.0, wn_rad_s=0.05)
    _ap, _sitl, log = _fly(vehicle="ipdt", steps="0:20,5:20.5", duration_s=200.0, depth=depth)
    final = log.true_depth_m[-1]
    assert final == pytest.approx(20.5, abs=0.02)
    overshoot = (max(log.true_depth_m) - 20.5) / 0.5
    assert 0.0 < overshoot < 0.3


def test_in_memory_pair_is_bit_reproducible_for_a_seed() -> None:
    digests = set()
    for _ in range(2):
        _ap, _sitl, log = _fly(vehicle="npsauv", steps="0:20,5:25", duration_s=30.0, seed=7)
        digests.add(hashlib.sha256(log.to_csv().encode()).hexdigest())
    assert len(digests) == 1
    _ap, _sitl, other = _fly(vehicle="npsauv", steps="0:20,5:25", duration_s=30.0, seed=8)
    assert hashlib.sha256(other.to_csv().encode()).hexdigest() not in digests


def _free_surge(*, loop: bool) -> RunLog:
    from ipi_mav.autopilot.core import SurgeLoopConfig

    sitl = SitlCore(SimCore(SimConfig(surge="free", u_m_s=0.8)), SitlConfig(duration_s=80.0))
    # fixed depth gains: the surge loop alone (scheduled on the measured speed, the depth
    # gains would change the dive, and so its drag, with the speed the loop is holding)
    ap = AutopilotCore(AutopilotConfig(surge=SurgeLoopConfig(enabled=loop),
                                       depth=DepthLoopConfig(gain_schedule=0)),
                       schedule=parse_depth_steps("0:20,5:30"))
    LinkPair(ap, sitl).pump(budget=_budget(80.0))
    return RunLog.from_records(ap.drain_records())


def test_surge_loop_holds_speed_through_a_dive_in_free_surge() -> None:
    """In free surge the dive drags the vehicle; the propeller loop keeps u near 0.8 m/s."""
    held, open_loop = _free_surge(loop=True), _free_surge(loop=False)
    sag_held = 0.8 - min(held.surge_m_s)
    sag_open = 0.8 - min(open_loop.surge_m_s)
    assert sag_open > 0.06  # the manoeuvre's drag is real (X'ww w², X'δsδs δs², ...)
    assert sag_held < 0.6 * sag_open
    assert held.surge_m_s[-1] == pytest.approx(0.8, abs=0.02)
    assert max(held.prop_rpm) > max(open_loop.prop_rpm)  # it did push harder


def test_heading_loop_turns_the_6dof_model_to_a_new_heading() -> None:
    """The rudder sign is right on the real model: a 10° heading change converges."""
    from ipi_mav.autopilot.modes import Mode
    from ipi_mav.autopilot.vehicle_state import VehicleState

    sitl = SitlCore(SimCore(SimConfig()), SitlConfig(duration_s=60.0))
    state = VehicleState(mode=Mode.ALT_HOLD, armed=True, heading_target_rad=math.radians(10.0))
    ap = AutopilotCore(AutopilotConfig(), state=state, schedule=parse_depth_steps("0:20"))
    LinkPair(ap, sitl).pump(budget=_budget(60.0))
    log = RunLog.from_records(ap.drain_records())
    assert math.degrees(log.heading_rad[-1]) == pytest.approx(10.0, abs=0.3)
    assert math.degrees(max(log.heading_rad)) < 11.5  # < 15 % overshoot
    assert max(abs(log.true_depth_m - 20.0)) < 0.05  # the turn does not upset the depth loop
