"""The simulator link authenticated by its peer (issue 14 items 2 and 3), on real processes.

The attacks of the issue, reproduced against ``ipi-mav sim``, ``autopilot`` and ``link``
started on free loopback ports (:class:`ipi_mav.experiments.processes.SitlProcesses`):

* one forged HIL_SENSOR (``time_usec`` 0.5 s, ``abs_pressure`` 1e30 hPa) from a foreign
  socket at the autopilot's simulator socket: no sim reset, no depth trip, the CSV the
  same as without it;
* a burst of forged frames at the link emulator's forward socket: no sim reset, the
  actuators (the whole CSV) the same;
* the sim stopped (SIGSTOP) for 1.5 s while a stranger on the same host sends valid
  frames as the autopilot's system (a HEARTBEAT first: the restart sign): the real
  autopilot keeps the sim, the stranger gets nothing.

Lockstep runs are bit-reproducible for a seed, so "unaffected" is checked as the strong
thing: the run's CSV, tlog and truth are byte-identical to a run without the attack.
The in-memory rules are in ``tests/test_sim_program.py`` and ``tests/test_link_program.py``
(the latch) and below (the autopilot's drop and its STATUSTEXT).
"""

from __future__ import annotations

import hashlib
import json
import os
import signal
import time
from pathlib import Path
from typing import Any

import pytest
from gcs_harness import GcsLink
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from ipi_mav.autopilot.core import AutopilotCore
from ipi_mav.autopilot.program import AutopilotProgram
from ipi_mav.autopilot.schedule import parse_depth_steps
from ipi_mav.experiments.processes import SitlProcesses
from ipi_mav.experiments.specs import LinkSpec, RunSpec
from ipi_mav.mavlink import hil
from ipi_mav.mavlink.codec import MavCodec
from ipi_mav.mavlink.transport import UdpTransport

_LOOPBACK = "127.0.0.1"
_FILES = ("run.csv", "run.tlog", "truth.csv")


def _forged_sensor(codec: MavCodec, *, time_usec: int = 500_000,
                   abs_pressure_hpa: float = 1e30) -> bytes:
    """The issue's datagram: a well-formed HIL_SENSOR from the sim's ids, absurd values."""
    return codec.encode(mavlink2.MAVLink_hil_sensor_message(
        time_usec, 0.0, 0.0, -9.8, 0.0, 0.0, 0.0, 0.2, 0.0, 0.45, abs_pressure_hpa,
        0.0, 0.0, 10.0, 0x1FFF, 0))


# ------------------------------------------------------------------ in memory: the autopilot
def test_the_autopilot_drops_a_foreign_sensor_counts_it_and_says_so_once() -> None:
    """In memory, the STATUSTEXT through a ground-station core and MAVLink bytes."""
    sim_at, stranger = ("sim.in-memory", 0), ("stranger.in-memory", 0)
    core = AutopilotCore(schedule=parse_depth_steps("0:20"))
    gcs = GcsLink(state=core.state)
    prog = AutopilotProgram(core, sim_address=sim_at)
    sim = MavCodec(system_id=hil.SIM_SYSTEM_ID, component_id=hil.SIM_COMPONENT_ID)

    def texts(now_s: float) -> list[str]:
        msgs = [m for m in gcs.tick(now_s) if m.get_type() == "STATUSTEXT"]
        return ["".join(m.text for m in msgs if "foreign" in m.text or m.chunk_seq)]

    prog.on_idle(0.0)  # the opening hello
    assert len(prog.on_datagram(_forged_sensor(sim, time_usec=0, abs_pressure_hpa=2000.0),
                                sim_at, 0.01).datagrams) == 1  # the simulator's: answered
    prog.after_send(0.01)
    for i in range(5):
        out = prog.on_datagram(_forged_sensor(sim), stranger, 0.02 + 0.001 * i)
        assert out.datagrams == []
        prog.after_send(0.02 + 0.001 * i)
    assert prog.stats.foreign_datagrams == 5
    assert core.stats.sim_resets == 0 and core.sim_time_us == 0
    assert texts(0.1) == ["foreign sim datagram from stranger.in-memory:0 dropped"]
    assert texts(0.2) == [""]  # said once
    prog.on_datagram(_forged_sensor(sim), stranger, 11.0)  # 10 s on: said again, with the count
    assert texts(11.0) == ["foreign sim datagram from stranger.in-memory:0 dropped (6 so far)"]
    assert prog.stats_report()["foreign_datagrams"] == 6


