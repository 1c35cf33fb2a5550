"""Flood the ground-station port of ``ipi-mav up`` with valid MAVLink and measure what holds.

Issue 14 item 5. One run: ``ipi-mav up --gcs udpin:127.0.0.1:P --out DIR`` (real time,
optionally ``--params FILE``) on free loopback ports; a ground station (system 255,
MAV_TYPE_GCS, a HEARTBEAT every second, the SYSID_MYGCS the GCS failsafe watches) reads
the telemetry through three phases: ``baseline`` (no flood), ``flood`` (a stranger,
system 200, sends ``--rate`` valid messages/s of ``--kind`` from its own socket) and
``after``. Then ``up`` is stopped by PID (SIGINT) and its ``autopilot.json`` read.

Reported per phase: the vehicle's HEARTBEATs (and whether every one said armed), the
stream telemetry rate (the messages the vehicle streams, not the replies), the
autopilot's sensor interval p99 over the phase (``sensor_interval_recent`` of the stats
file) and per 1-s wall window (``sensor_interval_windows``), against the nominal period
(the run's median), the autopilot's CPU share (``/proc/PID/stat``), the datagrams the flooder
sent, the kernel's drops on the port (``/proc/net/udp``), and the port's own counts
(drained, dropped over budget, late heartbeats, parameter-list transfers, STATUSTEXT
sent and suppressed, parameter-file writes). Kinds: ``param_request_list``,
``param_set`` (PILOT_SPEED_UP 50/60 cm/s alternately: with ``--params`` a write each),
``request_message`` (AUTOPILOT_VERSION), ``set_mode`` (ALT_HOLD/POSHOLD alternately,
ending in ALT_HOLD), ``heartbeat`` (a stranger's, MAV_TYPE_GCS), ``mix`` (all in turn),
and the control ``sink``: the ``mix`` frames at the same rate from the same loop, sent to
a socket of the station's own instead of the vehicle's port. The vehicle then gets no
flood, yet the host does the flooder's work: on a VM whose vCPUs share host cores a busy
vCPU delays the other vCPU's wake-ups (2-vCPU AMD EPYC: an 8 ms ``select`` woke p99
0.36 ms late with the other CPU idle, 2.4 ms with it busy), so the flood's sensor-interval
p99 is read beside the sink's: what the flood adds beyond it is the port's cost.

``--cost``: instead, the CPU and wall time of one ``GcsPort.service`` call taking the
flood's share of one 100 Hz period (``--rate``/100 datagrams), in this process.

Every wait is bounded; the processes are ended by PID. Example (the docs' figures)::

    .venv/bin/python tools/flood.py --kind all --rate 20000 --flood-s 10
    .venv/bin/python tools/flood.py --kind all --cost
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

_ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(_ROOT))

from ipi_mav.mavlink.codec import MavCodec  # noqa: E402
from ipi_mav.mavlink.transport import free_udp_port  # noqa: E402

M = mavlink2
KINDS = ("param_request_list", "param_set", "request_message", "set_mode", "heartbeat")
#: the control: the mix's frames and rate, sent to the station's own sink socket
SINK = "sink"
_NAMES = {msg_id: cls.msgname for msg_id, cls in M.mavlink_map.items()}
#: what the vehicle sends in answer to someone (not its streamed telemetry)
REPLIES = frozenset({"PARAM_VALUE", "STATUSTEXT", "COMMAND_ACK", "AUTOPILOT_VERSION"})


def cpu_model() -> str:
    """The CPU model (``lscpu``'s "Model name"; /proc/cpuinfo as a fallback)."""
    try:
        for line in subprocess.run(["lscpu"], capture_output=True, text=True,
                                   timeout=10).stdout.splitlines():
            if line.startswith("Model name:"):
                return line.split(":", 1)[1].strip()
    except (OSError, subprocess.SubprocessError):
        pass
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return "unknown"


def kernel_drops(port: int) -> int | None:
    """The kernel's receive drops of the UDP socket bound to 127.0.0.1:``port`` (Linux)."""
    try:
        lines = Path("/proc/net/udp").read_text().splitlines()[1:]
    except OSError:
        return None
    want = f"0100007F:{port:04X}"
    for line in lines:
        cols = line.split()
        if len(cols) > 12 and cols[1] == want:
            return int(cols[-1])
    return None


def cpu_s(pid: int | None) -> float:
    """CPU time (user + system) [s] of process ``pid`` so far (Linux ``/proc``; NaN if not)."""
    if pid is None:
        return math.nan
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return math.nan


def flood_frames(kind: str) -> list[bytes]:
    """The flood's datagrams (a ring), encoded by pymavlink from system 200."""
    codec = MavCodec(system_id=200, component_id=1)
    kinds = KINDS if kind in ("mix", SINK) else (kind,)
    frames: list[bytes] = []
    for k in kinds:
        if k == "param_request_list":
            msgs = [M.MAVLink_param_request_list_message(1, 1)] * 2
        elif k == "param_set":
            msgs = [M.MAVLink_param_set_message(1, 1, b"PILOT_SPEED_UP", v,
                                                M.MAV_PARAM_TYPE_REAL32) for v in (50, 60)]
        elif k == "request_message":
            msgs = [M.MAVLink_command_long_message(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0,
                                                   M.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                                                   0, 0, 0, 0, 0, 0)] * 2
        elif k == "set_mode":
            msgs = [M.MAVLink_set_mode_message(1, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, m)
                    for m in (16, 2)]
        elif k == "heartbeat":
            msgs = [M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID,
                                                0, 0, 0, 3)] * 2
        else:
            raise ValueError(f"unknown kind {k!r}; known: {', '.join(KINDS)}, mix")
        frames.extend(codec.encode(m) for m in msgs)
    return frames


