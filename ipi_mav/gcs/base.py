"""The ground-station core's shared machinery: state, clock, STATUSTEXT, the commander's events.

:class:`GcsBase` holds what every group of handlers uses: the shared
:class:`~ipi_mav.autopilot.vehicle_state.VehicleState` and its commander, the parameter
store, the mission protocol, the telemetry schedule, STATUSTEXT (chunked, rate-limited)
and COMMAND_ACK, the facts the mode/arming rules see, and the announcement of the
commander's events (mode changed, armed, refused, failsafe latched, status texts).
The handlers live in :mod:`~ipi_mav.gcs.commands`, :mod:`~ipi_mav.gcs.setpoints`,
:mod:`~ipi_mav.gcs.missions` and :mod:`~ipi_mav.gcs.telemetry`; :mod:`ipi_mav.gcs.core`
puts them together.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from ipi_mav.autopilot.commander import (
    ArmingChanged,
    ArmRefused,
    Event,
    FailsafeCleared,
    FailsafeLatched,
    ModeChanged,
    ModeRefused,
    StatusText,
    TargetChanged,
)
from ipi_mav.autopilot.mission import MissionItem, MissionProtocol, MissionRunner, check_item
from ipi_mav.autopilot.modes import Decision, Mode, VehicleFacts
from ipi_mav.autopilot.params import ParamStore, tuning_error
from ipi_mav.autopilot.vehicle_state import VehicleState
from ipi_mav.errors import ConfigError
from ipi_mav.gcs.param_list import ParamTransfers
from ipi_mav.gcs.wire import (
    DEFAULT_RATES_HZ,
    INFO,
    STATUSTEXT_LEN,
    WARNING,
    GcsConfig,
    Msg,
    Out,
    ReplyTo,
    Stream,
    i32,
)

__all__ = ["GcsBase", "default_streams"]

_M = mavlink2


def default_streams() -> dict[str, Stream]:
    """A link's stream table at its default rates (:data:`DEFAULT_RATES_HZ`)."""
    return {name: Stream(1.0 / hz if hz > 0.0 else None) for name, hz in DEFAULT_RATES_HZ.items()}


