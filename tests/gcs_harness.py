"""Test helper: a GcsCore driven through real MAVLink 2 bytes, no sockets.

Every message goes GCS codec -> bytes -> autopilot codec -> GcsCore -> autopilot
codec -> bytes -> GCS codec, so a reply that pymavlink cannot pack or parse
fails the test, exactly as it would on the wire.
"""

from __future__ import annotations

import math
from collections import deque
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from ipi_mav.autopilot.core import (
    NPSAUV_DEAD_TIME_S,
    NPSAUV_KP_M_S_PER_RAD,
    PLANE_LIMIT_RAD,
    AutopilotCore,
)
from ipi_mav.autopilot.params import ParamStore
from ipi_mav.autopilot.vehicle_state import Telemetry, VehicleState
from ipi_mav.gcs.core import GcsConfig, GcsCore
from ipi_mav.gcs.port import params_from_depth_loop
from ipi_mav.mavlink.codec import MavCodec
from ipi_mav.mavlink.pressure import depth_to_pressure_hpa

M = mavlink2


class GcsLink:
    """A GcsCore plus a ground-station codec (default MAVProxy's 255/230)."""

    def __init__(self, *, state: VehicleState | None = None, params: ParamStore | None = None,
                 config: GcsConfig | None = None, gcs_system: int = 255,
                 gcs_component: int = 230) -> None:
        self.state = state if state is not None else VehicleState()
        self.core = GcsCore(self.state, params, config=config)
        self.gcs = MavCodec(system_id=gcs_system, component_id=gcs_component)
        self.ap = MavCodec(system_id=1, component_id=1)
        self.now_s = 0.0

    def _wire(self, replies: list[Any]) -> list[Any]:
        out: list[Any] = []
        for reply in replies:
            decoded = self.gcs.feed(self.ap.encode(reply))
            assert len(decoded) == 1, f"reply {reply} did not survive the wire"
            out.append(decoded[0])
        return out

    def send(self, msg: Any, now_s: float | None = None, *, codec: MavCodec | None = None
             ) -> list[Any]:
        """Send ``msg`` from the GCS; return the decoded replies."""
        if now_s is not None:
            self.now_s = now_s
        data = (codec or self.gcs).encode(msg)
        replies: list[Any] = []
        for m in self.ap.feed(data):
            replies.extend(self.core.handle(m, self.now_s))
        return self._wire(replies)

    def tick(self, now_s: float) -> list[Any]:
        self.now_s = now_s
        return self._wire(self.core.tick(now_s))

    def run(self, t0_s: float, t1_s: float, dt_s: float = 0.01) -> list[Any]:
        """Tick from t0 to t1 (exclusive) in steps of dt; return everything sent."""
        out: list[Any] = []
        n = round((t1_s - t0_s) / dt_s)
        for i in range(n):
            out.extend(self.tick(t0_s + i * dt_s))
        return out

    def sensor(self, depth_m: float = 5.0, **fields: Any) -> None:
        """Pretend the control side has processed a sensor message at depth ``depth_m``."""
        base = dict(valid=True, time_s=self.now_s, depth_m=depth_m,
                    pressure_abs_pa=101325.0 + 1025.0 * 9.80665 * depth_m,
                    temperature_c=12.5, measurement_m=depth_m)
        base.update(fields)
        self.state.telemetry = Telemetry(**base)

    # --- shorthands ----------------------------------------------------------------------
    def command(self, cmd: int, *params: float, target_system: int = 1,
                target_component: int = 1) -> list[Any]:
        p = list(params) + [0.0] * (7 - len(params))
        return self.send(M.MAVLink_command_long_message(
            target_system, target_component, cmd, 0, *p))

    def command_int(self, cmd: int, frame: int, p1: float = 0.0, p2: float = 0.0,
                    p3: float = 0.0, p4: float = 0.0, x: int = 0, y: int = 0,
                    z: float = 0.0) -> list[Any]:
        return self.send(M.MAVLink_command_int_message(1, 1, frame, cmd, 0, 0, p1, p2, p3, p4,
                                                       x, y, z))

    def set_mode(self, mode: int) -> list[Any]:
        return self.command(M.MAV_CMD_DO_SET_MODE, 1, mode)

    def arm(self, force: bool = False) -> list[Any]:
        return self.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, 2989 if force else 0)

    def target_global(self, alt_m: float, *, mask: int = 3579, frame: int = 5) -> list[Any]:
        return self.send(M.MAVLink_set_position_target_global_int_message(
            0, 1, 1, frame, mask, 0, 0, alt_m, 0, 0, 0, 0, 0, 0, 0, 0))


