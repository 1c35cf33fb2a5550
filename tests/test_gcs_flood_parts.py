"""The pieces that keep the ground-station port up under a flood (issue 14 item 5), in memory.

* heartbeats found in the headers of datagrams over budget (``ipi_mav.gcs.intake``);
* one parameter-list transfer per client, paced (``ipi_mav.gcs.param_list``; ArduPilot's
  ``libraries/GCS_MAVLink/GCS_Param.cpp`` keeps one per channel and restarts it);
* STATUSTEXT limited, suppressed texts counted (``ipi_mav.gcs.textlimit``; ArduPilot's
  30-entry ``StatusTextQueue`` in ``libraries/GCS_MAVLink/GCS.h``, ``push_force`` and the
  5-s prune in ``GCS_Common.cpp``);
* the parameter file written once per interval under a PARAM_SET flood, the last value
  kept (``ipi_mav.gcs.persist``).

The same on real processes at 20 000 datagrams/s: ``tests/test_gcs_flood.py``.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from gcs_harness import M, of_type, ready_link

from ipi_mav.autopilot.modes import Mode
from ipi_mav.autopilot.params import PARAM_SPECS, ParamStore, load_param_file
from ipi_mav.errors import ConfigError
from ipi_mav.gcs.intake import IntakeBudget, heartbeat_sysids
from ipi_mav.gcs.param_list import ParamTransfers
from ipi_mav.gcs.persist import DebouncedSaver
from ipi_mav.gcs.textlimit import TextLimiter
from ipi_mav.mavlink.codec import MavCodec


def test_heartbeats_are_found_in_the_headers_of_v1_v2_signed_and_packed_datagrams() -> None:
    from ipi_mav.mavlink.signing import MavSigning, SigningConfig

    v2 = MavCodec(system_id=255, component_id=190)
    hb = M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, 8, 0, 0, 0, 3)
    other = M.MAVLink_param_request_list_message(1, 1)
    assert heartbeat_sysids(v2.encode(hb)) == [255]
    assert heartbeat_sysids(v2.encode(other)) == []
    # several frames in one datagram (a router): each header is read
    packed = v2.encode(other) + MavCodec(system_id=7, component_id=1).encode(hb)
    assert heartbeat_sysids(packed) == [7]
    signed = MavCodec(system_id=9, component_id=1, signing=MavSigning(
        SigningConfig.from_passphrase("a passphrase", link_id=1), now_unix_s=1.7e9))
    assert heartbeat_sysids(signed.encode(other) + signed.encode(hb)) == [9]
    v1 = M.MAVLink(None, srcSystem=42, srcComponent=1)  # MAVLink 1 framing
    v1.WIRE_PROTOCOL_VERSION = "1.0"
    frame_v1 = hb.pack(v1, force_mavlink1=True)
    assert frame_v1[0] == M.PROTOCOL_MARKER_V1 and heartbeat_sysids(frame_v1) == [42]
    assert heartbeat_sysids(b"") == [] and heartbeat_sysids(b"\xfd\x09garbage") == []


def test_garbage_over_budget_is_dropped_without_a_fault() -> None:
    """Empty, one-byte and truncated datagrams in the over-budget part (the fuzzer's)."""
    from ipi_mav.gcs.intake import Intake
    from ipi_mav.mavlink.datagram import MemoryTransport

    a, b = MemoryTransport.pair()
    intake = Intake(a, IntakeBudget(max_messages=1, backlog=0))
    hb = MavCodec(system_id=255, component_id=1).encode(
        M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, 8, 0, 0, 0, 3))
    for data in (b"x", b"", b"\xfd", b"\xfe\x01", hb[:5], b"\xfd" * 30, hb):
        b.send(data)
    taken, rest = intake.take(intake.drain())
    kept = intake.over_budget(rest, lambda sysid: sysid == 255)
    assert len(taken) == 1 and kept == [(hb, b.local_address)]
    assert intake.stats["dropped"] == 5 and intake.stats["late_heartbeats"] == 1
    with pytest.raises(ConfigError, match="max_messages"):
        IntakeBudget(max_messages=0)
    with pytest.raises(ConfigError, match="handle_s"):
        IntakeBudget(handle_s=0.0)


def test_one_param_list_transfer_per_client_a_repeat_neither_restarts_nor_duplicates() -> None:
    t = ParamTransfers(29, batch=10)
    assert t.request((255, 190))
    first = t.next_batch((255, 190))
    assert first == list(range(10))
    for _ in range(1000):  # a flood of repeats from the same client
        assert not t.request((255, 190))
    sent = list(first)
    for _ in range(10):
        sent += t.next_batch()
    # no restart: the transfer went on from index 10; one full cycle after the last
    # repeat, so every parameter was sent after it; never two transfers at once
    assert sent[10:13] == [10, 11, 12] and sorted(set(sent)) == list(range(29))
    assert len(sent) == 10 + 29 and t.active == 0
    assert t.stats == {"started": 1, "merged": 1000, "refused": 0, "completed": 1, "sent": 39}
    # one per client: another client gets its own, from index 0; no room: refused
    small = ParamTransfers(29, batch=5, max_clients=2)
    assert small.request((255, 190)) and small.request((254, 1))
    assert not small.request((200, 1)) and small.stats["refused"] == 1
    assert small.next_batch() == [0, 1, 2, 3, 4, 0, 1, 2, 3, 4]


