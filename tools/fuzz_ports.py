"""Fuzz the live MAVLink ports of ipi-mav processes and check that they fly on (issue 7).

Targets (each run starts its own processes on free loopback ports and ends them by PID):

sim
    ``ipi-mav sim`` in lockstep. This tool plays the autopilot (one
    HIL_ACTUATOR_CONTROLS echoing each HIL_SENSOR, from the socket the sim
    locked onto) and sends a burst of hostile datagrams from that same socket
    after every answer, so the garbage reaches the sim's decoder. State check:
    the HIL_SENSOR stream of the fuzzed run is byte-identical to a reference
    run without fuzz (lockstep is deterministic: garbage changed nothing).
link
    The same through ``ipi-mav link --mode lockstep`` (which decodes the
    stream to hold actuator commands); the link relays the garbage on to the sim.
sim-foreign
    ``ipi-mav sim`` in lockstep, as ``sim``, but every hostile datagram comes from a
    *foreign* socket (another port on the same host), and each burst opens with an
    intact forgery: a HIL_ACTUATOR_CONTROLS echoing the current HIL_SENSOR with full
    planes, or a HEARTBEAT as the autopilot's system (the restart sign of
    ``ipi_mav.mavlink.peer``). State checks: the sensor stream is byte-identical to the
    reference, and the sim counted every hostile datagram as foreign (issue 14).
link-forward
    ``ipi-mav sim`` + ``ipi-mav link --mode lockstep``; this tool plays the autopilot on
    the link's listen side, and the hostile datagrams go from a foreign socket to the
    link's *forward* socket (the port it sends to the sim from), each burst opening with
    a forged HIL_SENSOR at the current sim time (abs_pressure 1e30 hPa, the issue's
    attack). State checks: the sensor stream the autopilot side sees is byte-identical
    to the reference, and the link counted every hostile datagram as a forward-side
    foreign drop.
autopilot-gcs
    ``ipi-mav sim`` + ``ipi-mav autopilot --gcs udpin:...``: hostile datagrams
    at the ground-station port from one socket, while an observer ground station
    (sysid 255) watches HEARTBEAT/ATTITUDE and reads all parameters before and
    after. State check: mode, armed flag and every parameter unchanged, depth
    setpoint in the autopilot's CSV constant.

Reported: datagrams sent (per kind), whether the processes were alive at the
end of the fuzz phase, the control-loop rate before/during/after (lockstep
steps per wall second; for autopilot-gcs the sim-time rate seen in ATTITUDE),
kernel UDP receive drops of the fuzzed socket (Linux ``/proc/net/udp``), and
the state checks. Every wait is bounded; ``--max-wall-s`` bounds the fuzz phase.

Example::

    .venv/bin/python tools/fuzz_ports.py --target sim --count 1000000 --seed 7
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import json
import math
import os
import signal
import subprocess
import sys
import tempfile
import time
from collections import Counter
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ipi_mav.errors import IpiMavError, LinkError
from ipi_mav.mavlink import hil
from ipi_mav.mavlink.codec import MavCodec, mavlink2
from ipi_mav.mavlink.fuzz import DatagramFuzzer, FuzzConfig
from ipi_mav.mavlink.hil import HilCommand, actuator_command_to_msg
from ipi_mav.mavlink.transport import UdpTransport, free_udp_port

TARGETS = ("sim", "link", "sim-foreign", "link-forward", "autopilot-gcs")
#: The targets whose hostile datagrams come from a foreign socket.
FOREIGN_TARGETS = ("sim-foreign", "link-forward")
_LOOPBACK = "127.0.0.1"
_READY_TIMEOUT_S = 20.0
_STEP_TIMEOUT_S = 5.0
_QUEUE_LIMIT_B = 48 * 1024  # pause while the victim's receive queue holds more than this
_POOL = 4096  # distinct frames kept per pymavlink-packed kind (the generator must not be the limit)
_ID_SENSOR = mavlink2.MAVLINK_MSG_ID_HIL_SENSOR
# what the sim legitimately acts on without a target field: never fuzz it with valid CRCs
_SIM_PORT_EXCLUDE = frozenset({mavlink2.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS})
_AUTOPILOT_EXCLUDE = frozenset({mavlink2.MAVLINK_MSG_ID_HIL_SENSOR,
                                mavlink2.MAVLINK_MSG_ID_HIL_STATE_QUATERNION})


@dataclass
class PortFuzzResult:
    """What one fuzz run of one port found."""

    target: str
    seed: int
    datagrams_sent: int = 0
    bytes_sent: int = 0
    kinds: dict[str, int] = field(default_factory=dict)
    alive: bool = False
    exit_codes: dict[str, int | None] = field(default_factory=dict)
    rate_name: str = "steps_per_s"
    rate_before: float = math.nan
    rate_during: float = math.nan
    rate_after: float = math.nan
    fuzz_wall_s: float = math.nan
    udp_drops: int | None = None
    checks: dict[str, bool] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)

    @property
    def state_unchanged(self) -> bool:
        """All state checks passed (and there was at least one)."""
        return bool(self.checks) and all(self.checks.values())

    @property
    def ok(self) -> bool:
        """Alive, state unchanged."""
        return self.alive and self.state_unchanged

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready fields."""
        out = {k: getattr(self, k) for k in (
            "target", "seed", "datagrams_sent", "bytes_sent", "kinds", "alive", "exit_codes",
            "rate_name", "rate_before", "rate_during", "rate_after", "fuzz_wall_s",
            "udp_drops", "checks", "notes")}
        for k, v in out.items():
            if isinstance(v, float) and not math.isfinite(v):
                out[k] = None  # strict JSON
        out["state_unchanged"] = self.state_unchanged
        out["ok"] = self.ok
        return out

    def line(self) -> str:
        """One human-readable summary line."""
        rate = (f"{self.rate_name} before {self.rate_before:.0f}, during {self.rate_during:.0f}, "
                f"after {self.rate_after:.0f}")
        failed = [k for k, v in self.checks.items() if not v]
        return (f"{self.target}: {self.datagrams_sent} datagrams ({self.bytes_sent} B) in "
                f"{self.fuzz_wall_s:.1f} s, alive={self.alive}, {rate}, udp drops "
                f"{self.udp_drops}, state {'unchanged' if self.state_unchanged else 'CHANGED'}"
                + (f" (failed: {', '.join(failed)})" if failed else ""))