def of_type(msgs: list[Any], kind: str) -> list[Any]:
    return [m for m in msgs if m.get_type() == kind]


def acks(msgs: list[Any]) -> list[tuple[int, int]]:
    return [(m.command, m.result) for m in of_type(msgs, "COMMAND_ACK")]


def texts(msgs: list[Any]) -> list[str]:
    return [m.text for m in of_type(msgs, "STATUSTEXT")]


def ready_link(depth_m: float = 5.0, **kwargs: Any) -> GcsLink:
    """A link whose vehicle has a valid depth (pre-arm checks pass)."""
    link = GcsLink(**kwargs)
    link.sensor(depth_m)
    return link


def isclose(a: float, b: float, tol: float = 1e-6) -> bool:
    return math.isclose(a, b, rel_tol=0.0, abs_tol=tol)


#: Control period of :class:`IpdtRig` [s of sim time].
RIG_DT_S = 0.05


class IpdtRig:
    """An IPDT plant ``kp e^{-dead_s s}/s`` (default: the NPS AUV II's identified model)
    <-> AutopilotCore <-> one VehicleState <-> GcsCore <-> a GCS codec, as the autopilot
    process wires them minus the sockets: ground-station messages go to the GcsCore through
    MAVLink bytes, sensor messages to the AutopilotCore every ``RIG_DT_S`` of sim time.
    ``sent`` holds every message the ground station received (replies and telemetry),
    ``sterns`` every stern plane commanded [rad]."""

    def __init__(self, *, kp: float = NPSAUV_KP_M_S_PER_RAD,
                 dead_s: float = NPSAUV_DEAD_TIME_S, depth_m: float = 20.0,
                 params: dict[str, float] | None = None) -> None:
        self.state = VehicleState()  # ArduSub power-on: MANUAL, disarmed
        self.ap = AutopilotCore(state=self.state)
        overrides = {**params_from_depth_loop(self.ap.depth_config), **(params or {})}
        self.params = ParamStore(overrides=overrides)
        self.gcs = GcsCore(self.state, self.params)
        self.gcs_codec = MavCodec(system_id=255, component_id=190)
        self.ap_codec = MavCodec(system_id=1, component_id=1)
        self.kp = kp
        self.depth_m = depth_m
        self.delay: deque[float] = deque([0.0] * round(dead_s / RIG_DT_S))
        self.t_us = 0
        self.sent: list[Any] = []
        self.sterns: list[float] = []

    def send(self, msg: Any) -> list[Any]:
        """Send one message from the ground station; return (and record) the replies."""
        out: list[Any] = []
        for m in self.ap_codec.feed(self.gcs_codec.encode(msg)):
            for reply in self.gcs.handle(m, self.t_us / 1e6):
                out.extend(self.gcs_codec.feed(self.ap_codec.encode(reply)))
        self.sent.extend(out)
        return out

    def fly(self, duration_s: float, *, until_idle: bool = False) -> None:
        """Fly ``duration_s`` of sim time (``until_idle``: stop once no auto-tune runs)."""
        for _ in range(round(duration_s / RIG_DT_S)):
            sensor = mavlink2.MAVLink_hil_sensor_message(
                self.t_us, 0.0, 0.0, -9.8, 0.0, 0.0, 0.0, 0.2, 0.0, 0.45,
                depth_to_pressure_hpa(self.depth_m), 0.0, 0.0, 10.0, 0x1FFF, 0)
            (act,) = self.ap.handle(sensor)
            stern = act.controls[0] * PLANE_LIMIT_RAD
            self.sterns.append(stern)
            for msg in self.gcs.tick(self.t_us / 1e6):
                self.sent.extend(self.gcs_codec.feed(self.ap_codec.encode(msg)))
            self.delay.append(stern)
            self.depth_m += self.kp * self.delay.popleft() * RIG_DT_S
            self.t_us += round(RIG_DT_S * 1e6)
            if until_idle and not self.state.autotune.active:
                return

    def command(self, cmd: int, *p: float) -> Any:
        """COMMAND_LONG ``cmd`` with params ``p`` (the rest 0); its COMMAND_ACK."""
        params = list(p) + [0.0] * (7 - len(p))
        (ack,) = of_type(self.send(M.MAVLink_command_long_message(1, 1, cmd, 0, *params)),
                         "COMMAND_ACK")
        return ack
