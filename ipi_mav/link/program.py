"""The link emulator's program: what each datagram causes, sans IO (no sockets, no clock).

:class:`LinkProgram` is the :class:`ipi_mav.program.Program` of ``ipi-mav link``. It
owns the core (:func:`ipi_mav.link.core.make_core`) and the per-datagram rules of the
process:

- **direction**: a datagram that arrived on the *forward* side (from the server)
  travels ``down``; one that arrived on the *listen* side travels ``up``;
- **the client latch** (:class:`ipi_mav.mavlink.peer.PeerLatch`): the first sender on
  the listen side is the client, whatever it sent; another address takes its place
  only once the client has been silent for ``client_silence_s`` (1 s) and only with
  a datagram that holds a valid MAVLink frame (pymavlink parses it; CRC and
  CRC_EXTRA checked), so a restarted client (new port; the autopilot repeats its
  HEARTBEAT after a second of silence) is adopted at its first frame. Anything else
  from another address is refused and counted (:attr:`LinkProgram.foreign_drops`):
  not relayed, and it cannot hijack the downlink (issue 7);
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

from ipi_mav.link.config import Direction, LinkConfig, LockstepInitial
from ipi_mav.link.core import LinkCore, LockstepLinkCore, make_core
from ipi_mav.mavlink.peer import PeerLatch
from ipi_mav.program import Address, Output

__all__ = ["CLIENT_SILENCE_S", "LinkProgram", "holds_valid_frame"]

#: Seconds the client must be silent before another address may take its place.
CLIENT_SILENCE_S = 1.0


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

    __slots__ = ("_immediate", "_out", "core", "forward", "last_rx_s", "latch", "no_peer_drops")

    def __init__(self, config: LinkConfig, *, forward: Address,
                 initial: LockstepInitial = "hold",
                 client_silence_s: float = CLIENT_SILENCE_S) -> None:
        self.core: LinkCore | LockstepLinkCore = make_core(config, initial=initial)
        self.forward = forward
        #: The client: the adopted sender on the listen side.
        self.latch = PeerLatch(client_silence_s)
        #: ``down`` datagrams dropped because no client had spoken yet.
        self.no_peer_drops = 0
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
        if source == self.forward:
            return self.on_down(data, now_s)
        return self.on_up(data, source, now_s)

    def after_send(self, now_s: float) -> Output:
        """Nothing waits for the answer in the link: an empty output."""
        return self._out.clear()

    def on_idle(self, now_s: float) -> Output:
        """Release every datagram due at or before ``now_s``."""
        out = self._out.clear()
        self._release(now_s, out)
        return out

    def deadline_s(self, now_s: float) -> float:
        """The earliest scheduled delivery [s], or ``math.inf`` when nothing is held."""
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
            if latch.peer is not None and not holds_valid_frame(data):
                latch.refuse()  # the client is silent, but this is no MAVLink
                return out
            latch.adopt(source, now_s)  # the first sender, or a valid one after a silence
        self.last_rx_s = now_s
        self.core.push(Direction.UP, data, now_s)
        if self._immediate:
            self._release(now_s, out)
        return out

    def on_down(self, data: bytes, now_s: float) -> Output:
        """A datagram read on the forward side (from the server) at ``now_s``."""
        out = self._out.clear()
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


def holds_valid_frame(data: bytes) -> bool:
    """True if ``data`` contains at least one valid MAVLink frame (CRC and CRC_EXTRA checked)."""
    from pymavlink.dialects.v20 import ardupilotmega as mavlink2  # only strangers need it

    mav = mavlink2.MAVLink(None)
    mav.robust_parsing = True
    try:
        msgs = mav.parse_buffer(data)
    except Exception:  # pymavlink raises on some malformed input even when robust
        return False
    return any(m.get_type() != "BAD_DATA" for m in msgs or ())
