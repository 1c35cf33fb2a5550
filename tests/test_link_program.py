"""The link emulator's program in memory: client latch, routing, drops (no sockets, no clock)."""

from __future__ import annotations

from ipi_mav.link.core import DirectionConfig, LinkConfig
from ipi_mav.link.program import CLIENT_SILENCE_S, LinkProgram, holds_valid_frame
from ipi_mav.mavlink.codec import MavCodec
from ipi_mav.program import Address, Output

# address labels only (the program is driven in memory; no socket is opened)
SERVER: Address = ("server.in-memory", 0)
CLIENT: Address = ("client.in-memory", 0)
STRANGER: Address = ("stranger.in-memory", 0)
RESTARTED: Address = ("client.in-memory", 1)  # the client's host, a new port


def _heartbeat(system_id: int = 9) -> bytes:
    codec = MavCodec(system_id=system_id, component_id=1)
    return codec.encode(codec.mav.heartbeat_encode(6, 8, 0, 0, 0))


def _sent(out: Output) -> list[tuple[bytes, Address | None]]:
    return list(out.datagrams)


def test_up_goes_to_the_forward_peer_and_down_to_the_client() -> None:
    p = LinkProgram(LinkConfig(), forward=SERVER)
    assert _sent(p.on_datagram(b"up-1", CLIENT, 1.0)) == []  # real time: only scheduled
    assert p.deadline_s(1.0) == 1.0
    assert _sent(p.on_idle(1.0)) == [(b"up-1", SERVER)]
    assert p.client == CLIENT
    p.on_datagram(b"down-1", SERVER, 1.1)  # from the forward peer: down
    assert _sent(p.on_idle(1.1)) == [(b"down-1", CLIENT)]
    assert p.deadline_s(1.1) == float("inf")
    assert _sent(p.after_send(1.1)) == []
    st = p.core.stats()
    assert (st.up.packets_out, st.down.packets_out) == (1, 1)


def test_real_time_holds_until_the_delay_has_passed() -> None:
    p = LinkProgram(LinkConfig(up=DirectionConfig(delay_s=0.010)), forward=SERVER)
    p.on_up(b"x", CLIENT, 2.0)
    assert p.deadline_s(2.0) == 2.01
    assert _sent(p.on_idle(2.005)) == []
    assert _sent(p.on_idle(2.010)) == [(b"x", SERVER)]


def test_the_first_sender_is_the_client_whatever_it_sends() -> None:
    p = LinkProgram(LinkConfig(), forward=SERVER)
    p.on_up(b"not mavlink", CLIENT, 0.0)
    assert p.client == CLIENT and p.foreign_drops == 0
    assert _sent(p.on_idle(0.0)) == [(b"not mavlink", SERVER)]


def test_a_stranger_is_refused_while_the_client_is_alive() -> None:
    p = LinkProgram(LinkConfig(), forward=SERVER)
    p.on_up(b"hello", CLIENT, 0.0)
    p.on_up(b"garbage", STRANGER, 0.1)
    p.on_up(_heartbeat(), STRANGER, 0.2)  # even a valid frame: the client spoke 0.2 s ago
    assert p.foreign_drops == 2 and p.client == CLIENT
    p.on_up(b"again", CLIENT, 0.9)  # the client keeps itself alive
    p.on_up(_heartbeat(), STRANGER, 0.9 + CLIENT_SILENCE_S - 0.01)
    assert p.foreign_drops == 3
    assert _sent(p.on_idle(5.0)) == [(b"hello", SERVER), (b"again", SERVER)]
    p.on_down(b"reply", 5.0)
    assert _sent(p.on_idle(5.0)) == [(b"reply", CLIENT)]  # the downlink stays with the client


def _listen(p: LinkProgram, t0: float, t1: float) -> None:
    """The shell's looks at its sockets from ``t0`` to ``t1`` (every 0.05 s)."""
    for i in range(round((t1 - t0) / 0.05) + 1):
        p.look(t0 + 0.05 * i)


def test_after_a_silence_only_the_restart_sign_takes_the_client_over() -> None:
    p = LinkProgram(LinkConfig(), forward=SERVER)
    p.on_up(_heartbeat(), CLIENT, 0.0)  # the client: system 9
    p.on_idle(0.0)
    _listen(p, 0.0, 1.5)
    p.on_up(b"garbage", RESTARTED, 1.5)  # the client is gone, but this is no MAVLink
    p.on_up(_heartbeat(), STRANGER, 1.5)  # a HEARTBEAT from another host
    p.on_up(_heartbeat(system_id=4), RESTARTED, 1.5)  # ... as another system
    assert p.client == CLIENT and p.foreign_drops == 3
    frame = _heartbeat()
    p.on_up(frame, RESTARTED, 1.6)  # a restarted client on a new port
    assert p.client == RESTARTED and p.latch.adopted == 2
    assert _sent(p.on_idle(1.6)) == [(frame, SERVER)]
    p.on_down(b"reply", 1.7)
    assert _sent(p.on_idle(1.7)) == [(b"reply", RESTARTED)]


def test_the_links_own_stall_is_not_the_clients_silence() -> None:
    p = LinkProgram(LinkConfig(), forward=SERVER)
    p.on_up(_heartbeat(), CLIENT, 0.0)
    _listen(p, 0.0, 0.2)
    p.look(3.0)  # stopped 2.8 s; the frames queued meanwhile (arrival stamps) meet a live client
    for t in (1.1, 2.0, 3.0):
        p.on_up(_heartbeat(), RESTARTED, t)
    assert p.client == CLIENT and p.foreign_drops == 3 and p.latch.stalls == 1


def test_the_forward_socket_relays_only_the_server() -> None:
    """Issue 14 item 2: a stranger at the forward socket's port reaches nobody."""
    p = LinkProgram(LinkConfig(mode="lockstep", step_s=0.01), forward=SERVER)
    hb = _heartbeat()
    p.on_up(hb, CLIENT, 0.0)
    assert _sent(p.on_down(hb, 0.0, STRANGER)) == []
    assert _sent(p.on_down(hb, 0.0, SERVER)) == [(hb, CLIENT)]
    assert p.forward_foreign_drops == 1 and p.foreign_drops == 0


def test_down_before_any_client_is_dropped_and_counted() -> None:
    p = LinkProgram(LinkConfig(), forward=SERVER)
    p.on_down(b"early", 0.0)
    p.on_down(b"early-2", 0.0)
    assert _sent(p.on_idle(0.0)) == []
    assert p.no_peer_drops == 2
    assert p.core.stats().down.packets_out == 2  # the core released them; nobody to send to


def test_lockstep_outputs_come_back_at_once() -> None:
    """Lockstep: a relayed datagram is due at once, so on_up / on_down return it."""
    p = LinkProgram(LinkConfig(mode="lockstep", step_s=0.01), forward=SERVER)
    hb = _heartbeat()
    assert _sent(p.on_datagram(hb, CLIENT, 0.0)) == [(hb, SERVER)]  # passed through
    assert _sent(p.on_datagram(hb, SERVER, 0.0)) == [(hb, CLIENT)]
    assert p.deadline_s(0.0) == float("inf")
    assert p.core.stats().lockstep is not None


def test_holds_valid_frame() -> None:
    assert holds_valid_frame(_heartbeat())
    assert not holds_valid_frame(b"")
    assert not holds_valid_frame(b"\xfd" + bytes(30))