# ----------------------------------------------------------------- process helpers
class _Procs:
    """Child processes started by this tool, ended by PID (SIGTERM, then SIGKILL)."""

    def __init__(self, workdir: Path) -> None:
        self.workdir = workdir
        self.procs: dict[str, subprocess.Popen[bytes]] = {}

    def spawn(self, name: str, args: Sequence[str]) -> subprocess.Popen[bytes]:
        log = (self.workdir / f"{name}.log").open("wb")
        proc = subprocess.Popen([sys.executable, "-m", "ipi_mav", *args],
                                stdin=subprocess.DEVNULL, stdout=log, stderr=log)
        log.close()
        self.procs[name] = proc
        return proc

    def wait_ready(self, name: str, path: Path) -> dict[str, Any]:
        proc = self.procs[name]
        deadline = time.monotonic() + _READY_TIMEOUT_S
        while time.monotonic() < deadline:
            if path.exists():
                with contextlib.suppress(ValueError):
                    data: dict[str, Any] = json.loads(path.read_text())
                    return data
            if proc.poll() is not None:
                break
            time.sleep(0.02)
        raise LinkError(f"{name} did not become ready (exit {proc.poll()}, waited at most "
                        f"{_READY_TIMEOUT_S:g} s); see {self.workdir / (name + '.log')}: "
                        f"{self.log_tail(name)}")

    def log_tail(self, name: str) -> str:
        p = self.workdir / f"{name}.log"
        return p.read_text(errors="replace")[-400:] if p.exists() else ""

    def alive(self) -> bool:
        return bool(self.procs) and all(p.poll() is None for p in self.procs.values())

    def stop_all(self) -> dict[str, int | None]:
        codes: dict[str, int | None] = {}
        for name, proc in reversed(list(self.procs.items())):
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
                try:
                    proc.wait(timeout=10.0)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait(timeout=5.0)
            codes[name] = proc.returncode
        self.procs.clear()
        return codes


def udp_queue(port: int) -> tuple[int, int] | None:
    """(receive-queue bytes, kernel drops) of the loopback UDP socket on ``port`` (Linux).

    From ``/proc/net/udp``; ``None`` where that is not available.
    """
    try:
        lines = Path("/proc/net/udp").read_text().splitlines()[1:]
    except OSError:
        return None
    for line in lines:
        parts = line.split()
        if len(parts) >= 13 and int(parts[1].split(":")[1], 16) == port:
            return int(parts[4].split(":")[1], 16), int(parts[12])
    return None


def udp_drops(port: int) -> int | None:
    """Kernel receive drops of the UDP socket bound to ``port`` (Linux), else None."""
    q = udp_queue(port)
    return None if q is None else q[1]


