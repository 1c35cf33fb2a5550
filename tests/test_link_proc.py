"""``ipi-mav link`` as a real process on free loopback ports.

A bounded run of numbered, timestamped datagrams goes through the relay in
both directions; the delay, loss and reordering measured at the far end are
compared with the configuration, the statistics JSON with what was seen, and
the process is stopped by SIGTERM (its PID). No timing assertions beyond
causality (nothing arrives before its configured delay) and a generous upper
bound; accuracy figures are ``tools/link_accuracy.py``'s job.
"""

from __future__ import annotations

import json
import math
import signal
import struct
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from ipi_mav.mavlink.codec import MavCodec
from ipi_mav.mavlink.transport import UdpTransport

pytestmark = pytest.mark.integration

_HDR = struct.Struct("<Id")  # sequence number, send time (perf_counter) [s]
_PAD = bytes(32)


def _start(args: list[str], tmp: Path) -> tuple[subprocess.Popen[str], dict[str, Any]]:
    ready = tmp / "ready.json"
    proc = subprocess.Popen([sys.executable, "-m", "ipi_mav", "link", *args,
                             "--ready-file", str(ready)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 30.0
    while time.monotonic() < deadline:
        if ready.exists():
            return proc, json.loads(ready.read_text())
        if proc.poll() is not None:
            _, err = proc.communicate(timeout=5)
            pytest.fail(f"ipi-mav link exited with {proc.returncode}: {err}")
        time.sleep(0.02)
    proc.kill()
    proc.wait(timeout=10)
    pytest.fail("ipi-mav link did not become ready within 30 s")


def _stop(proc: subprocess.Popen[str]) -> tuple[int, str, str]:
    proc.send_signal(signal.SIGTERM)
    try:
        out, err = proc.communicate(timeout=15)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, err = proc.communicate(timeout=10)
        pytest.fail("ipi-mav link ignored SIGTERM for 15 s")
    return proc.returncode, out, err


@pytest.fixture
def server() -> Iterator[UdpTransport]:
    with UdpTransport(port=0) as t:
        yield t


def test_relay_delay_loss_reorder_both_directions(tmp_path: Path, server: UdpTransport) -> None:
    n, interval_s = 400, 0.002
    up_delay, down_delay, loss, reorder = 0.020, 0.005, 0.10, 0.05
    stats_path = tmp_path / "stats.json"
    proc, info = _start([
        "--listen", "udpin:127.0.0.1:0", "--forward", f"udpout:127.0.0.1:{server.port}",
        "--up-delay-ms", "20", "--up-jitter-ms", "1", "--up-loss", str(loss),
        "--up-reorder", str(reorder), "--up-reorder-delay-ms", "12",
        "--down-delay-ms", "5", "--seed", "3", "--stats-json", str(stats_path),
    ], tmp_path)
    clock = time.perf_counter
    up_delays: dict[int, float] = {}
    up_order: list[int] = []
    rtts: list[float] = []
    echoed = 0
    client = UdpTransport(port=0, peer=("127.0.0.1", int(info["listen_port"])))
    try:
        next_send = clock()
        sent = 0
        stop_at = next_send + n * interval_s + 1.0  # bounded in time, whatever happens
        while clock() < stop_at:
            now = clock()
            if sent < n and now >= next_send:
                client.send(_HDR.pack(sent, clock()) + _PAD)
                sent += 1
                next_send += interval_s
            got = server.recv(0.0005)
            if got is not None:
                seq, t0 = _HDR.unpack_from(got[0])
                up_delays[seq] = clock() - t0
                up_order.append(seq)
                server.send(got[0], got[1])  # echo: the reply travels down
                echoed += 1
            back = client.recv(0.0)
            if back is not None:
                _, t0 = _HDR.unpack_from(back[0])
                rtts.append(clock() - t0)
            if sent == n and len(rtts) >= len(up_order) >= n * (1 - loss) * 0.8 \
                    and clock() > next_send + 0.2:
                break
    finally:
        code, out, err = _stop(proc)
        # what the relay sent before it stopped is in the socket buffers: count it too
        while (late := server.recv(0.05)) is not None:
            up_order.append(_HDR.unpack_from(late[0])[0])
        while client.recv(0.05) is not None:
            rtts.append(math.nan)
        client.close()
    assert code == 0, err
    st = json.loads(stats_path.read_text())
    assert st["mode"] == "realtime" and st["shell"]["stop_reason"] == "signal"
    up, down = st["up"], st["down"]
    # the statistics agree with what was seen at both ends
    assert up["packets_in"] == n
    assert up["packets_out"] == len(up_order)
    assert up["packets_out"] + up["dropped_loss"] + up["in_flight"] == n
    assert down["packets_in"] == echoed
    assert down["packets_out"] == len(rtts)
    assert down["packets_out"] + down["in_flight"] == echoed and down["dropped"] == 0
    # loss: binomial, 4 sigma
    assert abs(up["dropped_loss"] - n * loss) < 4 * math.sqrt(n * loss * (1 - loss))
    # reordering: some datagrams overtaken, and only those the relay says it reordered
    overtaken = sum(1 for i, s in enumerate(up_order) if s < max(up_order[:i], default=-1))
    assert 0 < overtaken <= up["reordered"]
    assert abs(up["reordered"] - n * reorder) < 4 * math.sqrt(n * reorder)
    # delay: what the relay scheduled is what was asked (jitter 1 ms, reorders +12 ms)...
    assert up["delay"]["p50_s"] == pytest.approx(up_delay, abs=0.0015)
    assert down["delay"]["p99_s"] == pytest.approx(down_delay, abs=1e-9)
    # ...and nothing arrived before it (jitter is truncated at 3 sigma = 3 ms); how late it
    # arrived depends on the machine's load, which is tools/link_accuracy.py's business
    assert min(up_delays.values()) >= up_delay - 0.003
    assert np.nanmin(rtts) >= up_delay + down_delay - 0.003
    # one line per direction on exit
    assert "ipi-mav link: up: in 400" in out
    assert "ipi-mav link: down:" in out


def _hil_sensor(codec: MavCodec, t_us: int) -> bytes:
    msg = codec.mav.hil_sensor_encode(t_us, 0, 0, -9.81, 0, 0, 0, 0.2, 0, 0.4, 1013.25, 0, 0,
                                      15.0, 0x1FFF, 0)
    return codec.encode(msg)


def test_lockstep_relay_between_a_sim_and_an_autopilot(tmp_path: Path,
                                                       server: UdpTransport) -> None:
    """The sim gets exactly one actuator message per sensor message, k steps old."""
    stats_path = tmp_path / "stats.json"
    proc, info = _start([
        "--listen", "udpin:127.0.0.1:0", "--forward", f"udpout:127.0.0.1:{server.port}",
        "--mode", "lockstep", "--step-s", "0.01", "--delay-ms", "20",  # 2 x 20 ms = 4 steps
        "--stats-json", str(stats_path),
    ], tmp_path)
    sim, ap = MavCodec(system_id=1, component_id=200), MavCodec(system_id=1, component_id=1)
    sim_rx, ap_rx = MavCodec(system_id=1, component_id=200), MavCodec(system_id=1, component_id=1)
    applied: list[float] = []
    try:
        autopilot = UdpTransport(port=0, peer=("127.0.0.1", int(info["listen_port"])))
        # the autopilot speaks first (PX4), so that the sim learns where to answer
        autopilot.send(ap.encode(ap.mav.heartbeat_encode(12, 12, 0, 0, 0)))
        hello = server.recv(5.0)
        assert hello is not None
        assert [m.get_type() for m in sim_rx.feed(hello[0])] == ["HEARTBEAT"]
        for n in range(60):
            server.send(_hil_sensor(sim, n * 10_000))
            got = autopilot.recv(5.0)
            assert got is not None
            (m,) = ap_rx.feed(got[0])
            assert m.get_type() == "HIL_SENSOR" and m.time_usec == n * 10_000
            reply = ap.mav.hil_actuator_controls_encode(m.time_usec, [float(n)] + [0.0] * 15,
                                                        129, 1)
            autopilot.send(ap.encode(reply))
            back = server.recv(5.0)
            assert back is not None
            (a,) = sim_rx.feed(back[0])
            assert a.get_type() == "HIL_ACTUATOR_CONTROLS"
            assert a.time_usec == n * 10_000  # stamped as the answer to this step
            applied.append(a.controls[0])
            assert server.recv(0.002) is None  # exactly one per sensor message
        autopilot.close()
    finally:
        code, _, err = _stop(proc)
    assert code == 0, err
    assert all(math.isnan(c) for c in applied[:4])  # "hold": the sim keeps its own command
    assert applied[4:] == [float(n) for n in range(56)]
    st = json.loads(stats_path.read_text())
    assert st["lockstep"]["k_steps"] == 4
    assert st["lockstep"]["replies"] == 60 and st["lockstep"]["initial_replies"] == 4
    assert st["lockstep"]["passthrough"] == 1  # the heartbeat


def _run_lockstep_flight(tmp: Path, tag: str, *, link_args: list[str] | None,
                         sim_args: list[str]) -> bytes:
    """sim (ipdt) [+ link] + autopilot in lockstep for 4 s of sim time; the sim's truth CSV."""
    work = tmp / tag
    work.mkdir()
    truth = work / "truth.csv"
    procs: list[subprocess.Popen[bytes]] = []

    def start(args: list[str], ready: Path | None) -> dict[str, Any]:
        proc = subprocess.Popen([sys.executable, "-m", "ipi_mav", *args],
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        procs.append(proc)
        if ready is None:
            return {}
        deadline = time.monotonic() + 30.0
        while time.monotonic() < deadline:
            if ready.exists():
                return dict(json.loads(ready.read_text()))
            assert proc.poll() is None, f"{args[0]} exited early with {proc.returncode}"
            time.sleep(0.02)
        pytest.fail(f"{args[0]} not ready within 30 s")

    try:
        sim = start(["sim", "--port", "0", "--ready-file", str(work / "sim.json"),
                     "--vehicle", "ipdt", "--kp", "0.0506", "--dead-time", "6",
                     "--duration-s", "4", "--give-up-s", "20", "--truth-csv", str(truth),
                     *sim_args], work / "sim.json")
        port = int(sim["port"])
        if link_args is not None:
            link = start(["link", "--listen", "udpin:127.0.0.1:0",
                          "--forward", f"udpout:127.0.0.1:{port}",
                          "--ready-file", str(work / "link.json"), *link_args],
                         work / "link.json")
            port = int(link["listen_port"])
        start(["autopilot", "--sim", f"udpout:127.0.0.1:{port}", "--depth-steps", "0:21",
               "--kp", "0.0506", "--dead-time", "6", "--sim-timeout-s", "20"], None)
        assert procs[0].wait(timeout=60) == 0  # the sim ends at 4 s of sim time
    finally:
        for proc in reversed(procs):
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
                try:
                    proc.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait(timeout=10)
    return truth.read_bytes()


def test_lockstep_link_flies_exactly_like_the_sims_own_actuator_delay(tmp_path: Path) -> None:
    """The same dead time two ways: 2 x 20 ms on the link at 100 Hz = 4 steps in the sim."""
    via_link = _run_lockstep_flight(tmp_path, "link", sim_args=[],
                                    link_args=["--mode", "lockstep", "--step-s", "0.01",
                                               "--delay-ms", "20"])
    in_sim = _run_lockstep_flight(tmp_path, "sim", sim_args=["--actuator-delay-steps", "4"],
                                  link_args=None)
    no_delay = _run_lockstep_flight(tmp_path, "none", sim_args=[], link_args=None)
    assert via_link.count(b"\n") > 90  # the flight happened (truth at 25 Hz for 4 s)
    assert via_link == in_sim  # byte for byte: deterministic and the same experiment
    assert via_link != no_delay  # and the delay did change the flight


def test_a_stranger_cannot_hijack_the_downlink(tmp_path: Path, server: UdpTransport) -> None:
    stats_path = tmp_path / "stats.json"
    proc, info = _start(["--listen", "udpin:127.0.0.1:0",
                         "--forward", f"udpout:127.0.0.1:{server.port}",
                         "--stats-json", str(stats_path)], tmp_path)
    listen = ("127.0.0.1", int(info["listen_port"]))
    codec = MavCodec(system_id=9, component_id=9)
    with UdpTransport(port=0, peer=listen) as client, \
            UdpTransport(port=0, peer=listen) as stranger:
        try:
            client.send(b"client-1")  # the first sender is the client
            got = server.recv(5.0)
            assert got is not None and got[0] == b"client-1"
            # queued back to back, so the client spoke a moment before the stranger did
            client.send(b"client-2")
            stranger.send(b"garbage")
            stranger.send(codec.encode(codec.mav.heartbeat_encode(6, 8, 0, 0, 0)))  # valid frame
            got = server.recv(5.0)
            assert got is not None and got[0] == b"client-2"
            assert server.recv(0.3) is None  # the stranger's datagrams were not relayed
            server.send(b"reply", got[1])
            back = client.recv(5.0)
            assert back is not None and back[0] == b"reply"  # the downlink still goes to the client
            assert stranger.recv(0.2) is None
        finally:
            code, _, err = _stop(proc)
    assert code == 0, err
    st = json.loads(stats_path.read_text())
    assert st["shell"]["foreign_drops"] == 2
    assert st["up"]["packets_in"] == 2 and st["down"]["packets_out"] == 1


def test_duration_stop(tmp_path: Path) -> None:
    stats_path = tmp_path / "s.json"
    proc = subprocess.run(
        [sys.executable, "-m", "ipi_mav", "link", "--listen", "udpin:127.0.0.1:0",
         "--forward", "udpout:127.0.0.1:9", "--duration-s", "0.3", "--stats-json",
         str(stats_path)], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert json.loads(stats_path.read_text())["shell"]["stop_reason"] == "duration"


@pytest.mark.parametrize(
    ("extra", "word"),
    [
        (["--listen", "tcp:1:2", "--forward", "udpout:127.0.0.1:9"], "tcp"),
        (["--listen", "udpin:127.0.0.1:0", "--forward", "udpout:127.0.0.1:9", "--loss", "2"],
         "loss"),
        (["--listen", "udpin:127.0.0.1:0", "--forward", "udpout:127.0.0.1:9",
          "--mode", "lockstep"], "--step-s"),
        (["--listen", "udpin:127.0.0.1:0", "--forward", "udpin:127.0.0.1:9"], "udpout"),
        (["--listen", "udpin:127.0.0.1:0", "--forward", "udpout:127.0.0.1:9",
          "--mode", "lockstep", "--step-s", "0.01", "--dup", "0.1"], "lockstep"),
        (["--listen", "udpin:127.0.0.1:0", "--forward", "udpout:127.0.0.1:9",
          "--spin-us", "-1"], "--spin-us"),
        (["--listen", "udpin:127.0.0.1:0", "--forward", "udpout:127.0.0.1:9",
          "--stats-json", "NOWHERE/no/such/dir.json"], "does not exist"),
    ],
)
def test_bad_arguments_one_line_exit_2_no_output(extra: list[str], word: str, tmp_path: Path,
                                                  capsys: pytest.CaptureFixture[str],
                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    from ipi_mav.cli import main

    monkeypatch.chdir(tmp_path)
    # a path that cannot be written is a file-system error: exit 3 (issue 14 item 7)
    assert main(["link", *extra]) == (3 if "--stats-json" in extra else 2)
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and word in err[0], err
    assert list(tmp_path.iterdir()) == []  # nothing written


@pytest.mark.bench
def test_accuracy_benchmark_runs() -> None:
    from ipi_mav.link import accuracy  # the module the bench itself uses

    link_accuracy = accuracy
    result = link_accuracy.run_benchmark(delays_ms=[2.0], count=30, interval_s=0.003,
                                         spin_us=500.0)
    row = result["delays"][0]
    assert row["n"] + row["lost"] == 30 and row["lost"] == 0
    assert row["p50_us"] > -100.0  # never meaningfully early: it is a delay, not a prediction
    assert row["hold_p50_us"] is not None


def _wait_stopped(pid: int) -> None:
    """Bounded wait until /proc says the process is stopped (state T)."""
    for _ in range(500):
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        if fields[0] in ("T", "t"):
            return
        time.sleep(0.002)
    pytest.fail(f"process {pid} did not stop within 1 s of SIGSTOP")


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="SIGSTOP and /proc: Linux")
@pytest.mark.parametrize("kernel", [True, False], ids=["kernel-arrival", "read-time"])
def test_hold_starts_at_kernel_arrival_not_at_the_read(tmp_path: Path, server: UdpTransport,
                                                       kernel: bool) -> None:
    # The relay is frozen (SIGSTOP) while a datagram reaches its socket, then thawed
    # 0.2 s later. Held from the kernel's arrival time, the 20 ms delay is long over when
    # it reads the datagram: it goes out at once and the core records it ~0.18 s late.
    # Held from the read, it goes out a full delay after the thaw.
    stats_path = tmp_path / "stats.json"
    args = ["--listen", "udpin:127.0.0.1:0", "--forward", f"udpout:127.0.0.1:{server.port}",
            "--delay-ms", "20", "--stats-json", str(stats_path)]
    proc, info = _start(args if kernel else [*args, "--no-kernel-timestamps"], tmp_path)
    probe = UdpTransport(kernel_timestamps=True)
    kernel_here = probe.kernel_timestamps
    probe.close()
    if kernel and not kernel_here:
        _stop(proc)
        pytest.skip("the kernel does not stamp UDP arrivals here (SO_TIMESTAMPNS)")
    listen = ("127.0.0.1", int(info["listen_port"]))
    with UdpTransport(port=0, peer=listen) as client:
        try:
            client.send(b"warm-up")
            assert server.recv(5.0) is not None
            proc.send_signal(signal.SIGSTOP)
            try:
                _wait_stopped(proc.pid)
                t_send = time.perf_counter()
                client.send(b"frozen")
                time.sleep(0.2)
            finally:
                proc.send_signal(signal.SIGCONT)
            got = server.recv(5.0)
            t_got = time.perf_counter()
            assert got is not None and got[0] == b"frozen"
        finally:
            code, _, err = _stop(proc)
    assert code == 0, err
    late = json.loads(stats_path.read_text())["up"]["late"]
    if kernel:
        assert late["max_s"] >= 0.15  # due 20 ms after the arrival, sent >= 0.2 s after it
    else:
        assert t_got - t_send >= 0.2 + 0.02  # the hold began only after the thaw
