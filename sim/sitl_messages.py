"""The SITL's messages: what one exchange step sends, and how an answer is read.

:class:`StepMessages` turns the plant's state into the messages of one exchange step
(HEARTBEAT and HIL_STATE_QUATERNION when due on their sim-time schedules, then the
HIL_SENSOR: the order of :mod:`sim.sitl_core`'s "Rates"), decodes the autopilot's
HIL_ACTUATOR_CONTROLS into an :class:`~sim.actuators.ActuatorCommand` (a repeat of the
last controls takes a shortcut), and answers MAV_CMD_SET_MESSAGE_INTERVAL for the truth
message. Sans-IO, like the :class:`sim.sitl_core.SitlCore` that owns it.
"""

from __future__ import annotations

import math
from typing import Protocol

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from ipi_mav.mavlink import hil
from sim.actuators import ActuatorCommand
from sim.core import TruthState
from sim.sensors import SensorSample
from sim.sitl_config import SitlConfig, SitlStats

__all__ = ["Plant", "SnapshotPlant", "StepMessages"]

_US_PER_S = 1_000_000


class Plant(Protocol):
    """What :class:`sim.sitl_core.SitlCore` drives (:class:`sim.core.SimCore` satisfies it)."""

    @property
    def time_usec(self) -> int: ...
    @property
    def command(self) -> ActuatorCommand: ...
    def set_command(self, cmd: ActuatorCommand) -> None: ...
    def advance(self, dt_s: float) -> None: ...
    def sensors(self) -> SensorSample: ...
    def truth(self) -> TruthState: ...


class SnapshotPlant(Plant, Protocol):
    """A plant that can be put back to an earlier state (:class:`sim.core.SimCore` can)."""

    def snapshot(self) -> object: ...
    def restore(self, snapshot: object) -> None: ...


def _interval_us(rate_hz: float) -> int:
    """The sim-time period [µs] of a rate [Hz]; 0 for a rate of 0 (never)."""
    return 0 if rate_hz == 0.0 else round(_US_PER_S / rate_hz)


