"""The sim's program: everything a datagram causes in ``ipi-mav sim``, sans IO.

:class:`SimProgram` is the :class:`ipi_mav.program.Program` of the sim process. The
shell (:class:`sim.sitl.SimProcess`) and the in-process router drive the same object:
they hand it each datagram with its source and their clock's time and send what it
returns. It owns

- the **peer latch** (:class:`ipi_mav.mavlink.peer.PeerLatch`): the first address
  that sends a valid MAVLink frame is the autopilot; another address is refused (and
  counted) while it is alive. It is gone only after ``peer_silence_s`` of silence while
  the sim listened (a stall of the sim itself, longer than :data:`PEER_STALL_S` between
  two looks at the socket, does not count), and is then replaced only by a datagram
  with the restart sign: a HEARTBEAT from the same host and system id (a restarted
  autopilot binds a new port and speaks first). In lockstep the sim meanwhile keeps
  waiting for it, re-sending the outstanding HIL_SENSOR to it;
- the codec and the :class:`sim.sitl_core.SitlCore` (lockstep or real time) around
  the :class:`sim.core.SimCore` plant;
- the **predicted answer**: an autopilot that holds its controls sends the same
  HIL_ACTUATOR_CONTROLS but for its time, so the next answer's bytes are predicted
  (:meth:`ipi_mav.mavlink.codec.MavCodec.expect`) and recognised without decoding;
- **speculation** (lockstep): after the answer is out, the next step is taken ahead
  under the last command (:meth:`sim.sitl_core.SitlCore.speculate`), while a
  :class:`sim.sitl_speculation.SpeculationChooser` finds that it pays, and its
  messages are packed ahead (:meth:`ipi_mav.mavlink.codec.MavCodec.encode_ahead`);
- the **truth rows** (:class:`sim.truth_csv.TruthRow`, one per HIL_STATE_QUATERNION sent)
  as records, read from the plant after the sends and before the speculative step;
- the **round-trip stamps**: sensor sent -> matching answer received, wall s;
- the connect timeout (no autopilot spoke) and the diagnostics (logged to
  ``ipi_mav.sim``).

Calls, each with the caller's one clock ``now_s`` [s] (the shell's ``perf_counter``;
an in-process router may pass 0.0 throughout, as lockstep needs no wall time):

- :meth:`on_datagram`: the datagrams to send at once (address None: the autopilot);
- :meth:`after_send` after **every** output with datagrams was sent (from
  :meth:`on_datagram` or :meth:`on_idle`): its ``now_s`` is taken as the time the
  HIL_SENSOR went out, so the shell reads its clock *just before* its first send (the
  autopilot can answer before ``sendto`` returns); it returns the truth rows as
  records, then packs the speculative step ahead;
- :meth:`on_idle` when nothing arrived by :meth:`deadline_s`: lockstep re-sends and
  timeouts, real-time steps, the connect timeout.

Each call returns one of the program's two :class:`~ipi_mav.program.Output` objects
(one for :meth:`after_send`, which holds records only, one for the others), cleared
first: consume it before the next call.
"""

from __future__ import annotations

import logging
import math
import statistics
from collections import deque

from ipi_mav.mavlink import hil
from ipi_mav.mavlink.codec import EncodedAhead, ExpectedFrame, MavCodec, mavlink2
from ipi_mav.mavlink.peer import PeerLatch
from ipi_mav.program import Address, Output
from sim.core import SimCore
from sim.process_config import SimProcessConfig
from sim.sitl_core import SitlCore
from sim.sitl_speculation import SpeculationChooser
from sim.summary import SimSummary, percentile
from sim.truth_csv import TruthRow

__all__ = ["PEER_SILENCE_S", "PEER_STALL_S", "SimProgram"]

_log = logging.getLogger("ipi_mav.sim")

# (told apart by class: an isinstance is cheaper than the get_msgId() method call)
_SENSOR = mavlink2.MAVLink_hil_sensor_message
_ACTUATOR = mavlink2.MAVLink_hil_actuator_controls_message
_TRUTH = mavlink2.MAVLink_hil_state_quaternion_message
#: Wall seconds the autopilot must be silent, while the sim listens, before another
#: address may take its place (a restarted autopilot binds a new port; a stranger cannot
#: cut in on a live one). The rule: :mod:`ipi_mav.mavlink.peer`, docs/sim-link.md.
PEER_SILENCE_S = 1.0
#: A gap longer than this [wall s] between two looks at the socket is the sim's own stall
#: (SIGSTOP, starved of the CPU), not the autopilot's silence: the shell looks at least
#: every 0.1 s.
PEER_STALL_S = 0.5
_MAX_RTT_SAMPLES = 200_000
_MAX_STAMPS = 1000  # sensor send times kept for answers still to come