def test_a_param_request_list_flood_costs_one_paced_transfer() -> None:
    link = ready_link()
    n = len(PARAM_SPECS)
    got = []
    for k in range(1000):  # 1000 requests over 0.5 s of ticks at 100 Hz, 20 per tick
        got += link.send(M.MAVLink_param_request_list_message(1, 1))
        if k % 20 == 19:
            got += link.tick(0.01 * (k // 20 + 1))
    for k in range(10):
        got += link.tick(1.0 + 0.01 * (k + 1))
    values = of_type(got, "PARAM_VALUE")
    # without the rule: 1000 x 29 = 29 000 PARAM_VALUE; with it one transfer, running on
    # while repeats keep coming (at most batch per tick: 10 per 10 ms) plus its last cycle
    assert {v.param_index for v in values} == set(range(n))
    assert len(values) <= 10 * 60
    assert link.core.param_transfers.active == 0


def test_statustext_is_rate_limited_and_the_suppressed_counted() -> None:
    link = ready_link()
    limiter = TextLimiter()  # 10/s, bursts of 20, queue 30, 5 s
    sent_texts = 0
    for k in range(3000):  # 1 000 mode changes/s for 3 s (wall = sim here)
        now = k / 1000.0
        mode = Mode.POSHOLD if k % 2 else Mode.ALT_HOLD
        out = link.send(M.MAVLink_set_mode_message(1, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                                   int(mode)), now)
        sent_texts += len(of_type(limiter.filter(out, now), "STATUSTEXT"))
    unlimited = limiter.stats["sent"] + limiter.stats["suppressed"] + limiter.waiting
    assert unlimited >= 2_900  # what would have gone out (one "Mode X" per change)
    assert sent_texts == limiter.stats["sent"] <= 20 + 10 * 3 + 1
    assert limiter.stats["suppressed"] >= unlimited - (20 + 10 * 3 + 1) - 30  # queue: 30
    # a quiet vehicle sees no difference: a burst goes out at once and in order
    quiet = TextLimiter()
    burst = [M.MAVLink_statustext_message(M.MAV_SEVERITY_INFO, f"t{i}".encode(), 0, 0)
             for i in range(20)]
    assert [m.text for m in quiet.filter(burst, 0.0)] == [f"t{i}" for i in range(20)]
    # ... and a failsafe text is never held behind a flood of others
    crit = M.MAVLink_statustext_message(M.MAV_SEVERITY_CRITICAL, b"GCS Failsafe", 0, 0)
    assert crit in quiet.filter([*burst, crit], 0.1)
    # queued texts older than 5 s are dropped, counted
    quiet.filter([], 100.0)
    assert quiet.waiting == 0 and quiet.stats["suppressed"] >= 1


def test_a_param_set_flood_writes_the_file_once_per_interval_and_the_last_value(
        tmp_path: Path) -> None:
    path = tmp_path / "vehicle.parm"
    store = ParamStore(path=path)
    saver = DebouncedSaver(store, interval_s=1.0)
    assert store.set("PILOT_SPEED_UP", 60).accepted  # quiet: written at once, as before
    assert load_param_file(path)["PILOT_SPEED_UP"] == 60
    saver.poll(0.0)
    values = [100 + k % 300 for k in range(5000)]
    for k, v in enumerate(values):  # 5 000 sets in 2.5 s of wall time
        assert store.set("PILOT_SPEED_UP", v).accepted
        saver.poll(k / 2000.0)
    assert store.saves <= 1 + 3  # (once at the start, then at most once per second)
    saver.poll(10.0)  # the hold ends: the last value is on disk
    assert load_param_file(path)["PILOT_SPEED_UP"] == values[-1]
    saver.poll(20.0)
    assert not store.hold_saves  # quiet again: the next change is written at once
    assert store.set("PILOT_SPEED_UP", 55).accepted
    assert load_param_file(path)["PILOT_SPEED_UP"] == 55
    saver.poll(20.1)
    assert store.set("PILOT_SPEED_UP", 45).accepted  # held ...
    assert load_param_file(path)["PILOT_SPEED_UP"] == 55
    saver.poll(20.2, final=True)  # ... and written at exit
    assert load_param_file(path)["PILOT_SPEED_UP"] == 45
    with pytest.raises(ConfigError, match="save_interval_s"):
        DebouncedSaver(store, interval_s=0.0)