def _sim_args(seed: int, ready: Path, *, extra: Sequence[str] = ()) -> list[str]:
    return ["sim", "--host", _LOOPBACK, "--port", "0", "--lockstep", "--seed", str(seed),
            "--ready-file", str(ready), "--connect-timeout-s", "30", *extra]


def _wait_queue(port: int | None, limit_b: int, timeout_s: float = 2.0) -> None:
    """Wait (bounded) until the victim's receive queue holds at most ``limit_b`` bytes."""
    if port is None:
        return
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        q = udp_queue(port)
        if q is None or q[0] <= limit_b:
            return
        time.sleep(0.0005)


def _send_burst(tr: UdpTransport, fuzzer: DatagramFuzzer, n: int, res: PortFuzzResult,
                victim_port: int | None = None) -> None:
    for kind, data in fuzzer.take(n):
        if len(data) > 4096:  # a big datagram needs room in the victim's buffer
            _wait_queue(victim_port, _QUEUE_LIMIT_B)
        try:
            tr.send(data)
        except LinkError as exc:  # e.g. EMSGSIZE for a datagram the OS will not carry
            res.notes.append(f"send refused for a {len(data)}-byte {kind}: {exc}")
            continue
        res.datagrams_sent += 1
        res.bytes_sent += len(data)


def _send_forgery(tr: UdpTransport, data: bytes, res: PortFuzzResult) -> None:
    """An intact forged frame (kind ``forged``)."""
    tr.send(data)
    res.datagrams_sent += 1
    res.bytes_sent += len(data)
    res.kinds["forged"] = res.kinds.get("forged", 0) + 1


# ---------------------------------------------------------- lockstep (sim, link) runs
@dataclass
class _LockstepLog:
    payloads: list[bytes] = field(default_factory=list)
    last_t_us: int = 0
    phase_steps: Counter[str] = field(default_factory=Counter)
    phase_wall_s: dict[str, float] = field(default_factory=dict)


def _drive_lockstep(dest: tuple[str, int], *, steps_before: int, steps_after: int,
                    fuzzer: DatagramFuzzer | None, count: int, burst: int, max_wall_s: float,
                    res: PortFuzzResult, ref_steps: int | None = None,
                    foreign: bool = False, intruder_dest: tuple[str, int] | None = None,
                    forge: Callable[[int, int], bytes] | None = None,
                    ) -> tuple[_LockstepLog, int]:
    """Play the autopilot against a lockstep sim at ``dest``; fuzz between steps.

    ``foreign``: the last datagram of every burst comes from another socket (an
    intruder on another port) instead of the autopilot's own. ``intruder_dest``: every
    datagram of every burst comes from an intruder socket, sent to ``intruder_dest``,
    the burst opening with the intact forgery ``forge(burst_number, sim_time_us)``.
    Returns the log and the local port of the fuzzing socket.
    """
    tr = UdpTransport(host=_LOOPBACK, port=0, peer=dest)
    intruder = (UdpTransport(host=_LOOPBACK, port=0, peer=intruder_dest or dest)
                if foreign or intruder_dest is not None else None)
    bursts = 0
    codec = MavCodec(system_id=1, component_id=1)
    log = _LockstepLog()
    cmd = HilCommand(stern_rad=0.05, prop_rpm=600.0)
    seen: set[int] = set()
    try:
        t0 = time.monotonic()
        last_hello = -math.inf
        while not log.payloads:  # speak first, as the autopilot does
            now = time.monotonic()
            if now - t0 > _READY_TIMEOUT_S:
                raise LinkError(f"no HIL_SENSOR from {dest} within {_READY_TIMEOUT_S:g} s")
            if now - last_hello > 0.2:
                tr.send(codec.encode(codec.mav.heartbeat_encode(12, 3, 0, 0, 3)))
                last_hello = now
            got = tr.recv(0.05)
            if got is not None:
                _answer(tr, codec, got[0], cmd, log, seen)
        phase = "before"
        t_phase = time.monotonic()
        fuzz_deadline = math.inf
        total_target = ref_steps
        while True:
            if ref_steps is not None:
                if len(log.payloads) >= total_target:  # type: ignore[operator]
                    break
            elif phase == "before" and log.phase_steps["before"] >= steps_before:
                log.phase_wall_s["before"] = time.monotonic() - t_phase
                phase, t_phase = "during", time.monotonic()
                fuzz_deadline = t_phase + max_wall_s
            elif phase == "during" and (res.datagrams_sent >= count
                                        or time.monotonic() > fuzz_deadline):
                log.phase_wall_s["during"] = time.monotonic() - t_phase
                if res.datagrams_sent < count:
                    res.notes.append(f"fuzz phase stopped by --max-wall-s={max_wall_s:g} after "
                                     f"{res.datagrams_sent} datagrams")
                phase, t_phase = "after", time.monotonic()
            elif phase == "after" and log.phase_steps["after"] >= steps_after:
                log.phase_wall_s["after"] = time.monotonic() - t_phase
                break
            got = tr.recv(_STEP_TIMEOUT_S)
            if got is None:
                res.notes.append(f"no HIL_SENSOR for {_STEP_TIMEOUT_S:g} s in phase {phase}")
                break
            new = _answer(tr, codec, got[0], cmd, log, seen)
            log.phase_steps[phase] += new
            if phase == "during" and new and fuzzer is not None:
                n = min(burst, count - res.datagrams_sent)
                if intruder is not None and intruder_dest is not None:
                    if forge is not None and n > 0:
                        _send_forgery(intruder, forge(bursts, log.last_t_us), res)
                        n -= 1
                    _send_burst(intruder, fuzzer, n, res, intruder_dest[1])
                    bursts += 1
                elif intruder is not None and n > 1:
                    _send_burst(tr, fuzzer, n - 1, res, dest[1])
                    _send_burst(intruder, fuzzer, 1, res, dest[1])
                else:
                    _send_burst(tr, fuzzer, n, res, dest[1])
        return log, tr.port
    finally:
        tr.close()
        if intruder is not None:
            intruder.close()


