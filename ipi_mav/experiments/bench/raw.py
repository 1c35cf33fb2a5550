"""The raw floor: UDP ping-pong with an echo child process, as the lockstep loop exchanges.

The echo child is ``python -m ipi_mav.experiments.bench --echo-child READY``
(:func:`echo_main`); it imports no vehicle model beyond the Python one it
needs for one frame, so its memory is the floor of a program's.
"""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys
import time
from pathlib import Path

from ipi_mav.errors import LinkTimeout
from ipi_mav.experiments.bench.common import RssTracker, stop_child, wait_file

__all__ = ["STOP", "Echo", "echo_main", "frames"]


def frames() -> tuple[bytes, bytes]:
    """A real HIL_SENSOR frame (sim -> autopilot) and HIL_ACTUATOR_CONTROLS (back)."""
    from ipi_mav.mavlink import hil
    from ipi_mav.mavlink.codec import MavCodec
    from sim.core import SimConfig, SimCore

    # the Python model: the frame does not depend on it, and the echo child must not load
    # numba (~110 MB) just to build one frame
    plant = SimCore(SimConfig(model_backend="python"))
    sim_codec = MavCodec(system_id=hil.SIM_SYSTEM_ID, component_id=hil.SIM_COMPONENT_ID)
    ap_codec = MavCodec(system_id=1, component_id=1)
    sensor = sim_codec.encode(hil.sensor_to_msg(plant.sensors(), time_usec=plant.time_usec))
    act = ap_codec.encode(ap_codec.mav.hil_actuator_controls_encode(
        plant.time_usec, [0.1, -0.2, 0.0, 0.0, 0.5] + [0.0] * 11, 0, 1))
    return sensor, act


#: The datagram that ends the echo child.
STOP = b"ipi-mav-bench-stop"


def echo_main(ready_path: str) -> int:
    """The raw-floor echo child: answer each datagram with an actuator frame.

    Waits as the autopilot shell does (``recv(0.05)``: ``select`` then
    ``recvfrom``) and answers with ``send``. Ends on the stop datagram, after
    60 s without any datagram, or after 600 s in all.
    """
    from ipi_mav.fileio import atomic_write_json
    from ipi_mav.mavlink.transport import UdpTransport

    _, reply = frames()
    tr = UdpTransport(port=0)
    atomic_write_json(Path(ready_path), {"port": tr.port, "pid": os.getpid()}, indent=None)
    clock = time.monotonic
    start = last = clock()
    recv, send = tr.recv, tr.send
    try:
        while True:
            got = recv(0.05)
            now = clock()
            if got is None:
                if now - last > 60.0 or now - start > 600.0:
                    return 1
                continue
            last = now
            if got[0] == STOP:
                return 0
            send(reply, got[1])
            if now - start > 600.0:
                return 1
    finally:
        tr.close()


class Echo:
    """The echo child process and this side's transport."""

    def __init__(self, work: Path, rss: RssTracker) -> None:
        from ipi_mav.mavlink.transport import UdpTransport

        ready = work / "echo.ready"
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "ipi_mav.experiments.bench", "--echo-child", str(ready)],
            stdin=subprocess.DEVNULL)
        self.rss = rss
        try:
            info = wait_file(ready, self.proc, 120.0)
            self.tr = UdpTransport(port=0, peer=("127.0.0.1", int(info["port"])))
        except BaseException:
            stop_child(self.proc)
            raise
        self.sensor, _ = frames()

    def trial(self, n: int) -> list[float]:
        """``n`` round trips after 100 of warm-up; returns each RTT [s]."""
        tr, clock, data = self.tr, time.perf_counter, self.sensor
        send, recv = tr.send, tr.recv
        out: list[float] = []
        for i in range(n + 100):
            t0 = clock()
            send(data)
            got = recv(1.0)
            t1 = clock()
            if got is None:
                raise LinkTimeout("the raw-floor echo child did not answer within 1 s")
            if i >= 100:
                out.append(t1 - t0)
        self.rss.sample("echo", self.proc.pid)
        return out

    def close(self) -> None:
        """Stop the child (the stop datagram, then a terminate if need be)."""
        with contextlib.suppress(Exception):
            self.tr.send(STOP)
        try:
            self.proc.wait(timeout=5.0)
        except subprocess.TimeoutExpired:
            stop_child(self.proc)
        self.tr.close()