class StepMessages:
    """The messages of one plant's exchange steps, and the decoding of its answers.

    Parameters
    ----------
    plant
        The simulator, at its initial state (its command is the "previous" command
        that non-finite controls fall back to).
    config
        The exchange (rates, scaling, origin).
    stats
        The counters of the run (rejected and clipped values, ignored messages).

    Attributes
    ----------
    next_hb_us, next_truth_us : int
        Sim time [µs] at or after which the next HEARTBEAT / HIL_STATE_QUATERNION is due.
    last_key : tuple of float or None
        ``controls[:5]`` of the last answer decoded, None if its values were rejected
        or clipped (such an answer is decoded afresh each time).
    last_cmd : ActuatorCommand
        The command of that answer (the plant's initial command before any).
    """

    __slots__ = ("_cfg", "_hb_us", "_hil_prev", "_period_us", "_plant", "_stats", "_truth_us",
                 "last_cmd", "last_key", "next_hb_us", "next_truth_us")

    def __init__(self, plant: Plant, config: SitlConfig, stats: SitlStats) -> None:
        self._plant = plant
        self._cfg = config
        self._stats = stats
        self._period_us = config.period_usec
        self._truth_us = _interval_us(config.truth_rate_hz)
        self._hb_us = _interval_us(config.heartbeat_rate_hz)
        self.next_truth_us = self.next_hb_us = plant.time_usec
        start = plant.command
        self._hil_prev = hil.HilCommand(
            rudder_rad=start.rudder_rad, stern_rad=start.stern_rad,
            bow_port_rad=start.bow_port_rad, bow_stbd_rad=start.bow_stbd_rad,
            prop_rpm=start.prop_rpm,
        )
        self.last_key: tuple[float, ...] | None = None
        self.last_cmd: ActuatorCommand = start

    def step(self) -> tuple[list[mavlink2.MAVLink_message], int, int]:
        """Heartbeat and truth (if due) and the HIL_SENSOR of the plant's current sim
        time, with the next heartbeat and truth times: not stored (the caller stores
        them in :attr:`next_hb_us` / :attr:`next_truth_us` once the step is taken)."""
        plant = self._plant
        t_us = plant.time_usec
        out: list[mavlink2.MAVLink_message] = []
        next_hb, next_truth = self.next_hb_us, self.next_truth_us
        if self._hb_us and t_us >= next_hb:
            out.append(hil.sim_heartbeat_msg())
            next_hb += self._hb_us * (1 + (t_us - next_hb) // self._hb_us)
        if self._truth_us and t_us >= next_truth:
            out.append(self._truth_msg(plant.truth()))
            next_truth += self._truth_us * (1 + (t_us - next_truth) // self._truth_us)
        out.append(hil.sensor_to_msg(plant.sensors(), time_usec=t_us))
        return out, next_hb, next_truth

    def _truth_msg(self, tr: TruthState) -> mavlink2.MAVLink_message:
        vb = tr.velocity_body_m_s
        return hil.truth_to_msg(
            time_usec=tr.time_usec, quaternion=tr.quaternion,
            rates_body_rad_s=tr.rates_body_rad_s, position_ned_m=tr.position_ned_m,
            velocity_ned_m_s=tr.velocity_ned_m_s,
            speed_m_s=math.sqrt(vb[0] * vb[0] + vb[1] * vb[1] + vb[2] * vb[2]),
            specific_force_body_m_s2=tr.specific_force_body_m_s2, origin=self._cfg.origin,
        )

    def decode(self, msg: mavlink2.MAVLink_message) -> tuple[ActuatorCommand, int]:
        """The command of a HIL_ACTUATOR_CONTROLS and the ``time_usec`` it echoes.

        A repeat of the last controls returns :attr:`last_cmd` itself (the same object:
        callers test ``is`` to tell that the controls did not change).
        """
        controls = msg.controls
        key = (controls[0], controls[1], controls[2], controls[3], controls[4])
        if key == self.last_key:
            # The autopilot repeats its output between control updates (e.g. 9 of 10
            # answers at a 10 Hz controller and a 100 Hz exchange): same controls, same
            # command. NaN never compares equal, so rejected values take the full path.
            return self.last_cmd, int(msg.time_usec)
        dec = hil.msg_to_actuator_command(msg, previous=self._hil_prev, scaling=self._cfg.scaling)
        stats = self._stats
        if dec.rejected:
            stats.rejected_values += dec.rejected
        if dec.clipped:
            stats.clipped_values += dec.clipped
        c = dec.command
        self._hil_prev = c
        cmd = ActuatorCommand(c.rudder_rad, c.stern_rad, c.bow_port_rad, c.bow_stbd_rad,
                              c.prop_rpm)
        if not dec.rejected and not dec.clipped:
            self.last_key, self.last_cmd = key, cmd
        else:
            self.last_key = None
        return cmd, dec.time_usec

    def command_long(self, msg: mavlink2.MAVLink_message,
                     out: list[mavlink2.MAVLink_message]) -> None:
        """Answer a COMMAND_LONG addressed to the sim (else count it as ignored): an ACK
        to MAV_CMD_SET_MESSAGE_INTERVAL for HIL_STATE_QUATERNION (its rate changes; never
        faster than the exchange), UNSUPPORTED to anything else; appended to ``out``."""
        if msg.target_system not in (0, hil.SIM_SYSTEM_ID) or msg.target_component not in (
                0, hil.SIM_COMPONENT_ID):
            self._stats.ignored_messages += 1
            return
        result = mavlink2.MAV_RESULT_UNSUPPORTED
        if (msg.command == mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL
                and msg.param1 == mavlink2.MAVLINK_MSG_ID_HIL_STATE_QUATERNION):
            interval = float(msg.param2)
            if interval < 0.0:
                self._truth_us = 0
                result = mavlink2.MAV_RESULT_ACCEPTED
            elif interval == 0.0:
                self._truth_us = _interval_us(self._cfg.truth_rate_hz)
                result = mavlink2.MAV_RESULT_ACCEPTED
            elif math.isfinite(interval):
                # never faster than the exchange, whole exchange periods
                periods = max(1, round(interval / self._period_us))
                self._truth_us = periods * self._period_us
                result = mavlink2.MAV_RESULT_ACCEPTED
            else:
                result = mavlink2.MAV_RESULT_DENIED
            self.next_truth_us = min(self.next_truth_us, self._plant.time_usec + self._truth_us)
        out.append(mavlink2.MAVLink_command_ack_message(
            msg.command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()))