def _answer(tr: UdpTransport, codec: MavCodec, data: bytes, cmd: HilCommand,
            log: _LockstepLog, seen: set[int]) -> int:
    """Answer every HIL_SENSOR in ``data``; return how many were new steps."""
    new = 0
    for msg in codec.feed(data):
        if msg.get_msgId() != _ID_SENSOR:
            continue
        t_us = int(msg.time_usec)
        tr.send(codec.encode(actuator_command_to_msg(cmd, time_usec=t_us)))
        if t_us not in seen:  # a re-sent sensor is answered again but is not a new step
            seen.add(t_us)
            log.last_t_us = t_us
            log.payloads.append(bytes(msg.get_payload()))
            new += 1
    return new


def fuzz_lockstep(*, target: str, count: int, seed: int, burst: int = 50,
                  steps_before: int = 300, steps_after: int = 300, max_wall_s: float = 60.0,
                  reference: bool = True, foreign: bool = False,
                  workdir: Path | None = None) -> PortFuzzResult:
    """Fuzz the sim's port (``target="sim"``; ``"sim-foreign"`` from a foreign socket),
    the link emulator's listen port (``"link"``) or its forward port (``"link-forward"``,
    from a foreign socket).

    ``foreign``: one datagram per burst comes from a second socket (an intruder).
    """
    res = PortFuzzResult(target=target, seed=seed)
    from_stranger = target in FOREIGN_TARGETS
    via_link = target in ("link", "link-forward")
    if target == "link-forward":  # the forward socket relays down, to the autopilot
        fuzz_cfg = FuzzConfig(seed=seed, victim_system=1, victim_component=1,
                              exclude_msg_ids=frozenset(), pool_size=_POOL)
        templates, forge = _autopilot_templates(), _forge_sensor
    else:  # a stranger's frames must be ignored whatever they hold: nothing excluded
        fuzz_cfg = FuzzConfig(seed=seed, victim_system=hil.SIM_SYSTEM_ID,
                              victim_component=hil.SIM_COMPONENT_ID,
                              exclude_msg_ids=frozenset() if from_stranger
                              else _SIM_PORT_EXCLUDE, pool_size=_POOL)
        templates, forge = _sim_templates(), _forge_answer
    fuzzer = DatagramFuzzer(fuzz_cfg, templates=templates)
    with tempfile.TemporaryDirectory(prefix="fuzz-ports-") as tmp:
        wd = workdir or Path(tmp)

        def start(tag: str) -> _Started:
            procs = _Procs(wd)
            try:
                return _start_lockstep(procs, wd, tag, seed=seed, via_link=via_link)
            except BaseException:
                procs.stop_all()
                raise

        run = start("fuzz")
        procs = run.procs
        victim_port = run.dest[1]
        intruder_dest = None
        if from_stranger:
            intruder_dest = run.forward_local if target == "link-forward" else run.dest
            victim_port = intruder_dest[1]
        try:
            log, _ = _drive_lockstep(run.dest, steps_before=steps_before,
                                     steps_after=steps_after, fuzzer=fuzzer, count=count,
                                     burst=burst, max_wall_s=max_wall_s, res=res,
                                     foreign=foreign, intruder_dest=intruder_dest,
                                     forge=forge if from_stranger else None)
            res.alive = procs.alive()
            res.udp_drops = udp_drops(victim_port)
        finally:
            res.exit_codes.update(procs.stop_all())
        forged = res.kinds.get("forged", 0)
        res.kinds = {k: v for k, v in fuzzer.counts.items() if v}
        if forged:
            res.kinds["forged"] = forged
        res.rate_before = _rate(log, "before")
        res.rate_during = _rate(log, "during")
        res.rate_after = _rate(log, "after")
        res.fuzz_wall_s = float(log.phase_wall_s.get("during", math.nan))
        res.checks["all_datagrams_sent"] = res.datagrams_sent >= count
        res.checks["stepped_after_fuzz"] = log.phase_steps["after"] >= steps_after
        res.checks["clean_exit"] = all(c == 0 for c in res.exit_codes.values())
        if from_stranger:
            _check_counted(res, run, target)
        if reference:
            _check_reference(res, log, start, max_wall_s)
    return res


