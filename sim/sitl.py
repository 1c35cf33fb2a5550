"""The ``ipi-mav sim`` process shell: one UDP socket, one clock, one ``SitlCore``.

The shell binds the sim link (``udpin``: default ``127.0.0.1:4560``), announces
readiness (a line on stdout and, with ``ready_file``, a small JSON file written
atomically so that runners can bind port 0 and read the port back), waits for
the autopilot to speak first, then pumps datagrams between the socket and the
core until the run's duration, a stop request (SIGINT/SIGTERM in the CLI) or an
error, and returns a :class:`SimSummary`.

Its only clock is :func:`time.perf_counter` (wall, monotonic), passed to the core
as ``now_s``: in lockstep it decides timeouts and measures the round trip, never
the simulated state, so a lockstep run is bit-identical for a seed whatever the
wall-clock speed of either process (and across SIGSTOP/SIGCONT of either one).

The sim answers one autopilot: the first address that sends a valid MAVLink
message; datagrams from any other address are ignored and counted.
"""

from __future__ import annotations

import json
import logging
import math
import os
import statistics
import tempfile
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

from ipi_mav.errors import ConfigError, LinkTimeout
from ipi_mav.fileio import atomic_write_text
from ipi_mav.mavlink import hil
from ipi_mav.mavlink.codec import EncodedAhead, ExpectedFrame, MavCodec, mavlink2
from ipi_mav.mavlink.endpoint import LOOPBACK
from ipi_mav.mavlink.transport import Address, Transport, UdpTransport
from sim.core import SimConfig, SimCore, TruthState
from sim.sitl_core import SitlConfig, SitlCore

__all__ = [
    "TRUTH_CSV_COLUMNS",
    "SimProcess",
    "SimProcessConfig",
    "SimSummary",
    "SpeculationChooser",
    "SpinWindow",
    "TruthCsvWriter",
    "write_ready_file",
]

_log = logging.getLogger("ipi_mav.sim")

_ID_SENSOR = mavlink2.MAVLINK_MSG_ID_HIL_SENSOR
_ID_ACTUATOR = mavlink2.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS
_ID_TRUTH = mavlink2.MAVLINK_MSG_ID_HIL_STATE_QUATERNION
_IDLE_WAIT_S = 0.1  # longest single wait: how quickly a stop request is noticed
#: Wall seconds the autopilot must be silent before another address may take its place
#: (a restarted autopilot binds a new port; a stranger cannot cut in on a live one).
_PEER_SILENCE_S = 1.0
_MAX_RTT_SAMPLES = 200_000
_SPIN_MIN_S = 0.0002  # adaptive real-time spin window: floor ...
_SPIN_MAX_S = 0.005  # ceiling of a fixed window (half of a 100 Hz period)
_SPIN_AUTO_MAX_S = 0.003  # ceiling of the adaptive window; later wake-ups are ignored
_SWITCH_MARGIN = 0.95  # a probed speculation mode must be 5 % faster to be chosen
_PREEMPTED_S = 0.0003  # a step this late after a timely wake-up: preempted while spinning

#: Columns of the optional ground-truth CSV (one row per HIL_STATE_QUATERNION sent).
TRUTH_CSV_COLUMNS = (
    "time_s", "north_m", "east_m", "depth_m", "roll_rad", "pitch_rad", "yaw_rad",
    "u_m_s", "v_m_s", "w_m_s", "p_rad_s", "q_rad_s", "r_rad_s",
    "rudder_rad", "stern_rad", "bow_port_rad", "bow_stbd_rad", "prop_rpm", "stern_cmd_rad",
)


