"""Delay accuracy of the ``ipi-mav link`` emulator in real time.

Starts ``ipi-mav link`` as a separate process for each requested delay D,
sends it timestamped, numbered datagrams from this process and receives them
back here, all against one clock (``time.perf_counter``). For each datagram

    error = (arrival - send) - D

which includes two loopback UDP hops and the relay's holding error (and, with
``--link-read-time``, the relay's wake-up on arrival). What "arrival" is
depends on ``--receiver``:

* ``kernel`` (default, and what ``measure_relay`` uses unless told): the
  kernel's receive timestamp of the datagram (``SO_TIMESTAMPNS``, converted to
  ``perf_counter``; see ``ipi_mav/mavlink/transport.py``); this process sleeps in
  ``select`` and its own wake-up is not in the figure, nor does it take a
  core from the relay. Falls back to ``spin`` where the kernel cannot stamp.
* ``spin`` (the measurement before kernel timestamps): the receiver sleeps
  until 2 ms before a datagram is due, then busy-polls; arrival is the time
  of the read, so a late wake-up or a preemption of this process counts. Its
  rows also carry ``rx_kernel``: the same datagrams timed by the kernel stamp.

The same run also measures

* ``direct``: this process sending to itself, no relay (the floor of one hop);
* ``relay_0``: the relay with D = 0 (the cost of two hops through a process);
* ``hold``: the relay's own clock error (its ``late`` statistic: time it sent
  the datagram minus the time it was due), from its ``--stats-json``.

Prints a table (µs) and, with ``--json``, a JSON document, with the load and
the CPU shares during the run (busy / idle / steal; steal is time the
hypervisor gave the VM's CPUs to someone else, which no process inside can
avoid). No assertions: figures vary with the machine's load; quote medians
measured in one run, and only runs with a free core as "the" accuracy.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import struct
import subprocess
import sys
import tempfile
import time
from collections import deque
from pathlib import Path
from typing import Any

import numpy as np

from ipi_mav.mavlink.transport import UdpTransport

_PAYLOAD = struct.Struct("<Id")  # sequence number, send time [s]
_PAD = bytes(40)  # about the size of a HIL_ACTUATOR_CONTROLS frame with the header


def _cpu_times() -> tuple[int, int, int] | None:
    """(busy, idle, steal) jiffies from /proc/stat (Linux), or None."""
    try:
        fields = Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:]
    except OSError:
        return None
    v = [int(x) for x in fields]
    steal = v[7] if len(v) > 7 else 0
    idle = v[3] + v[4]
    return sum(v[:8]) - idle - steal, idle, steal


def _cpu_share(before: tuple[int, int, int] | None, after: tuple[int, int, int] | None
               ) -> dict[str, float] | None:
    """Busy / idle / steal shares of all CPUs between two samples (steal: the hypervisor's)."""
    if before is None or after is None:
        return None
    d = [a - b for a, b in zip(after, before, strict=True)]
    total = sum(d) or 1
    return {"busy": d[0] / total, "idle": d[1] / total, "steal": d[2] / total}


def _percentiles_us(errors_s: list[float]) -> dict[str, float]:
    arr = np.asarray(errors_s, dtype=np.float64) * 1e6
    if arr.size == 0:
        return {"n": 0, "p50_us": float("nan"), "p99_us": float("nan"),
                "max_us": float("nan"), "mean_us": float("nan")}
    p50, p99 = np.percentile(arr, [50.0, 99.0])
    return {"n": int(arr.size), "p50_us": float(p50), "p99_us": float(p99),
            "max_us": float(arr.max()), "mean_us": float(arr.mean())}


def _exchange(tx: UdpTransport, rx: UdpTransport, *, count: int, interval_s: float,
              delay_s: float, drain_s: float, window_s: float,
              receiver: str = "spin") -> tuple[list[float], int, list[float]]:
    """Send ``count`` datagrams every ``interval_s`` and receive them; return errors [s].

    ``receiver="spin"``: the receiver sleeps until ``window_s`` before a
    datagram is expected (send time + ``delay_s``) and busy-polls from then
    until it arrives, so its own wake-up latency mostly stays out of the
    figures without keeping a core busy all the time. ``receiver="kernel"``:
    it sleeps in ``select`` until the next send or arrival and times each
    datagram by its kernel receive timestamp (``rx`` must have
    ``kernel_timestamps``).

    Returns
    -------
    (errors, lost, kernel_errors)
        Errors [s] by the receiver's arrival time, datagrams not received, and
        (``spin`` with a stamping ``rx`` only, else empty) the errors of the
        same datagrams by their kernel receive timestamps.
    """
    if receiver == "kernel":
        return _exchange_kernel(tx, rx, count=count, interval_s=interval_s,
                                delay_s=delay_s, drain_s=drain_s)
    clock = time.perf_counter
    errors: list[float] = []
    k_errors: list[float] = []
    stamped = rx.kernel_timestamps
    expected: deque[float] = deque()
    next_send = clock()
    sent = 0
    received = 0
    stop_at = next_send + count * interval_s + delay_s + drain_s
    while received < count:
        now = clock()
        if now >= stop_at:
            break
        if sent < count and now >= next_send:
            t_send = clock()
            tx.send(_PAYLOAD.pack(sent, t_send) + _PAD)
            expected.append(t_send + delay_s)
            sent += 1
            next_send += interval_s
        if expected and now >= expected[0] - window_s:
            got = rx.recv_stamped(0.0) if stamped else rx.recv(0.0)
            if got is not None:
                t_arr = clock()
                _, t_sent = _PAYLOAD.unpack_from(got[0])
                errors.append(t_arr - t_sent - delay_s)
                if len(got) == 3:
                    k_errors.append(got[2] - t_sent - delay_s)
                received += 1
                expected.popleft()
            elif now > expected[0] + drain_s:
                expected.popleft()  # lost: stop waiting for it
            continue
        wake = min(next_send if sent < count else stop_at,
                   expected[0] - window_s if expected else stop_at)
        if wake - now > 0.0:
            time.sleep(wake - now)
    return errors, count - received, k_errors


def _exchange_kernel(tx: UdpTransport, rx: UdpTransport, *, count: int, interval_s: float,
                     delay_s: float, drain_s: float) -> tuple[list[float], int, list[float]]:
    """The ``kernel`` receiver of :func:`_exchange`: sleep in ``select``, time by the kernel."""
    clock = time.perf_counter
    errors: list[float] = []
    next_send = clock()
    sent = 0
    received = 0
    stop_at = next_send + count * interval_s + delay_s + drain_s
    while received < count:
        now = clock()
        if now >= stop_at:
            break
        if sent < count and now >= next_send:
            t_send = clock()
            tx.send(_PAYLOAD.pack(sent, t_send) + _PAD)
            sent += 1
            next_send += interval_s
            continue
        wake = next_send if sent < count else stop_at
        got = rx.recv_stamped(max(0.0, wake - now))
        if got is not None:
            _, t_sent = _PAYLOAD.unpack_from(got[0])
            errors.append(got[2] - t_sent - delay_s)
            received += 1
    return errors, count - received, []


def _wait_ready(path: Path, proc: subprocess.Popen[bytes], timeout_s: float) -> dict[str, Any]:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if path.exists():
            data: dict[str, Any] = json.loads(path.read_text())
            return data
        if proc.poll() is not None:
            raise RuntimeError(f"ipi-mav link exited early with code {proc.returncode}")
        time.sleep(0.02)
    raise TimeoutError(f"ipi-mav link did not write {path} within {timeout_s} s")


def _check_receiver(receiver: str) -> None:
    if receiver not in ("kernel", "spin"):
        raise ValueError(f"receiver={receiver!r} is unknown; use 'kernel' or 'spin'")


def _receiver(rx: UdpTransport, receiver: str) -> str:
    """The receiver actually used: ``kernel`` needs a stamping ``rx``, else ``spin``."""
    return receiver if rx.kernel_timestamps else "spin"


def measure_relay(delay_s: float, *, count: int, interval_s: float, spin_us: float,
                  workdir: Path, spin_after_us: float = 0.0, receiver: str = "kernel",
                  link_read_time: bool = False) -> dict[str, Any]:
    """Run one relay at ``delay_s`` and measure its end-to-end delay error.

    ``receiver``: ``"kernel"`` (arrival = kernel receive timestamp; falls back
    to ``"spin"`` where unsupported) or ``"spin"`` (arrival = this process's
    busy-polled read); the row's ``receiver`` says which was used.
    ``link_read_time``: run the relay with ``--no-kernel-timestamps`` (its
    hold starts when it reads the datagram, the behaviour before kernel
    timestamps).
    """
    _check_receiver(receiver)
    rx = UdpTransport(port=0, kernel_timestamps=True)
    used = _receiver(rx, receiver)
    ready = workdir / f"ready-{delay_s:g}.json"
    stats = workdir / f"stats-{delay_s:g}.json"
    cmd = [sys.executable, "-m", "ipi_mav", "link", "--listen", "udpin:127.0.0.1:0",
           "--forward", f"udpout:127.0.0.1:{rx.port}", "--delay-ms", f"{delay_s * 1e3:g}",
           "--spin-us", f"{spin_us:g}", "--spin-after-us", f"{spin_after_us:g}",
           "--ready-file", str(ready), "--stats-json", str(stats),
           "--quiet"]
    if link_read_time:
        cmd.append("--no-kernel-timestamps")
    proc = subprocess.Popen(cmd)
    try:
        info = _wait_ready(ready, proc, 30.0)
        tx = UdpTransport(port=0, peer=("127.0.0.1", int(info["listen_port"])))
        _exchange(tx, rx, count=20, interval_s=interval_s, delay_s=delay_s, drain_s=0.5,
                  window_s=0.002, receiver=used)  # warm-up
        errors, lost, k_errors = _exchange(tx, rx, count=count, interval_s=interval_s,
                                           delay_s=delay_s, drain_s=1.0, window_s=0.002,
                                           receiver=used)
        tx.close()
    finally:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=10.0)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=10.0)
        rx.close()
    row: dict[str, Any] = {"delay_ms": delay_s * 1e3, **_percentiles_us(errors), "lost": lost,
                           "receiver": used}
    if k_errors:
        row["rx_kernel"] = _percentiles_us(k_errors)
    if stats.exists():
        late = json.loads(stats.read_text())["up"]["late"]
        row["hold_p50_us"] = None if late["p50_s"] is None else late["p50_s"] * 1e6
        row["hold_p99_us"] = None if late["p99_s"] is None else late["p99_s"] * 1e6
    return row