@dataclass
class _Started:
    procs: _Procs
    dest: tuple[str, int]  # where the autopilot (this tool) sends
    forward_local: tuple[str, int]  # the link's forward socket (the sim's port without one)
    sim_summary: Path
    link_stats: Path | None


def _start_lockstep(procs: _Procs, wd: Path, tag: str, *, seed: int,
                    via_link: bool) -> _Started:
    ready = wd / f"sim-{tag}.ready"
    summary = wd / f"sim-{tag}.json"
    procs.spawn(f"sim-{tag}", _sim_args(seed, ready, extra=("--summary-json", str(summary))))
    sim_port = int(procs.wait_ready(f"sim-{tag}", ready)["port"])
    if not via_link:
        return _Started(procs, (_LOOPBACK, sim_port), (_LOOPBACK, sim_port), summary, None)
    lready = wd / f"link-{tag}.ready"
    stats = wd / f"link-{tag}.json"
    procs.spawn(f"link-{tag}", ["link", "--listen", f"udpin:{_LOOPBACK}:0",
                                "--forward", f"udpout:{_LOOPBACK}:{sim_port}",
                                "--mode", "lockstep", "--step-s", "0.01",
                                # no busy-poll: on 2 shared cores a spinning
                                # relay starves the sim and this driver
                                "--spin-us", "0", "--spin-after-us", "0",
                                "--ready-file", str(lready), "--stats-json", str(stats),
                                "--quiet"])
    info = procs.wait_ready(f"link-{tag}", lready)
    return _Started(procs, (_LOOPBACK, int(info["listen_port"])),
                    (_LOOPBACK, int(info["forward_local_port"])), summary, stats)


def _check_counted(res: PortFuzzResult, run: _Started, target: str) -> None:
    """Every hostile datagram from the foreign socket was counted as foreign, none used."""
    drops = res.udp_drops or 0
    try:
        if target == "link-forward":
            assert run.link_stats is not None
            counted = int(json.loads(run.link_stats.read_text())["shell"]
                          ["forward_foreign_drops"])
        else:
            counted = int(json.loads(run.sim_summary.read_text())["foreign_datagrams"])
    except (OSError, ValueError, KeyError) as exc:
        res.notes.append(f"no foreign count: {exc}")
        res.checks["foreign_datagrams_counted"] = False
        return
    res.checks["foreign_datagrams_counted"] = res.datagrams_sent - drops <= counted <= (
        res.datagrams_sent)
    if not res.checks["foreign_datagrams_counted"]:
        res.notes.append(f"{counted} counted as foreign of {res.datagrams_sent} sent "
                         f"({drops} kernel drops)")


def _check_reference(res: PortFuzzResult, log: _LockstepLog,
                     start: Callable[[str], _Started], max_wall_s: float) -> None:
    """The sensor stream of a clean run, compared with the fuzzed run's."""
    ref_res = PortFuzzResult(target=res.target, seed=res.seed)
    run = start("ref")
    try:
        ref, _ = _drive_lockstep(run.dest, steps_before=0, steps_after=0, fuzzer=None,
                                 count=0, burst=0, max_wall_s=max_wall_s, res=ref_res,
                                 ref_steps=len(log.payloads))
    finally:
        run.procs.stop_all()
    n = len(log.payloads)
    same = ref.payloads[:n] == log.payloads
    res.checks["sensor_stream_identical_to_reference"] = same and len(ref.payloads) >= n
    if not same:
        first = next(i for i, (a, b) in enumerate(zip(ref.payloads, log.payloads,
                                                      strict=False)) if a != b)
        res.notes.append(f"sensor stream differs from the reference at step {first}")