class Station:
    """The genuine ground station (system 255) and the flooder (system 200), sockets only."""

    def __init__(self, gcs_port: int) -> None:
        self.dest = ("127.0.0.1", gcs_port)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
        self.flooder = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.flooder.bind(("127.0.0.1", 0))
        self.flooder.setblocking(False)
        # the control's destination: the same loopback traffic, not to the vehicle
        # (a small buffer that nobody reads: the kernel drops the rest, as on the port)
        self.sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sink.bind(("127.0.0.1", 0))
        self.codec = MavCodec(system_id=255, component_id=190)
        self._hb = M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0,
                                               0, 3)

    def close(self) -> None:
        self.sock.close()
        self.flooder.close()
        self.sink.close()

    def phase(self, seconds: float, *, frames: list[bytes] | None = None,
              rate_hz: float = 0.0, to_sink: bool = False) -> dict[str, Any]:
        """Heartbeat at 1 Hz, read everything, flood ``frames`` at ``rate_hz`` (to the
        vehicle, or with ``to_sink`` to the station's sink socket); bounded."""
        t0 = time.monotonic()
        next_hb, sent, tried, got = t0, 0, 0, Counter[str]()
        beats: list[tuple[float, int, bool]] = []  # (arrival, mode, armed)
        flood_dest = self.sink.getsockname() if to_sink else self.dest
        send = self.flooder.sendto
        ring = frames or []
        n = len(ring)
        while (now := time.monotonic()) - t0 < seconds:
            if now >= next_hb:
                self.sock.sendto(self.codec.encode(self._hb), self.dest)
                next_hb += 1.0
            if n and rate_hz > 0.0:
                due = min(int((now - t0) * rate_hz) - tried, 4000)
                for i in range(tried, tried + due):
                    try:
                        send(ring[i % n], flood_dest)
                        sent += 1
                    except BlockingIOError:  # (our own buffer full: not sent, not counted)
                        continue
                tried += max(due, 0)
            if not self._read(got, beats):
                time.sleep(0.0005)  # (the flood goes in batches: no busy wait)
        t1 = time.monotonic()
        return {"t0": t0, "t1": t1, "sent": sent, "counts": dict(got), "beats": beats}

    def _read(self, got: Counter[str], beats: list[tuple[float, int, bool]]) -> bool:
        busy = False
        for _ in range(2000):
            try:
                data = self.sock.recv(65535)
            except BlockingIOError:
                break
            busy = True
            if len(data) >= 12 and data[0] == M.PROTOCOL_MARKER_V2 and (data[7] or data[8]
                                                                      or data[9]):
                # not a HEARTBEAT: counted by the header's message id, not decoded (this
                # station must not be the bottleneck of what it measures)
                got[_NAMES.get(data[7] | data[8] << 8 | data[9] << 16, "?")] += 1
                continue
            for m in self.codec.feed(data):
                kind = m.get_type()
                got[kind] += 1
                if kind == "HEARTBEAT" and m.get_srcSystem() == 1:
                    beats.append((time.monotonic(), int(m.custom_mode),
                                  bool(m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)))
        return busy

    def wait_armed(self, timeout_s: float) -> bool:
        """Until the vehicle's HEARTBEAT says armed (bounded)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            ph = self.phase(0.5)
            if any(armed for _, _, armed in ph["beats"]):
                return True
        return False


def _autopilot_pid(out: Path) -> int | None:
    """The autopilot's PID from its ready file in ``up``'s output directory."""
    try:
        return int(json.loads((out / "autopilot.ready").read_text())["pid"])
    except (OSError, ValueError, KeyError, TypeError):
        return None


def _windows(stats: dict[str, Any], t0: float, t1: float) -> list[tuple[float, float]]:
    """(p99, max) [ms] of the sensor-interval windows lying inside [t0, t1]."""
    w = stats.get("sensor_interval_windows") or {}
    span = float(w.get("window_s", 1.0))
    return [(p / 1e3, mx / 1e3) for end, p, mx in zip(w.get("end_s", []), w.get("p99_us", []),
                                                      w.get("max_us", []), strict=True)
            if end - span >= t0 and end <= t1]


def _span_p99(stats: dict[str, Any], t0: float, t1: float) -> tuple[float, int]:
    """(p99 [ms], count) of the sensor intervals ending within [t0, t1] (exact, from the
    stats file's ``sensor_interval_recent``)."""
    rec = stats.get("sensor_interval_recent") or {}
    vals = sorted(us / 1e3 for end, us in zip(rec.get("end_us", []), rec.get("us", []),
                                              strict=True) if t0 <= end / 1e6 <= t1)
    if not vals:
        return math.nan, 0
    k = min(len(vals) - 1, math.ceil(0.99 * len(vals)) - 1)  # nearest rank
    return vals[k], len(vals)


def summarise(phase: dict[str, Any], stats: dict[str, Any], nominal_ms: float) -> dict[str, Any]:
    """One phase's figures (see the module docstring)."""
    dur = phase["t1"] - phase["t0"]
    counts = phase["counts"]
    stream = sum(v for k, v in counts.items() if k not in REPLIES)
    wins = _windows(stats, phase["t0"], phase["t1"])
    p99s = sorted(p for p, _ in wins)
    span_p99, span_n = _span_p99(stats, phase["t0"], phase["t1"])
    return {
        "interval_p99_ms": span_p99, "intervals": span_n,
        "seconds": round(dur, 2),
        "flood_sent": phase["sent"], "flood_rate_hz": round(phase["sent"] / dur),
        "heartbeats": len(phase["beats"]),
        "armed_throughout": all(a for _, _, a in phase["beats"]) and bool(phase["beats"]),
        "modes": sorted({m for _, m, _ in phase["beats"]}),
        "telemetry_hz": round(stream / dur, 1),
        "attitude_hz": round(counts.get("ATTITUDE", 0) / dur, 1),
        "statustext": counts.get("STATUSTEXT", 0),
        "windows": len(wins),
        "interval_p99_ms_median": p99s[len(p99s) // 2] if p99s else math.nan,
        "interval_p99_ms_worst": p99s[-1] if p99s else math.nan,
        "interval_max_ms": max((mx for _, mx in wins), default=math.nan),
        "nominal_ms": nominal_ms,
        "autopilot_cpu_pct": round(100.0 * phase.get("cpu_s", math.nan) / dur, 1),
    }


def run_flood(kind: str, *, rate_hz: float, flood_s: float, baseline_s: float = 3.0,
              after_s: float = 2.0, params: bool = False, work: Path | None = None,
              start_timeout_s: float = 60.0, control_s: float = 0.0) -> dict[str, Any]:
    """One ``up`` run with a flood of ``kind``; the figures (see the module docstring).
    ``control_s`` > 0: a ``sink`` control phase of that length between the baseline and
    the flood (the same sending work, nothing to the vehicle), reported as ``control``."""
    tmp = Path(tempfile.mkdtemp(prefix="ipi-mav-flood-")) if work is None else work
    out = tmp / f"up-{kind}"
    gcs_port = free_udp_port()
    args = [sys.executable, "-m", "ipi_mav", "up", "--gcs", f"udpin:127.0.0.1:{gcs_port}",
            "--out", str(out)]
    if params:
        args += ["--params", str(tmp / f"{kind}.parm")]
    env = {**os.environ, "PYTHONPATH": str(_ROOT)}
    proc = subprocess.Popen(args, cwd=_ROOT, env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE)
    station = Station(gcs_port)
    try:
        if not station.wait_armed(start_timeout_s):
            raise RuntimeError(f"ipi-mav up did not report armed within {start_timeout_s:g} s")
        pid = _autopilot_pid(out)
        cpu = [cpu_s(pid)]
        phases: list[tuple[str, dict[str, Any]]] = [("baseline", station.phase(baseline_s))]
        cpu.append(cpu_s(pid))
        if control_s > 0.0:
            phases.append(("control", station.phase(control_s, frames=flood_frames(SINK),
                                                    rate_hz=rate_hz, to_sink=True)))
            cpu.append(cpu_s(pid))
        drops0 = kernel_drops(gcs_port)  # the flood's own (the control sends none here)
        phases.append(("flood", station.phase(flood_s, frames=flood_frames(kind),
                                              rate_hz=rate_hz, to_sink=kind == SINK)))
        cpu.append(cpu_s(pid))
        drops1 = kernel_drops(gcs_port)
        phases.append(("after", station.phase(after_s)))
        cpu.append(cpu_s(pid))
        for (_name, ph), c0, c1 in zip(phases, cpu[:-1], cpu[1:], strict=True):
            ph["cpu_s"] = c1 - c0
    finally:
        station.close()
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
        try:
            _, err = proc.communicate(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
            _, err = proc.communicate(timeout=10)
    stats = json.loads((out / "autopilot.json").read_text())
    iv = stats["sensor_interval_us"]
    nominal_ms = iv["median"] / 1e3
    gcs = (stats.get("gcs") or [{}])[0]
    result = {
        "kind": kind, "rate_hz": rate_hz, "params": params, "cpu": cpu_model(),
        "load_avg": os.getloadavg()[0],
        **{name: summarise(ph, stats, nominal_ms) for name, ph in phases},
        "kernel_drops": (None if drops0 is None or drops1 is None else drops1 - drops0),
        "gcs_losses": stats["failsafe"].get("gcs_losses"),
        "sim_link_losses": stats["failsafe"].get("sim_link_losses"),
        "port": gcs,
        "up_exit": proc.returncode,
        "up_stderr_tail": err.decode(errors="replace").strip().splitlines()[-3:],
    }
    if params:
        result["params_file_lines"] = len((tmp / f"{kind}.parm").read_text().splitlines())
    if work is None:
        shutil.rmtree(tmp, ignore_errors=True)
    return result


def service_cost(kind: str, *, calls: int = 100, per_call: int = 200) -> dict[str, float]:
    """CPU and wall time [ms] of one ``GcsPort.service`` call taking ``per_call`` flood
    datagrams (200 = 20 000/s at a 100 Hz loop), in this process: median and p99 of
    ``calls`` calls (``time.process_time`` / ``perf_counter`` around the call)."""
    from ipi_mav.autopilot.vehicle_state import Telemetry, VehicleState
    from ipi_mav.gcs.core import GcsCore
    from ipi_mav.gcs.port import GcsPort
    from ipi_mav.mavlink.endpoint import parse_endpoint

    state = VehicleState()
    state.telemetry = Telemetry(valid=True, time_s=1.0, depth_m=3.0)
    port = GcsPort(GcsCore(state), [parse_endpoint("udpin:127.0.0.1:0")])
    dest = port.local_addresses[0]
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    frames = flood_frames(kind)
    cpu, wall = [], []
    try:
        sock.bind(("127.0.0.1", 0))
        for call in range(calls):
            for i in range(per_call):
                sock.sendto(frames[i % len(frames)], dest)
            t0, c0 = time.perf_counter(), time.process_time()
            port.service(sim_time_s=1.0 + 0.01 * call, wall_s=1.0 + 0.01 * call)
            cpu.append(time.process_time() - c0)
            wall.append(time.perf_counter() - t0)
    finally:
        port.close()
        sock.close()
    cpu.sort()
    wall.sort()
    k99 = min(calls - 1, math.ceil(0.99 * calls) - 1)
    return {"cpu_median_ms": cpu[calls // 2] * 1e3, "cpu_p99_ms": cpu[k99] * 1e3,
            "wall_median_ms": wall[calls // 2] * 1e3, "wall_p99_ms": wall[k99] * 1e3}


def _line(r: dict[str, Any]) -> str:
    b, f = r["baseline"], r["flood"]
    port = r["port"]
    intake = port.get("intake", {})
    return (f"{r['kind']:<19} sent {f['flood_sent']:>7} ({f['flood_rate_hz']}/s) "
            f"armed {'yes' if f['armed_throughout'] and r['after']['armed_throughout'] else 'NO'}"
            f" hb {f['heartbeats']}/{f['seconds']:.0f}s telemetry {b['telemetry_hz']}->"
            f"{f['telemetry_hz']}/s interval p99 {b['interval_p99_ms']:.2f}->"
            f"{f['interval_p99_ms']:.2f} ms (worst 1-s window {f['interval_p99_ms_worst']:.2f},"
            f" nominal {f['nominal_ms']:.2f}) kernel drops {r['kernel_drops']} "
            f"dropped {intake.get('dropped')} late hb {intake.get('late_heartbeats')} "
            f"texts {f['statustext']} (suppressed {port.get('statustext', {}).get('suppressed')})"
            f" file writes {port.get('param_held_saves')} autopilot CPU "
            f"{b['autopilot_cpu_pct']}->{f['autopilot_cpu_pct']} %"
            + (f" (control, same sends to a sink: interval p99 "
               f"{r['control']['interval_p99_ms']:.2f} ms)" if "control" in r else ""))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n", 1)[0])
    p.add_argument("--kind", default="all",
                   help=f"{', '.join(KINDS)}, mix, {SINK} (the control), or all")
    p.add_argument("--rate", type=float, default=20_000.0, help="flood datagrams/s")
    p.add_argument("--flood-s", type=float, default=10.0)
    p.add_argument("--baseline-s", type=float, default=3.0)
    p.add_argument("--control-s", type=float, default=0.0,
                   help="a sink control phase of this length before each flood (0: none)")
    p.add_argument("--params", action="store_true",
                   help="run up with --params (a PARAM_SET flood then writes the file)")
    p.add_argument("--json", type=Path, default=None, help="write every result here")
    p.add_argument("--cost", action="store_true",
                   help="only the in-process cost of one service call under the flood")
    args = p.parse_args(argv)
    # the control first and last: the host's timing with the flooder's work, before and after
    kinds = [SINK, *KINDS, "mix", SINK] if args.kind == "all" else [args.kind]
    print(f"host: {cpu_model()}, {os.cpu_count()} CPUs, load {os.getloadavg()[0]:.2f}")
    if args.cost:
        for kind in kinds:
            if kind == SINK:
                continue  # the vehicle's port gets nothing from the control
            c = service_cost(kind, per_call=max(1, round(args.rate / 100.0)))
            print(f"{kind:<19} one service call: CPU {c['cpu_median_ms']:.2f} ms median, "
                  f"{c['cpu_p99_ms']:.2f} p99; wall {c['wall_median_ms']:.2f} / "
                  f"{c['wall_p99_ms']:.2f} ms")
        return 0
    results = []
    for kind in kinds:
        r = run_flood(kind, rate_hz=args.rate, flood_s=args.flood_s,
                      baseline_s=args.baseline_s, params=args.params or kind == "param_set",
                      control_s=args.control_s)
        results.append(r)
        print(_line(r), flush=True)
    if args.json is not None:
        args.json.write_text(json.dumps(results, indent=2, default=str) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
