"""UdpTransport on loopback port 0, MemoryTransport pairs, and the error messages."""

from __future__ import annotations

import logging
import threading

import pytest

from ipi_mav.errors import ConfigError, LinkError
from ipi_mav.mavlink.endpoint import parse_endpoint
from ipi_mav.mavlink.transport import MemoryTransport, UdpTransport, free_udp_port


def test_udpin_learns_its_peer_and_replies() -> None:
    with UdpTransport(port=0) as server:
        host, port = server.local_address
        assert host == "127.0.0.1" and port > 0
        assert server.peer is None
        with UdpTransport.open(parse_endpoint(f"udpout:127.0.0.1:{port}")) as client:
            assert client.peer == ("127.0.0.1", port)
            client.send(b"hello")
            got = server.recv(2.0)
            assert got is not None and got[0] == b"hello"
            assert got[1] == client.local_address
            assert server.peer == client.local_address
            server.send(b"world")
            reply = client.recv(2.0)
            assert reply == (b"world", server.local_address)
            assert client.stats.datagrams_out == 1 and client.stats.datagrams_in == 1


def test_datagram_boundaries_are_kept_and_recv_all_drains() -> None:
    with UdpTransport() as a, UdpTransport(peer=None) as b:
        for i in range(5):
            a.send(bytes([i]) * (i + 1), b.local_address)
        first = b.recv(2.0)
        assert first is not None and first[0] == b"\x00"
        # Loopback delivery is synchronous on Linux: the other four are queued already.
        rest = [d for d, _ in b.recv_all()]
        assert rest == [b"\x01" * 2, b"\x02" * 3, b"\x03" * 4, b"\x04" * 5]
        assert b.recv_all() == []


def test_recv_times_out_with_none() -> None:
    with UdpTransport() as a:
        assert a.recv(0.0) is None
        assert a.recv(0.02) is None


def test_spinning_recv_still_receives_and_times_out() -> None:
    with UdpTransport(spin_s=0.001) as a, UdpTransport() as b:
        assert a.recv(0.005) is None
        b.send(b"x", a.local_address)
        assert a.recv(1.0) == (b"x", b.local_address)


def test_port_in_use_gives_actionable_link_error() -> None:
    with UdpTransport() as a, pytest.raises(LinkError, match="port in use; choose another"):
        UdpTransport(port=a.port)


def test_unavailable_address_is_a_link_error() -> None:
    with pytest.raises(LinkError, match="not available"):
        UdpTransport(host="192.0.2.1", port=0)  # TEST-NET-1, never local


def test_send_without_peer_explains_who_speaks_first() -> None:
    with UdpTransport() as a, pytest.raises(LinkError, match="only reply after its peer"):
        a.send(b"x")


def test_non_loopback_bind_warns(caplog: pytest.LogCaptureFixture) -> None:
    with caplog.at_level(logging.WARNING, logger="ipi_mav.mavlink.transport"), \
            UdpTransport(host="0.0.0.0"):
        pass
    assert "not loopback" in caplog.text


def test_bad_arguments_are_config_errors() -> None:
    with pytest.raises(ConfigError, match="port=70000"):
        UdpTransport(port=70000)
    with pytest.raises(ConfigError, match="spin_s"):
        UdpTransport(spin_s=1.0)


def test_free_udp_port_is_bindable() -> None:
    port = free_udp_port()
    assert 0 < port < 65536
    with UdpTransport(port=port) as a:
        assert a.port == port


def test_close_is_idempotent() -> None:
    a = UdpTransport()
    a.close()
    a.close()
    assert a.closed


def test_memory_pair_exchanges_in_order() -> None:
    a, b = MemoryTransport.pair()
    assert a.peer == b.local_address and b.peer == a.local_address
    a.send(b"1")
    a.send(b"2")
    assert b.recv(0.0) == (b"1", a.local_address)
    assert b.recv_all() == [(b"2", a.local_address)]
    assert b.recv(0.0) is None
    b.send(b"r")
    assert a.recv(0.0) == (b"r", b.local_address)
    with pytest.raises(LinkError, match="can only reach"):
        a.send(b"x", ("127.0.0.1", 1))


def test_memory_pair_recv_waits_for_another_thread() -> None:
    a, b = MemoryTransport.pair()
    timer = threading.Timer(0.02, a.send, args=(b"late",))
    timer.start()
    try:
        got = b.recv(2.0)
    finally:
        timer.join(2.0)
    assert got == (b"late", a.local_address)


def test_memory_send_to_closed_end_is_dropped() -> None:
    a, b = MemoryTransport.pair()
    b.close()
    a.send(b"x")
    assert a.stats.send_dropped == 1
    a.close()
    with pytest.raises(LinkError, match="closed"):
        a.send(b"x")