def _rate(log: _LockstepLog, phase: str) -> float:
    wall = log.phase_wall_s.get(phase, 0.0)
    return log.phase_steps[phase] / wall if wall > 0 else math.nan


def _sim_templates() -> list[bytes]:
    """Harmless frames for the sim port: stale actuator answers, a heartbeat."""
    c = MavCodec(system_id=1, component_id=1)
    cmd = HilCommand(stern_rad=0.3, prop_rpm=1500.0)
    return [c.encode(actuator_command_to_msg(cmd, time_usec=t)) for t in (0, 1, 2**63)] + [
        c.encode(c.mav.heartbeat_encode(12, 3, 0, 0, 3))]


def _autopilot_templates() -> list[bytes]:
    """Frames as the sim sends them (to mutate; the forward socket must drop them all)."""
    c = MavCodec(system_id=hil.SIM_SYSTEM_ID, component_id=hil.SIM_COMPONENT_ID)
    return [_forge_sensor_with(c, t, p) for t, p in ((0, 1013.25), (500_000, 1e30))] + [
        c.encode(c.mav.heartbeat_encode(18, 8, 0, 0, 0))]


_FORGER = MavCodec(system_id=hil.SIM_SYSTEM_ID, component_id=hil.SIM_COMPONENT_ID)
_FORGER_AP = MavCodec(system_id=1, component_id=1)


def _forge_sensor_with(codec: MavCodec, t_us: int, abs_pressure_hpa: float) -> bytes:
    return codec.encode(mavlink2.MAVLink_hil_sensor_message(
        t_us, 0.0, 0.0, -9.8, 0.0, 0.0, 0.0, 0.2, 0.0, 0.45, abs_pressure_hpa,
        0.0, 0.0, 10.0, 0x1FFF, 0))


def _forge_sensor(burst: int, t_us: int) -> bytes:
    """The issue's forgery at the link's forward port: a HIL_SENSOR from the sim's ids at
    the current sim time (or the next step, or 0.5 s), abs_pressure 1e30 hPa."""
    t = (t_us, t_us + 10_000, 500_000)[burst % 3]
    return _forge_sensor_with(_FORGER, t, 1e30)


def _forge_answer(burst: int, t_us: int) -> bytes:
    """A stranger's forgery at the sim: the answer to the current HIL_SENSOR with the
    planes full down, or (every other burst) a HEARTBEAT as the autopilot's system."""
    if burst % 2:
        return _FORGER_AP.encode(_FORGER_AP.mav.heartbeat_encode(12, 3, 0, 0, 4))
    cmd = HilCommand(stern_rad=0.35, prop_rpm=1500.0)
    return _FORGER_AP.encode(actuator_command_to_msg(cmd, time_usec=t_us))


# ----------------------------------------------------------------- autopilot-gcs run
class _Observer:
    """A well-behaved ground station (sysid 255) watching the vehicle."""

    def __init__(self, port: int) -> None:
        self.tr = UdpTransport(host=_LOOPBACK, port=0, peer=(_LOOPBACK, port))
        self.codec = MavCodec(system_id=255, component_id=190)
        self.heartbeats: list[tuple[float, int, bool]] = []  # wall, custom_mode, armed
        self.attitude: list[tuple[float, int]] = []  # wall, time_boot_ms
        self.params: dict[str, float] = {}
        self.param_count: int | None = None
        self._last_hb = -math.inf

    def service(self, until: float) -> None:
        while True:
            now = time.monotonic()
            if now - self._last_hb >= 0.25:
                self.tr.send(self.codec.encode(self.codec.mav.heartbeat_encode(6, 8, 0, 0, 4)))
                self._last_hb = now
            if now >= until:
                return
            got = self.tr.recv(min(0.01, until - now))
            if got is None:
                continue
            for msg in self.codec.feed(got[0]):
                self._take(msg, time.monotonic())

    def _take(self, msg: Any, now: float) -> None:
        if msg.get_srcSystem() != 1:
            return
        t = msg.get_type()
        if t == "HEARTBEAT" and msg.get_srcComponent() == 1:
            armed = bool(msg.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED)
            self.heartbeats.append((now, int(msg.custom_mode), armed))
        elif t == "ATTITUDE":
            self.attitude.append((now, int(msg.time_boot_ms)))
        elif t == "PARAM_VALUE":
            name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode()
            self.params[name] = float(msg.param_value)
            self.param_count = int(msg.param_count)

    def read_params(self, timeout_s: float = 5.0) -> dict[str, float]:
        self.params.clear()
        self.param_count = None
        self.tr.send(self.codec.encode(self.codec.mav.param_request_list_encode(1, 1)))
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            self.service(time.monotonic() + 0.05)
            if self.param_count is not None and len(self.params) >= self.param_count:
                break
        return dict(self.params)

    def sim_rate(self, t0: float, t1: float) -> float:
        """Sim seconds per wall second between wall times ``t0`` and ``t1`` (ATTITUDE stamps)."""
        pts = [(w, ms) for w, ms in self.attitude if t0 <= w <= t1]
        if len(pts) < 2 or pts[-1][0] <= pts[0][0]:
            return math.nan
        return (pts[-1][1] - pts[0][1]) / 1e3 / (pts[-1][0] - pts[0][0])

    def close(self) -> None:
        self.tr.close()


