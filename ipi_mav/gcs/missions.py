"""Missions on the ground-station side: the protocol's messages, guided items, AUTO's progress.

The mission microservice itself (upload, download, clear, set current) is
:class:`ipi_mav.autopilot.mission.MissionProtocol`; here its replies are sent, a guided
MISSION_ITEM(_INT) (current=2: GUIDED goto; current=3: MAVProxy's change altitude)
sets a depth target, and in AUTO the :class:`~ipi_mav.autopilot.mission.MissionRunner`
steps through the items, setting targets through the commander.

The protocol's answers go to the link and address that asked (ArduPilot's
``MissionItemProtocol`` answers on the requesting channel, its upload's re-sent requests
on the upload's link: ``libraries/GCS_MAVLink/MissionItemProtocol.cpp``); AUTO's progress
(MISSION_ITEM_REACHED, MISSION_CURRENT) goes to every link, as
``GCS::send_mission_item_reached_message`` (``libraries/GCS_MAVLink/GCS_Common.cpp``).
"""

from __future__ import annotations

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from ipi_mav.autopilot.mission import item_depth_m
from ipi_mav.autopilot.modes import MODE_SPECS, Mode
from ipi_mav.gcs.base import GcsBase
from ipi_mav.gcs.wire import INFO, WARNING, Msg, Out

__all__ = ["MissionsMixin"]

_M = mavlink2


class MissionsMixin(GcsBase):
    """Mission handlers and AUTO's progress."""

    def _run_mission(self, now_s: float, out: Out) -> None:
        st = self.state
        runner = self._runner
        if runner is None or st.mode != Mode.AUTO or not st.armed:
            return
        depth = self._current_depth()
        upd = runner.step(now_s, depth)
        if upd.depth_target_m is not None:
            self.commander.set_depth_target(upd.depth_target_m)  # (refused: not flown)
        if upd.speed_m_s is not None:
            self.commander.set_speed_target(min(upd.speed_m_s, self.config.max_speed_m_s))
        for seq in upd.reached:
            out.msgs.append(_M.MAVLink_mission_item_reached_message(seq))
            self._text(out, INFO, f"Reached waypoint #{seq}")
        for sev, text in upd.statustexts:
            self._text(out, sev, text)
        if upd.current_changed:
            st.mission_seq = runner.seq
            self.mission.current = min(runner.seq, max(0, runner.total - 1))
            out.msgs.append(self._mission_current())

    def _on_mission(self, msg: Msg, src: tuple[int, int], now_s: float, out: Out) -> None:
        kind = msg.get_type()
        if kind in ("MISSION_ITEM_INT", "MISSION_ITEM") and int(msg.current) in (2, 3):
            self._guided_item(msg, src, now_s, out)
            return
        if kind == "MISSION_CLEAR_ALL" and self._mission_running() and int(msg.mission_type) in (
                _M.MAV_MISSION_TYPE_MISSION, _M.MAV_MISSION_TYPE_ALL):
            # AP_Mission::clear() refuses while the mission runs (libraries/AP_Mission/
            # AP_Mission.cpp) and MissionItemProtocol::handle_mission_clear_all
            # (libraries/GCS_MAVLink/MissionItemProtocol.cpp) then ACKs MAV_MISSION_ERROR.
            out.reply(_M.MAVLink_mission_ack_message(src[0], src[1], _M.MAV_MISSION_ERROR,
                                                     int(msg.mission_type)))
            return
        reply = self.mission.handle(msg, now_s)
        # every protocol answer on the asking link (MissionItemProtocol.cpp: _link.get_chan())
        out.reply(*reply.messages)
        if kind == "MISSION_COUNT" and self.mission.partner == src:
            # the upload's link (init_send_requests: ``link = &_link``; a partner's restart
            # from another link moves it): re-sent requests, timeout. A refused MISSION_COUNT
            # from another client leaves it where it is.
            self._mission_route = out.asker
        for sev, text in reply.statustexts:
            self._text(out, sev, text)
        if reply.mission_changed:
            self.state.mission_total = len(self.mission.items())
            if self.state.mode == Mode.AUTO:
                if len(self.mission.items()) >= 2:
                    self._start_mission(seq=1)
                else:
                    self._runner = None
                    self._set_mode(int(Mode.ALT_HOLD), now_s, out, reason="mission cleared")
        if reply.set_current is not None:
            self._set_current(reply.set_current, now_s, out)

    def _mission_running(self) -> bool:
        """AP_Mission's MISSION_RUNNING: in AUTO with a mission started and not complete."""
        runner = self._runner
        return self.state.mode == Mode.AUTO and runner is not None and not runner.complete

    def _guided_item(self, msg: Msg, src: tuple[int, int], now_s: float, out: Out) -> None:
        """MISSION_ITEM(_INT) current=2 (guided goto) or current=3 (change altitude)."""
        mtype = int(getattr(msg, "mission_type", 0))
        current = int(msg.current)
        mode = self.state.mode
        if current == 2 and mode != Mode.GUIDED:
            self._text(out, WARNING, f"Guided target refused: mode {mode.name} is not GUIDED")
            result = _M.MAV_MISSION_ERROR
        elif current == 3 and not MODE_SPECS[mode].accepts_setpoints:
            self._text(out, WARNING, f"Change altitude refused in {mode.name}")
            result = _M.MAV_MISSION_ERROR
        else:
            depth = item_depth_m(int(msg.frame), float(msg.z))
            if depth is None:
                self._text(out, WARNING, f"Guided target refused: frame {msg.frame} has no depth")
                result = _M.MAV_MISSION_UNSUPPORTED_FRAME
            elif self._set_depth_target(depth, now_s, out, origin="Guided"):
                result = _M.MAV_MISSION_INVALID_PARAM7
            else:
                result = _M.MAV_MISSION_ACCEPTED
        out.reply(_M.MAVLink_mission_ack_message(src[0], src[1], result, mtype))
