"""The autopilot process shell: one clock, one simulator transport, one codec, the core.

:class:`AutopilotProcess` connects :class:`ipi_mav.autopilot.core.AutopilotCore` to
the simulator link (``udpout`` to the simulator's port; **the autopilot speaks
first**: it sends a HEARTBEAT, repeated every ``hello_interval_s`` of wall time
until the first sensor message arrives, as PX4 does to start its simulator).
After that it is purely reactive: every datagram from the simulator is
decoded, given to the core, and the core's answer (one ``HIL_ACTUATOR_CONTROLS``
per ``HIL_SENSOR``) is sent straight back. Nothing in the control path reads
the wall clock: the core runs on the sensor messages' sim time.

The shell's one clock (``time.monotonic``) is used only to
* resend the opening heartbeat (until the first sensor message, and again
  whenever the simulator has been silent for a second: a restarted simulator
  waits for the autopilot to speak first),
* flush the CSV and ``.tlog`` at least once per wall-clock second,
* give up after ``sim_timeout_s`` without a sensor message (a ``LinkTimeout``),
* measure the link (inter-arrival, processing time) and the real-time factor.

Outputs (all optional): the streaming CSV (:class:`ipi_mav.autopilot.runlog.CsvLogWriter`,
one row per control update), the ``.tlog`` of the simulator link with sim-time
stamps (:class:`ipi_mav.mavlink.tlog.TlogWriter`: our HEARTBEAT once at the first
sensor message, then every message received from the simulator after it (its
HEARTBEATs, paced in sim time, stamped with the latest sensor time) and every
message sent to it), and a stats JSON written on exit.

Determinism: in lockstep, everything written depends only on the sensor
messages, so two runs with the same seed give byte-identical CSV and ``.tlog``
whatever the wall-clock speed. Three details make that hold when a process is
paused or slow: a HIL_SENSOR the simulator *re-sends* (same ``time_usec``,
after its lockstep timeout or during its start-up phase) is answered by
re-sending the previous answer byte for byte (same sequence number) and is not
logged again; the logged frames of each source are numbered contiguously
(:class:`ipi_mav.mavlink.tlog.TlogPacker`: as received, re-packed only after a retransmission broke
the sequence), so a retransmission by the simulator never shifts the sequence
numbers of later frames; our own frames are logged as sent; and the opening
heartbeats use a codec of their own.

Failsafes: the shell always services a :class:`ipi_mav.autopilot.failsafe.FailsafeMonitor`
(first among the side ports) with the sim time and its wall clock; the
simulator-link and GCS-heartbeat timeouts are evaluated in wall time there
(see that module for why).

Ground-station side: :class:`SidePort` is the seam for the GCS endpoints
(issue 5). A side port is serviced after every simulator datagram that holds a
sensor message (sim time moved; the ground-truth datagrams in between change
nothing a side port reads) and at least every ``idle_poll_s`` of wall time; it
gets the sim time and must not block.
"""

from __future__ import annotations

import json
import math
import os
import signal
import time
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType
from typing import Any, Protocol

import numpy as np

from ipi_mav.autopilot.core import AutopilotCore
from ipi_mav.autopilot.failsafe import FailsafeMonitor
from ipi_mav.autopilot.runlog import CsvLogWriter
from ipi_mav.errors import ConfigError, LinkTimeout
from ipi_mav.fileio import atomic_write_text
from ipi_mav.mavlink.codec import EncodedAhead, MavCodec
from ipi_mav.mavlink.endpoint import Endpoint
from ipi_mav.mavlink.tlog import TlogPacker, TlogWriter
from ipi_mav.mavlink.transport import Transport, UdpTransport
from ipi_mav.stats import latency_stats

#: Wall seconds of silence from the simulator after which the opening HEARTBEAT is repeated.
_RELINK_AFTER_S = 1.0
#: Timing samples kept (the most recent), for the median/p99 in the stats file.
_MAX_TIMING_SAMPLES = 200_000