def test_select_wait_and_its_poll_fallback_report_readiness() -> None:
    with UdpTransport() as a, UdpTransport() as b:
        assert not a._wait_poll(0.001) and not a._wait_select(0.0002)
        b.send(b"x", a.local_address)
        assert a._wait_select(1.0) and a._wait_poll(1.0)  # the fallback for fd >= 1024
        assert a.recv(0.0) == (b"x", b.local_address)


def test_read_first_returns_a_queued_datagram_and_still_waits_when_none_is() -> None:
    with UdpTransport(port=0, read_first=True) as a, UdpTransport(port=0) as b:
        assert a.recv(0.01) is None  # nothing queued: it sleeps, then gives up
        b.send(b"ping", a.local_address)
        got = None
        for _ in range(100):  # loopback delivery is quick but not instantaneous
            got = a.recv(0.05)
            if got is not None:
                break
        assert got is not None and got[0] == b"ping" and got[1] == b.local_address
        assert a.stats.datagrams_in == 1


def _wait_for_kernel_stamps(rx: UdpTransport, tx: UdpTransport) -> None:
    """Linux turns receive timestamping on for the whole stack with deferred work when the
    first socket asks (``net_enable_timestamp``); until a kernel worker runs it, datagrams
    are stamped when read. On a loaded machine that worker can wait: send probes until one
    comes back stamped well before its read (bounded: 5 s, else skip with the figure)."""
    import time

    t0 = time.perf_counter()
    probes = 0
    while time.perf_counter() - t0 < 5.0:
        tx.send(b"probe", rx.local_address)
        probes += 1
        time.sleep(0.02)
        got = rx.recv_stamped(1.0)
        t_read = time.perf_counter()
        if got is not None and got[2] < t_read - 0.01:
            rx.recv_all_stamped()
            return
    pytest.skip(f"the kernel stamped no datagram at its arrival within 5 s ({probes} probes): "
                "its deferred work that turns timestamping on did not run (machine loaded)")


def _stamp_once(monkeypatch: pytest.MonkeyPatch) -> tuple[float, float, float, float, float]:
    """One stamped datagram: ``(t_before, t_queued, t_arr, t_read, uncertainty_s)``.

    ``t_queued``: when this process first saw the datagram readable (polled right after the
    send: on an idle machine the loopback delivery happens inside the send; under load the
    kernel may defer it to ksoftirqd, and the kernel's stamp is then that later delivery).
    ``uncertainty_s``: half the time the transport took between its two realtime samples
    around the perf_counter one (the conversion's error bound)."""
    import select
    import time

    real = time.time_ns
    samples: list[int] = []

    def spy() -> int:  # records each realtime sample the transport reads
        value = real()
        samples.append(value)
        return value

    with UdpTransport(kernel_timestamps=True) as rx, UdpTransport() as tx:
        if not rx.kernel_timestamps:
            pytest.skip("the kernel does not stamp UDP arrivals here (SO_TIMESTAMPNS)")
        _wait_for_kernel_stamps(rx, tx)
        poller = select.poll()
        poller.register(rx.fileno(), select.POLLIN)
        t_before = time.perf_counter()
        tx.send(b"stamp me", rx.local_address)
        while True:  # bounded: 2 s
            readable = poller.poll(0)
            t_queued = time.perf_counter()  # after the poll that saw it: an upper bound
            if readable or t_queued - t_before > 2.0:
                break
        time.sleep(0.05)  # the datagram waits in the buffer at least this long
        monkeypatch.setattr(time, "time_ns", spy)
        got = rx.recv_stamped(2.0)
        monkeypatch.setattr(time, "time_ns", real)
        t_read = time.perf_counter()
        assert got is not None
        data, addr, t_arr = got
        assert data == b"stamp me" and addr == tx.local_address
    assert len(samples) >= 2
    r0, r1 = samples[-2:]
    return t_before, t_queued, t_arr, t_read, (r1 - r0) / 2e9


def test_kernel_timestamp_is_the_arrival_not_the_read(monkeypatch: pytest.MonkeyPatch) -> None:
    """The stamp is the kernel's queueing time, not the read 50 ms later. The test measures
    what a loaded machine changes (issue 14 item 9): when the datagram became readable
    (the kernel may deliver it late, stamping it then) and the conversion's error bound
    (a preemption between the transport's clock reads widens it); past 20 ms of either the
    test retries once, then skips with the measured figures. The window: + 10 ms."""
    measured = []
    for _attempt in (1, 2):
        t_before, t_queued, t_arr, t_read, unc = _stamp_once(monkeypatch)
        late = t_queued - t_before
        if unc <= 0.02 and late <= 0.02:
            break
        measured.append(f"delivered {1e3 * late:.1f} ms after the send, conversion bound "
                        f"{1e3 * unc:.1f} ms")
    else:
        pytest.skip("the machine did not keep time: " + "; ".join(measured) + " (> 20 ms)")
    assert t_arr <= t_read  # never later than the read
    assert t_read - t_arr < 1.0  # on the same clock (perf_counter), not CLOCK_REALTIME
    # it is when the kernel queued it, not when we read it 50 ms later: a read-time stamp
    # would be after t_queued + 0.05; allow the measured conversion error + 10 ms
    slack = 0.01 + unc
    assert t_before - slack <= t_arr <= t_queued + slack
    assert t_arr < t_read - 0.05 + slack


