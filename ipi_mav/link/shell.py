"""The link emulator's process shell: two UDP endpoints, one clock, the sans-IO core.

Topology::

    client --> [listen endpoint]  ipi-mav link  [forward endpoint] --> server
               (udpin: binds)     up: listen -> forward               (udpout: sends to it)
                                  down: forward -> listen (to the client)

For the simulator link, the autopilot talks to the listen endpoint as if it
were the sim and the sim is the forward endpoint, so ``up`` carries
HIL_ACTUATOR_CONTROLS and ``down`` HIL_SENSOR; for a ground-station link, the
autopilot sends to the listen endpoint and the ground station is the forward
endpoint.

The client (where ``down`` goes) is the first sender; after that, another
address becomes the client only once the client has been silent for
``_CLIENT_SILENCE_S`` (1 s) and only with a datagram that holds a valid
MAVLink frame (pymavlink parses it; CRC and CRC_EXTRA checked), so a restarted
client (new port; the autopilot repeats its HEARTBEAT after a second of
silence) is adopted at its first frame. Anything else from another address
is dropped and counted (``foreign_drops``): it is not relayed and cannot
hijack the downlink (issue 7; repro ``tools/fuzz_ports.py --target link
--foreign``).

The one clock is :func:`time.perf_counter` (monotonic). Holding strategy in
real time: sleep in ``select`` until ``spin_s`` before the next delivery, then
busy-poll both sockets (receiving whatever arrives meanwhile) until the due
time, then send. ``select`` alone wakes 50–150 µs late with a long tail
(``perf-baselines.md``); the short spin trades a little CPU (at most
``spin_s`` per held datagram) for delivery errors of a few µs. ``spin_s=0``
gives the plain select-timed relay.

In real time the hold starts at the datagram's **kernel arrival time**
(``SO_TIMESTAMPNS``, :meth:`~ipi_mav.mavlink.transport.UdpTransport.recv_all_stamped`;
``kernel_timestamps=True``, the default), not at the moment this process woke
up and read it, so the wake-up latency on arrival (50–150 µs from ``select``,
milliseconds if preempted) no longer adds to the delay. Where the kernel
cannot stamp (not Linux), the read time is used, as before. Lockstep has no
wall-clock hold and keeps the plain reads.

The shell stops on SIGTERM or SIGINT (or after ``duration_s``), then writes the
statistics JSON atomically and returns them.
"""

from __future__ import annotations

import gc
import json
import math
import os
import select
import signal
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from types import FrameType
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from ipi_mav.errors import ConfigError, LinkError
from ipi_mav.fileio import atomic_write_text
from ipi_mav.link.core import Direction, LinkConfig, LinkStats, LockstepInitial, make_core
from ipi_mav.mavlink.endpoint import Endpoint
from ipi_mav.mavlink.transport import UdpTransport

__all__ = ["LinkProcessConfig", "LinkRunResult", "run_link", "write_json_atomic"]

_IDLE_WAIT_S = 0.05  # longest sleep with nothing in flight: how fast a stop request is seen