@dataclass(frozen=True, slots=True)
class SimProcessConfig:
    """Everything ``ipi-mav sim`` needs.

    Parameters
    ----------
    host, port
        Address to bind (udpin); port 0 = a free port (see ``ready_file``).
        Default loopback, 4560 (PX4's simulator port).
    sim
        The vehicle simulation (seeded).
    sitl
        The exchange (lockstep / real time, rates, timeouts).
    spin_s
        Busy-poll this long before sleeping when waiting for a datagram, s (0..0.01);
        shortens the lockstep cycle at the cost of a busy core. Default 0.
    connect_timeout_s
        Wall-clock bound on waiting for the autopilot's first message, s (> 0), or
        None to wait until stopped. Default 60.
    ready_file
        Write ``{"host", "port", "pid", "endpoint"}`` here (atomically) once bound.
    truth_csv
        Write ground truth here (one row per truth message, full precision), or None.
    realtime_spin_s
        Real time: sleep until this long before each step, then busy-poll to the
        deadline, s in [0, 0.005]; 0 = sleep only. Default None: **adaptive** (see
        :class:`SpinWindow`): just longer than the recent wake-up lateness of the
        sleeps, between 0.2 and 5 ms. A sleep comes back late by the VM's and the
        scheduler's wake-up latency: about 0.1 ms with a free core, but now and then
        1–3 ms on this machine kind, which a fixed 1 ms window missed (period error
        p99 2.2 ms) and a fixed 5 ms window covers at the price of half a core. The
        adaptive window costs a few % of a core when wake-ups are prompt and widens
        only while they are not.
    adaptive_speculation
        Lockstep with ``sitl.speculate``: measure whether speculating pays right now
        and speculate only while it does (:class:`SpeculationChooser`); it pays when a
        second CPU is free and costs when other jobs occupy both. False: always
        speculate. Outputs are the same either way. Default True.
    """

    host: str = LOOPBACK
    port: int = hil.DEFAULT_SIM_PORT
    sim: SimConfig = field(default_factory=SimConfig)
    sitl: SitlConfig = field(default_factory=SitlConfig)
    spin_s: float = 0.0
    connect_timeout_s: float | None = 60.0
    ready_file: Path | None = None
    truth_csv: Path | None = None
    realtime_spin_s: float | None = None
    adaptive_speculation: bool = True

    def __post_init__(self) -> None:
        rs = self.realtime_spin_s
        if rs is not None and not (math.isfinite(rs) and 0.0 <= rs <= _SPIN_MAX_S):
            raise ConfigError(f"realtime_spin_s={rs!r} is out of range: use 0..0.005 s "
                              "(or None: adaptive)")
        if not 0 <= self.port <= 65535:
            raise ConfigError(f"port={self.port} is out of range: use 0..65535 (0 = a free port)")
        if not (math.isfinite(self.spin_s) and 0.0 <= self.spin_s <= 0.01):
            raise ConfigError(f"spin_s={self.spin_s!r} is out of range: use 0..0.01 s")
        if self.connect_timeout_s is not None and not (
                math.isfinite(self.connect_timeout_s) and self.connect_timeout_s > 0.0):
            raise ConfigError(f"connect_timeout_s={self.connect_timeout_s!r} is invalid: "
                              "must be > 0 s (or None to wait until stopped)")
        period_us = self.sitl.period_usec
        if period_us % self.sim.physics_dt_us:
            raise ConfigError(
                f"rate_hz={self.sitl.rate_hz:g} does not fit physics_dt_s="
                f"{self.sim.physics_dt_s:g}: the exchange period must be a whole number of "
                "physics steps (e.g. 100 Hz with 0.01 s, 50 Hz with 0.01 s)"
            )


