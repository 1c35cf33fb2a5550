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

What each datagram causes (its direction, the client latch, where the core's
outputs go, the no-peer and foreign drops on either side) is the sans-IO
:class:`~ipi_mav.link.program.LinkProgram`'s; this shell keeps the sockets, the
clock, the select/spin holding, the kernel timestamps, the signals and the
statistics file. A datagram read on the listen socket goes to
:meth:`~ipi_mav.link.program.LinkProgram.on_up` with its sender, one read on the
forward socket to :meth:`~ipi_mav.link.program.LinkProgram.on_down`; what the
program returns is sent at once, a datagram addressed to the forward peer from the
forward socket, any other (the client) from the listen socket.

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

from ipi_mav.errors import ConfigError, LinkError
from ipi_mav.fileio import atomic_write_json
from ipi_mav.link.core import LinkConfig, LinkStats, LockstepInitial
from ipi_mav.link.program import LinkProgram
from ipi_mav.mavlink.endpoint import Endpoint
from ipi_mav.mavlink.transport import UdpTransport
from ipi_mav.program import Output

__all__ = ["LinkProcessConfig", "LinkRunResult", "run_link"]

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
        Datagrams on the listen side from an address other than the client (dropped,
        not relayed, the client not changed; :mod:`ipi_mav.mavlink.peer`).
    forward_foreign_drops : int
        Datagrams on the forward socket from an address other than the server
        (dropped, not relayed).
    client_changes : int
        Clients adopted after the first (restarted clients, after their silence).
    """

    stats: LinkStats
    no_peer_drops: int
    send_dropped: int
    wall_s: float
    stop_reason: str
    foreign_drops: int = 0
    forward_foreign_drops: int = 0
    client_changes: int = 0

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict: the core's statistics plus the shell's counters."""
        out = self.stats.to_dict()
        out["shell"] = {"no_peer_drops": self.no_peer_drops, "send_dropped": self.send_dropped,
                        "wall_s": self.wall_s, "stop_reason": self.stop_reason,
                        "foreign_drops": self.foreign_drops,
                        "forward_foreign_drops": self.forward_foreign_drops,
                        "client_changes": self.client_changes}
        return out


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
    stop = {"reason": ""}
    previous = _on_signals(stop)
    stamped = config.kernel_timestamps and config.link.mode == "realtime"
    lsock = UdpTransport.open(config.listen, kernel_timestamps=stamped)
    try:
        fsock = UdpTransport.open(config.forward, kernel_timestamps=stamped)
    except BaseException:
        lsock.close()
        raise
    t_start = time.perf_counter()
    try:
        assert fsock.peer is not None  # a udpout endpoint has its destination
        program = LinkProgram(config.link, forward=fsock.peer, initial=config.lockstep_initial)
        _announce(config.ready_file, on_ready, lsock.port, fsock.port)
        gc.freeze()  # keep the collector's pauses off the held packets
        _relay(program, lsock, fsock, config, stamped, stop, t_start)
        result = LinkRunResult(
            stats=program.core.stats(), no_peer_drops=program.no_peer_drops,
            foreign_drops=program.foreign_drops,
            forward_foreign_drops=program.forward_foreign_drops,
            client_changes=max(0, program.latch.adopted - 1),
            send_dropped=lsock.stats.send_dropped + fsock.stats.send_dropped,
            wall_s=time.perf_counter() - t_start, stop_reason=stop["reason"],
        )
    finally:
        gc.unfreeze()
        lsock.close()
        fsock.close()
        for s, handler in previous.items():
            signal.signal(s, handler)
    if config.stats_json is not None:
        _write_stats(config.stats_json, result)
    return result


def _announce(ready_file: Path | None, on_ready: Callable[[int, int], None] | None,
              listen_port: int, forward_local_port: int) -> None:
    """Both sockets are bound: write the ready file (atomically), call ``on_ready``."""
    if ready_file is not None:
        atomic_write_json(ready_file, {"listen_port": listen_port,
                                       "forward_local_port": forward_local_port,
                                       "pid": os.getpid()}, sort_keys=True)
    if on_ready is not None:
        on_ready(listen_port, forward_local_port)


def _on_signals(stop: dict[str, str]) -> dict[int, Any]:
    """Make SIGTERM and SIGINT set ``stop["reason"]``; the handlers they had before.

    Signal handlers can only be installed from the main thread; elsewhere (a test
    harness thread) nothing is installed and the run ends by ``duration_s`` only.
    """
    if threading.current_thread() is not threading.main_thread():
        return {}

    def _on_signal(signum: int, frame: FrameType | None) -> None:
        stop["reason"] = "signal"

    return {s: signal.signal(s, _on_signal) for s in (signal.SIGTERM, signal.SIGINT)}


def _write_stats(path: Path, result: LinkRunResult) -> None:
    try:
        atomic_write_json(path, result.to_dict(), sort_keys=True)
    except OSError as exc:
        raise LinkError(f"cannot write --stats-json {path}: {exc}; "
                        "check that its directory exists and is writable") from exc


def _relay(program: LinkProgram, lsock: UdpTransport, fsock: UdpTransport,
           config: LinkProcessConfig, stamped: bool, stop: dict[str, str],
           t_start: float) -> None:
    """The loop: read both sockets into the program, hold until its deadline, send.

    Sleeps in ``select`` until ``spin_s`` before the program's next delivery, then
    busy-polls (still reading) until it is due; sets ``stop["reason"]`` to
    ``"duration"`` at ``config.duration_s``; returns once a reason is set.
    """
    clock = time.perf_counter
    drain, send = _io(program, lsock, fsock, stamped=stamped)
    on_idle, deadline_s = program.on_idle, program.deadline_s
    spin_s, spin_after_s = config.spin_s, config.spin_after_s
    fds = [lsock.fileno(), fsock.fileno()]
    deadline = math.inf if config.duration_s is None else t_start + config.duration_s
    inf = math.inf
    while not stop["reason"]:
        now = clock()
        if now >= deadline:
            stop["reason"] = "duration"
            break
        due = deadline_s(now)
        wait = _IDLE_WAIT_S if due == inf else due - now
        wait = min(wait, deadline - now, _IDLE_WAIT_S + spin_s)
        if wait > spin_s:
            if now - program.last_rx_s < spin_after_s:  # traffic just passed: an answer is near
                drain()
                continue
            try:
                ready, _, _ = select.select(fds, [], [], wait - spin_s)
            except InterruptedError:  # pragma: no cover - PEP 475 retries; a handler may stop
                ready = []
            if ready:
                drain()
            continue
        while due != inf and clock() < due:  # the short spin, still receiving
            drain()
            due = deadline_s(clock())  # a datagram received meanwhile may be due earlier
        out = on_idle(clock())
        if out.datagrams:
            send(out)


def _io(program: LinkProgram, lsock: UdpTransport, fsock: UdpTransport, *, stamped: bool,
        ) -> tuple[Callable[[], None], Callable[[Output], None]]:
    """``drain()``: read both sockets into the program (sending what it answers at once);
    ``send(out)``: a datagram to the forward peer from the forward socket, any other from
    the listen socket. ``stamped``: each datagram's time is the kernel's arrival stamp."""
    clock = time.perf_counter
    forward = program.forward
    on_up, on_down = program.on_up, program.on_down
    lsend, fsend = lsock.send, fsock.send

    def send(out: Output) -> None:
        for data, addr in out.datagrams:
            if addr == forward:
                fsend(data)
            else:
                lsend(data, addr)

    look = program.look

    def drain_plain() -> None:
        look(clock())  # (before reading: what queued during a stall meets a live client)
        for data, addr in lsock.recv_all():
            out = on_up(data, addr, clock())
            if out.datagrams:
                send(out)
        for data, addr in fsock.recv_all():
            out = on_down(data, clock(), addr)
            if out.datagrams:
                send(out)

    def drain_stamped() -> None:
        # the hold starts at the kernel's arrival time, not at this wake-up
        look(clock())
        for data, addr, t_rx in lsock.recv_all_stamped():
            out = on_up(data, addr, t_rx)
            if out.datagrams:
                send(out)
        for data, addr, t_rx in fsock.recv_all_stamped():
            out = on_down(data, t_rx, addr)
            if out.datagrams:
                send(out)

    return (drain_stamped if stamped else drain_plain), send
