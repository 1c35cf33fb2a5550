"""The link emulator's program: what each datagram causes, sans IO (no sockets, no clock).

:class:`LinkProgram` is the :class:`ipi_mav.program.Program` of ``ipi-mav link``. It
owns the core (:func:`ipi_mav.link.core.make_core`) and the per-datagram rules of the
process:

- **direction**: a datagram that arrived on the *forward* side (from the server)
  travels ``down``; one that arrived on the *listen* side travels ``up``;
- **the client latch** (:class:`ipi_mav.mavlink.peer.PeerLatch`): the first sender on
  the listen side is the client, whatever it sent. Another address is refused and
  counted (:attr:`LinkProgram.foreign_drops`: not relayed, and it cannot hijack the
  downlink, issue 7) while the client is alive; the client is gone only after
  ``client_silence_s`` (1 s) of silence while the link listened (a stall of the link
  itself, a gap of more than :data:`LINK_STALL_S` between two looks at its sockets, is
  not the client's silence), and is then replaced only by a datagram with the restart
  sign (:mod:`ipi_mav.mavlink.peer`: a valid HEARTBEAT, CRC and CRC_EXTRA checked by
  pymavlink, from the client's host and system id), so a restarted client (new port;
  the autopilot repeats its HEARTBEAT after a second of silence) is adopted at its
  first HEARTBEAT;
- **the forward peer**: only the server's address (``forward``) is relayed ``down``; a
  datagram on the forward socket from any other address is dropped and counted
  (:attr:`LinkProgram.forward_foreign_drops`, issue 14): a stranger cannot feed the
  client through the forward socket's port;
- **where the core's outputs go**: ``up`` to the forward peer, ``down`` to the
  latched client; a ``down`` datagram due before any client spoke is dropped and
  counted (:attr:`LinkProgram.no_peer_drops`).

Which side a datagram came on: the shell, which has one socket per side, calls
:meth:`LinkProgram.on_up` (listen socket, with the sender's address) and
:meth:`LinkProgram.on_down` (forward socket) directly. The
:meth:`LinkProgram.on_datagram` of the :class:`~ipi_mav.program.Program` face (the
in-process router's entry, :mod:`ipi_mav.router`) tells the side from the source
address alone: from ``forward`` (the server's address) is the forward side, any other
address the listen side. Both paths run the same two methods.

The :class:`~ipi_mav.program.Output` addresses: ``forward`` for ``up``, the client
for ``down`` (the shell sends a datagram addressed to ``forward`` from its forward
socket, any other from its listen socket).

When the outputs are due. **Lockstep** (:class:`~ipi_mav.link.core.LockstepLinkCore`):
at once, so :meth:`on_up` / :meth:`on_down` return them. **Real time**
(:class:`~ipi_mav.link.core.LinkCore`): they only schedule; the shell waits until
:meth:`deadline_s` (the earliest delivery) and :meth:`on_idle` releases what is due
at the time it is given (so the core's ``late`` statistic measures the shell's real
release time). The link has no deferred work: :meth:`after_send` returns an empty
output.

Time ``now_s`` is the caller's clock [s] (the shell's ``time.perf_counter`` or the
datagram's kernel arrival stamp; any monotonic clock in a router).
"""

from __future__ import annotations

import math
from typing import Any

from ipi_mav.link.config import Direction, LinkConfig, LockstepInitial
from ipi_mav.link.core import LinkCore, LockstepLinkCore, make_core
from ipi_mav.mavlink.peer import PeerLatch
from ipi_mav.program import Address, Output

__all__ = ["CLIENT_SILENCE_S", "LINK_STALL_S", "LinkProgram", "holds_valid_frame",
           "valid_frames"]

#: Seconds the client must be silent, while the link listens, before another address
#: may take its place.
CLIENT_SILENCE_S = 1.0
#: A gap longer than this [s] between two looks at the sockets is the link's own stall,
#: not the client's silence (the shell looks at least every 0.05 s).
LINK_STALL_S = 0.5