@dataclass(frozen=True, slots=True)
class SimSummary:
    """The outcome of one sim process run.

    Attributes
    ----------
    steps : int
        Exchange steps simulated.
    sim_time_s, wall_time_s : float
        Simulated time and wall time from the autopilot's first message to the end, s.
    timeouts, resends, stale_actuators, overruns, rejected_values : int
        See :class:`sim.sitl_core.SitlStats`.
    foreign_datagrams : int
        Datagrams from other addresses than the autopilot's (ignored).
    rtt_median_us, rtt_p90_us, rtt_p99_us : float
        Sensor sent -> matching actuator received, wall µs (NaN without samples).
    age_median_us : float
        Sim-time age of the applied actuator messages, µs (dead time in real time).
    stop_reason : str
        Why the run ended.
    failed : bool
        True if it ended on an error (no autopilot, give-up, stop on timeout).
    speculated, speculation_hits : int
        Lockstep steps taken ahead while the autopilot worked, and those its answer
        confirmed (:meth:`sim.sitl_core.SitlCore.speculate`).
    speculation_skips : int
        Lockstep steps not taken ahead because the answer was expected to change the
        controls (a control update of the autopilot).
    cpu_s : float
        CPU time of this process (user + system) from the autopilot's first message to
        the end, s: the exchange's cost without start-up.
    model_backend : str
        The vehicle model's backend (``"python"`` or ``"numba"``; ``""`` for the IPDT plant).
    speculation_epochs, speculation_epochs_on : int
        Lockstep: epochs measured by the :class:`SpeculationChooser`, and those spent
        speculating.
    spin_window_us : float
        Real time: the busy-poll window before each step at the end of the run, µs
        (:class:`SpinWindow`; NaN in lockstep).
    predicted_answers : int
        Autopilot answers recognised by their bytes as predicted, not decoded
        (:meth:`ipi_mav.mavlink.codec.MavCodec.expect`).
    spin_preemptions : int
        Real time: steps that came late although the sim woke in time (it lost the CPU
        while busy-polling: other jobs wanted it).
    """

    steps: int
    sim_time_s: float
    wall_time_s: float
    timeouts: int
    resends: int
    stale_actuators: int
    overruns: int
    rejected_values: int
    foreign_datagrams: int
    rtt_median_us: float
    rtt_p90_us: float
    rtt_p99_us: float
    age_median_us: float
    stop_reason: str
    failed: bool
    speculated: int = 0
    speculation_hits: int = 0
    speculation_skips: int = 0
    spin_window_us: float = math.nan
    spin_preemptions: int = 0
    predicted_answers: int = 0
    speculation_epochs: int = 0
    speculation_epochs_on: int = 0
    cpu_s: float = math.nan
    model_backend: str = ""

    @property
    def real_time_factor(self) -> float:
        """Simulated seconds per wall second (NaN before any wall time)."""
        return self.sim_time_s / self.wall_time_s if self.wall_time_s > 0.0 else math.nan

    def line(self) -> str:
        """The one-line summary the CLI prints."""
        rtf = self.real_time_factor
        rtf_text = f"{rtf:.1f}x" if math.isfinite(rtf) else "no exchange"
        rtt_text = (f"RTT median {self.rtt_median_us:.0f} us (p90 {self.rtt_p90_us:.0f} us)"
                    if math.isfinite(self.rtt_median_us) else "no RTT samples")
        return (
            f"{self.steps} steps, {self.sim_time_s:.2f} s sim in {self.wall_time_s:.2f} s wall "
            f"({rtf_text}), timeouts {self.timeouts}, resends {self.resends}, "
            f"stale {self.stale_actuators}, {rtt_text}; {self.stop_reason}"
        )

    def as_dict(self) -> dict[str, object]:
        """JSON-ready fields, plus ``real_time_factor``."""
        out: dict[str, object] = {name: getattr(self, name) for name in self.__slots__}
        out["real_time_factor"] = self.real_time_factor
        return out


def write_ready_file(path: Path, *, host: str, port: int) -> None:
    """Atomically write ``{"host", "port", "pid", "endpoint"}`` (JSON) to ``path``.

    ``endpoint`` is what the autopilot passes to reach the sim (``udpout:HOST:PORT``).
    """
    payload = {"host": host, "port": port, "pid": os.getpid(),
               "endpoint": f"udpout:{host}:{port}"}
    atomic_write_text(path, json.dumps(payload) + "\n")