# ------------------------------------------------------------------ processes
def _spec(*, link: LinkSpec | None = None, duration_s: float = 20.0) -> RunSpec:
    return RunSpec(schedule=parse_depth_steps("0:20,5:23"), duration_s=duration_s, seed=11,
                   link=link)


def _digests(work: Path) -> dict[str, str]:
    return {name: hashlib.sha256((work / name).read_bytes()).hexdigest() for name in _FILES}


def _stats(work: Path, name: str) -> dict[str, Any]:
    data: dict[str, Any] = json.loads((work / name).read_text())
    return data


def _plain(tmp: Path, spec: RunSpec) -> Path:
    work = tmp / "plain"
    with SitlProcesses(spec, work, duration_s=spec.duration_s) as procs:
        procs.wait_autopilot(120.0)
        procs.wait_sim(10.0)
    return work


def _flood_until_done(procs: SitlProcesses, attacker: UdpTransport, frames: list[bytes], *,
                      max_s: float = 60.0) -> int:
    """Send ``frames`` round-robin (a 1 ms gap) until the autopilot exits; return the count."""
    assert procs.autopilot is not None
    sent = 0
    deadline = time.monotonic() + max_s
    while procs.autopilot.poll() is None and time.monotonic() < deadline:
        attacker.send(frames[sent % len(frames)])
        sent += 1
        time.sleep(0.001)
    return sent


@pytest.mark.integration
def test_a_forged_sensor_from_a_foreign_socket_changes_nothing(tmp_path: Path) -> None:
    """Issue 14 item 2: the forged HIL_SENSOR at the autopilot's simulator socket."""
    spec = _spec()
    plain = _plain(tmp_path, spec)
    work = tmp_path / "attacked"
    forged = _forged_sensor(MavCodec(system_id=hil.SIM_SYSTEM_ID,
                                     component_id=hil.SIM_COMPONENT_ID))
    with SitlProcesses(spec, work, duration_s=spec.duration_s) as procs:
        target = (_LOOPBACK, int(procs.autopilot_ready["local_port"]))
        with UdpTransport(host=_LOOPBACK, port=0, peer=target) as attacker:
            sent = _flood_until_done(procs, attacker, [forged])
        procs.wait_autopilot(120.0)
        procs.wait_sim(10.0)
    ap = _stats(work, "autopilot.json")
    print(f"forged HIL_SENSOR at the autopilot: {sent} sent, {ap['foreign_datagrams']} "
          f"dropped, sim resets {ap['core']['sim_resets']}")
    assert sent >= 1 and 1 <= ap["foreign_datagrams"] <= sent
    assert ap["core"]["sim_resets"] == 0
    assert ap["failsafe"]["rejected_samples"] == 0  # no forged sample reached the gate
    assert ap["stop_reason"] == "duration reached" and ap["sensor_messages"] == 2001
    assert _digests(work) == _digests(plain)  # depth, planes, truth: as if nobody had sent