class SimProgram:
    """The sim process's program (see the module docstring).

    Parameters
    ----------
    config
        The process configuration; the program reads ``sim``, ``sitl``,
        ``connect_timeout_s``, ``adaptive_speculation``, and returns truth rows only
        if ``truth_csv`` is set (the shell writes them there).
    peer_silence_s
        How long [s] the autopilot must be silent before another address is adopted.

    Attributes
    ----------
    plant, core, codec, latch
        The plant, the SITL state machine, the sim's codec and the peer latch.
    speculation
        Whether speculating pays (lockstep with ``adaptive_speculation``).
    rtt_s
        Round trips, s: HIL_SENSOR sent -> its HIL_ACTUATOR_CONTROLS received.
    connected_s
        When the first autopilot was adopted [caller's clock s], None before.
    connect_timed_out
        True if the run ended because no autopilot spoke within ``connect_timeout_s``.
    """

    def __init__(self, config: SimProcessConfig, *,
                 peer_silence_s: float = PEER_SILENCE_S) -> None:
        self.config = config
        self.plant = SimCore(config.sim)
        self.core = SitlCore(self.plant, config.sitl)
        self.codec = MavCodec(system_id=hil.SIM_SYSTEM_ID, component_id=hil.SIM_COMPONENT_ID)
        self.latch = PeerLatch(peer_silence_s, stall_s=PEER_STALL_S)
        self.speculation = SpeculationChooser()
        sitl = config.sitl
        self._chooser = (self.speculation if config.adaptive_speculation and sitl.speculate
                         and sitl.mode == "lockstep" else None)
        self._truth_records = config.truth_csv is not None
        self.rtt_s: deque[float] = deque(maxlen=_MAX_RTT_SAMPLES)
        self.connected_s: float | None = None
        self.connect_timed_out = False
        self._wait_start_s: float | None = None
        self._sent_at: dict[int, float] = {}
        self._out = Output()
        self._after = Output()  # after_send's: it only ever holds records
        # the speculative step's messages, packed ahead (see SitlCore.speculate)
        self._ahead: EncodedAhead | None = None
        # the autopilot's last answer, and its predicted next one (same controls): a
        # datagram equal to it byte for byte needs no decoding (MavCodec.expect)
        self._last_answer: mavlink2.MAVLink_message | None = None
        self._expected: ExpectedFrame | None = None
        self._expected_ids = (0, 0, 0)  # its sequence number, system and component ids
        # what after_send owes the last output: was there one, its truth messages, and
        # the time_usec of its HIL_SENSOR
        self._sent = False
        self._truths = 0
        self._t_sensor: int | None = None
        # the last HIL_SENSOR sent and its frame: a re-send (the same message object, at
        # start-up or after a lockstep timeout) goes out as the same bytes, sequence
        # number included, as a retransmission should; a new number would put every later
        # frame one ahead of the autopilot's logged numbering (and make it re-pack each)
        self._sensor_frame: tuple[mavlink2.MAVLink_message, bytes] | None = None

    # -- views --------------------------------------------------------------------------
    @property
    def peer(self) -> Address | None:
        """The autopilot's address (None until one spoke)."""
        return self.latch.peer

    @property
    def finished(self) -> bool:
        """True once the run has ended (duration, stop, an error, the connect timeout)."""
        return self.core.finished

    @property
    def steps(self) -> int:
        """Exchange steps simulated so far."""
        return self.core.stats.steps

    # -- the program face -----------------------------------------------------------------
    def on_datagram(self, data: bytes, source: Address, now_s: float) -> Output:
        """One datagram from ``source``: decode it if the latch admits it, let the core
        answer, and return the answer (and any steps or re-sends due by ``now_s``)."""
        out = self._out  # (it holds datagrams and the stop only: after_send has its own)
        out.datagrams.clear()
        out.stop = None
        latch, core = self.latch, self.core
        if latch.peer is None and self._connect_expired(now_s):
            return self._settle(out)
        msgs: list[mavlink2.MAVLink_message] = []
        latch.look(now_s)
        if latch.admits(source, now_s):
            known = source == latch.peer
            decoded = self.codec.feed(data, self._expected if known else None)
            if not known:
                if decoded and latch.takes_over(source, decoded):
                    # the first autopilot, or (gone, then the restart sign) a restarted one
                    self._adopt(source, now_s, decoded[0].get_srcSystem())
                else:
                    latch.refuse()  # noise, or a stranger without the restart sign
                    decoded = []
            for msg in decoded:
                if isinstance(msg, _ACTUATOR):
                    t_sent = self._sent_at.pop(int(msg.time_usec), None)
                    if t_sent is not None:
                        self.rtt_s.append(now_s - t_sent)
                    self._last_answer = msg
                msgs += core.handle(msg, now_s)
        else:
            latch.refuse()
        msgs += core.poll(now_s)
        if msgs:
            self._pack(msgs, out)
        if core.unsettled:
            self._settle(out)
        return out

    def after_send(self, now_s: float) -> Output:
        """The work the last output's sends deferred: stamp the HIL_SENSOR's send time
        (``now_s``), return the truth rows as records, take the next step ahead and pack
        it (lockstep speculation), predict the autopilot's next answer (its own
        :class:`~ipi_mav.program.Output`, holding records only)."""
        out = self._after
        if out.records:
            out.records.clear()
        if not self._sent:
            return out
        self._sent = False
        core, t_sensor = self.core, self._t_sensor
        if t_sensor is not None:
            sent_at = self._sent_at
            if len(sent_at) > _MAX_STAMPS:
                del sent_at[next(iter(sent_at))]
            sent_at[t_sensor] = now_s
        if self._truths and self._truth_records:
            # after the sends (the plant does not move in between): off the lockstep
            # critical path; before the speculative step, which moves the plant
            row = TruthRow(self.plant.truth(), core.applied_command.stern_rad)
            out.records.extend([row] * self._truths)
        chooser = self._chooser
        pre = None
        if chooser is None or chooser.update(core.stats.steps, now_s):
            pre = core.speculate()
            if pre:
                self._ahead = self.codec.encode_ahead(pre)
        if t_sensor is not None and self._last_answer is not None:
            if pre or not core.answer_change_due:
                self._predict(self._last_answer, t_sensor)
            else:  # a repeat of the last answer would not match: decoded when it comes
                self._expected = None
        return out

    def on_idle(self, now_s: float) -> Output:
        """Nothing arrived by :meth:`deadline_s`: re-sends, timeouts, real-time steps."""
        out = self._out.clear()
        self.latch.look(now_s)
        if self.latch.peer is None and self._connect_expired(now_s):
            return self._settle(out)
        core = self.core
        msgs = core.poll(now_s)
        if msgs:
            self._pack(msgs, out)
        if core.unsettled:
            self._settle(out)
        return out

    def deadline_s(self, now_s: float) -> float:
        """When [caller's clock s] :meth:`on_idle` is due at the latest (``inf``: only
        datagrams can move the run, e.g. before the autopilot spoke without a timeout)."""
        self.latch.look(now_s)
        due = self.core.next_poll_s()
        if self.latch.peer is None:
            timeout = self.config.connect_timeout_s
            if timeout is not None:
                if self._wait_start_s is None:
                    self._wait_start_s = now_s
                due = min(due, self._wait_start_s + timeout)
        return due

    def stop(self, reason: str) -> None:
        """End the run (not an error), e.g. on a stop request."""
        self.core.stop(reason)
        self._log_events()

    # -- internals ------------------------------------------------------------------------
    def _adopt(self, source: Address, now_s: float, system_id: int) -> None:
        if self.latch.adopt(source, now_s, system_id=system_id):
            self.connected_s = now_s
            _log.info("autopilot at %s:%d (system %d)", source[0], source[1], system_id)
        else:
            _log.warning("autopilot restarted at %s:%d (system %d): adopted after %g s of "
                         "silence", source[0], source[1], system_id, self.latch.silence_s)

    def _connect_expired(self, now_s: float) -> bool:
        """No autopilot yet: end the run if none spoke within ``connect_timeout_s`` (the
        wait starts at the program's first call)."""
        timeout = self.config.connect_timeout_s
        if timeout is None:
            return False
        if self._wait_start_s is None:
            self._wait_start_s = now_s
        if now_s - self._wait_start_s < timeout:
            return False
        self.connect_timed_out = True
        self.core.stop(f"no autopilot spoke within {timeout:g} s")
        return True

    def _pack(self, msgs: list[mavlink2.MAVLink_message], out: Output) -> None:
        """Encode ``msgs`` for the autopilot (the frames packed ahead if they are the
        speculative step's), noting what :meth:`after_send` owes them."""
        if self.latch.peer is None:
            return
        codec = self.codec
        ahead = self._ahead
        frames = None if ahead is None else codec.take_ahead(ahead, msgs)
        self._ahead = None
        encode = codec.encode
        datagrams = out.datagrams
        truths = 0
        t_sensor: int | None = None
        last_sensor = self._sensor_frame
        for i, msg in enumerate(msgs):
            if frames is not None:
                frame = frames[i]
            elif last_sensor is not None and msg is last_sensor[0]:
                frame = last_sensor[1]  # a re-send: the same bytes
            else:
                frame = encode(msg)
            datagrams.append((frame, None))
            if isinstance(msg, _SENSOR):
                self._sensor_frame = (msg, frame)
                t_sensor = int(msg.time_usec)
            elif isinstance(msg, _TRUTH):
                truths += 1
        self._sent, self._truths, self._t_sensor = True, truths, t_sensor

    def _predict(self, last: mavlink2.MAVLink_message, t_sensor: int) -> None:
        """Expect the autopilot to repeat ``last`` for the sensor stamped ``t_sensor``."""
        expected = self._expected
        if expected is not None and last is expected.msg:
            # the prediction came true and has been handled: it is the next one but for
            # its time (nothing else keeps it)
            predicted = last
            predicted.time_usec = t_sensor
            seq, src_system, src_component = self._expected_ids  # (its header's)
        else:
            predicted = hil.repeat_actuator_msg(last, time_usec=t_sensor)
            seq, src_system, src_component = (last.get_seq(), last.get_srcSystem(),
                                              last.get_srcComponent())
        seq = (seq + 1) & 0xFF
        self._expected_ids = (seq, src_system, src_component)
        self._expected = self.codec.expect(predicted, seq=seq, src_system=src_system,
                                           src_component=src_component)

    def _settle(self, out: Output) -> Output:
        """Log the core's events; note in ``out`` that the run ended, if it did."""
        core = self.core
        if core.has_events:
            self._log_events()
        if core.finished:
            out.stop = core.stop_reason or "stopped"
        return out

    def _log_events(self) -> None:
        for event in self.core.drain_events():
            if "timeout" in event or "overrun" in event or "never" in event:
                _log.warning("%s", event)
            else:
                _log.info("%s", event)

    # -- the outcome ----------------------------------------------------------------------
    def summary(self, *, wall_time_s: float, cpu_s: float = math.nan,
                spin_window_us: float = math.nan, spin_preemptions: int = 0) -> SimSummary:
        """The run's summary; the shell adds what only it measures (wall and CPU time
        from the first autopilot's message, the real-time spin window)."""
        core = self.core
        st = core.stats
        rtts = sorted(self.rtt_s)
        ages = list(st.age_usec)
        return SimSummary(
            steps=st.steps,
            sim_time_s=core.sim_time_usec / 1e6,
            wall_time_s=wall_time_s,
            timeouts=st.timeouts, resends=st.resends, stale_actuators=st.stale_actuators,
            overruns=st.overruns, rejected_values=st.rejected_values,
            foreign_datagrams=self.latch.refused,
            peers_adopted=self.latch.adopted, stalls=self.latch.stalls,
            rtt_median_us=percentile(rtts, 0.5) * 1e6,
            rtt_p90_us=percentile(rtts, 0.9) * 1e6,
            rtt_p99_us=percentile(rtts, 0.99) * 1e6,
            age_median_us=float(statistics.median(ages)) if ages else math.nan,
            stop_reason=core.stop_reason or "stopped",
            failed=core.failed,
            speculated=st.speculated, speculation_hits=st.speculation_hits,
            speculation_skips=st.speculation_skips,
            cpu_s=cpu_s,
            speculation_epochs=self.speculation.epochs,
            speculation_epochs_on=self.speculation.epochs_on,
            spin_window_us=spin_window_us,
            spin_preemptions=spin_preemptions,
            predicted_answers=self.codec.stats.predicted,
            model_backend=self.plant.model_backend or "",
        )