__all__ = [
    "AutopilotProcConfig", "AutopilotProcess", "AutopilotRunStats", "SidePort",
]


class SidePort(Protocol):
    """Something else the autopilot process serves (a ground-station endpoint)."""

    def service(self, *, sim_time_s: float, wall_s: float) -> None:
        """Handle whatever is waiting and send what is due; never block."""

    def close(self) -> None:
        """Release sockets (idempotent)."""


@dataclass(frozen=True)
class AutopilotProcConfig:
    """Settings of the process shell.

    Parameters
    ----------
    sim
        Simulator endpoint (``udpout:127.0.0.1:PORT``: the simulator binds, we send to it).
    duration_s
        Stop after answering the first sensor message at sim time >= this [s];
        None: run until stopped (SIGINT/SIGTERM) or the link times out.
    hello_interval_s
        Resend the opening HEARTBEAT this often [wall s] until a sensor message arrives.
    start_timeout_s
        Give up if no sensor message arrives within this [wall s] of the start.
    sim_timeout_s
        Give up if the sensor messages stop for this long [wall s] (None: wait forever).
    idle_poll_s
        Longest wait in one receive call [wall s] (bounds the response to signals).
    flush_interval_s
        Flush the CSV and tlog at least this often [wall s] (<= 1).
    spin_s
        Busy-poll the simulator socket this long before sleeping, s (0..0.01; default
        0). Shortens each lockstep wake-up by ~10 µs when a CPU is free for it, and
        keeps that CPU busy all the time the simulator computes: never on a shared or
        a 2-worker machine.
    csv_path, tlog_path, stats_path, ready_path
        Output files (None: not written). ``ready_path`` gets a JSON line with the
        PID and local port once the opening heartbeat has been sent.
    """

    sim: Endpoint
    duration_s: float | None = None
    hello_interval_s: float = 0.2
    start_timeout_s: float = 30.0
    sim_timeout_s: float | None = 30.0
    idle_poll_s: float = 0.05
    flush_interval_s: float = 1.0
    spin_s: float = 0.0
    csv_path: Path | None = None
    tlog_path: Path | None = None
    stats_path: Path | None = None
    ready_path: Path | None = None

    def __post_init__(self) -> None:
        if self.sim.kind != "udpout":
            raise ConfigError(
                f"--sim {self.sim} is invalid: the simulator binds its port and the autopilot "
                "sends to it; give udpout:HOST:PORT"
            )
        if self.duration_s is not None and not (
                math.isfinite(self.duration_s) and self.duration_s > 0.0):
            raise ConfigError(f"duration_s={self.duration_s!r} is invalid: must be > 0 s")
        for name in ("hello_interval_s", "start_timeout_s", "idle_poll_s", "flush_interval_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ConfigError(f"{name}={v!r} is invalid: must be a finite time > 0 s")
        if not (math.isfinite(self.spin_s) and 0.0 <= self.spin_s <= 0.01):
            raise ConfigError(f"spin_s={self.spin_s!r} is out of range: use 0..0.01 s")
        if self.flush_interval_s > 1.0:
            raise ConfigError(
                f"flush_interval_s={self.flush_interval_s!r} is invalid: valid range (0, 1] s")
        if self.sim_timeout_s is not None and not (
                math.isfinite(self.sim_timeout_s) and self.sim_timeout_s > 0.0):
            raise ConfigError(f"sim_timeout_s={self.sim_timeout_s!r} is invalid: must be > 0 s")


@dataclass
class AutopilotRunStats:
    """What the shell measured (wall times from its monotonic clock)."""

    sensor_messages: int = 0
    control_updates: int = 0
    first_sim_time_s: float = math.nan
    last_sim_time_s: float = math.nan
    first_sensor_wall_s: float = math.nan
    last_sensor_wall_s: float = math.nan
    hellos_sent: int = 0
    datagrams_in: int = 0
    duplicate_sensors: int = 0
    #: answers whose frame was packed ahead (the core repeated its output)
    answers_packed_ahead: int = 0
    #: CPU time of the process (user + system) from the first sensor message to the end [s]
    cpu_s: float = math.nan
    stop_reason: str = ""
    cycle_s: deque[float] = field(default_factory=lambda: deque(maxlen=_MAX_TIMING_SAMPLES))
    #: per sensor message: its datagram received -> the answer sent [wall s] (the
    #: autopilot's share of the lockstep critical path; logging comes after it)
    processing_s: deque[float] = field(
        default_factory=lambda: deque(maxlen=_MAX_TIMING_SAMPLES))

    @property
    def realtime_factor(self) -> float:
        """Sim seconds per wall second between the first and last sensor message."""
        wall = self.last_sensor_wall_s - self.first_sensor_wall_s
        sim = self.last_sim_time_s - self.first_sim_time_s
        return sim / wall if wall > 0.0 else math.nan

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready summary (cycle and processing times as median/p99 in µs)."""
        cyc = latency_stats(self.cycle_s)
        proc = latency_stats(self.processing_s)
        return {
            "sensor_messages": self.sensor_messages,
            "control_updates": self.control_updates,
            "sim_time_s": [self.first_sim_time_s, self.last_sim_time_s],
            "wall_time_s": self.last_sensor_wall_s - self.first_sensor_wall_s,
            "realtime_factor": self.realtime_factor,
            "hellos_sent": self.hellos_sent,
            "datagrams_in": self.datagrams_in,
            "duplicate_sensors": self.duplicate_sensors,
            "answers_packed_ahead": self.answers_packed_ahead,
            "cpu_s": self.cpu_s,
            "stop_reason": self.stop_reason,
            "sensor_interval_us": {"median": cyc.median_s * 1e6, "p99": cyc.p99_s * 1e6,
                                   "max": cyc.max_s * 1e6, "count": cyc.count},
            "processing_us": {"median": proc.median_s * 1e6, "p99": proc.p99_s * 1e6,
                              "count": proc.count},
        }


class AutopilotProcess:
    """The autopilot's process shell (see the module docstring).

    Parameters
    ----------
    core
        The control side.
    config
        Shell settings.
    transport
        The simulator transport; default ``UdpTransport.open(config.sim, wait_in_recv=True)``
        (the shell only waits for the simulator or its idle poll, so it sleeps inside
        ``recvfrom``: one system call per datagram).
    side_ports
        Further endpoints to service (the ground-station side, issue 5).
    """

    def __init__(self, core: AutopilotCore, config: AutopilotProcConfig, *,
                 transport: Transport | None = None,
                 side_ports: Sequence[SidePort] = ()) -> None:
        self.core = core
        self.config = config
        self.transport: Transport = (transport if transport is not None
                                     else UdpTransport.open(config.sim, spin_s=config.spin_s,
                                                            wait_in_recv=True))
        cfg = core.config
        self.codec = MavCodec(system_id=cfg.system_id, component_id=cfg.component_id)
        self._hello_codec = MavCodec(system_id=cfg.system_id, component_id=cfg.component_id)
        #: The failsafes (issue 7), serviced before the other side ports.
        self.failsafe = FailsafeMonitor(core.state, sensor_count=lambda: core.stats.sensor_messages,
                                        gate=core.gate, on_sim_link=core.set_sim_link_lost)
        self.side_ports: list[SidePort] = [self.failsafe, *side_ports]
        self.stats = AutopilotRunStats()
        self._stop: str | None = None
        self._cpu0 = math.nan

    def request_stop(self, reason: str = "stopped") -> None:
        """Ask the loop to end after the current datagram (safe from a signal handler)."""
        self._stop = reason

    def _on_signal(self, signum: int, _frame: FrameType | None) -> None:
        self.request_stop(signal.Signals(signum).name)

    def run(self, *, install_signal_handlers: bool = True) -> AutopilotRunStats:
        """Fly until the duration is reached, a stop is requested, or the link times out.

        Raises
        ------
        LinkTimeout
            No sensor message within ``start_timeout_s`` of the start, or a gap
            longer than ``sim_timeout_s``. Outputs are closed (readable) first.
        """
        cfg = self.config
        if install_signal_handlers:
            signal.signal(signal.SIGTERM, self._on_signal)
            signal.signal(signal.SIGINT, self._on_signal)
        csv = CsvLogWriter(cfg.csv_path) if cfg.csv_path is not None else None
        tlog = TlogWriter(cfg.tlog_path) if cfg.tlog_path is not None else None
        try:
            self._loop(csv, tlog)
        finally:
            if self._cpu0 == self._cpu0:  # not NaN: the flight started
                self.stats.cpu_s = time.process_time() - self._cpu0
            self.stats.control_updates = self.core.stats.control_updates
            self.stats.datagrams_in = self.codec.stats.datagrams_in  # (it reads them all)
            if csv is not None:
                csv.close()
            if tlog is not None:
                tlog.close()
            for port in self.side_ports:
                port.close()
            self.transport.close()
            if cfg.stats_path is not None:
                self._write_stats(cfg.stats_path)
        return self.stats

    def _write_stats(self, path: Path) -> None:
        data = self.stats.as_dict()
        data["core"] = dict(vars(self.core.stats))
        data["codec"] = dict(vars(self.codec.stats))
        data["failsafe"] = {**vars(self.failsafe.stats),
                            "rejected_samples": self.core.gate.rejected}
        atomic_write_text(path, json.dumps(_finite_json(data), indent=2) + "\n")

    def _hello(self) -> None:
        for msg in self.core.hello():
            self.transport.send(self._hello_codec.encode(msg))
        self.stats.hellos_sent += 1

    def _loop(self, csv: CsvLogWriter | None, tlog: TlogWriter | None) -> None:
        cfg = self.config
        core, codec, transport, st = self.core, self.codec, self.transport, self.stats
        clock = time.monotonic
        start = clock()
        self._hello()
        if cfg.ready_path is not None:
            local = getattr(transport, "local_address", None)
            info = {"pid": os.getpid(), "sim": str(cfg.sim),
                    "local_port": local[1] if local else None}
            atomic_write_text(cfg.ready_path, json.dumps(info) + "\n")
        last_hello = last_flush = last_data = last_side = start
        last_sensor_wall: float | None = None
        last_sensor_us: int | None = None
        last_answer: Sequence[bytes] = ()
        packer = TlogPacker()
        started = False
        duration_us = None if cfg.duration_s is None else round(cfg.duration_s * 1e6)
        idle_poll_s, flush_interval_s = cfg.idle_poll_s, cfg.flush_interval_s
        side = self.side_ports
        # the answer to the next HIL_SENSOR if the core holds its output, packed ahead
        ahead: EncodedAhead | None = None
        take_ahead, encode_ahead = codec.take_ahead, codec.encode_ahead
        recv, feed, send = transport.recv, codec.feed, transport.send
        handle, encode = core.handle, codec.encode
        tlog_write = tlog.write if tlog is not None else None
        tlog_frames = tlog.write_frames if tlog is not None else None
        processing, cycle = st.processing_s.append, st.cycle_s.append
        while self._stop is None:
            got = recv(idle_poll_s)
            now = clock()
            if got is None:
                if started and now - last_data > _RELINK_AFTER_S and (
                        now - last_hello >= cfg.hello_interval_s):
                    # The simulator went quiet (paused, or restarted and waiting for us to
                    # speak first): say hello again. Its own codec: the logged frames' sequence
                    # numbers do not change, and a live simulator ignores HEARTBEATs.
                    self._hello()
                    last_hello = now
                if not started:
                    if now - start > cfg.start_timeout_s:
                        st.stop_reason = "start timeout"
                        raise LinkTimeout(
                            f"no sensor message from the simulator at {cfg.sim} within "
                            f"{cfg.start_timeout_s:g} s; is `ipi-mav sim` running on that port?")
                    if now - last_hello >= cfg.hello_interval_s:
                        self._hello()
                        last_hello = now
                elif cfg.sim_timeout_s is not None and now - last_data > cfg.sim_timeout_s:
                    st.stop_reason = "sim timeout"
                    raise LinkTimeout(
                        f"the simulator at {cfg.sim} sent nothing for {cfg.sim_timeout_s:g} s "
                        "(stopped or crashed?); the autopilot gives up")
                sensed = True  # (service the side ports: nothing else happens now)
            else:
                last_data = now
                sensed = False
                for msg in feed(got[0]):
                    if msg.get_type() != "HIL_SENSOR" or msg.id != 0:
                        # ground truth, heartbeats, ...: given to the core, logged as received
                        t_log = max(0, int(getattr(msg, "time_usec", core.sim_time_us or 0)))
                        replies = handle(msg)
                        answer: Sequence[bytes] = [encode(r) for r in replies] if replies else ()
                        for data in answer:
                            send(data)
                        if tlog_frames is not None:
                            tlog_frames(t_log, [packer.pack(msg), *answer])
                        continue
                    sensed = True
                    t_msg: int = msg.time_usec
                    if t_msg == last_sensor_us:
                        # A retransmission of the sensor message we answered last: repeat
                        # our answer byte for byte (same sequence number), log neither.
                        for data in last_answer:
                            send(data)
                        st.duplicate_sensors += 1
                        continue
                    if not started:
                        started = True
                        st.first_sim_time_s = t_msg / 1e6
                        st.first_sensor_wall_s = now
                        self._cpu0 = time.process_time()
                        if tlog_write is not None:
                            tlog_write(t_msg, encode(core.heartbeat()))
                    replies = handle(msg)
                    # the frame packed ahead if the core answered with the message it
                    # promised (identity; take_ahead also checks the sequence number)
                    frames = take_ahead(ahead, replies) if ahead is not None else None
                    ahead = None
                    if frames:
                        answer = frames
                        st.answers_packed_ahead += 1
                    else:
                        answer = [encode(r) for r in replies]
                    for data in answer:
                        send(data)
                    t_out = clock()  # datagram in -> answer out: the critical path
                    # log after sending (same frames, same order: received, then
                    # answers): the re-pack is off the lockstep critical path
                    if tlog_frames is not None:
                        tlog_frames(max(0, t_msg), [packer.pack(msg), *answer])
                    last_answer = answer
                    if last_sensor_us is not None and t_msg > last_sensor_us:
                        # off the critical path: the next answer, if the core holds its
                        # output, is already packed when its sensor message arrives
                        nxt = core.answer_ahead(2 * t_msg - last_sensor_us)
                        if nxt is not None:
                            ahead = encode_ahead([nxt])
                    last_sensor_us = t_msg
                    st.sensor_messages += 1
                    processing(t_out - now)
                    if last_sensor_wall is not None:
                        cycle(now - last_sensor_wall)
                    last_sensor_wall = now
                    st.last_sensor_wall_s = now
                    st.last_sim_time_s = t_msg / 1e6
                    if duration_us is not None and t_msg >= duration_us:
                        self._stop = "duration reached"
                if core.records_pending:  # a control update ran (10 Hz)
                    records = core.drain_records()
                    if csv is not None:
                        for rec in records:
                            csv.write(rec)
            # The side ports (failsafes first) after every sensor message (sim time moved)
            # and at least every idle_poll_s: the datagrams in between (ground truth) change
            # nothing they look at.
            if side and (sensed or now - last_side >= idle_poll_s):
                last_side = now
                sim_s = core.sim_time_s
                for port in side:
                    port.service(sim_time_s=sim_s, wall_s=now)
            if now - last_flush >= flush_interval_s:
                if csv is not None:
                    csv.flush()
                if tlog is not None:
                    tlog.flush()
                last_flush = now
        if not st.stop_reason:
            st.stop_reason = self._stop or ""


def _finite_json(obj: Any) -> Any:
    """``obj`` with NaN/inf floats as None and numpy scalars as Python numbers (valid JSON)."""
    if isinstance(obj, dict):
        return {str(k): _finite_json(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_finite_json(v) for v in obj]
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj
