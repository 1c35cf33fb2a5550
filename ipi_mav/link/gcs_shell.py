"""The bad ground-station link's runner: sockets, the wall clock and a thread around
:class:`~ipi_mav.link.gcs_relay.GcsLinkProgram`, for ``ipi-mav up --gcs-link-*``.

One :class:`GcsLinkRelay` stands in for one ground-station endpoint of ``up``; the
ground stations use the endpoint ``up`` prints, exactly as without the bad link:

``udpin:H:P`` (the vehicle listens; MAVSDK ``udpout://``, dronekit / pymavlink ``udpout:``,
MAVProxy ``--master=udpout:`` speak first)
    The relay binds ``H:P``. Each ground station (each source address) gets a session
    and its own socket towards the autopilot, whose endpoint becomes
    ``udpin:127.0.0.1:Q`` (a free port): the autopilot sees one peer per ground
    station, as it would without the relay, and answers each on its socket.
``udpout:H:P`` (the vehicle pushes to a ground station listening at ``H:P``; MAVProxy
``--master=udpin:``, the BlueOS / ArduSub SITL default)
    The relay binds a free port ``Q`` for the autopilot (its endpoint becomes
    ``udpout:127.0.0.1:Q``) and sends to ``H:P`` from a socket of its own; one session,
    the ground station at ``H:P`` (anything else arriving there is dropped and counted).

The thread sleeps in ``select`` until the next delivery (or 50 ms), reads every socket,
and sends what is due: millisecond accuracy, which a ground-station link of tens to
hundreds of milliseconds needs (the simulator link's shell, :mod:`ipi_mav.link.shell`,
spins for microseconds; this one does not). The clock is ``time.monotonic``.
:meth:`GcsLinkRelay.stop` ends the thread, closes the sockets and returns the statistics
(written as JSON if asked).
"""

from __future__ import annotations

import logging
import select
import threading
import time
from pathlib import Path
from typing import Any

from ipi_mav.errors import LinkError
from ipi_mav.fileio import atomic_write_json
from ipi_mav.link.config import Direction, LinkConfig
from ipi_mav.link.gcs_relay import GcsLinkProgram
from ipi_mav.mavlink.endpoint import LOOPBACK, Endpoint
from ipi_mav.mavlink.transport import Address, UdpTransport

__all__ = ["GcsLinkRelay"]

_log = logging.getLogger(__name__)

_IDLE_WAIT_S = 0.05  # longest sleep: how fast a stop request is seen


class GcsLinkRelay:
    """The bad link in front of one ground-station endpoint (module docstring).

    Parameters
    ----------
    outside
        The endpoint ``up`` was asked to serve (what the ground stations use).
    config
        Impairments of both directions (``up`` = ground station -> vehicle) and the seed.

    Raises
    ------
    LinkError
        A socket cannot be bound (the port is in use, ...).
    """

    def __init__(self, outside: Endpoint, config: LinkConfig) -> None:
        self.outside = outside
        self.program = GcsLinkProgram(config)
        self._inside: list[UdpTransport] = []  # one per session, index = session
        self._vehicle: Address | None = None
        self._fixed_ground: Address | None = None
        #: Datagrams that came from somewhere they should not (dropped).
        self.strangers = 0
        #: Datagrams a socket refused to send.
        self.send_errors = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        if outside.kind == "udpin":
            self._outer = UdpTransport(host=outside.host, port=outside.port, learn_peer=False)
            try:
                probe = UdpTransport(port=0)
            except BaseException:
                self._outer.close()
                raise
            port = probe.port
            probe.close()  # the autopilot binds it (a free port a moment ago)
            self._vehicle = (LOOPBACK, port)
            self.vehicle_endpoint = f"udpin:{LOOPBACK}:{port}"
        else:
            self._outer = UdpTransport.open(outside)
            self._fixed_ground = self._outer.peer
            try:
                inside = UdpTransport(port=0, learn_peer=False)
            except BaseException:
                self._outer.close()
                raise
            self._inside.append(inside)
            assert self._fixed_ground is not None
            self.program.session_for(self._fixed_ground, time.monotonic())
            self.vehicle_endpoint = f"udpout:{LOOPBACK}:{inside.port}"

    # ------------------------------------------------------------------ life cycle
    def start(self) -> GcsLinkRelay:
        """Start relaying in a thread of this process."""
        self._thread = threading.Thread(target=self._run, name="gcs-link", daemon=True)
        self._thread.start()
        return self

    def stop(self, stats_json: Path | None = None) -> dict[str, Any]:
        """End the thread (within a second), close the sockets; the statistics (also
        written atomically to ``stats_json`` if given; a failed write is a warning)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        for t in (self._outer, *self._inside):
            t.close()
        stats = self.stats()
        if stats_json is not None:
            try:
                atomic_write_json(stats_json, stats, sort_keys=True)
            except OSError as exc:
                _log.warning("cannot write %s: %s", stats_json, exc)
        return stats

    def stats(self) -> dict[str, Any]:
        """The sessions' link statistics and the relay's own counters (JSON-ready)."""
        return {"outside": str(self.outside), "vehicle": self.vehicle_endpoint,
                "strangers": self.strangers, "send_errors": self.send_errors,
                **self.program.stats()}

    # ------------------------------------------------------------------ the loop
    def _run(self) -> None:
        clock = time.monotonic
        program = self.program
        while not self._stop.is_set():
            now = clock()
            wait = min(_IDLE_WAIT_S, max(0.0, program.deadline_s() - now))
            fds = [self._outer.fileno(), *(t.fileno() for t in self._inside)]
            try:
                ready, _, _ = select.select(fds, [], [], wait)
            except (OSError, ValueError):  # a socket closed under us: stop() is running
                return
            try:
                if ready:
                    self._drain(clock())
                self._deliver(clock())
            except LinkError as exc:
                if self._stop.is_set():
                    return
                _log.warning("ground-station link: %s", exc)

    def _drain(self, now_s: float) -> None:
        program = self.program
        for data, addr in self._outer.recv_all():
            fixed = self._fixed_ground
            if fixed is not None and addr != fixed:
                self.strangers += 1
                continue
            i = program.from_ground(data, addr, now_s)
            if i is not None and i >= len(self._inside):  # a new slot: its own socket
                self._inside.append(UdpTransport(port=0, learn_peer=False))
        for i, inside in enumerate(self._inside):
            for data, addr in inside.recv_all():
                if self._fixed_ground is not None:
                    if self._vehicle is None:
                        self._vehicle = addr  # the autopilot's sending socket
                    elif addr != self._vehicle:
                        self.strangers += 1
                        continue
                elif addr != self._vehicle:
                    self.strangers += 1
                    continue
                program.from_vehicle(i, data, now_s)

    def _deliver(self, now_s: float) -> None:
        if self.program.deadline_s() > now_s:
            return
        sessions = self.program.sessions
        for i, direction, data in self.program.due(now_s):
            try:
                if direction is Direction.UP:
                    if self._vehicle is None:
                        continue  # the autopilot has not spoken yet: nowhere to send
                    self._inside[i].send(data, self._vehicle)
                else:
                    self._outer.send(data, sessions[i].ground)
            except LinkError:
                self.send_errors += 1
