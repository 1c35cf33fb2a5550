"""The in-process router: order, addresses, sinks, stops and bounds, with toy programs."""

from __future__ import annotations

from typing import Any

import pytest

from ipi_mav.errors import ConfigError
from ipi_mav.link.core import LinkConfig
from ipi_mav.link.program import LinkProgram
from ipi_mav.mavlink.codec import MavCodec
from ipi_mav.program import Address, Output
from ipi_mav.router import CoreProgram, Router

A: Address = ("a", 1)
B: Address = ("b", 2)
C: Address = ("c", 3)


class Toy:
    """Answers datagram ``n`` with ``n + 1`` to its peer until ``last``; logs everything."""

    def __init__(self, name: str, journal: list[str], *, last: int = 10,
                 stop_at: int | None = None) -> None:
        self.name, self.journal, self.last, self.stop_at = name, journal, last, stop_at
        self.sources: list[Address] = []
        self.idles = 0
        self.idle_sends: list[bytes] = []
        self._out = Output()

    def on_datagram(self, data: bytes, source: Address, now_s: float) -> Output:
        out = self._out.clear()
        n = int(data)
        self.journal.append(f"{self.name}:{n}")
        self.sources.append(source)
        if n < self.last:
            out.datagrams.append((str(n + 1).encode(), None))
        if self.stop_at is not None and n >= self.stop_at:
            out.stop = f"{self.name} done"
        return out

    def after_send(self, now_s: float) -> Output:
        out = self._out.clear()
        if not self.journal or not self.journal[-1].startswith(self.name + ":"):
            return out  # nothing of its own to log (after an idle call)
        out.tlog.append((len(self.journal), [self.journal[-1].encode()]))
        out.records.append(self.journal[-1])
        return out

    def on_idle(self, now_s: float) -> Output:
        self.idles += 1
        out = self._out.clear()
        for data in self.idle_sends:
            out.datagrams.append((data, None))
        self.idle_sends = []
        return out

    def deadline_s(self, now_s: float) -> float:
        return now_s


def test_a_ping_pong_runs_to_quiet_with_sources_and_sinks() -> None:
    journal: list[str] = []
    a, b = Toy("a", journal), Toy("b", journal)
    frames: list[tuple[int, list[bytes]]] = []

    class Writer:
        def __init__(self) -> None:
            self.rows: list[Any] = []

        def write(self, record: Any) -> None:
            self.rows.append(record)

    writer = Writer()
    router = Router()
    router.add(a, A, peer=B, tlog=lambda t, f: frames.append((t, f)), records=writer)
    router.add(b, B, peer=A)
    router.send(b"0", source=B, dest=A)
    result = router.run(budget=100)
    assert (result.delivered, result.reason) == (11, "quiet")
    assert journal == [f"{'ab'[i % 2]}:{i}" for i in range(11)]
    assert set(a.sources) == {B} and set(b.sources) == {A}
    assert writer.rows == [f"a:{i}" for i in range(0, 11, 2)]  # a's records only
    assert [f[0] for f in frames] == list(range(1, 12, 2))


def test_priority_follows_the_order_of_add() -> None:
    journal: list[str] = []
    a, b = Toy("a", journal, last=0), Toy("b", journal, last=0)
    router = Router()
    router.add(b, B)
    router.add(a, A)
    for n in (1, 2):
        router.send(str(n).encode(), source=C, dest=A)
        router.send(str(n).encode(), source=C, dest=B)
    router.run(budget=10)
    assert journal == ["b:1", "b:2", "a:1", "a:2"]


def test_a_stopped_program_reads_nothing_more() -> None:
    journal: list[str] = []
    a, b = Toy("a", journal, last=100, stop_at=4), Toy("b", journal, last=100)
    router = Router()
    router.add(a, A, peer=B)
    router.add(b, B, peer=A)
    router.send(b"0", source=B, dest=A)
    result = router.run(budget=100)
    assert router.stopped(a) == "a done" and router.stopped(b) is None
    assert journal == ["a:0", "b:1", "a:2", "b:3", "a:4", "b:5"]  # a's last answer still went
    assert router.dropped == 1 and result.reason == "quiet"


