"""What a control update reports: the log record (``run.csv``) and the telemetry snapshot.

:class:`Measurements` holds what the control side last measured (depth from pressure,
its rate, temperature, body rates); :func:`log_record` and :func:`telemetry` build the
two outputs of a control update from it, the ground truth
(:class:`ipi_mav.autopilot.truth.Truth`), the command and the depth controller's step
(its terms through :func:`ipi_mav.control.loops.step_terms`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

from ipi_mav.autopilot.runlog import LogRecord
from ipi_mav.autopilot.sensor_gate import SensorGate
from ipi_mav.autopilot.truth import Truth
from ipi_mav.autopilot.vehicle_state import Telemetry
from ipi_mav.control.ipi import ControllerStep
from ipi_mav.control.loops import step_terms
from ipi_mav.control.schedule_rule import ScheduledGains
from ipi_mav.mavlink.hil import HilCommand

__all__ = ["AutopilotStats", "Measurements", "log_record", "telemetry"]


@dataclass
class AutopilotStats:
    """Counters of one :class:`AutopilotCore` (mutable; read them)."""

    sensor_messages: int = 0
    actuator_messages: int = 0
    control_updates: int = 0
    state_messages: int = 0
    other_messages: int = 0
    rejected_samples: int = 0
    sim_resets: int = 0
    sim_heartbeats: int = 0
    stale_sensors: int = 0


@dataclass
class Measurements:
    """The control side's last measurements (mutable; NaN until measured).

    Attributes
    ----------
    depth_m
        Depth from the last accepted pressure sample [m].
    depth_rate_m_s
        Its rate over the last control period [m/s].
    pressure_hpa
        The last accepted absolute pressure [hPa].
    temperature_c
        Water temperature [°C].
    gyro
        Body rates (p, q, r) of the last ``HIL_SENSOR`` [rad/s].
    last_depth_for_rate_m
        The depth at the last control update, for the rate (None: start afresh).
    """

    depth_m: float = math.nan
    depth_rate_m_s: float = math.nan
    pressure_hpa: float = math.nan
    temperature_c: float = math.nan
    gyro: tuple[float, float, float] = (0.0, 0.0, 0.0)
    last_depth_for_rate_m: float | None = None

    def update_rate(self, dt_s: float) -> None:
        """At a control update ``dt_s`` [s] after the last: the depth rate over it."""
        depth = self.depth_m
        depth_ok = math.isfinite(depth)
        if depth_ok and self.last_depth_for_rate_m is not None and dt_s > 0.0:
            self.depth_rate_m_s = (depth - self.last_depth_for_rate_m) / dt_s
        self.last_depth_for_rate_m = depth if depth_ok else None

    def accept_pressure(self, now_s: float, p_hpa: float, temperature_c: float,
                        atmosphere_hpa: float, rho_g: float, gate: SensorGate,
                        params: Mapping[str, float], vd_m_s: float) -> bool:
        """Take a pressure sample if the gate finds it plausible (False: rejected).

        Depth ``100 (p − p_atm) / (ρ g)`` [m] (:func:`ipi_mav.mavlink.pressure.pressure_to_depth_m`
        inlined, same operations and bits: this runs for every sensor message), checked by
        ``gate`` against ``FS_DRATE_MAX`` and ``FS_PRESS_XTOL`` and the INS vertical
        velocity ``vd_m_s``; a rejected sample leaves the last good depth in place.
        """
        depth = (100.0 * (p_hpa - atmosphere_hpa) / rho_g
                 if math.isfinite(p_hpa) and p_hpa >= 0.0 else math.nan)
        max_rate = params.get("FS_DRATE_MAX", 5.0)
        xtol = params.get("FS_PRESS_XTOL", 1.0)
        if not gate.accept(now_s, depth, max_rate, vd_m_s, xtol):  # (positional: every sample)
            return False
        self.pressure_hpa = p_hpa
        self.depth_m = depth
        self.temperature_c = temperature_c
        return True


def log_record(now_s: float, setpoint_m: float, m: Measurements, truth: Truth,
               cmd: HilCommand, step: ControllerStep | None,
               heading_setpoint_rad: float | None) -> LogRecord:
    """The log record of a control update (``cmd``: the command it computed)."""
    stern = cmd.stern_rad
    u_unsat, ff_i, fb_p, fb_i, saturated = step_terms(step, stern)
    return LogRecord(
        time_s=now_s,
        setpoint_m=setpoint_m,
        depth_m=m.depth_m,
        true_depth_m=truth.depth_m,
        stern_rad=stern,
        stern_unsat_rad=u_unsat,
        ff_i_rad=ff_i,
        fb_p_rad=fb_p,
        fb_i_rad=fb_i,
        saturated_flag=1.0 if saturated else 0.0,
        pitch_rad=truth.pitch_rad if truth.valid else math.nan,
        pitch_rate_rad_s=m.gyro[1],
        heave_m_s=truth.heave_m_s,
        surge_m_s=truth.surge_m_s,
        heading_rad=truth.yaw_rad if truth.valid else math.nan,
        heading_setpoint_rad=(heading_setpoint_rad if heading_setpoint_rad is not None
                              else math.nan),
        rudder_rad=cmd.rudder_rad,
        prop_rpm=cmd.prop_rpm,
        engaged_flag=1.0 if step is not None else 0.0,
    )


def telemetry(now_s: float, dt_s: float, m: Measurements, truth: Truth, cmd: HilCommand,
              controls: list[float], *, prop_channel: int, step: ControllerStep | None,
              setpoint_m: float, sim_link_ok: bool, sensor_ok: bool,
              gains: ScheduledGains | None = None, depth_ctl_ok: bool = True) -> Telemetry:
    """The telemetry snapshot after a control update (``cmd``: the command sent; ``gains``
    the depth loop's active ones)."""
    v = truth.v_ned_m_s
    _u_unsat, ff_i, fb_p, fb_i, saturated = step_terms(step, cmd.stern_rad)
    gyro = m.gyro
    return Telemetry(
        valid=True,
        time_s=now_s,
        depth_m=m.depth_m,
        depth_rate_m_s=m.depth_rate_m_s,
        pressure_abs_pa=m.pressure_hpa * 100.0,
        temperature_c=m.temperature_c,
        roll_rad=truth.roll_rad,
        pitch_rad=truth.pitch_rad,
        yaw_rad=truth.yaw_rad,
        p_rad_s=gyro[0],
        q_rad_s=gyro[1],
        r_rad_s=gyro[2],
        vn_m_s=v[0],
        ve_m_s=v[1],
        vd_m_s=v[2],
        surge_m_s=truth.surge_m_s if math.isfinite(truth.surge_m_s) else 0.0,
        stern_plane_rad=cmd.stern_rad,
        bow_plane_rad=cmd.bow_port_rad,
        rudder_rad=cmd.rudder_rad,
        propeller=controls[prop_channel],
        controls=tuple(controls),
        setpoint_m=setpoint_m,
        measurement_m=m.depth_m,
        ff_i=ff_i,
        fb_p=fb_p,
        fb_i=fb_i,
        output=cmd.stern_rad,
        saturated=saturated,
        sim_link_ok=sim_link_ok,
        sensor_ok=sensor_ok,
        loop_rate_hz=1.0 / dt_s if dt_s > 0.0 else math.nan,
        sched_speed_m_s=gains.speed_m_s if gains is not None else math.nan,
        sched_kp_m_s_per_rad=gains.kp_m_s_per_rad if gains is not None else math.nan,
        sched_dead_time_s=gains.dead_time_s if gains is not None else math.nan,
        kc=gains.kc if gains is not None else math.nan,
        ti_s=gains.ti_s if gains is not None else math.nan,
        depth_ctl_ok=depth_ctl_ok,
    )
