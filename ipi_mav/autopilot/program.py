"""The autopilot program: everything a datagram from the simulator causes, sans IO.

:class:`AutopilotProgram` is the autopilot process minus its socket, clock and files
(:mod:`ipi_mav.program` describes the face). It owns the codec, the core
(:class:`ipi_mav.autopilot.core.AutopilotCore`), the answers packed ahead, the
``.tlog`` frames and their numbering, the CSV records, the failsafes and the side
ports, and the run statistics. The process shell
(:class:`ipi_mav.autopilot.shell.AutopilotProcess`) and the in-process router drive
the same object.

**The autopilot speaks first**: the first :meth:`~AutopilotProgram.on_idle` sends a
HEARTBEAT (its :meth:`~AutopilotProgram.deadline_s` is due at once until then),
repeated every ``hello_interval_s`` until the first sensor message arrives, as PX4
does to start its simulator, and again whenever the simulator has been silent for
``relink_after_s`` (a restarted simulator waits for the autopilot to speak first).
After that it is purely reactive: every ``HIL_SENSOR`` gets one
``HIL_ACTUATOR_CONTROLS`` in the output of :meth:`~AutopilotProgram.on_datagram`.
Nothing in the control path reads a clock: the core runs on the sensor messages'
sim time, and ``now_s`` (the caller's wall clock) only paces the hellos, the
timeouts and the side ports, and measures the link. A caller without a clock (an
in-memory lockstep flight) may pass 0.0 throughout: nothing logged changes, no hello is
repeated and no timeout fires.

What can wait until the answer is out comes from :meth:`~AutopilotProgram.after_send`
(so the lockstep critical path is decode, control, encode, send): the ``.tlog``
frames (every message received, stamped with its own or the latest sensor time, and
every message sent back; our HEARTBEAT once, at the first sensor message), the CSV
records of the control updates, packing the next answer ahead
(:meth:`AutopilotCore.answer_ahead`, :meth:`MavCodec.encode_ahead`: when the core
holds its output the next answer is already packed), the side ports, and the stop
once the duration is reached.

Determinism: in lockstep, everything logged depends only on the sensor messages, so
two runs with the same seed give byte-identical CSV and ``.tlog`` whatever the
wall-clock speed. A HIL_SENSOR the simulator *re-sends* (same ``time_usec``, after
its lockstep timeout or during its start-up phase) is answered by re-sending the
previous answer byte for byte (same sequence number) and is not logged again; the
logged frames of each source are numbered contiguously
(:class:`ipi_mav.mavlink.tlog.TlogPacker`); our own frames are logged as sent; and
the hellos use a codec of their own (they never shift a logged sequence number).

Failsafes and side ports: a :class:`ipi_mav.autopilot.failsafe.FailsafeMonitor` is
always the first side port. Side ports (:class:`SidePort`: the ground-station
endpoints, which own their sockets) are serviced after every datagram that holds a
sensor message (sim time moved; the ground-truth datagrams in between change nothing
they read) and at least every ``idle_poll_s``, with the sim time and ``now_s``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from ipi_mav import validate
from ipi_mav.autopilot.core import AutopilotCore
from ipi_mav.autopilot.failsafe import FailsafeMonitor
from ipi_mav.autopilot.run_stats import AutopilotRunStats
from ipi_mav.autopilot.side_port import SidePort
from ipi_mav.autopilot.sim_source import SimSource
from ipi_mav.errors import LinkTimeout
from ipi_mav.mavlink.codec import EncodedAhead, MavCodec
from ipi_mav.mavlink.tlog import TlogPacker
from ipi_mav.program import Address, Output

__all__ = ["AutopilotProgram", "AutopilotProgramConfig", "AutopilotRunStats", "SidePort"]


@dataclass(frozen=True)
class AutopilotProgramConfig:
    """Settings of the autopilot program (wall times are of the caller's clock, ``now_s``).

    Parameters
    ----------
    duration_s
        Stop after answering the first sensor message at sim time >= this [s];
        None: run until stopped or the link times out.
    hello_interval_s
        Resend the opening HEARTBEAT this often [wall s] until a sensor message arrives.
    start_timeout_s
        Give up if no sensor message arrives within this [wall s] of the first call.
    sim_timeout_s
        Give up if the simulator sends nothing for this long [wall s] (None: wait forever).
    idle_poll_s
        Service the side ports at least this often [wall s]; the caller waits at most
        this long before :meth:`AutopilotProgram.on_idle` (:meth:`~AutopilotProgram.deadline_s`).
    relink_after_s
        Say hello again after this long [wall s] without a datagram from the simulator.
    tlog
        Make ``.tlog`` frames (False: :attr:`Output.tlog` stays empty, nothing is packed).
    sim_label
        How the simulator is named in the timeout messages (its endpoint).
    """

    duration_s: float | None = None
    hello_interval_s: float = 0.2
    start_timeout_s: float = 30.0
    sim_timeout_s: float | None = 30.0
    idle_poll_s: float = 0.05
    relink_after_s: float = 1.0
    tlog: bool = True
    sim_label: str = "(in memory)"

    def __post_init__(self) -> None:
        for name in ("hello_interval_s", "start_timeout_s", "idle_poll_s", "relink_after_s"):
            validate.positive(name, getattr(self, name), "s")
        for name in ("duration_s", "sim_timeout_s"):
            if getattr(self, name) is not None:
                validate.positive(name, getattr(self, name), "s")


class AutopilotProgram:
    """The autopilot as a program (see the module docstring); a :class:`ipi_mav.program.Program`.

    Parameters
    ----------
    core
        The control side.
    config
        Timing and stop settings.
    side_ports
        Further endpoints to service after the failsafes (the ground-station side).
    sim_address
        The simulator's address: datagrams from any other source are dropped, counted and
        announced (:class:`ipi_mav.autopilot.sim_source.SimSource`; None: every source is
        the simulator, e.g. a test feeding the program).

    Attributes
    ----------
    codec, hello_codec
        The simulator link's codec, and the one of the hellos.
    failsafe
        The failsafes, the first of :attr:`side_ports`.
    stats
        The run's statistics (:meth:`final_stats` completes them).
    """

    def __init__(self, core: AutopilotCore, config: AutopilotProgramConfig | None = None, *,
                 side_ports: Sequence[SidePort] = (),
                 sim_address: Address | None = None) -> None:
        self.core = core
        self.sim_source = SimSource(sim_address, core.state.post_status)
        self.config = cfg = config if config is not None else AutopilotProgramConfig()
        ids = core.config
        self.codec = MavCodec(system_id=ids.system_id, component_id=ids.component_id)
        self.hello_codec = MavCodec(system_id=ids.system_id, component_id=ids.component_id)
        self.failsafe = FailsafeMonitor(core.state, sensor_count=lambda: core.stats.sensor_messages,
                                        gate=core.gate, on_sim_link=core.set_sim_link_lost)
        self.side_ports: list[SidePort] = [self.failsafe, *side_ports]
        self.packer = TlogPacker()
        self.stats = AutopilotRunStats()
        self._duration_us = None if cfg.duration_s is None else round(cfg.duration_s * 1e6)
        self._idle_poll_s = cfg.idle_poll_s
        self._out = Output()  # of on_datagram and on_idle
        self._later = Output()  # of after_send
        self._start_s: float | None = None  # the first call: the opening hello
        self._last_hello_s = self._last_side_s = 0.0
        self._started = False
        self._last_sensor_us: int | None = None
        self._last_answer: Sequence[bytes] = ()
        self._ahead: EncodedAhead | None = None
        # what the last on_datagram leaves to after_send
        self._rx_s = 0.0  # its now_s (the last datagram from the simulator; the start before)
        self._sensed = False  # it held a sensor message
        self._new_sensors = 0  # ... that was not a re-send (so many)
        self._prev_sensor_us: int | None = None  # the one before the last new one
        self._done = False  # the duration is reached
        self._to_log: list[tuple[int, Any, Sequence[bytes]]] = []  # (stamp, message, answer)
        self._tlog = cfg.tlog
        self._pack = self.packer.pack
        self._feed, self._encode, self._handle = self.codec.feed, self.codec.encode, core.handle
        self._on_sensor = core.on_sensor

    # ------------------------------------------------------------------ views
    @property
    def started(self) -> bool:
        """True once the first sensor message has arrived."""
        return self._started

    def final_stats(self) -> AutopilotRunStats:
        """:attr:`stats` with the counters of the core and the codec copied in."""
        st = self.stats
        st.control_updates = self.core.stats.control_updates
        st.datagrams_in = self.codec.stats.datagrams_in  # (it reads them all)
        return st

    def stats_report(self) -> dict[str, Any]:
        """The stats JSON: :meth:`AutopilotRunStats.as_dict` plus core, codec and failsafes."""
        data = self.final_stats().as_dict()
        data["core"] = dict(vars(self.core.stats))
        data["codec"] = {**vars(self.codec.stats), "tlog_repacked": self.packer.repacked}
        data["failsafe"] = {**vars(self.failsafe.stats),
                            "rejected_samples": self.core.gate.rejected}
        for port in self.side_ports:  # the ground-station port's counters (issue 14)
            report = getattr(port, "report", None)
            if callable(report):
                data.setdefault("gcs", []).append(report())
        autotune = self.core.state.autotune.report()
        if autotune is not None:  # issue 18: what the auto-tune identified and applied
            data["autotune"] = autotune
        return data

    def close(self) -> None:
        """Close the side ports (their sockets)."""
        for port in self.side_ports:
            port.close()

    # ------------------------------------------------------------------ the program face
    def deadline_s(self, now_s: float) -> float:
        """When :meth:`on_idle` is due [s of the caller's clock]: at once before the opening
        hello, else ``idle_poll_s`` after the side ports were last serviced (never later
        than ``now_s + idle_poll_s``; the hellos and timeouts are checked there)."""
        if self._start_s is None:
            return now_s
        return min(self._last_side_s + self._idle_poll_s, now_s + self._idle_poll_s)

    def on_datagram(self, data: bytes, source: Address, now_s: float) -> Output:
        """Decode one datagram from the simulator (another ``source``: dropped); the
        answers to send at once."""
        out = self._out
        dg = out.datagrams
        if dg:
            dg.clear()
        sim_address = self.sim_source.address
        if source != sim_address and sim_address is not None:
            return self._foreign(source, now_s, out)
        if self._start_s is None:
            self._start_s = self._last_hello_s = self._last_side_s = now_s
        self._rx_s = now_s
        core, to_log, encode, handle = self.core, self._to_log, self._encode, self._handle
        sensed, new = False, 0
        for msg in self._feed(data):
            if msg.get_type() != "HIL_SENSOR" or msg.id != 0:
                # ground truth, heartbeats, ...: given to the core, logged as received
                t_log = max(0, int(getattr(msg, "time_usec", core.sim_time_us or 0)))
                replies = handle(msg)
                answer: Sequence[bytes] = [encode(r) for r in replies] if replies else ()
                for frame in answer:
                    dg.append((frame, None))
                to_log.append((t_log, msg, answer))
                continue
            sensed = True
            t_msg: int = msg.time_usec
            if t_msg == self._last_sensor_us:
                # A retransmission of the sensor message we answered last: repeat our
                # answer byte for byte (same sequence number), log neither.
                for frame in self._last_answer:
                    dg.append((frame, None))
                self.stats.duplicate_sensors += 1
                continue
            if not self._started:
                self._first_sensor(t_msg, now_s)
            replies = self._on_sensor(msg)  # (told apart already: no second dispatch)
            # the frame packed ahead if the core answered with the message it promised
            # (identity; take_ahead also checks the sequence number)
            ahead, frames = self._ahead, None
            if ahead is not None:
                self._ahead = None
                frames = self.codec.take_ahead(ahead, replies)
            if frames:
                answer = frames
                self.stats.answers_packed_ahead += 1
            else:
                answer = [encode(r) for r in replies]
            for frame in answer:
                dg.append((frame, None))
            to_log.append((t_msg if t_msg > 0 else 0, msg, answer))
            self._last_answer = answer
            self._prev_sensor_us = self._last_sensor_us
            self._last_sensor_us = t_msg
            new += 1
            if self._duration_us is not None and t_msg >= self._duration_us:
                self._done = True
        self._sensed = sensed
        self._new_sensors = new
        return out

    def after_send(self, now_s: float) -> Output:
        """What the last :meth:`on_datagram` leaves until its answer is out (``now_s``: when
        it went out): the ``.tlog`` frames, the CSV records, the next answer packed ahead,
        the side ports, and the stop once the duration is reached."""
        out = self._later
        tlog, records = out.tlog, out.records
        if tlog:
            tlog.clear()
        if records:
            records.clear()
        to_log = self._to_log
        if to_log:
            if self._tlog:
                pack = self._pack
                for t_us, msg, answer in to_log:
                    tlog.append((t_us, [*answer] if msg is None else [pack(msg), *answer]))
            to_log.clear()
        core, rx_s = self.core, self._rx_s
        n = self._new_sensors
        if n:  # new sensor messages (1: the simulator sends one message a datagram)
            self._new_sensors = 0
            t_new, prev_us = self._last_sensor_us, self._prev_sensor_us
            assert t_new is not None
            if prev_us is not None and t_new > prev_us:
                # the next answer, if the core holds its output, is already packed when
                # its sensor message arrives (one period on)
                nxt = core.answer_ahead(2 * t_new - prev_us)
                if nxt is not None:
                    self._ahead = self.codec.encode_ahead([nxt])
            st = self.stats
            st.sensor_messages += n
            if n == 1:
                st.processing_s.append(now_s - rx_s)
            else:
                st.processing_s.extend([now_s - rx_s] * n)
            last_wall = st.last_sensor_wall_s
            if last_wall == last_wall:  # not NaN: a sensor message came before
                st.cycle_s.append(rx_s - last_wall)
            st.last_sensor_wall_s = rx_s
            st.last_sim_time_s = t_new / 1e6
        if core.records_pending:  # a control update ran (10 Hz)
            records.extend(core.drain_records())
        if self._sensed or rx_s - self._last_side_s >= self._idle_poll_s:
            # the side ports, failsafes first (sim time moved, or idle_poll_s passed)
            self._last_side_s = rx_s
            sim_s = core.sim_time_s
            for port in self.side_ports:
                port.service(sim_time_s=sim_s, wall_s=rx_s)
        if self._done:
            out.stop = self.stats.stop_reason = "duration reached"
        return out

    def on_idle(self, now_s: float) -> Output:
        """Nothing arrived: the opening hello and its repeats, the timeouts, the side ports.

        Raises
        ------
        LinkTimeout
            No sensor message within ``start_timeout_s`` of the first call, or nothing
            from the simulator for ``sim_timeout_s`` after the first sensor message.
        """
        out = self._out.clear()
        cfg = self.config
        if self._start_s is None:  # the first call: speak first
            self._start_s = self._rx_s = self._last_side_s = now_s
            self._hello(out, now_s)
            return out
        since_hello = now_s - self._last_hello_s
        if not self._started:
            if now_s - self._start_s > cfg.start_timeout_s:
                self.stats.stop_reason = "start timeout"
                raise LinkTimeout(
                    f"no sensor message from the simulator at {cfg.sim_label} within "
                    f"{cfg.start_timeout_s:g} s; is `ipi-mav sim` running on that port?")
            if since_hello >= cfg.hello_interval_s:
                self._hello(out, now_s)
        else:
            silent_s = now_s - self._rx_s
            if silent_s > cfg.relink_after_s and since_hello >= cfg.hello_interval_s:
                # The simulator went quiet (paused, or restarted and waiting for us to
                # speak first): say hello again. Its own codec: the logged frames' sequence
                # numbers do not change, and a live simulator ignores HEARTBEATs.
                self._hello(out, now_s)
            if cfg.sim_timeout_s is not None and silent_s > cfg.sim_timeout_s:
                self.stats.stop_reason = "sim timeout"
                raise LinkTimeout(
                    f"the simulator at {cfg.sim_label} sent nothing for {cfg.sim_timeout_s:g} s "
                    "(stopped or crashed?); the autopilot gives up")
        self._service(now_s)
        return out

    # ------------------------------------------------------------------ the parts
    def _foreign(self, source: Address, now_s: float, out: Output) -> Output:
        """A stranger's datagram: not decoded, not answered, no sign of the simulator's
        life; counted and told (:class:`SimSource`)."""
        self._sensed = False
        self._new_sensors = 0
        self.sim_source.drop(source, now_s)
        self.stats.foreign_datagrams = self.sim_source.dropped
        return out

    def _hello(self, out: Output, now_s: float) -> None:
        encode = self.hello_codec.encode
        for msg in self.core.hello():
            out.datagrams.append((encode(msg), None))
        self.stats.hellos_sent += 1
        self._last_hello_s = now_s

    def _first_sensor(self, t_us: int, now_s: float) -> None:
        self._started = True
        st = self.stats
        st.first_sim_time_s = t_us / 1e6
        st.first_sensor_wall_s = now_s
        if self._tlog:  # our HEARTBEAT opens the log (encoded before the answer: it
            # takes a sequence number of the link's codec, as when it was sent)
            self._to_log.append((t_us, None, (self.codec.encode(self.core.heartbeat()),)))

    def _service(self, wall_s: float) -> None:
        self._last_side_s = wall_s
        sim_s = self.core.sim_time_s
        for port in self.side_ports:
            port.service(sim_time_s=sim_s, wall_s=wall_s)
