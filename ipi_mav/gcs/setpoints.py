"""Setpoints and pilot input: position and attitude targets, MANUAL_CONTROL, RC override.

Depth targets (SET_POSITION_TARGET_GLOBAL_INT: ``alt`` metres up, depth = -alt, in
ALT_HOLD and GUIDED, ``type_mask`` Z_IGNORE honoured; SET_POSITION_TARGET_LOCAL_NED in
GUIDED: LOCAL_NED absolute z down, the offset frames relative to the current depth)
go through the commander, which refuses a target that is non-finite, above the surface
or deeper than FS_DEPTH_MAX (a rate-limited STATUSTEXT says so; the previous target
stays). Horizontal targets are accepted but not flown. In ALT_HOLD and POSHOLD the
pilot's heave stick moves the depth target (ArduSub's PILOT_SPEED_UP / _DN;
:data:`ipi_mav.autopilot.pilot.PILOT_CLIMB_MODES`).
"""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from ipi_mav.autopilot.modes import MODE_SPECS, Mode
from ipi_mav.autopilot.pilot import PILOT_CLIMB_MODES, climb_stick_out
from ipi_mav.autopilot.vehicle_state import ManualInputs
from ipi_mav.gcs.base import GcsBase
from ipi_mav.gcs.wire import INT16_MAX, UINT16_MAX, WARNING, Msg, Out, clip1, wrap_2pi

__all__ = ["SetpointsMixin"]

_M = mavlink2