@dataclass(frozen=True)
class LinkProcessConfig:
    """Where the link emulator listens and forwards, and how it holds packets.

    Parameters
    ----------
    listen : Endpoint
        ``udpin`` endpoint the client talks to (port 0: a free port, see ``ready_file``).
    forward : Endpoint
        ``udpout`` endpoint of the server.
    link : LinkConfig
        Impairments, seed and mode.
    spin_s : float
        Busy-wait before each real-time delivery [s], 0..0.005 (0: select only).
    duration_s : float or None
        Stop after this long [s] (> 0), or run until SIGTERM/SIGINT.
    stats_json : Path or None
        Where to write the statistics on exit (atomically).
    ready_file : Path or None
        Written (atomically) once both sockets are bound: JSON with
        ``listen_port``, ``forward_local_port`` and ``pid``.
    spin_after_s : float
        Busy-poll this long after each received datagram before sleeping
        [s], 0..0.01. In lockstep the answer to a relayed message comes back
        within tens of µs; spinning for it saves a sleep and a wake-up per
        exchange (at the cost of a busy core while the exchange runs).
    lockstep_initial : {"hold", "first", "neutral"}
        Answer for the first k steps in lockstep (see
        :class:`~ipi_mav.link.core.LockstepLinkCore`).
    kernel_timestamps : bool
        Real time only: start each hold at the kernel's receive timestamp of
        the datagram (Linux ``SO_TIMESTAMPNS``; falls back to the read time
        where unsupported). False: at the time the shell read it. Default True.
    """

    listen: Endpoint
    forward: Endpoint
    link: LinkConfig
    spin_s: float = 0.001
    duration_s: float | None = None
    stats_json: Path | None = None
    ready_file: Path | None = None
    lockstep_initial: LockstepInitial = "hold"
    spin_after_s: float = 0.0
    kernel_timestamps: bool = True

    def __post_init__(self) -> None:
        if not (math.isfinite(self.spin_after_s) and 0.0 <= self.spin_after_s <= 0.01):
            raise ConfigError(f"spin_after_s={self.spin_after_s!r} is out of range; use 0..0.01 s")
        if self.listen.kind != "udpin":
            raise ConfigError(f"listen={self.listen} must be a udpin endpoint "
                              "(udpin:HOST:PORT, the address the client sends to)")
        if self.forward.kind != "udpout":
            raise ConfigError(f"forward={self.forward} must be a udpout endpoint "
                              "(udpout:HOST:PORT, the server the link sends to)")
        if not (math.isfinite(self.spin_s) and 0.0 <= self.spin_s <= 0.005):
            raise ConfigError(f"spin_s={self.spin_s!r} is out of range; use 0..0.005 s")
        d = self.duration_s
        if d is not None and not (math.isfinite(d) and d > 0.0):
            raise ConfigError(f"duration_s={d!r} is out of range; use > 0 or None")