def test_recv_all_stamped_keeps_order_and_monotonic_stamps() -> None:
    import time

    with UdpTransport(kernel_timestamps=True) as rx, UdpTransport() as tx:
        for i in range(4):
            tx.send(bytes([i]), rx.local_address)
        got = rx.recv_all_stamped()
        t_read = time.perf_counter()
        assert [d for d, _, _ in got] == [b"\x00", b"\x01", b"\x02", b"\x03"]
        stamps = [t for _, _, t in got]
        assert stamps == sorted(stamps) and stamps[-1] <= t_read and t_read - stamps[0] < 1.0
        assert rx.stats.datagrams_in == 4 and rx.peer == tx.local_address
        # the plain calls still work on a stamping socket (the stamp is discarded)
        tx.send(b"plain", rx.local_address)
        assert rx.recv(2.0) == (b"plain", tx.local_address)
        assert rx.recv_stamped(0.0) is None and rx.recv_all_stamped() == []


def test_stamped_calls_fall_back_to_the_read_time_and_time_out() -> None:
    import time

    with UdpTransport(spin_s=0.001) as rx, UdpTransport() as tx:
        assert not rx.kernel_timestamps  # opt-in only
        assert rx.recv_stamped(0.01) is None  # spins, then select, then gives up
        tx.send(b"x", rx.local_address)
        t0 = time.perf_counter()
        got = rx.recv_stamped(2.0)
        t1 = time.perf_counter()
        assert got is not None and got[0] == b"x"
        assert t0 <= got[2] <= t1  # the user-space read time


def test_open_passes_kernel_timestamps() -> None:
    with UdpTransport.open(parse_endpoint("udpin:127.0.0.1:0"), kernel_timestamps=True) as t:
        assert isinstance(t.kernel_timestamps, bool)
        with UdpTransport.open(parse_endpoint(f"udpout:127.0.0.1:{t.port}"),
                               kernel_timestamps=True) as out:
            assert out.kernel_timestamps == t.kernel_timestamps
            out.send(b"hi")
            got = t.recv_stamped(2.0)
            assert got is not None and got[0] == b"hi"


def test_wait_in_recv_sleeps_in_recvfrom_and_never_blocks_elsewhere() -> None:
    with UdpTransport(wait_in_recv=True) as rx, UdpTransport() as tx:
        if not rx.wait_in_recv:
            pytest.skip("no kernel receive timeout here (wait_in_recv is Linux only)")
        assert rx.recv(0.0) is None
        assert rx.recv(0.02) is None  # the kernel's timeout: None, as with select
        tx.send(b"a", rx.local_address)
        tx.send(b"b", rx.local_address)
        # a 30 s wait that returns at once (queued), leaving SO_RCVTIMEO at 30 s ...
        assert rx.recv(30.0) == (b"a", tx.local_address)
        assert rx.recv_all() == [(b"b", tx.local_address)]
        # ... so any call that forgot MSG_DONTWAIT would block for 30 s here
        results: list[object] = []

        def non_blocking_calls() -> None:
            results.extend([rx.recv(0.0), rx.recv_all(), rx.recv_stamped(0.0),
                            rx.recv_all_stamped()])

        worker = threading.Thread(target=non_blocking_calls, daemon=True)
        worker.start()
        worker.join(10.0)
        assert not worker.is_alive(), "a non-blocking call blocked"
        assert results == [None, [], None, []]
        rx.send(b"reply", tx.local_address)  # sends do not block either (MSG_DONTWAIT)
        assert tx.recv(2.0) == (b"reply", rx.local_address)
        assert rx.stats.datagrams_in == 2 and rx.stats.datagrams_out == 1


def test_wait_in_recv_spins_then_waits_and_open_passes_it() -> None:
    with UdpTransport.open(parse_endpoint("udpin:127.0.0.1:0"), wait_in_recv=True,
                           spin_s=0.001) as rx:
        assert isinstance(rx.wait_in_recv, bool)
        assert rx.recv(0.005) is None  # spins 1 ms, then the kernel's timeout
        with UdpTransport.open(parse_endpoint(f"udpout:127.0.0.1:{rx.port}"),
                               wait_in_recv=True) as out:
            out.send(b"hi")
            got = rx.recv(2.0)
            assert got is not None and got[0] == b"hi" and rx.peer == out.local_address
    with UdpTransport() as plain:
        assert not plain.wait_in_recv  # opt-in only