def fuzz_autopilot_gcs(*, count: int, seed: int, burst: int = 32, period_s: float = 0.001,
                       observe_s: float = 1.5, max_wall_s: float = 60.0,
                       workdir: Path | None = None) -> PortFuzzResult:
    """Fuzz the autopilot's ground-station port while the lockstep pair flies."""
    res = PortFuzzResult(target="autopilot-gcs", seed=seed, rate_name="sim_s_per_wall_s")
    fuzzer = DatagramFuzzer(FuzzConfig(seed=seed, victim_system=1, victim_component=1,
                                       exclude_msg_ids=_AUTOPILOT_EXCLUDE, pool_size=_POOL))
    with tempfile.TemporaryDirectory(prefix="fuzz-ports-") as tmp:
        wd = workdir or Path(tmp)
        procs = _Procs(wd)
        csv_path = wd / "autopilot.csv"
        obs: _Observer | None = None
        fz: UdpTransport | None = None
        try:
            procs.spawn("sim", _sim_args(seed, wd / "sim.ready"))
            sim_port = int(procs.wait_ready("sim", wd / "sim.ready")["port"])
            gcs_port = free_udp_port()
            procs.spawn("autopilot", [
                "autopilot", "--sim", f"udpout:{_LOOPBACK}:{sim_port}",
                "--gcs", f"udpin:{_LOOPBACK}:{gcs_port}", "--csv", str(csv_path),
                "--ready-file", str(wd / "autopilot.ready"), "--sim-timeout-s", "20"])
            procs.wait_ready("autopilot", wd / "autopilot.ready")
            obs = _Observer(gcs_port)
            t_a = time.monotonic()
            obs.service(t_a + observe_s)
            params_before = obs.read_params()
            t_b = time.monotonic()
            fz = UdpTransport(host=_LOOPBACK, port=0, peer=(_LOOPBACK, gcs_port))
            deadline = t_b + max_wall_s
            drops0 = udp_drops(gcs_port)
            while res.datagrams_sent < count and time.monotonic() < deadline:
                # Flow control: send only while the victim's receive queue is short, so
                # the loopback buffer is never the bottleneck (no kernel drops); the
                # victim's own decoding speed sets the pace.
                q = udp_queue(gcs_port)
                if q is not None and q[0] > _QUEUE_LIMIT_B:
                    obs.service(time.monotonic() + period_s)
                    continue
                _send_burst(fz, fuzzer, min(burst, count - res.datagrams_sent), res, gcs_port)
                obs.service(time.monotonic() + (0.0 if q is not None else period_s))
            t_c = time.monotonic()
            if res.datagrams_sent < count:
                res.notes.append(f"fuzz phase stopped by --max-wall-s={max_wall_s:g}")
            res.alive = procs.alive()
            drops1 = udp_drops(gcs_port)
            res.udp_drops = None if drops0 is None or drops1 is None else drops1 - drops0
            obs.service(time.monotonic() + observe_s)
            params_after = obs.read_params()
            t_d = time.monotonic()
            res.rate_before = obs.sim_rate(t_a, t_b)
            res.rate_during = obs.sim_rate(t_b, t_c)
            res.rate_after = obs.sim_rate(t_c, t_d)
            res.fuzz_wall_s = t_c - t_b
            hb_before = {(m, a) for w, m, a in obs.heartbeats if w < t_b}
            hb_all = {(m, a) for _, m, a in obs.heartbeats}
            res.checks["all_datagrams_sent"] = res.datagrams_sent >= count
            res.checks["heartbeats_during_and_after"] = any(w > t_c for w, _, _ in obs.heartbeats)
            res.checks["mode_and_armed_unchanged"] = len(hb_before) == 1 and hb_all == hb_before
            res.checks["params_read"] = bool(params_before) and len(params_before) == len(
                params_after)
            res.checks["params_unchanged"] = params_before == params_after
            if hb_all != hb_before:
                res.notes.append(f"heartbeat (mode, armed) before {sorted(hb_before)}, "
                                 f"seen {sorted(hb_all)}")
        finally:
            if fz is not None:
                fz.close()
            if obs is not None:
                obs.close()
            res.exit_codes.update(procs.stop_all())
        res.kinds = {k: v for k, v in fuzzer.counts.items() if v}
        res.checks["clean_exit"] = all(c == 0 for c in res.exit_codes.values())
        setpoints = _csv_column(csv_path, "setpoint_m")
        res.checks["depth_setpoint_unchanged"] = len(setpoints) > 10 and len(set(setpoints)) == 1
        if len(set(setpoints)) > 1:
            res.notes.append(f"depth setpoints seen: {sorted(set(setpoints))[:5]}")
    return res