@dataclass(frozen=True)
class LinkRunResult:
    """What a link emulator run did.

    Attributes
    ----------
    stats : LinkStats
        The core's statistics.
    no_peer_drops : int
        ``down`` datagrams dropped because no client had spoken yet.
    send_dropped : int
        Datagrams the sockets refused (full buffer, ICMP unreachable).
    wall_s : float
        Run time [s].
    stop_reason : str
        ``"signal"``, ``"duration"``.
    foreign_drops : int
        Datagrams from an address other than the client that held no valid
        MAVLink frame (dropped, not relayed, the client not changed).
    """

    stats: LinkStats
    no_peer_drops: int
    send_dropped: int
    wall_s: float
    stop_reason: str
    foreign_drops: int = 0

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict: the core's statistics plus the shell's counters."""
        out = self.stats.to_dict()
        out["shell"] = {"no_peer_drops": self.no_peer_drops, "send_dropped": self.send_dropped,
                        "wall_s": self.wall_s, "stop_reason": self.stop_reason,
                        "foreign_drops": self.foreign_drops}
        return out


def write_json_atomic(path: Path, data: dict[str, Any]) -> None:
    """Write ``data`` as JSON to ``path`` via a temporary file and :func:`os.replace`."""
    atomic_write_text(path, json.dumps(data, indent=2, sort_keys=True, allow_nan=False) + "\n")


def run_link(config: LinkProcessConfig, *,
             on_ready: Callable[[int, int], None] | None = None) -> LinkRunResult:
    """Run the link emulator until SIGTERM/SIGINT or ``config.duration_s``.

    Installs SIGTERM and SIGINT handlers for the duration of the run and
    restores the previous ones afterwards (from the main thread only; from
    another thread the run ends by ``duration_s`` alone).

    Parameters
    ----------
    config : LinkProcessConfig
        Endpoints, impairments, holding strategy, output files.
    on_ready : callable or None
        Called with ``(listen_port, forward_local_port)`` once both sockets are bound.

    Returns
    -------
    LinkRunResult
        Statistics (also written to ``config.stats_json`` if given).

    Raises
    ------
    LinkError
        If a socket cannot be bound or used.
    """
    core = make_core(config.link, initial=config.lockstep_initial)
    stop = {"reason": ""}
    client: list[tuple[str, int] | None] = [None]
    foreign = [0]
    client_rx = [-math.inf]

    def _on_signal(signum: int, frame: FrameType | None) -> None:
        stop["reason"] = "signal"

    # signal handlers can only be installed from the main thread; elsewhere (a
    # test harness thread) the run ends by duration_s only
    previous = ({s: signal.signal(s, _on_signal) for s in (signal.SIGTERM, signal.SIGINT)}
                if threading.current_thread() is threading.main_thread() else {})
    stamped = config.kernel_timestamps and config.link.mode == "realtime"
    lsock = UdpTransport.open(config.listen, kernel_timestamps=stamped)
    try:
        fsock = UdpTransport.open(config.forward, kernel_timestamps=stamped)
    except BaseException:
        lsock.close()
        raise
    clock = time.perf_counter
    t_start = clock()
    no_peer = 0
    try:
        listen_port = lsock.port
        if config.ready_file is not None:
            write_json_atomic(config.ready_file, {"listen_port": listen_port,
                                                  "forward_local_port": fsock.port,
                                                  "pid": os.getpid()})
        if on_ready is not None:
            on_ready(listen_port, fsock.port)
        spin_s = config.spin_s
        spin_after_s = config.spin_after_s
        fds = [lsock.fileno(), fsock.fileno()]
        deadline = math.inf if config.duration_s is None else t_start + config.duration_s
        push = core.push
        pop_due = core.pop_due
        next_due = core.next_due_s
        up, down = Direction.UP, Direction.DOWN
        gc.freeze()  # keep the collector's pauses off the held packets

        last_rx = -math.inf

        def take_up(data: bytes, addr: tuple[str, int], now_rx: float) -> None:
            nonlocal last_rx
            if addr != client[0]:
                if client[0] is not None and (now_rx - client_rx[0] < _CLIENT_SILENCE_S
                                              or not _holds_valid_frame(data)):
                    foreign[0] += 1  # a stranger: neither relayed nor learned
                    return
                client[0] = addr
            client_rx[0] = last_rx = now_rx
            push(up, data, now_rx)

        def drain_plain() -> None:
            nonlocal last_rx
            for data, addr in lsock.recv_all():
                take_up(data, addr, clock())
            for data, _ in fsock.recv_all():
                last_rx = clock()
                push(down, data, last_rx)

        def drain_stamped() -> None:
            # the hold starts at the kernel's arrival time, not at this wake-up
            nonlocal last_rx
            for data, addr, t_rx in lsock.recv_all_stamped():
                take_up(data, addr, t_rx)
            for data, _, t_rx in fsock.recv_all_stamped():
                last_rx = t_rx
                push(down, data, t_rx)

        drain = drain_stamped if stamped else drain_plain

        while not stop["reason"]:
            now = clock()
            if now >= deadline:
                stop["reason"] = "duration"
                break
            due = next_due()
            wait = _IDLE_WAIT_S if due is None else due - now
            wait = min(wait, deadline - now, _IDLE_WAIT_S + spin_s)
            if wait > spin_s:
                if now - last_rx < spin_after_s:  # traffic just passed: an answer is near
                    drain()
                    continue
                try:
                    ready, _, _ = select.select(fds, [], [], wait - spin_s)
                except InterruptedError:  # pragma: no cover - PEP 475 retries; a handler may stop
                    ready = []
                if ready:
                    drain()
                continue
            while due is not None and clock() < due:  # the short spin, still receiving
                drain()
                due = next_due()  # a datagram received meanwhile may be due earlier
            for direction, data in pop_due(clock()):
                if direction is up:
                    fsock.send(data)
                elif client[0] is None:
                    no_peer += 1
                else:
                    lsock.send(data, client[0])
        result = LinkRunResult(
            stats=core.stats(), no_peer_drops=no_peer, foreign_drops=foreign[0],
            send_dropped=lsock.stats.send_dropped + fsock.stats.send_dropped,
            wall_s=clock() - t_start, stop_reason=stop["reason"],
        )
    finally:
        gc.unfreeze()
        lsock.close()
        fsock.close()
        for s, handler in previous.items():
            signal.signal(s, handler)
    if config.stats_json is not None:
        try:
            write_json_atomic(config.stats_json, result.to_dict())
        except OSError as exc:
            raise LinkError(f"cannot write --stats-json {config.stats_json}: {exc}; "
                            "check that its directory exists and is writable") from exc
    return result


#: Wall seconds the client must be silent before another address may take its place.
_CLIENT_SILENCE_S = 1.0


def _holds_valid_frame(data: bytes) -> bool:
    """True if ``data`` contains at least one valid MAVLink frame (CRC and CRC_EXTRA checked)."""
    mav = mavlink2.MAVLink(None)
    mav.robust_parsing = True
    try:
        msgs = mav.parse_buffer(data)
    except Exception:  # pymavlink raises on some malformed input even when robust
        return False
    return any(m.get_type() != "BAD_DATA" for m in msgs or ())