def test_the_budget_and_the_stop_condition_bound_a_run() -> None:
    journal: list[str] = []
    router = Router()
    router.add(Toy("a", journal, last=10**9), A, peer=B)
    router.add(Toy("b", journal, last=10**9), B, peer=A)
    router.send(b"0", source=B, dest=A)
    assert router.run(budget=50).reason == "budget"
    assert len(journal) == 50
    result = router.run(budget=1000, until=lambda: len(journal) >= 60)
    assert (result.delivered, result.reason) == (10, "until")
    with pytest.raises(ConfigError):
        router.run(budget=-1)


def test_unrouted_and_duplicate_addresses() -> None:
    journal: list[str] = []
    router = Router()
    router.add(Toy("a", journal), A, peer=C)  # nobody at C
    router.send(b"0", source=B, dest=A)
    router.send(b"0", source=B, dest=C)
    router.run(budget=10)
    assert router.unrouted == 2 and journal == ["a:0"]
    with pytest.raises(ConfigError, match="twice"):
        router.add(Toy("b", journal), A)


def test_idle_is_given_only_when_asked_and_ends_when_it_sends_nothing() -> None:
    journal: list[str] = []
    a, b = Toy("a", journal, last=0), Toy("b", journal, last=0)
    router = Router(clock=lambda: 5.0)
    router.add(a, A, peer=B)
    router.add(b, B, peer=A)
    assert router.run(budget=10).reason == "quiet" and a.idles == 0
    a.idle_sends = [b"7"]
    result = router.run(budget=10, idle=True)
    assert journal == ["b:7"] and result.reason == "quiet"
    assert a.idles == 2 and b.idles == 2  # once with the hello, once with nothing left


def test_the_link_program_between_two_programs_sees_both_sides() -> None:
    """The link's listen side at L, its forward socket at F: the sim sees F as the source."""
    journal: list[str] = []
    ap, sim = Toy("ap", journal, last=6), Toy("sim", journal, last=6)
    listen, forward_local = ("link", 10), ("link", 11)
    link = LinkProgram(LinkConfig(mode="lockstep", step_s=0.01), forward=B)
    router = Router()
    router.add(link, listen, sends_from={B: forward_local})
    router.add(sim, B, peer=forward_local)  # it answers the link's forward socket
    router.add(ap, A, peer=listen)
    router.send(b"0", source=A, dest=listen)
    router.run(budget=100)
    assert journal == ["sim:0", "ap:1", "sim:2", "ap:3", "sim:4", "ap:5", "sim:6"]
    assert set(sim.sources) == {forward_local} and set(ap.sources) == {listen}
    assert link.client == A
    assert link.core.stats().lockstep is not None


def test_core_program_wraps_a_bare_core_through_the_codec() -> None:
    """A bare core answers each HEARTBEAT with one until three were seen; no logs."""
    seen: list[int] = []

    def handle(msg: Any, now_s: float) -> list[Any]:
        seen.append(msg.get_srcSystem())
        return [codec_b.mav.heartbeat_encode(6, 8, 0, 0, 0)] if len(seen) < 3 else []

    codec_a, codec_b = MavCodec(system_id=1, component_id=1), MavCodec(system_id=2,
                                                                       component_id=1)
    drained: list[Any] = []
    pa = CoreProgram(codec_a, handle, drain=lambda: ["rec"])
    pb = CoreProgram(codec_b, handle, finished=lambda: "b done" if len(seen) >= 3 else None)
    router = Router()
    router.add(pa, A, peer=B, records=drained.append)
    router.add(pb, B, peer=A)
    router.send(codec_a.encode(codec_a.mav.heartbeat_encode(6, 8, 0, 0, 0)), source=A, dest=B)
    router.run(budget=10)
    assert seen == [1, 2, 1]  # sources: a's codec, b's, a's; b stopped at its second
    assert router.stopped(pb) == "b done" and drained == ["rec"]
    assert pa.on_idle(0.0).datagrams == [] and pa.deadline_s(0.0) == float("inf")