@pytest.mark.integration
def test_forged_frames_at_the_links_forward_port_reach_nobody(tmp_path: Path) -> None:
    """Issue 14 item 2: a burst of forged frames at the link emulator's forward socket."""
    spec = _spec(link=LinkSpec(delay_s=0.02))
    plain = _plain(tmp_path, spec)
    work = tmp_path / "attacked"
    sim = MavCodec(system_id=hil.SIM_SYSTEM_ID, component_id=hil.SIM_COMPONENT_ID)
    frames = [_forged_sensor(sim, time_usec=t, abs_pressure_hpa=p)
              for t, p in ((500_000, 1e30), (0, 1013.25), (10**12, 5e3), (7, -1.0))]
    frames.append(sim.encode(sim.mav.heartbeat_encode(18, 8, 0, 0, 0)))
    with SitlProcesses(spec, work, duration_s=spec.duration_s) as procs:
        target = (_LOOPBACK, int(procs.link_ready["forward_local_port"]))
        with UdpTransport(host=_LOOPBACK, port=0, peer=target) as attacker:
            for i in range(500):  # the burst, at once
                attacker.send(frames[i % len(frames)])
            sent = 500 + _flood_until_done(procs, attacker, frames)
        procs.wait_autopilot(120.0)
        procs.wait_sim(10.0)
        procs.stop()
        link = procs.link_stats()
    ap = _stats(work, "autopilot.json")
    assert ap["core"]["sim_resets"] == 0 and ap["sensor_messages"] == 2001
    assert ap["foreign_datagrams"] == 0  # nothing reached the autopilot's socket from it
    assert link is not None
    shell = link["shell"]
    print(f"forged frames at the link's forward socket: {sent} sent, "
          f"{shell['forward_foreign_drops']} dropped, sim resets {ap['core']['sim_resets']}")
    assert 500 <= shell["forward_foreign_drops"] <= sent
    assert shell["foreign_drops"] == 0 and shell["client_changes"] == 0
    assert _digests(work) == _digests(plain)


@pytest.mark.integration
def test_a_stalled_sim_keeps_its_autopilot_and_a_stranger_gets_nothing(tmp_path: Path) -> None:
    """Issue 14 item 3: SIGSTOP of the sim for 1.5 s; a stranger on the same host sends
    valid frames as system 1 (HEARTBEAT first, then answers) during the stall and after."""
    spec = _spec(duration_s=60.0)
    plain = _plain(tmp_path, spec)
    work = tmp_path / "attacked"
    ap_codec = MavCodec(system_id=1, component_id=1)
    frames = [ap_codec.encode(ap_codec.mav.heartbeat_encode(12, 3, 0, 0, 4))]
    frames += [ap_codec.encode(hil.actuator_command_to_msg(
        hil.HilCommand(stern_rad=-0.3, prop_rpm=1500.0), time_usec=10_000 * k))
        for k in range(0, 6000, 7)]
    with SitlProcesses(spec, work, duration_s=spec.duration_s) as procs:
        assert procs.sim is not None
        target = (_LOOPBACK, procs.sim_port)
        with UdpTransport(host=_LOOPBACK, port=0, peer=target) as stranger:
            time.sleep(0.1)  # into the flight
            os.kill(procs.sim.pid, signal.SIGSTOP)
            try:
                t_cont = time.monotonic() + 1.5  # > the 1 s silence and lockstep timeout
                sent = 0
                while time.monotonic() < t_cont:
                    stranger.send(frames[sent % len(frames)])
                    sent += 1
                    time.sleep(0.005)
            finally:
                os.kill(procs.sim.pid, signal.SIGCONT)
            sent += _flood_until_done(procs, stranger, frames)
            received = stranger.recv_all()
        procs.wait_autopilot(120.0)
        procs.wait_sim(10.0)
    assert received == []  # the stranger got nothing
    sim, ap = _stats(work, "sim.json"), _stats(work, "autopilot.json")
    print(f"sim stopped 1.5 s: stranger sent {sent} (received {len(received)}), sim refused "
          f"{sim['foreign_datagrams']}, stalls {sim['stalls']}, peers adopted "
          f"{sim['peers_adopted']}, longest sensor gap {ap['sensor_interval_us']['max']:.0f} us")
    assert ap["sensor_interval_us"]["max"] > 1.0e6  # the stall was mid-flight
    assert sim["stalls"] >= 1 and sim["peers_adopted"] == 1
    assert sim["foreign_datagrams"] >= 1
    assert ap["stop_reason"] == "duration reached" and ap["core"]["sim_resets"] == 0
    assert _digests(work) == _digests(plain)  # the real autopilot flew the whole run