class LinkProgram:
    """The link emulator's per-datagram rules around its core.

    Parameters
    ----------
    config
        Impairments, seed and mode (the core is :func:`~ipi_mav.link.core.make_core`'s).
    forward
        The server's address (the forward endpoint): where ``up`` goes, and the source
        :meth:`on_datagram` reads as the forward side.
    initial
        The lockstep core's answer for the first k steps (ignored in real time).
    client_silence_s
        How long [s] the client must be silent before another address may replace it.

    Examples
    --------
    >>> p = LinkProgram(LinkConfig(), forward=("127.0.0.1", 9))
    >>> p.on_up(b"hi", ("127.0.0.1", 5000), 1.0).datagrams
    []
    >>> p.on_idle(1.0).datagrams
    [(b'hi', ('127.0.0.1', 9))]
    >>> p.on_down(b"back", 1.5).datagrams
    []
    >>> p.on_idle(1.5).datagrams
    [(b'back', ('127.0.0.1', 5000))]
    """

    __slots__ = ("_immediate", "_out", "core", "forward", "forward_foreign_drops", "last_rx_s",
                 "latch", "no_peer_drops")

    def __init__(self, config: LinkConfig, *, forward: Address,
                 initial: LockstepInitial = "hold",
                 client_silence_s: float = CLIENT_SILENCE_S) -> None:
        self.core: LinkCore | LockstepLinkCore = make_core(config, initial=initial)
        self.forward = forward
        #: The client: the adopted sender on the listen side.
        self.latch = PeerLatch(client_silence_s, stall_s=LINK_STALL_S)
        #: ``down`` datagrams dropped because no client had spoken yet.
        self.no_peer_drops = 0
        #: Datagrams on the forward side from another address than ``forward``: dropped.
        self.forward_foreign_drops = 0
        #: When the program last took a datagram (either side) [caller's clock s].
        self.last_rx_s = -math.inf
        self._immediate = config.mode == "lockstep"
        self._out = Output()

    @property
    def client(self) -> Address | None:
        """Where ``down`` goes (None until the first sender on the listen side)."""
        return self.latch.peer

    @property
    def foreign_drops(self) -> int:
        """Datagrams from a stranger on the listen side: neither relayed nor learned."""
        return self.latch.refused

    # ------------------------------------------------------------------ the program face
    def on_datagram(self, data: bytes, source: Address, now_s: float) -> Output:
        """One datagram from ``source``: from ``forward`` it travels down, else up."""
        self.latch.look(now_s)
        if source == self.forward:
            return self.on_down(data, now_s)
        return self.on_up(data, source, now_s)

    def look(self, now_s: float) -> None:
        """The shell looks at its sockets at ``now_s`` (its clock, not an arrival stamp):
        a long gap since the last look is the link's stall, not the client's silence."""
        self.latch.look(now_s)

    def after_send(self, now_s: float) -> Output:
        """Nothing waits for the answer in the link: an empty output."""
        return self._out.clear()

    def on_idle(self, now_s: float) -> Output:
        """Release every datagram due at or before ``now_s``."""
        self.latch.look(now_s)
        out = self._out.clear()
        self._release(now_s, out)
        return out

    def deadline_s(self, now_s: float) -> float:
        """The earliest scheduled delivery [s], or ``math.inf`` when nothing is held."""
        self.latch.look(now_s)
        due = self.core.next_due_s()
        return math.inf if due is None else due

    # ------------------------------------------------------------------ the two sides
    def on_up(self, data: bytes, source: Address, now_s: float) -> Output:
        """A datagram read on the listen side from ``source`` at ``now_s``."""
        out = self._out.clear()
        latch = self.latch
        if not latch.admits(source, now_s):  # a stranger while the client is alive
            latch.refuse()
            return out
        if source != latch.peer:
            msgs = valid_frames(data)
            if latch.peer is not None and not (msgs and latch.takes_over(source, msgs)):
                latch.refuse()  # the client is gone, but this is no restart sign
                return out
            # the first sender, or a restarted client after the silence
            latch.adopt(source, now_s, system_id=msgs[0].get_srcSystem() if msgs else None)
        self.last_rx_s = now_s
        self.core.push(Direction.UP, data, now_s)
        if self._immediate:
            self._release(now_s, out)
        return out

    def on_down(self, data: bytes, now_s: float, source: Address | None = None) -> Output:
        """A datagram read on the forward side at ``now_s``, from ``source`` (None: the
        server's, as the router's :meth:`on_datagram` knows); from anyone else than the
        server it is dropped and counted (:attr:`forward_foreign_drops`)."""
        out = self._out.clear()
        if source is not None and source != self.forward:
            self.forward_foreign_drops += 1
            return out
        self.last_rx_s = now_s
        self.core.push(Direction.DOWN, data, now_s)
        if self._immediate:
            self._release(now_s, out)
        return out

    def _release(self, now_s: float, out: Output) -> None:
        client = self.latch.peer
        for direction, data in self.core.pop_due(now_s):
            if direction is Direction.UP:
                out.datagrams.append((data, self.forward))
            elif client is None:
                self.no_peer_drops += 1
            else:
                out.datagrams.append((data, client))


def valid_frames(data: bytes) -> list[Any]:
    """The valid MAVLink frames in ``data`` (CRC and CRC_EXTRA checked; pymavlink messages)."""
    from pymavlink.dialects.v20 import ardupilotmega as mavlink2  # only strangers need it

    mav = mavlink2.MAVLink(None)
    mav.robust_parsing = True
    try:
        msgs = mav.parse_buffer(data)
    except Exception:  # pymavlink raises on some malformed input even when robust
        return []
    return [m for m in msgs or () if m.get_type() != "BAD_DATA"]


def holds_valid_frame(data: bytes) -> bool:
    """True if ``data`` contains at least one valid MAVLink frame (CRC and CRC_EXTRA checked)."""
    return bool(valid_frames(data))
