"""Test helper: the emulator (``ipi-mav sim`` + ``ipi-mav autopilot --gcs ...``) as two processes.

Everything on 127.0.0.1 and free ports; both children are stopped by PID
(SIGTERM, then SIGKILL after a grace period). Also a small pymavlink client
with bounded waits, and :func:`interrupt` for the tests that start ``ipi-mav up``.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from types import TracebackType
from typing import Any

from pymavlink import mavutil

from ipi_mav.mavlink.transport import UdpTransport

CLI = [sys.executable, "-m", "ipi_mav"]


def interrupt(proc: subprocess.Popen[Any], grace_s: float = 30.0) -> None:
    """Stop a command as Ctrl-C does (SIGINT: ``ipi-mav up`` stops both children and
    closes its logs), kill it if it has not ended within ``grace_s`` [s], and reap it."""
    proc.send_signal(signal.SIGINT)
    try:
        proc.wait(timeout=grace_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(timeout=10)


class Emulator:
    """Simulator + autopilot serving ground stations on ``gcs`` endpoints.

    ``gcs`` defaults to one ``udpin`` endpoint on a free port; a client then
    connects with :attr:`client_url` (``udpout:127.0.0.1:PORT``).
    """

    def __init__(self, work: Path, *, gcs: Sequence[str] | None = None, speedup: float = 1.0,
                 initial_depth_m: float | None = None, mode: str = "MANUAL",
                 armed: bool = False, autopilot_args: Sequence[str] = (),
                 sim_args: Sequence[str] = (), sim_rate_hz: float = 50.0,
                 ready_timeout_s: float = 30.0, gcs_port: int | None = None) -> None:
        self.work = work
        self.gcs_port = gcs_port if gcs_port is not None else free_ports(1)[0]
        self.gcs = list(gcs) if gcs is not None else [f"udpin:127.0.0.1:{self.gcs_port}"]
        self.speedup = speedup
        self.initial_depth_m = initial_depth_m
        self.mode = mode
        self.armed = armed
        self.autopilot_args = list(autopilot_args)
        # 50 Hz of HIL_SENSOR (the sim's default is 100) halves both processes' load;
        # the depth loop runs at 10 Hz either way.
        self.sim_args = ["--rate-hz", repr(sim_rate_hz), *sim_args]
        self.ready_timeout_s = ready_timeout_s
        self.procs: list[subprocess.Popen[bytes]] = []

    @property
    def client_url(self) -> str:
        """pymavlink connection string for a client of the default udpin endpoint."""
        return f"udpout:127.0.0.1:{self.gcs_port}"

    def _spawn(self, name: str, argv: list[str]) -> subprocess.Popen[bytes]:
        out = open(self.work / f"{name}.out", "wb")  # noqa: SIM115 - closed by the child's exit
        proc = subprocess.Popen(argv, stdout=out, stderr=subprocess.STDOUT, cwd=self.work)
        out.close()
        self.procs.append(proc)
        return proc

    def _ready(self, proc: subprocess.Popen[bytes], path: Path) -> dict[str, Any]:
        deadline = time.monotonic() + self.ready_timeout_s
        while time.monotonic() < deadline:
            if path.exists():
                with contextlib.suppress(ValueError):
                    info: dict[str, Any] = json.loads(path.read_text())
                    return info
            if proc.poll() is not None:
                raise RuntimeError(f"{path.stem} exited {proc.returncode}: {self.log(path.stem)}")
            time.sleep(0.02)
        raise TimeoutError(f"{path.stem} not ready in {self.ready_timeout_s} s")

    def log(self, name: str) -> str:
        p = self.work / f"{name}.out"
        return p.read_text(errors="replace")[-3000:] if p.exists() else ""

    def start(self) -> Emulator:
        self.work.mkdir(parents=True, exist_ok=True)
        sim_argv = [*CLI, "sim", "--port", "0", "--realtime", "--speedup", repr(self.speedup),
                    "--ready-file", str(self.work / "sim.ready"), "--connect-timeout-s", "30"]
        if self.initial_depth_m is not None:
            sim_argv += ["--initial-depth", repr(self.initial_depth_m)]
        sim = self._spawn("sim", sim_argv + self.sim_args)
        try:
            port = int(self._ready(sim, self.work / "sim.ready")["port"])
            ap_argv = [*CLI, "autopilot", "--sim", f"udpout:127.0.0.1:{port}", "--realtime",
                       "--mode", self.mode, "--ready-file", str(self.work / "autopilot.ready"),
                       "--sim-timeout-s", "30"]
            if not self.armed:
                ap_argv.append("--disarmed")
            for g in self.gcs:
                ap_argv += ["--gcs", g]
            ap = self._spawn("autopilot", ap_argv + self.autopilot_args)
            self._ready(ap, self.work / "autopilot.ready")
        except BaseException:
            self.stop()
            raise
        return self

    def stop(self, grace_s: float = 5.0) -> None:
        for proc in reversed(self.procs):  # autopilot first, then the simulator
            if proc.poll() is None:
                with contextlib.suppress(ProcessLookupError):
                    os.kill(proc.pid, signal.SIGTERM)
                try:
                    proc.wait(timeout=grace_s)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait(timeout=grace_s)
        self.procs.clear()

    def alive(self) -> bool:
        return bool(self.procs) and all(p.poll() is None for p in self.procs)

    def __enter__(self) -> Emulator:
        return self.start()

    def __exit__(self, et: type[BaseException] | None, e: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.stop()


class MavClient:
    """A pymavlink ground station with bounded waits (sys 255 comp 190 by default)."""

    def __init__(self, url: str, *, source_system: int = 255, source_component: int = 190
                 ) -> None:
        self.m = mavutil.mavlink_connection(url, source_system=source_system,
                                            source_component=source_component,
                                            dialect="ardupilotmega")
        self.seen: list[Any] = []

    def heartbeat(self) -> None:
        self.m.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS,
                                  mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)

    def connect(self, timeout_s: float = 10.0) -> Any:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            self.heartbeat()
            hb = self.m.wait_heartbeat(timeout=0.5)
            if hb is not None and hb.get_srcSystem() == 1:
                return hb
        raise TimeoutError(f"no vehicle heartbeat within {timeout_s} s")

    def wait(self, pred: Callable[[Any], bool], timeout_s: float = 5.0) -> Any:
        """The first message (from now on) for which ``pred`` is true; TimeoutError otherwise."""
        deadline = time.monotonic() + timeout_s
        last_hb = 0.0
        while True:
            now = time.monotonic()
            if now >= deadline:
                raise TimeoutError(f"no matching message within {timeout_s:.1f} s")
            if now - last_hb > 0.5:
                self.heartbeat()
                last_hb = now
            msg = self.m.recv_match(blocking=True, timeout=min(0.2, deadline - now))
            if msg is None or msg.get_type() == "BAD_DATA":
                continue
            self.seen.append(msg)
            if pred(msg):
                return msg

    def wait_type(self, kind: str, timeout_s: float = 5.0,
                  pred: Callable[[Any], bool] = lambda m: True) -> Any:
        return self.wait(lambda m: m.get_type() == kind and pred(m), timeout_s)

    def drain(self) -> None:
        while self.m.recv_match(blocking=False) is not None:
            pass

    def command(self, cmd: int, *params: float, timeout_s: float = 5.0) -> Any:
        p = list(params) + [0.0] * (7 - len(params))
        self.m.mav.command_long_send(1, 1, cmd, 0, *p)
        return self.wait_type("COMMAND_ACK", timeout_s, lambda a: a.command == cmd)

    def mark(self) -> int:
        """A position in :attr:`seen`, for :meth:`texts_since`."""
        return len(self.seen)

    def texts_since(self, mark: int) -> list[str]:
        """STATUSTEXT texts received since ``mark``."""
        return [m.text for m in self.seen[mark:] if m.get_type() == "STATUSTEXT"]

    def close(self) -> None:
        self.m.close()


def free_ports(n: int) -> list[int]:
    """``n`` distinct free UDP ports on 127.0.0.1 (all bound at once while choosing, so two
    calls in a row cannot return the same port, as two ``free_udp_port()`` calls can)."""
    held = [UdpTransport(port=0) for _ in range(n)]
    try:
        return [t.port for t in held]
    finally:
        for t in held:
            t.close()