def _csv_column(path: Path, name: str) -> list[str]:
    if not path.exists():
        return []
    with path.open(newline="") as fh:
        rows: Iterator[dict[str, str]] = csv.DictReader(fh)
        return [row[name] for row in rows if row.get(name) not in (None, "")]


def run_target(target: str, *, count: int, seed: int, max_wall_s: float,
               burst: int | None = None, foreign: bool = False) -> PortFuzzResult:
    """Run one target with the tool's defaults."""
    if target == "autopilot-gcs":
        return fuzz_autopilot_gcs(count=count, seed=seed, max_wall_s=max_wall_s,
                                  burst=32 if burst is None else burst)
    return fuzz_lockstep(target=target, count=count, seed=seed, max_wall_s=max_wall_s,
                         burst=50 if burst is None else burst, foreign=foreign)


def main(argv: Sequence[str] | None = None) -> int:
    """Command line: fuzz one or all targets; exit 0 if every run stayed alive and unchanged."""
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--target", choices=(*TARGETS, "all"), default="all",
                   help="which port to fuzz (default all)")
    p.add_argument("--count", type=int, default=100_000,
                   help="hostile datagrams per port (default 100000)")
    p.add_argument("--seed", type=int, default=1, help="fuzz seed (default 1)")
    p.add_argument("--burst", type=int, default=None,
                   help="datagrams per burst (default 50 per lockstep step; 32 per burst "
                        "for autopilot-gcs, paced by the victim's receive queue)")
    p.add_argument("--max-wall-s", type=float, default=600.0,
                   help="bound of each fuzz phase [wall s] (default 600)")
    p.add_argument("--foreign", action="store_true",
                   help="sim/link: one datagram per burst from a second socket (an intruder "
                        "on another port), to test that a port cannot be hijacked "
                        "(sim-foreign and link-forward send every datagram from one)")
    p.add_argument("--json", type=Path, default=None, help="write the results here (JSON)")
    args = p.parse_args(argv)
    if args.count < 1 or args.seed < 0 or not (args.max_wall_s > 0) or (
            args.burst is not None and args.burst < 1):
        print("fuzz_ports: --count and --burst must be >= 1, --seed >= 0, --max-wall-s > 0",
              file=sys.stderr)
        return 2
    targets = TARGETS if args.target == "all" else (args.target,)
    results: list[PortFuzzResult] = []
    try:
        for target in targets:
            res = run_target(target, count=args.count, seed=args.seed,
                             max_wall_s=args.max_wall_s, burst=args.burst,
                             foreign=args.foreign)
            print(res.line(), flush=True)
            for note in res.notes[:5]:
                print(f"  note: {note}")
            results.append(res)
    except (IpiMavError, OSError) as exc:
        print(f"fuzz_ports: {exc}", file=sys.stderr)
        return 1
    if args.json is not None:
        tmp = args.json.with_name(f".{args.json.name}.tmp")
        tmp.write_text(json.dumps([r.as_dict() for r in results], indent=2) + "\n")
        os.replace(tmp, args.json)
    return 0 if all(r.ok for r in results) else 1


if __name__ == "__main__":
    raise SystemExit(main())