class GcsBase:
    """State and shared helpers of :class:`ipi_mav.gcs.core.GcsCore` (see there)."""

    def __init__(self, state: VehicleState, params: ParamStore | None = None, *,
                 config: GcsConfig | None = None,
                 params_check: Callable[[Mapping[str, float]], str] | None = None) -> None:
        self.state = state
        self.params = params if params is not None else ParamStore()
        self.config = config if config is not None else GcsConfig()
        self._params_check: Callable[[Mapping[str, float]], str] = (
            params_check if params_check is not None else tuning_error)
        self.state.params = self.params.values
        cfg = self.config
        # Home is item 0 of every mission, an empty one included (ArduPilot's AP_Mission).
        home = MissionItem(seq=0, frame=_M.MAV_FRAME_GLOBAL, command=_M.MAV_CMD_NAV_WAYPOINT,
                           x=i32(cfg.home_lat_deg * 1e7), y=i32(cfg.home_lon_deg * 1e7),
                           z=cfg.home_alt_msl_m)
        self.mission = MissionProtocol(validate=self._validate_item, home=home)
        self._runner: MissionRunner | None = None
        self._streams: dict[str, Stream] = default_streams()
        #: each link's own stream table (GCS_Common.cpp keeps rates per channel); ``_streams``
        #: is the selected link's (``TelemetryMixin.use_link``), link 0 by default
        self._by_link: dict[int, dict[str, Stream]] = {0: self._streams}
        self._last_now_s = -math.inf
        self._last_tick_s: float | None = None
        self.commander = state.commander
        #: the commander's events not yet announced; those from ``_mark`` on are this
        #: handler's own (announced in place), the earlier ones wait for ``tick``
        self._events: list[Event] = []
        self._mark = 0
        #: PARAM_REQUEST_LIST transfers, one per client, paced by :meth:`tick`, each sent
        #: where its request came from (``_param_routes``), as ArduPilot's per channel
        self.param_transfers = ParamTransfers(self.params.count)
        self._param_routes: dict[tuple[int, int], ReplyTo | None] = {}
        #: where the open mission upload's partner asked from (its re-sent requests and
        #: its timeout go there, as MissionItemProtocol's ``link``)
        self._mission_route: ReplyTo | None = None
        self.commander.subscribe(self._on_event)
        self._text_last: dict[str, float] = {}
        self._text_id = 0
        self._params_error_rev = -1
        self._params_error = ""
        self._rc: dict[int, float] = {}
        self.gcs_seen: dict[tuple[int, int], float] = {}
        #: Counters for diagnostics: ignored (wrong target), unhandled (unknown type).
        self.counters: dict[str, int] = {"ignored": 0, "unhandled": 0, "handled": 0}

    def has_pending(self) -> bool:
        """True if the commander (or the auto-tune) has announced something :meth:`tick` has
        not sent yet."""
        return bool(self._events) or self.state.autotune.needs_ground_side

    def facts(self, now_s: float) -> VehicleFacts:
        """The :class:`~ipi_mav.autopilot.modes.VehicleFacts` the mode/arming rules see now."""
        st = self.state
        tel = st.telemetry
        manual = st.manual.effective(now_s)
        if self._params_error_rev != st.params_revision:
            self._params_error = self._params_check(self.params.values)
            self._params_error_rev = st.params_revision
        return VehicleFacts(
            mode=int(st.mode), armed=st.armed,
            depth_sensor_ok=tel.valid and tel.sensor_ok and math.isfinite(tel.depth_m),
            depth_m=tel.depth_m if tel.valid else math.nan,
            sim_link_ok=tel.valid and tel.sim_link_ok,
            mission_items=len(self.mission.items()),
            failsafes=tuple(st.failsafes),
            arming_check=int(self.params.get("ARMING_CHECK")),
            max_depth_m=self.params.get("FS_DEPTH_MAX"),
            pilot_neutral=abs(manual.forward) < 0.1 and abs(manual.heave) < 0.1,
            params_error=self._params_error,
        )

    def set_rate(self, name: str, rate_hz: float | None) -> None:
        """Set the rate [Hz] of a telemetry message (None or 0 = off)."""
        if name not in self._streams:
            raise ConfigError(f"unknown telemetry message {name!r}; "
                              f"known: {', '.join(sorted(self._streams))}")
        stream = self._streams[name]
        if rate_hz is None or rate_hz <= 0.0:
            stream.interval_s = None
        else:
            stream.interval_s = 1.0 / rate_hz
            stream.next_s = min(stream.next_s, self._last_now_s + stream.interval_s)

    def rate_hz(self, name: str) -> float:
        """Current rate [Hz] of a telemetry message (0 = off)."""
        iv = self._streams[name].interval_s
        return 0.0 if iv is None else 1.0 / iv

    def _clock(self, now_s: float) -> None:
        if now_s < self._last_now_s:  # time went backwards: restart the schedule
            for stream in (s for t in self._by_link.values() for s in t.values()):
                stream.next_s = now_s
            self._last_tick_s = None
            self._text_last.clear()
        self._last_now_s = now_s

    def _for_us(self, msg: Msg) -> bool:
        sysid = getattr(msg, "target_system", None)
        if sysid is None:
            sysid = getattr(msg, "target", None) if msg.get_type() == "MANUAL_CONTROL" else None
        if sysid is not None and sysid not in (0, self.config.system_id):
            return False
        comp = getattr(msg, "target_component", None)
        return comp is None or comp in (0, self.config.component_id)

    def _text(self, out: Out, severity: int, text: str, *, key: str | None = None,
              now_s: float | None = None) -> None:
        """Queue a STATUSTEXT (chunked if > 50 chars); ``key`` rate-limits repeats."""
        if key is not None and now_s is not None:
            last = self._text_last.get(key)
            if last is not None and now_s - last < self.config.statustext_repeat_s:
                return
            self._text_last[key] = now_s
        raw = text.encode("ascii", errors="replace")
        if len(raw) <= STATUSTEXT_LEN:
            out.msgs.append(_M.MAVLink_statustext_message(severity, raw, 0, 0))
            return
        self._text_id = self._text_id % 65535 + 1
        chunks = [raw[i:i + STATUSTEXT_LEN] for i in range(0, len(raw), STATUSTEXT_LEN)]
        for seq, chunk in enumerate(chunks[:256]):
            out.msgs.append(_M.MAVLink_statustext_message(severity, chunk, self._text_id, seq))

    def text_messages(self, severity: int, text: str) -> list[Msg]:
        """The STATUSTEXT message(s) saying ``text`` (chunked if > 50 characters), for the
        process shell's own news (e.g. a parameter file that could not be written)."""
        out = Out()
        self._text(out, severity, text)
        return out.msgs

    def _param_values(self, indices: list[int]) -> list[Msg]:
        names = self.params.names
        return [self.params.param_value(names[i]) for i in indices]

    def _ack(self, out: Out, cmd: int, result: int, src: tuple[int, int]) -> None:
        # to the requesting link only: mavlink_msg_command_ack_send(chan, ...) in
        # handle_command_long / handle_command_int (libraries/GCS_MAVLink/GCS_Common.cpp)
        out.reply(_M.MAVLink_command_ack_message(cmd, result, 0, 0, src[0], src[1]))

    def _on_event(self, event: Event) -> None:
        if not isinstance(event, TargetChanged):  # targets need no announcement
            self._events.append(event)

    def _flush(self, out: Out, *, status: bool = True) -> None:
        """Announce the commander's events from ``_mark`` on (status texts only if ``status``)."""
        events = self._events
        mark = self._mark
        if len(events) <= mark:
            return
        keep = events[:mark]
        self._events = keep
        for ev in events[mark:]:
            if isinstance(ev, ModeChanged):
                self._mode_changed(ev)
                suffix = f" ({ev.reason})" if ev.reason else ""
                self._text(out, INFO, f"Mode {ev.mode.name}{suffix}")
            elif isinstance(ev, ModeRefused | ArmRefused):
                self._text(out, WARNING, ev.decision.reason)
            elif isinstance(ev, ArmingChanged):
                self._text(out, INFO, ev.text)
            elif not status:
                keep.append(ev)
            elif isinstance(ev, FailsafeLatched):
                self._text(out, ev.severity, ev.text)
            elif isinstance(ev, FailsafeCleared):
                self._text(out, INFO, ev.text)
            elif isinstance(ev, StatusText):
                self._text(out, ev.severity, ev.text)

    def _mode_changed(self, ev: ModeChanged) -> None:
        """The mission side of a mode change: AUTO starts the mission, any other mode drops it."""
        if ev.mode == Mode.AUTO:
            self._start_mission(seq=max(1, self.mission.current))
        else:
            self._runner = None

    def _validate_item(self, item: MissionItem) -> tuple[int, str]:
        return check_item(item, max_depth_m=self.params.get("FS_DEPTH_MAX"))

    def _current_depth(self) -> float:
        tel = self.state.telemetry
        return tel.depth_m if tel.valid else math.nan

    def _set_mode(self, number: int, now_s: float, out: Out, *, reason: str = "") -> Decision:
        decision = self.commander.set_mode(number, self.facts(now_s), reason=reason)
        self._flush(out)
        return decision

    def _start_mission(self, *, seq: int) -> None:
        items = self.mission.items()
        self._runner = MissionRunner(items, tolerance_m=self.params.get("WP_DEPTH_TOL"),
                                     surface_depth_m=self.commander.surface_depth_m())
        self._runner.set_current(seq)
        self.state.mission_seq = self._runner.seq
        self.state.mission_total = len(items)
        self.mission.current = self._runner.seq
        self.commander.hold_depth_target(self._current_depth())

    def _arm(self, arm: bool, force: bool, now_s: float, out: Out) -> Decision:
        facts = self.facts(now_s)
        if arm:
            was_armed = self.state.armed
            decision = self.commander.arm(facts, force=force)
            if decision.allowed and not was_armed and self.state.mode == Mode.AUTO:
                self._start_mission(seq=max(1, self.mission.current))
        else:
            decision = self.commander.disarm(facts, force=force)
        self._flush(out)
        return decision

    def _set_depth_target(self, depth_m: float, now_s: float, out: Out, *, origin: str,
                          streamed: bool = False) -> str:
        """Set the depth target if valid; return "" or the refusal reason (STATUSTEXT sent)."""
        why = self.commander.depth_refusal(depth_m)
        if why:
            text = f"{origin} refused: {why}"
            if streamed:
                self._text(out, WARNING, text, key=origin + why.rsplit(" ", 1)[-1], now_s=now_s)
            else:
                self._text(out, WARNING, text)
            return why
        return self.commander.set_depth_target(depth_m)

    def _set_current(self, seq: int, now_s: float, out: Out) -> None:
        self.mission.current = seq
        if self._runner is not None:
            self._runner.set_current(seq)
            self.state.mission_seq = self._runner.seq
            self.mission.current = self._runner.seq
        # the asker's link (handle_mission_set_current: send_mission_current on its chan)
        out.reply(self._mission_current())
        del now_s

    def _mission_current(self) -> Msg:
        st = self.state
        total = len(self.mission.items())
        runner = self._runner
        if total == 0:
            state = _M.MISSION_STATE_NO_MISSION
        elif runner is None:
            state = _M.MISSION_STATE_NOT_STARTED
        elif runner.complete:
            state = _M.MISSION_STATE_COMPLETE
        elif st.mode == Mode.AUTO and st.armed:
            state = _M.MISSION_STATE_ACTIVE
        else:
            state = _M.MISSION_STATE_PAUSED
        seq = min(self.mission.current, max(0, total - 1))
        return _M.MAVLink_mission_current_message(seq, total, state,
                                                  int(st.mode == Mode.AUTO))

    # ------------------------------------------------------------------ provided by the mixins
    def _build_by_id(self, msg_id: int, now_s: float) -> list[Msg] | None:
        raise NotImplementedError  # ipi_mav.gcs.telemetry.TelemetryMixin

    def _autopilot_version(self) -> Msg:
        raise NotImplementedError  # ipi_mav.gcs.telemetry.TelemetryMixin

    def _home_position(self, now_s: float) -> Msg:
        raise NotImplementedError  # ipi_mav.gcs.telemetry.TelemetryMixin