class SetpointsMixin(GcsBase):
    """Target and pilot-input handlers of the ground-station core."""

    def _pilot_depth_rate(self, now_s: float, dt: float) -> None:
        """ALT_HOLD, POSHOLD: the pilot's heave stick moves the depth target (ArduSub
        PILOT_SPEED_*)."""
        st = self.state
        if not (st.armed and st.mode in PILOT_CLIMB_MODES and st.depth_target_m is not None):
            return
        manual = st.manual.effective(now_s)
        heave = manual.heave
        if not climb_stick_out(heave) or dt <= 0.0:
            return
        up = self.params.get("PILOT_SPEED_UP") / 100.0
        down = self.params.get("PILOT_SPEED_DN") / 100.0 or up
        rate = heave * (up if heave > 0 else down)  # m/s, + = up = shallower
        self.commander.move_depth_target(-(rate * dt))

    def _on_target_global(self, msg: Msg, src: tuple[int, int], now_s: float,
                          out: Out) -> None:
        mode = self.state.mode
        if not MODE_SPECS[mode].accepts_setpoints:
            self._text(out, WARNING, f"Position target ignored in {mode.name} "
                       "(use ALT_HOLD or GUIDED)", key="sptg-mode", now_s=now_s)
            return
        mask = int(msg.type_mask)
        frame = int(msg.coordinate_frame)
        if frame in (_M.MAV_FRAME_GLOBAL_TERRAIN_ALT, _M.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT):
            self._text(out, WARNING, "Position target refused: terrain frames need an "
                       "altimeter", key="sptg-frame", now_s=now_s)
            return
        if not mask & _M.POSITION_TARGET_TYPEMASK_Z_IGNORE:
            self._set_depth_target(-float(msg.alt), now_s, out, origin="Target",
                                   streamed=True)
        self._yaw_from_mask(mask, float(msg.yaw))

    def _on_target_local(self, msg: Msg, src: tuple[int, int], now_s: float,
                         out: Out) -> None:
        mode = self.state.mode
        if mode != Mode.GUIDED:
            self._text(out, WARNING, f"Local position target ignored in {mode.name} "
                       "(use GUIDED)", key="sptl-mode", now_s=now_s)
            return
        mask = int(msg.type_mask)
        frame = int(msg.coordinate_frame)
        z = float(msg.z)
        if not mask & _M.POSITION_TARGET_TYPEMASK_Z_IGNORE:
            if frame == _M.MAV_FRAME_LOCAL_NED:
                depth = z
            elif frame in (_M.MAV_FRAME_LOCAL_OFFSET_NED, _M.MAV_FRAME_BODY_NED,
                           _M.MAV_FRAME_BODY_OFFSET_NED, _M.MAV_FRAME_BODY_FRD):
                depth = self._current_depth() + z
            else:
                self._text(out, WARNING, f"Local position target refused: frame {frame} "
                           "not supported", key="sptl-frame", now_s=now_s)
                return
            self._set_depth_target(depth, now_s, out, origin="Local target", streamed=True)
        self._yaw_from_mask(mask, float(msg.yaw))

    def _yaw_from_mask(self, mask: int, yaw_rad: float) -> None:
        if not mask & _M.POSITION_TARGET_TYPEMASK_YAW_IGNORE and math.isfinite(yaw_rad):
            self.commander.set_heading_target(wrap_2pi(yaw_rad))

    def _on_attitude_target(self, msg: Msg, src: tuple[int, int], now_s: float,
                            out: Out) -> None:
        """SET_ATTITUDE_TARGET: only the heading is used (planes, no roll/pitch thrusters)."""
        if int(msg.type_mask) & _M.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE:
            return
        w, x, y, z = (float(v) for v in msg.q)
        if not all(math.isfinite(v) for v in (w, x, y, z)) or (w * w + x * x + y * y + z * z) < 0.5:
            return
        yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
        self.commander.set_heading_target(wrap_2pi(yaw))

    def _on_manual_control(self, msg: Msg, src: tuple[int, int], now_s: float,
                           out: Out) -> None:
        """MANUAL_CONTROL, from SYSID_MYGCS only and aimed at our system id only.

        ArduSub/GCS_MAVLink_Sub.cpp (handle_message, MANUAL_CONTROL): ``if (msg.sysid !=
        gcs().sysid_gcs()) break;`` and ``if (packet.target != gcs().sysid_this_mav())
        break;``: anything else is dropped silently, before it can count as the GCS's
        heartbeat. ``s`` > 0 is nose up (ArduSub/joystick.cpp: channel 1 = s + trim + 1500).
        """
        if src[0] != int(self.params.get("SYSID_MYGCS")) or int(msg.target) != \
                self.config.system_id:
            return

        def axis(v: int, scale: float = 1000.0) -> float:
            return 0.0 if int(v) == INT16_MAX else clip1(float(v) / scale)

        ext = int(getattr(msg, "enabled_extensions", 0) or 0)
        pitch = axis(msg.s) if ext & 1 else 0.0
        roll = axis(msg.t) if ext & 2 else 0.0
        z = int(msg.z)
        heave = 0.0 if z == INT16_MAX else clip1((float(z) - 500.0) / 500.0)
        # ArduSub (GCS_Mavlink.cpp): pilot input from the ground station counts as its
        # heartbeat for the GCS failsafe (which watches SYSID_MYGCS only).
        self.state.gcs_heartbeat_s[src[0]] = now_s
        self.state.manual = ManualInputs(
            pitch=pitch, roll=roll, heave=heave, yaw=axis(msg.r), forward=axis(msg.x),
            lateral=axis(msg.y), buttons=int(msg.buttons), time_s=now_s,
            source="manual_control", stale_after_s=self.params.get("FS_PILOT_TIMEOUT"))

    def _on_rc_override(self, msg: Msg, src: tuple[int, int], now_s: float, out: Out) -> None:
        if src[0] != int(self.params.get("SYSID_MYGCS")):
            self._text(out, WARNING, f"RC override from sys {src[0]} ignored: not SYSID_MYGCS",
                       key="rc-sysid", now_s=now_s)
            return
        self.state.gcs_heartbeat_s[src[0]] = now_s  # a heartbeat, as in ArduSub
        for ch in range(1, 19):
            raw = int(getattr(msg, f"chan{ch}_raw"))
            release = raw == 0 if ch <= 8 else raw in (0, UINT16_MAX - 1)
            if raw == UINT16_MAX and ch <= 8:
                continue  # ignore this channel, keep its value
            if ch > 8 and raw == UINT16_MAX:
                continue
            if release:
                self._rc.pop(ch, None)
            else:
                self._rc[ch] = clip1((raw - 1500.0) / 400.0)
        rc = self._rc
        self.state.manual = ManualInputs(
            pitch=rc.get(1, 0.0), roll=rc.get(2, 0.0), heave=rc.get(3, 0.0),
            yaw=rc.get(4, 0.0), forward=rc.get(5, 0.0), lateral=rc.get(6, 0.0),
            time_s=now_s if rc else -math.inf, source="rc_override" if rc else "none",
            stale_after_s=self.params.get("FS_PILOT_TIMEOUT"))