class TruthCsvWriter:
    """The sim's ground-truth CSV (:data:`TRUTH_CSV_COLUMNS`, SI units, NED, full ``repr``
    precision): rows written to a temp file beside ``path``, moved into place on close
    (``keep=False`` discards them). Also used by :mod:`ipi_mav.experiments.inprocess`, which must
    write the sim process's bytes."""

    def __init__(self, path: Path) -> None:
        self._path = Path(path)
        fd, tmp = tempfile.mkstemp(prefix=".truth-", suffix=".csv",
                                   dir=self._path.parent or Path("."))
        self._tmp = Path(tmp)
        self._fh: IO[str] = os.fdopen(fd, "w", encoding="utf-8", newline="")
        self._fh.write(",".join(TRUTH_CSV_COLUMNS) + "\n")

    def write(self, tr: TruthState, stern_cmd_rad: float) -> None:
        a = tr.actuators
        values = (tr.time_usec / 1e6, *tr.position_ned_m, *tr.euler_rad,
                  *tr.velocity_body_m_s, *tr.rates_body_rad_s,
                  a.rudder_rad, a.stern_rad, a.bow_port_rad, a.bow_stbd_rad, a.prop_rpm,
                  stern_cmd_rad)
        self._fh.write(",".join(map(repr, map(float, values))) + "\n")  # full precision

    def close(self, *, keep: bool = True) -> None:
        if self._fh.closed:
            return
        self._fh.close()
        if keep:
            os.replace(self._tmp, self._path)
        else:
            self._tmp.unlink(missing_ok=True)


