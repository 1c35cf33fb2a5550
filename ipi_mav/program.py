"""What a process *does*, apart from its sockets, clocks and files: the program face.

Each of ipi-mav's three processes (the sim, the autopilot, the link emulator) is one
sans-IO **program** object that owns everything a datagram causes: decoding, the
core's answer, answers packed ahead, speculation, tlog frames, CSV records, the
peer latch and the side ports. A **shell** (a process) gives it the datagrams it
reads, with the source address and its one clock's time, and does what the
:class:`Output` says; the in-process router (:mod:`ipi_mav.router`)
does the same in memory. So the programs and an in-process flight run the very
same code, speed tricks included.

The calls, all with the caller's time ``now_s`` (wall seconds of the shell's clock;
the router passes its own clock or 0.0 in lockstep):

- :meth:`Program.on_datagram` for each datagram read: returns the datagrams to send
  at once (the answer: the critical path);
- :meth:`Program.after_send` right after those were sent: the work that can wait
  until the answer is out (log frames, records, packing the next answer ahead,
  a speculative step), with its own output;
- :meth:`Program.on_idle` when nothing arrived within the wait the program asked for
  (:meth:`Program.deadline_s`): timeouts, hellos, real-time steps, side ports.

An :class:`Output` may be reused by the program from one call to the next (it is
cleared first): the caller consumes it before the next call.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol

__all__ = ["Address", "Output", "Program"]

#: A UDP address, ``(host, port)``.
Address = tuple[str, int]


@dataclass(slots=True)
class Output:
    """What one call caused.

    Attributes
    ----------
    datagrams
        ``(data, address)`` to send, in order; ``address`` None: the program's peer
        (the shell's default destination).
    tlog
        ``(time_usec, frames)``: frames to append to the ``.tlog`` with that stamp
        [sim µs], in order.
    records
        Rows for the process's CSV (the autopilot's :class:`LogRecord`, the sim's
        truth rows), in order.
    stop
        Set when the program has finished (the reason, e.g. ``"duration reached"``).
    """

    datagrams: list[tuple[bytes, Address | None]] = field(default_factory=list)
    tlog: list[tuple[int, list[bytes]]] = field(default_factory=list)
    records: list[Any] = field(default_factory=list)
    stop: str | None = None

    def clear(self) -> Output:
        """Empty it for reuse; return it."""
        self.datagrams.clear()
        self.tlog.clear()
        self.records.clear()
        self.stop = None
        return self


class Program(Protocol):
    """The face every program shows its shell and the in-process router."""

    def on_datagram(self, data: bytes, source: Address, now_s: float) -> Output:
        """One datagram read from ``source`` at ``now_s``; the datagrams to send at once."""

    def after_send(self, now_s: float) -> Output:
        """The deferred work of the last :meth:`on_datagram`, once its answer is out."""

    def on_idle(self, now_s: float) -> Output:
        """Nothing arrived within the wait: timeouts, hellos, due steps, side ports."""

    def deadline_s(self, now_s: float) -> float:
        """The latest time [shell clock s] at which :meth:`on_idle` must be called."""