def measure_direct(*, count: int, interval_s: float, receiver: str = "kernel") -> dict[str, Any]:
    """One loopback hop with no relay: the floor of the measurement."""
    _check_receiver(receiver)
    with (UdpTransport(port=0, kernel_timestamps=True) as rx,
          UdpTransport(port=0, peer=rx.local_address) as tx):
        used = _receiver(rx, receiver)
        errors, lost, k_errors = _exchange(tx, rx, count=count, interval_s=interval_s,
                                           delay_s=0.0, drain_s=0.5, window_s=0.002,
                                           receiver=used)
    row: dict[str, Any] = {"delay_ms": 0.0, **_percentiles_us(errors), "lost": lost,
                           "receiver": used}
    if k_errors:
        row["rx_kernel"] = _percentiles_us(k_errors)
    return row


def run_benchmark(*, delays_ms: list[float], count: int, interval_s: float,
                  spin_us: float, spin_after_us: float = 0.0, receiver: str = "kernel",
                  link_read_time: bool = False) -> dict[str, Any]:
    """Measure the direct floor, the zero-delay relay and each delay; return a JSON-ready dict."""
    cpu0 = _cpu_times()
    with tempfile.TemporaryDirectory(prefix="ipi-link-acc-") as tmp:
        work = Path(tmp)
        direct = measure_direct(count=count, interval_s=interval_s, receiver=receiver)
        relay0 = measure_relay(0.0, count=count, interval_s=interval_s, spin_us=spin_us,
                               spin_after_us=spin_after_us, receiver=receiver,
                               link_read_time=link_read_time, workdir=work)
        rows = [measure_relay(d * 1e-3, count=count, interval_s=interval_s, spin_us=spin_us,
                              spin_after_us=spin_after_us, receiver=receiver,
                              link_read_time=link_read_time, workdir=work) for d in delays_ms]
    return {"count": count, "interval_s": interval_s, "spin_us": spin_us,
            "spin_after_us": spin_after_us, "receiver": direct["receiver"],
            "link_kernel_timestamps": not link_read_time,
            "cpu_count": os.cpu_count(), "load_avg": list(os.getloadavg()),
            "cpu_share": _cpu_share(cpu0, _cpu_times()),
            "direct": direct, "relay_0": relay0, "delays": rows}


