"""The in-process router: moves datagrams between program objects in memory.

Each of ipi-mav's processes is a sans-IO program (:class:`ipi_mav.program.Program`)
driven by a thin shell that owns its sockets, clock and files. The :class:`Router`
is the shell of several programs at once, without sockets: a datagram a program
sends is put in the queue of the program registered at its destination address,
and handed to that program's :meth:`~ipi_mav.program.Program.on_datagram` with the
sender's address as its source, exactly as the kernel would hand it to the process
on the other end of a UDP socket. So the programs as processes and an in-process
flight (:mod:`ipi_mav.experiments.inprocess`), the bench's in-process trial and the
tests' pair run the very same per-datagram code, speed tricks included; only the
transport differs.

One delivery, in this order:

1. the first program in **priority order** (the order of :meth:`Router.add`) with a
   queued datagram takes the oldest one (``on_datagram(data, source, now_s)``);
2. its :attr:`~ipi_mav.program.Output.datagrams` go to their destinations' queues
   (address ``None``: the program's ``peer``), its ``tlog`` frames and ``records`` to
   the sinks given for that program, in order;
3. then its :meth:`~ipi_mav.program.Program.after_send` (the work that waits until
   the answer is out), whose output is handled the same way.

Priority order stands for the order in which the processes would read: for a
lockstep flight the link emulator first (its outputs are due at once, as if it
relayed each datagram the moment it arrived), then the sim, then the autopilot, as
:func:`ipi_mav.experiments.inprocess.run_inprocess` has always ordered them. A
program whose output set :attr:`~ipi_mav.program.Output.stop` has ended (its process
exited): datagrams to it are taken from its queue and dropped (counted in
:attr:`Router.dropped`). A datagram to an address no program holds is dropped
(:attr:`Router.unrouted`), as UDP would drop it.

Bounded: :meth:`Router.run` delivers at most ``budget`` datagrams, stops as soon as
``until()`` is true, and when no datagram is queued it either stops (``"quiet"``) or,
with ``idle=True``, gives :meth:`~ipi_mav.program.Program.on_idle` (then
:meth:`~ipi_mav.program.Program.after_send`, as after every output) to every running
program whose :meth:`~ipi_mav.program.Program.deadline_s` has come and stops if that
sent nothing. The router never sleeps. Its time ``now_s`` is ``clock()`` if a clock
is given, else 0.0 (lockstep: the programs' time comes from the messages).

Sinks (per program, optional; without one the output is discarded): the tlog sink is
a callable ``(time_usec, frames)`` or an object with ``write_frames(time_usec,
frames)`` (:class:`ipi_mav.experiments.outputs.TlogWriter`); the records sink is a
callable ``(record)`` or an object with ``write(record)``
(:class:`ipi_mav.autopilot.runlog.CsvLogWriter`).

:class:`CoreProgram` makes a bare message-level core (a codec, a ``handle``) a
program, with no logs: what the bench's in-process trial and the tests' pair fly.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from typing import Any, Literal, Protocol

from ipi_mav.errors import ConfigError
from ipi_mav.program import Address, Output, Program

__all__ = ["CoreProgram", "RouteResult", "Router"]

#: Where a program's tlog frames go: ``(time_usec, frames)``.
TlogSink = Callable[[int, list[bytes]], None]
#: Where a program's records go, one at a time.
RecordSink = Callable[[Any], None]


class _FramesWriter(Protocol):
    def write_frames(self, time_us: int, frames: list[bytes]) -> None: ...


class _RecordWriter(Protocol):
    def write(self, record: Any) -> None: ...


@dataclass(frozen=True)
class RouteResult:
    """How a :meth:`Router.run` ended.

    Attributes
    ----------
    delivered
        Datagrams taken from the queues in this run (those dropped at a stopped
        program included).
    reason
        ``"until"`` (the stop condition held), ``"quiet"`` (nothing left to deliver),
        ``"budget"`` (``budget`` datagrams delivered, the condition still false).
    """

    delivered: int
    reason: Literal["until", "quiet", "budget"]


class _Node:
    """One program in the router: its addresses, queue and sinks."""

    __slots__ = ("address", "peer", "program", "queue", "records", "sends_from", "stop", "tlog")

    def __init__(self, program: Program, address: Address, peer: Address | None,
                 sends_from: Mapping[Address, Address], tlog: TlogSink | None,
                 records: RecordSink | None) -> None:
        self.program = program
        self.address = address
        self.peer = peer
        self.sends_from = dict(sends_from)
        self.tlog = tlog
        self.records = records
        self.queue: deque[tuple[bytes, Address]] = deque()
        self.stop: str | None = None


class Router:
    """Programs wired by address in memory; see the module docstring.

    Parameters
    ----------
    clock
        The time handed to the programs [s]; None: 0.0 throughout (lockstep).
    """

    def __init__(self, *, clock: Callable[[], float] | None = None) -> None:
        self._clock = clock
        self._nodes: list[_Node] = []
        self._at: dict[Address, _Node] = {}
        #: Datagrams to a program that had stopped (taken from its queue, not read).
        self.dropped = 0
        #: Datagrams to an address no program holds.
        self.unrouted = 0

    def add(self, program: Program, address: Address, *, peer: Address | None = None,
            sends_from: Mapping[Address, Address] | None = None,
            tlog: TlogSink | _FramesWriter | None = None,
            records: RecordSink | _RecordWriter | None = None) -> None:
        """Register ``program`` at ``address`` (after the programs added before it).

        ``peer``: where its datagrams addressed ``None`` go. ``sends_from``: for a
        program with several sockets (the link emulator), destination -> the address
        it sends from (and also receives at); other destinations see ``address``.
        """
        node = _Node(program, address, peer, sends_from or {}, _tlog_sink(tlog),
                     _record_sink(records))
        for addr in (address, *node.sends_from.values()):
            if addr in self._at:
                raise ConfigError(f"address {addr} is taken twice in the router; give each "
                                  "program its own addresses")
            self._at[addr] = node
        self._nodes.append(node)

    def send(self, data: bytes, *, source: Address, dest: Address) -> None:
        """Queue one datagram from ``source`` to ``dest`` (e.g. a program's first hellos)."""
        node = self._at.get(dest)
        if node is None:
            self.unrouted += 1
        else:
            node.queue.append((data, source))

    def stopped(self, program: Program) -> str | None:
        """The stop reason ``program`` gave, or None while it runs."""
        for node in self._nodes:
            if node.program is program:
                return node.stop
        raise ConfigError("stopped(): that program is not in this router; add() it first")

    def pending(self) -> int:
        """Datagrams queued, all programs together."""
        return sum(len(n.queue) for n in self._nodes)

    def run(self, *, budget: int, until: Callable[[], bool] | None = None,
            idle: bool = False) -> RouteResult:
        """Deliver datagrams until ``until()``, nothing is left, or ``budget`` are delivered."""
        if budget < 0:
            raise ConfigError(f"budget={budget} must be >= 0 datagrams")
        nodes, clock, take, at = self._nodes, self._clock, self._take, self._at
        for delivered in range(budget):
            if until is not None and until():
                return RouteResult(delivered, "until")
            for node in nodes:  # the first program in priority order with a datagram
                if node.queue:
                    break
            else:
                if not (idle and self._idle()):
                    return RouteResult(delivered, "quiet")
                node = next(n for n in nodes if n.queue)
            data, source = node.queue.popleft()
            if node.stop is not None:
                self.dropped += 1
                continue
            now_s = 0.0 if clock is None else clock()
            program = node.program
            out = program.on_datagram(data, source, now_s)
            if out.tlog or out.records or out.stop is not None or node.sends_from:
                take(node, out)
            elif out.datagrams:  # the common case, inline: answers only, one address
                peer, address = node.peer, node.address
                for data, addr in out.datagrams:
                    target = at.get(peer if addr is None else addr)  # type: ignore[arg-type]
                    if target is None:
                        self.unrouted += 1
                    else:
                        target.queue.append((data, address))
            out = program.after_send(now_s)
            if out.datagrams or out.tlog or out.records or out.stop is not None:
                take(node, out)
        if until is not None and until():
            return RouteResult(budget, "until")
        if not idle and not self.pending():
            return RouteResult(budget, "quiet")
        return RouteResult(budget, "budget")

    def _idle(self) -> bool:
        """Give on_idle to the running programs whose deadline has come; True if any sent."""
        now_s = 0.0 if self._clock is None else self._clock()
        for node in self._nodes:
            program = node.program
            if node.stop is None and program.deadline_s(now_s) <= now_s:
                self._take(node, program.on_idle(now_s))
                self._take(node, program.after_send(now_s))
        return any(n.queue for n in self._nodes)

    def _take(self, node: _Node, out: Output) -> None:
        """Route ``out``'s datagrams, hand its frames and records to ``node``'s sinks."""
        if out.datagrams:
            at, sends_from, address = self._at, node.sends_from, node.address
            for data, addr in out.datagrams:
                dest = node.peer if addr is None else addr
                target = None if dest is None else at.get(dest)
                if dest is None or target is None:
                    self.unrouted += 1
                else:
                    target.queue.append((data, sends_from.get(dest, address)))
        if out.tlog and node.tlog is not None:
            for time_usec, frames in out.tlog:
                node.tlog(time_usec, frames)
        if out.records and node.records is not None:
            for record in out.records:
                node.records(record)
        if out.stop is not None and node.stop is None:
            node.stop = out.stop


def _tlog_sink(sink: TlogSink | _FramesWriter | None) -> TlogSink | None:
    if sink is None or callable(sink):
        return sink
    return sink.write_frames


def _record_sink(sink: RecordSink | _RecordWriter | None) -> RecordSink | None:
    if sink is None or callable(sink):
        return sink
    return sink.write


class CoreProgram:
    """A bare message-level core as a :class:`~ipi_mav.program.Program`, without logs.

    Each datagram is decoded with ``codec.feed``, each message answered by
    ``handle(msg, now_s=now_s)`` (``handle(msg)`` with ``timed=False``: a core whose
    time comes from the messages), each answer encoded with ``codec.encode`` and sent to the
    program's peer (address ``None``). Nothing is logged.

    Parameters
    ----------
    codec
        A :class:`~ipi_mav.mavlink.codec.MavCodec` (``feed``, ``encode``).
    handle
        ``(msg, now_s=...) -> messages to send`` (``now_s`` by keyword, as
        :meth:`sim.sitl_core.SitlCore.handle` takes it).
    timed
        False: ``handle(msg)``, without the time (e.g. ``AutopilotCore.handle``).
    poll
        ``now_s -> messages to send`` when idle (e.g. ``SitlCore.poll``); None: never idle.
    drain
        ``() -> records``, called after each answer is out (e.g.
        ``AutopilotCore.drain_records``); they go to the router's records sink.
    finished
        ``() -> stop reason or None``, checked after each call (e.g. the sim's end).
    """

    __slots__ = ("_after", "_answers", "_decode", "_drain", "_encode", "_finished", "_handle",
                 "_none", "_poll", "_timed", "codec")

    def __init__(self, codec: Any, handle: Callable[..., Iterable[Any]], *,
                 timed: bool = True,
                 poll: Callable[[float], Iterable[Any]] | None = None,
                 drain: Callable[[], Iterable[Any]] | None = None,
                 finished: Callable[[], str | None] | None = None) -> None:
        self.codec = codec
        self._decode = codec.feed
        self._encode = codec.encode
        self._handle = handle
        self._timed = timed
        self._poll = poll
        self._drain = drain
        self._finished = finished
        # one output per kind of call, each cleared only of what that call fills: the
        # answers (datagrams, stop), the drained records, and one that stays empty
        self._answers = Output()
        self._after = Output()
        self._none = Output()

    def on_datagram(self, data: bytes, source: Address, now_s: float) -> Output:
        """Decode, answer each message, encode the answers."""
        out = self._answers
        sent = out.datagrams
        sent.clear()
        handle, encode = self._handle, self._encode
        timed = self._timed
        for msg in self._decode(data):
            for answer in (handle(msg, now_s=now_s) if timed else handle(msg)):
                sent.append((encode(answer), None))
        if self._finished is not None:
            out.stop = self._finished()
        return out

    def after_send(self, now_s: float) -> Output:
        """The records the core has now (``drain``), for the router's sink."""
        if self._drain is None:
            return self._none
        out = self._after
        records = out.records
        records.clear()
        records.extend(self._drain())
        return out

    def on_idle(self, now_s: float) -> Output:
        """What ``poll`` sends as time passes."""
        out = self._answers
        out.datagrams.clear()
        if self._poll is not None:
            encode, sent = self._encode, out.datagrams
            for answer in self._poll(now_s):
                sent.append((encode(answer), None))
        if self._finished is not None:
            out.stop = self._finished()
        return out

    def deadline_s(self, now_s: float) -> float:
        """``now_s`` with a ``poll`` (always ready to be polled), else never."""
        return now_s if self._poll is not None else float("inf")