class SpeculationChooser:
    """Whether the sim speculates (:meth:`sim.sitl_core.SitlCore.speculate`), by measurement.

    Speculating overlaps the sim's next step with the autopilot's work: faster when a
    second CPU is free, slower when other jobs keep both busy (the busy sim then
    denies the autopilot a CPU). So the shell measures wall time per lockstep step
    over epochs of ``epoch_steps`` steps (the first one, start-up, is not counted):
    it first tries both modes, then keeps the
    faster one (its figure smoothed over its epochs) and now and then **probes** the
    other for a short epoch (a quarter as long, measured afresh; it must beat the
    choice by 5 % to replace it, so that noise does not flip it): after
    ``probe_every`` epochs, and, each time a probe confirms the choice, twice as many
    up to 4 × ``probe_every``, so that a wrong mode costs little when the load is
    steady; a probe that wins switches at once and resets the interval. The results
    of the run do not depend on the choice (speculation changes no output), only its
    speed does. No clock of its own: the shell passes its wall time.
    """

    __slots__ = ("_choice", "_cost", "_epoch_steps", "_epochs", "_interval", "_len", "_n0",
                 "_probe_every", "_probing", "_since_probe", "_t0", "_warm_up", "epochs_on",
                 "on")

    def __init__(self, *, epoch_steps: int = 200, probe_every: int = 8) -> None:
        if epoch_steps < 1 or probe_every < 2:
            raise ConfigError(f"epoch_steps={epoch_steps}, probe_every={probe_every} are "
                              "invalid: need epoch_steps >= 1 and probe_every >= 2")
        self._epoch_steps = epoch_steps
        self._probe_every = probe_every
        self._interval = probe_every
        self._since_probe = 0
        self._probing = False
        self._len = epoch_steps
        self._choice: bool | None = None
        self._warm_up = True
        self._cost: dict[bool, float] = {}
        self._epochs = 0
        self._t0 = math.nan
        self._n0 = 0
        #: speculate during the current epoch
        self.on = True
        #: epochs spent speculating (of all epochs measured)
        self.epochs_on = 0

    @property
    def epochs(self) -> int:
        """Epochs measured so far."""
        return self._epochs

    def update(self, *, steps: int, now_s: float) -> bool:
        """Report the step count and wall time after a sensor went out; speculate now?"""
        n = steps - self._n0
        if not n >= self._len:
            if self._t0 != self._t0:  # NaN: the first call starts the first epoch
                self._t0, self._n0 = now_s, steps
            return self.on
        per_step = (now_s - self._t0) / n
        if self._warm_up:  # the first epoch: start-up (the model's JIT compile), not a figure
            self._warm_up = False
            self._t0, self._n0 = now_s, steps
            return self.on
        mode = self.on
        old = self._cost.get(mode)
        self._cost[mode] = per_step if old is None or self._probing else 0.5 * (old + per_step)
        self._epochs += 1
        self.epochs_on += mode
        self._t0, self._n0 = now_s, steps
        on, off = self._cost.get(True), self._cost.get(False)
        if on is None or off is None:
            self.on = on is None  # try the mode not measured yet
            return self.on
        if self._choice is None:  # both explored: start with the faster
            self._choice = on <= off
        elif self._probing:  # a probe of the other mode just ended: switch if it won
            self._probing = False
            if self._cost[mode] < _SWITCH_MARGIN * self._cost[self._choice]:
                self._choice = mode
                self._interval = self._probe_every
            else:
                self._interval = min(2 * self._interval, 4 * self._probe_every)
        best = self._choice
        self._since_probe += 1
        if self._since_probe >= self._interval:
            self._since_probe = 0
            self._probing = True
            self.on = not best
            self._len = max(1, self._epoch_steps // 4)
        else:
            self.on = best
            self._len = self._epoch_steps
        return self.on


class SpinWindow:
    """How long before each real-time step the sim stops sleeping and busy-polls.

    Fixed (``fixed_s``), or adaptive: ``margin × peak + pad``, clamped to
    [0.2, 3] ms, where ``peak`` is the largest recent lateness of a sleep (how much
    later than asked ``select`` came back without data), decaying with a half-life of
    ``half_life_sleeps`` sleeps (5 s at 100 Hz) so that one late wake-up widens the
    window for a while and a quiet spell narrows it again. Starts at 2 ms.
    A sleep later than the 3 ms ceiling is not counted: that is other jobs holding
    the CPU, which no spin window covers, and widening it then only made things
    worse in a trial at load 2–3 (a longer spin is preempted more; period error p50
    1.7 ms against 0.2 ms with a fixed 1 ms). For the same reason a step that comes
    late although the sim woke in time (:meth:`preempted`: it lost the CPU while
    spinning) halves the window and holds it from widening for a while.
    No clock of its own: the shell reports each sleep's lateness.
    """

    __slots__ = ("_decay", "_fixed", "_hold", "_hold_sleeps", "_margin", "_pad_s", "_peak_s",
                 "preemptions", "window_s")

    def __init__(self, fixed_s: float | None = None, *, margin: float = 1.5,
                 pad_s: float = 0.0001, half_life_sleeps: int = 500) -> None:
        if fixed_s is not None and not (math.isfinite(fixed_s) and 0.0 <= fixed_s <= _SPIN_MAX_S):
            raise ConfigError(f"fixed_s={fixed_s!r} is out of range: use 0..0.005 s")
        self._fixed = fixed_s
        self._margin = margin
        self._pad_s = pad_s
        self._decay = 0.5 ** (1.0 / half_life_sleeps)
        self._peak_s = (0.002 - pad_s) / margin
        self._hold = 0
        self._hold_sleeps = half_life_sleeps // 2
        #: steps late although the sim woke in time (preempted while spinning)
        self.preemptions = 0
        self.window_s = 0.002 if fixed_s is None else fixed_s

    def observe(self, late_s: float) -> None:
        """One sleep came back ``late_s`` seconds after the time asked for (>= 0)."""
        if self._fixed is not None:
            return
        peak = self._peak_s * self._decay
        if self._hold:
            self._hold -= 1
        elif peak < late_s <= _SPIN_AUTO_MAX_S:
            peak = late_s
        self._peak_s = peak
        self._set(peak)

    def preempted(self) -> None:
        """A step came late although the sim woke in time: it lost the CPU while
        spinning (other jobs want it). Spinning less helps more than spinning longer,
        so the window halves and does not widen for ``half_life_sleeps / 2`` sleeps."""
        self.preemptions += 1
        if self._fixed is not None:
            return
        self._peak_s *= 0.5
        self._hold = self._hold_sleeps
        self._set(self._peak_s)

    def _set(self, peak: float) -> None:
        w = self._margin * peak + self._pad_s
        self.window_s = _SPIN_MIN_S if w < _SPIN_MIN_S else (
            _SPIN_AUTO_MAX_S if w > _SPIN_AUTO_MAX_S else w)


def _percentile(sorted_values: list[float], q: float) -> float:
    if not sorted_values:
        return math.nan
    i = min(len(sorted_values) - 1, max(0, round(q * (len(sorted_values) - 1))))
    return sorted_values[i]


class SimProcess:
    """The sim process: bind, announce, wait for the autopilot, exchange, summarise.

    Parameters
    ----------
    config
        Process configuration.
    transport
        Use this transport instead of binding UDP (tests: a ``MemoryTransport``).
    clock
        The process's one clock, wall seconds (default :func:`time.perf_counter`).

    Raises
    ------
    LinkError
        If the port cannot be bound (in use: choose another with --port).
    """

    def __init__(self, config: SimProcessConfig, *, transport: Transport | None = None,
                 clock: Callable[[], float] = time.perf_counter) -> None:
        self.config = config
        self._clock = clock
        if transport is None:
            # lockstep: the autopilot's answer is usually queued by the time the sim is
            # done with its side work (speculation), so read before sleeping
            udp = UdpTransport(host=config.host, port=config.port, spin_s=config.spin_s,
                               read_first=config.sitl.mode == "lockstep")
            self.local_address: Address = udp.local_address
            self._transport: Transport = udp
        else:
            self._transport = transport
            self.local_address = getattr(transport, "local_address", (config.host, config.port))
        self.plant = SimCore(config.sim)
        self.core = SitlCore(self.plant, config.sitl)
        self.codec = MavCodec(system_id=hil.SIM_SYSTEM_ID, component_id=hil.SIM_COMPONENT_ID)
        self.peer: Address | None = None
        self.foreign_datagrams = 0
        #: Autopilot addresses adopted (1 + restarts of the autopilot).
        self.peers_adopted = 0
        self._rtt_s: deque[float] = deque(maxlen=_MAX_RTT_SAMPLES)
        #: lockstep: whether speculating pays (measured during :meth:`run`)
        self.speculation = SpeculationChooser()
        #: the real-time busy-poll window (adapts during :meth:`run`)
        self.spin_window = SpinWindow(config.realtime_spin_s)
        self._sent_at: dict[int, float] = {}
        self._cpu0 = self._cpu_s = math.nan
        if config.ready_file is not None:
            write_ready_file(config.ready_file, host=self.endpoint.split(":")[1],
                             port=self.local_address[1])

    @property
    def endpoint(self) -> str:
        """What the autopilot uses to reach this sim: ``udpout:HOST:PORT``.

        A wildcard bind (``0.0.0.0``) is advertised as loopback.
        """
        host = self.local_address[0]
        return f"udpout:{LOOPBACK if host == '0.0.0.0' else host}:{self.local_address[1]}"

    def close(self) -> None:
        """Close the socket."""
        self._transport.close()

    def _log_events(self) -> None:
        for event in self.core.drain_events():
            if "timeout" in event or "overrun" in event or "never" in event:
                _log.warning("%s", event)
            else:
                _log.info("%s", event)

    def run(self, *, should_stop: Callable[[], bool] = lambda: False) -> SimSummary:
        """Run until the duration, ``should_stop()`` or an error; return the summary.

        ``should_stop`` is checked at least every 0.1 s of wall time.
        """
        cfg = self.config
        core, codec, tr, clock = self.core, self.codec, self._transport, self._clock
        truth_csv = TruthCsvWriter(cfg.truth_csv) if cfg.truth_csv is not None else None
        sent_at = self._sent_at
        rtts = self._rtt_s
        realtime = cfg.sitl.mode == "realtime"
        spin = self.spin_window
        speculate = core.speculate
        chooser = (self.speculation if cfg.adaptive_speculation and cfg.sitl.speculate
                   and not realtime else None)
        encode, encode_ahead, take_ahead = codec.encode, codec.encode_ahead, codec.take_ahead
        feed, expect = codec.feed, codec.expect
        handle, poll, next_poll_s, stats = core.handle, core.poll, core.next_poll_s, core.stats
        send = tr.send
        # the speculative step's messages, packed ahead (see SitlCore.speculate)
        ahead: EncodedAhead | None = None
        spun_in_time = False  # real time: the last sleep ended before its step was due
        # the autopilot's last answer, and its predicted next one (same controls): a
        # datagram equal to it byte for byte needs no decoding (MavCodec.expect)
        last_answer: mavlink2.MAVLink_message | None = None
        expected: ExpectedFrame | None = None
        start_wait = clock()
        t_first: float | None = None
        peer_rx = -math.inf
        ok = False
        try:
            while not core.finished:
                if should_stop():
                    core.stop("stopped on request")
                    break
                now = clock()
                if t_first is None and cfg.connect_timeout_s is not None and (
                        now - start_wait > cfg.connect_timeout_s):
                    core.stop(f"no autopilot spoke within {cfg.connect_timeout_s:g} s")
                    raise LinkTimeout(
                        f"no autopilot spoke to {self.endpoint[7:]} within "
                        f"{cfg.connect_timeout_s:g} s; start it with the sim endpoint "
                        f"{self.endpoint}"
                    )
                due = next_poll_s()
                wait = min(due - now, _IDLE_WAIT_S)
                if realtime:
                    # sleep to the spin window before the step, then busy-poll
                    window = spin.window_s
                    if wait > window:
                        sleep = wait - window
                        got = tr.recv(sleep)
                        after = clock()
                        if got is None:
                            late = after - now - sleep
                            spin.observe(late if late > 0.0 else 0.0)
                            # woken in time: from here on it spins to the step
                            spun_in_time = after < due
                        now = after
                    else:
                        got = tr.recv(0.0)
                        now = clock()
                else:
                    got = tr.recv(wait)
                    now = clock()
                out: list[mavlink2.MAVLink_message] = []
                if got is not None:
                    data, addr = got
                    known = addr == self.peer
                    if known:
                        peer_rx = now
                    if known or self.peer is None or now - peer_rx >= _PEER_SILENCE_S:
                        msgs = feed(data, expected if known else None)
                        if msgs and not known:
                            # the first autopilot, or (after its silence) a restarted one
                            # on a new port: adopted at its first valid frame
                            if self.peer is None:
                                t_first = now
                                self._cpu0 = time.process_time()
                            self.peer, peer_rx = addr, now
                            self.peers_adopted += 1
                            _log.info("autopilot at %s:%d", addr[0], addr[1])
                        elif not known:
                            self.foreign_datagrams += 1
                        for msg in msgs:
                            if msg.get_msgId() == _ID_ACTUATOR:
                                t_sent = sent_at.pop(int(msg.time_usec), None)
                                if t_sent is not None:
                                    rtts.append(now - t_sent)
                                last_answer = msg
                            out += handle(msg, now_s=now)
                    else:
                        self.foreign_datagrams += 1
                steps_before = stats.steps
                out += poll(now_s=now)
                if realtime and stats.steps != steps_before:
                    if spun_in_time and now - due > _PREEMPTED_S:
                        # woken in time, yet the step is late: preempted while spinning
                        spin.preempted()
                    spun_in_time = False
                if out:
                    peer = self.peer
                    if peer is not None:
                        frames = None if ahead is None else take_ahead(ahead, out)
                        ahead = None
                        truths = 0
                        t_sensor: int | None = None
                        for i, msg in enumerate(out):
                            data = encode(msg) if frames is None else frames[i]
                            mid = msg.get_msgId()
                            if mid == _ID_SENSOR:
                                t_sensor = int(msg.time_usec)
                                # stamp before sending: the peer may answer (and be
                                # scheduled) before sendto returns to us
                                if len(sent_at) > 1000:
                                    del sent_at[next(iter(sent_at))]
                                sent_at[int(msg.time_usec)] = clock()
                            send(data, peer)
                            if mid == _ID_TRUTH:
                                truths += 1
                        # after the sends (the plant does not move in between): the
                        # CSV row is off the lockstep critical path
                        if truths and truth_csv is not None:
                            tr_row = self.plant.truth()
                            stern_cmd = core.applied_command.stern_rad
                            for _ in range(truths):
                                truth_csv.write(tr_row, stern_cmd)
                        # then, while the autopilot works on its answer, the next step
                        # ahead (bit-identical either way; after the truth row, which
                        # reads the plant)
                        pre = (speculate() if chooser is None or chooser.update(
                            steps=stats.steps, now_s=now) else None)
                        if pre:
                            ahead = encode_ahead(pre)
                        if t_sensor is not None and last_answer is not None:
                            seq = last_answer.get_seq() + 1
                            if expected is not None and last_answer is expected.msg:
                                # the prediction came true and has been handled: it is
                                # the next one but for its time (nothing else keeps it)
                                predicted = last_answer
                                predicted.time_usec = t_sensor
                            else:
                                predicted = hil.repeat_actuator_msg(last_answer,
                                                                    time_usec=t_sensor)
                            expected = expect(predicted, seq=seq,
                                              src_system=last_answer.get_srcSystem(),
                                              src_component=last_answer.get_srcComponent())
                if core.has_events:
                    self._log_events()
            ok = True
        finally:
            if truth_csv is not None:
                truth_csv.close(keep=ok)
        self._log_events()
        wall = 0.0 if t_first is None else clock() - t_first
        self._cpu_s = math.nan if t_first is None else time.process_time() - self._cpu0
        return self._summary(wall)

    def _summary(self, wall_s: float) -> SimSummary:
        st = self.core.stats
        rtts = sorted(self._rtt_s)
        ages = list(st.age_usec)
        return SimSummary(
            steps=st.steps,
            sim_time_s=self.core.sim_time_usec / 1e6,
            wall_time_s=wall_s,
            timeouts=st.timeouts, resends=st.resends, stale_actuators=st.stale_actuators,
            overruns=st.overruns, rejected_values=st.rejected_values,
            foreign_datagrams=self.foreign_datagrams,
            rtt_median_us=_percentile(rtts, 0.5) * 1e6,
            rtt_p90_us=_percentile(rtts, 0.9) * 1e6,
            rtt_p99_us=_percentile(rtts, 0.99) * 1e6,
            age_median_us=float(statistics.median(ages)) if ages else math.nan,
            stop_reason=self.core.stop_reason or "stopped",
            failed=self.core.failed,
            speculated=st.speculated, speculation_hits=st.speculation_hits,
            speculation_skips=st.speculation_skips,
            cpu_s=self._cpu_s,
            speculation_epochs=self.speculation.epochs,
            speculation_epochs_on=self.speculation.epochs_on,
            spin_window_us=(self.spin_window.window_s * 1e6
                            if self.core.config.mode == "realtime" else math.nan),
            spin_preemptions=self.spin_window.preemptions,
            predicted_answers=self.codec.stats.predicted,
            model_backend=self.plant.model_backend or "",
        )
