"""The bad ground-station link's program: one impaired session per ground station, sans IO.

``ipi-mav up --gcs-link-*`` (:mod:`ipi_mav.link.gcs_shell` runs it) puts the link
emulator between the vehicle and its ground stations, for the people who test ground
stations and scripts against a lossy radio: parameter sync, mission retransmission,
duplicate and reordered PARAM_VALUE. Every ground station gets its own **session**: its
own :class:`~ipi_mav.link.realtime.LinkCore` (the emulator's real-time pipeline:
bandwidth, loss, delay and jitter, FIFO, reordering, duplication; ``docs/link.md``) with
its own random streams, so a second client neither shares nor shifts the first one's
draws. The *n*-th ground station heard (n = 0, 1, ...) uses the seed ``seed + n``. At
most ``max_sessions`` (16) at a time; a slot silent for 30 s goes to a newcomer.

Directions: ``up`` = ground station -> vehicle, ``down`` = vehicle -> ground station.

:class:`GcsLinkProgram` has no sockets and no clock: the shell tells it what arrived
(:meth:`~GcsLinkProgram.from_ground` with the ground station's address,
:meth:`~GcsLinkProgram.from_vehicle` with the session the vehicle answered on), sleeps
until :meth:`~GcsLinkProgram.deadline_s` and sends what :meth:`~GcsLinkProgram.due`
returns. Times are seconds of the caller's monotonic clock (wall time: a ground station
lives in wall time, whatever the simulator's speed-up).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

from ipi_mav.errors import ConfigError
from ipi_mav.link.config import Direction, LinkConfig
from ipi_mav.link.realtime import LinkCore
from ipi_mav.program import Address

__all__ = ["MAX_SESSIONS", "SESSION_IDLE_S", "GcsLinkProgram", "GcsSession"]

#: Most ground stations (distinct addresses) one bad link serves at a time.
MAX_SESSIONS = 16
#: A session silent this long [s] may be given to a new ground station when all are taken
#: (a restarted client comes back from a new port; the autopilot forgets a udpin peer
#: after 30 s too).
SESSION_IDLE_S = 30.0


@dataclass
class GcsSession:
    """One ground station behind the bad link.

    Attributes
    ----------
    index
        Its slot, 0 .. ``max_sessions`` - 1 (the shell's socket towards the vehicle).
    seed
        ``config.seed + n``, n = 0, 1, ... in order of first contact.
    ground
        The ground station's address (where ``down`` goes).
    core
        This session's impairments.
    """

    index: int
    seed: int
    ground: Address
    core: LinkCore
    last_rx_s: float = -math.inf


class GcsLinkProgram:
    """Sessions of impaired relaying between ground stations and the vehicle.

    Parameters
    ----------
    config
        The impairments of both directions and the seed (``mode`` must be ``"realtime"``).
    max_sessions
        Most ground stations served at a time; when all are taken, the one silent longest
        gives its slot to a new one if it has been silent for ``idle_s``, else the
        newcomer's datagram is refused and counted.
    idle_s
        See ``max_sessions`` [s].

    Examples
    --------
    >>> from ipi_mav.link.config import DirectionConfig
    >>> p = GcsLinkProgram(LinkConfig(up=DirectionConfig(delay_s=0.1)))
    >>> p.from_ground(b"hb", ("127.0.0.1", 5000), 1.0)
    0
    >>> p.due(1.05), p.due(1.1)
    ([], [(0, <Direction.UP: 'up'>, b'hb')])
    """

    def __init__(self, config: LinkConfig, *, max_sessions: int = MAX_SESSIONS,
                 idle_s: float = SESSION_IDLE_S) -> None:
        if config.mode != "realtime":
            raise ConfigError("the ground-station link runs in wall time: use mode='realtime'")
        if max_sessions < 1:
            raise ConfigError(f"max_sessions={max_sessions!r} is invalid: use >= 1")
        self.config = config
        self.max_sessions = max_sessions
        self.idle_s = idle_s
        self.sessions: list[GcsSession] = []
        self._by_ground: dict[Address, GcsSession] = {}
        self._opened = 0
        #: Datagrams from ground stations beyond ``max_sessions`` (dropped).
        self.refused = 0
        #: Sessions given to a new ground station after the old one's silence.
        self.replaced = 0

    def session_for(self, ground: Address, now_s: float = -math.inf) -> GcsSession | None:
        """The session of ``ground``, opened at its first datagram at ``now_s`` [s] (None:
        every slot is taken by a ground station heard within ``idle_s``)."""
        s = self._by_ground.get(ground)
        if s is not None:
            return s
        if len(self.sessions) < self.max_sessions:
            i = len(self.sessions)
            self.sessions.append(self._new(i, ground))
        else:
            oldest = min(self.sessions, key=lambda x: x.last_rx_s)
            if now_s - oldest.last_rx_s < self.idle_s:
                return None
            i = oldest.index
            del self._by_ground[oldest.ground]
            self.sessions[i] = self._new(i, ground)  # what the old one held is dropped
            self.replaced += 1
        s = self.sessions[i]
        self._by_ground[ground] = s
        return s

    def _new(self, index: int, ground: Address) -> GcsSession:
        seed = self.config.seed + self._opened
        self._opened += 1
        return GcsSession(index, seed, ground, LinkCore(replace(self.config, seed=seed)))

    def from_ground(self, data: bytes, ground: Address, now_s: float) -> int | None:
        """A datagram from the ground station at ``ground`` at ``now_s`` [s]: its session's
        index (None: refused, too many ground stations)."""
        s = self.session_for(ground, now_s)
        if s is None:
            self.refused += 1
            return None
        s.last_rx_s = now_s
        s.core.push(Direction.UP, data, now_s)
        return s.index

    def from_vehicle(self, session: int, data: bytes, now_s: float) -> None:
        """A datagram from the vehicle for session ``session`` at ``now_s`` [s]."""
        self.sessions[session].core.push(Direction.DOWN, data, now_s)

    def deadline_s(self) -> float:
        """The earliest delivery due [s], ``math.inf`` when nothing is held."""
        due = [d for s in self.sessions if (d := s.core.next_due_s()) is not None]
        return min(due) if due else math.inf

    def due(self, now_s: float) -> list[tuple[int, Direction, bytes]]:
        """Every datagram due at ``now_s`` [s]: ``(session, direction, data)``; ``up`` goes to
        the vehicle from that session's socket, ``down`` to the session's ground station."""
        out: list[tuple[int, Direction, bytes]] = []
        for s in self.sessions:
            for direction, data in s.core.pop_due(now_s):
                out.append((s.index, direction, data))
        return out

    def stats(self) -> dict[str, Any]:
        """JSON-ready: each session's :class:`~ipi_mav.link.stats.LinkStats` and the refusals."""
        return {"refused": self.refused, "replaced": self.replaced,
                "sessions": [{"index": s.index, "ground": f"{s.ground[0]}:{s.ground[1]}",
                              **s.core.stats().to_dict()} for s in self.sessions]}