def _fmt(x: Any) -> str:
    return "-" if x is None else f"{x:9.1f}"


def _fmt_k(row: dict[str, Any]) -> str:
    k = row.get("rx_kernel")
    return f"{'-':>18}" if k is None else f"{k['p50_us']:8.1f}/{k['p99_us']:<9.1f}"


def main(argv: list[str] | None = None) -> int:
    """Command-line entry: print the accuracy table (and JSON with ``--json``)."""
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--delays-ms", default="1,10,100",
                        help="comma-separated delays to test [ms] (default 1,10,100)")
    parser.add_argument("--count", type=int, default=500, help="datagrams per delay (default 500)")
    parser.add_argument("--interval-ms", type=float, default=4.0,
                        help="send interval [ms] (default 4)")
    parser.add_argument("--spin-us", type=float, default=1000.0,
                        help="the relay's --spin-us (default 1000; 0 = select only)")
    parser.add_argument("--spin-after-us", type=float, default=0.0,
                        help="the relay's --spin-after-us: busy-poll this long after each "
                             "received datagram (>= the send interval keeps it awake, so its "
                             "wake-up on arrival stays out of the delay; default 0)")
    parser.add_argument("--receiver", choices=("kernel", "spin"), default="kernel",
                        help="how this process times arrivals: kernel receive timestamps "
                             "(default) or a busy-polled read (the older measurement)")
    parser.add_argument("--link-read-time", action="store_true",
                        help="run the relay with --no-kernel-timestamps (its hold starts "
                             "when it reads each datagram, as before kernel timestamps)")
    parser.add_argument("--json", action="store_true", help="print JSON instead of the table")
    args = parser.parse_args(argv)
    try:
        delays = [float(x) for x in args.delays_ms.split(",") if x.strip()]
    except ValueError:
        print(f"link_accuracy: --delays-ms {args.delays_ms!r} is not a list of numbers; "
              "use e.g. 1,10,100", file=sys.stderr)
        return 2
    if args.count < 1 or args.interval_ms <= 0 or any(d < 0 for d in delays):
        print("link_accuracy: --count must be >= 1, --interval-ms > 0, delays >= 0",
              file=sys.stderr)
        return 2
    result = run_benchmark(delays_ms=delays, count=args.count,
                           interval_s=args.interval_ms * 1e-3, spin_us=args.spin_us,
                           spin_after_us=args.spin_after_us, receiver=args.receiver,
                           link_read_time=args.link_read_time)
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    share = result["cpu_share"]
    cpu = ("" if share is None else
           f", cpu busy {share['busy']:.0%} idle {share['idle']:.0%} steal {share['steal']:.0%}")
    print(f"link delay error, {args.count} datagrams every {args.interval_ms:g} ms, relay "
          f"spin {args.spin_us:g} us, receiver {result['receiver']}, relay hold from "
          f"{'its read' if args.link_read_time else 'kernel arrival'}, "
          f"load {result['load_avg'][0]:.2f} "
          f"({result['cpu_count']} cpus){cpu}")
    print(f"{'case':>12} {'p50 us':>9} {'p99 us':>9} {'max us':>9} {'hold p50':>9} "
          f"{'hold p99':>9} {'lost':>5} {'rx-kernel p50/p99':>18}")
    d = result["direct"]
    print(f"{'direct hop':>12} {_fmt(d['p50_us'])} {_fmt(d['p99_us'])} {_fmt(d['max_us'])} "
          f"{'-':>9} {'-':>9} {d['lost']:5d} {_fmt_k(d)}")
    for row in [result["relay_0"], *result["delays"]]:
        name = f"D={row['delay_ms']:g} ms"
        print(f"{name:>12} {_fmt(row['p50_us'])} {_fmt(row['p99_us'])} {_fmt(row['max_us'])} "
              f"{_fmt(row.get('hold_p50_us'))} {_fmt(row.get('hold_p99_us'))} {row['lost']:5d} "
              f"{_fmt_k(row)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
