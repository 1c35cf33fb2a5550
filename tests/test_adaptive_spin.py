"""The adaptive busy-poll (ipi_mav.mavlink.spin), its transport hook and the placement cache."""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import pytest

from ipi_mav.errors import ConfigError
from ipi_mav.mavlink.spin import AdaptiveSpin
from ipi_mav.mavlink.transport import UdpTransport
from ipi_mav.placement import host_key, host_placement


def test_window_learned_from_the_waits_and_bounded() -> None:
    spin = AdaptiveSpin(0.0004, epoch=10, margin=1.5, pad_s=0.0, quantile=0.9,
                        host_busy=lambda: False)
    assert spin.window_s == 0.0  # the first epoch only measures
    for _ in range(10):
        spin.missed(0.0, 0.00002)
    assert spin.window_s == pytest.approx(0.00003)
    for _ in range(10):
        spin.caught(0.00002)
    assert spin.window_s == pytest.approx(0.00003)
    assert spin.epochs == 2 and spin.epochs_spinning == 1
    for _ in range(10):
        spin.missed(0.0, 0.001)  # the answer comes much later than the bound
    assert spin.window_s == 0.0  # not worth spinning for: paused


def test_failed_probe_cut_short_and_back_off_doubles() -> None:
    spin = AdaptiveSpin(0.0004, epoch=10, min_hit_ratio=0.6, host_busy=lambda: False)
    for _ in range(10):
        spin.missed(0.0, 0.0001)  # measuring epoch
    assert spin.window_s > 0.0
    for _ in range(5):  # spins that never catch (the peer shares the CPU)
        spin.missed(spin.window_s, 0.0002)
    assert spin.window_s == 0.0  # cut short after 4 misses (> 0.4 x 10)
    assert spin.epochs == 2
    for _ in range(10):  # one epoch paused, then probe again
        spin.missed(0.0, 0.0001)
    assert spin.window_s > 0.0
    for _ in range(5):
        spin.missed(spin.window_s, 0.0002)
    assert spin.window_s == 0.0
    for _ in range(10):  # now two epochs of pause
        spin.missed(0.0, 0.0001)
    assert spin.window_s == 0.0
    for _ in range(10):
        spin.missed(0.0, 0.0001)
    assert spin.window_s > 0.0


def test_no_spin_while_the_host_has_no_idle_cpu() -> None:
    spin = AdaptiveSpin(0.0004, epoch=8, host_busy=lambda: True)
    for _ in range(64):
        spin.missed(0.0, 0.00005)  # answers that a spin would catch
    assert spin.window_s == 0.0 and spin.epochs_spinning == 0


def test_timeouts_stop_the_spin() -> None:
    spin = AdaptiveSpin(0.0004, epoch=8)
    for _ in range(16):
        spin.missed(0.0, math.inf)
    assert spin.window_s == 0.0


def test_bad_bound_refused() -> None:
    with pytest.raises(ConfigError):
        AdaptiveSpin(0.0)
    with pytest.raises(ConfigError):
        AdaptiveSpin(0.02)


def test_transport_adaptive_recv_delivers_and_times_out() -> None:
    spin = AdaptiveSpin(0.0004, epoch=8)
    with UdpTransport(adaptive_spin=spin) as a, UdpTransport(peer=a.local_address) as b:
        assert a.recv(0.002) is None  # nothing: the wait is recorded as a timeout
        b.send(b"one")
        got = a.recv(1.0)
        assert got is not None and got[0] == b"one"
        t0 = time.perf_counter()
        assert a.recv(0.01) is None
        assert time.perf_counter() - t0 >= 0.009
    assert spin.window_s == 0.0  # still measuring (first epoch)


def test_placement_forced_and_cached(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("IPI_MAV_PLACEMENT", "split")
    assert host_placement(path=tmp_path / "p.json")["placement"] == "split"
    monkeypatch.setenv("IPI_MAV_PLACEMENT", "sideways")
    with pytest.raises(ConfigError, match="IPI_MAV_PLACEMENT"):
        host_placement(path=tmp_path / "p.json")
    monkeypatch.delenv("IPI_MAV_PLACEMENT")
    cache = tmp_path / "p.json"
    cache.write_text(json.dumps({"placement": "shared", "host": host_key(),
                                 "cycle_us": {"shared": 1.0, "split": 2.0}}))
    got = host_placement(path=cache)
    assert got["placement"] == "shared" and got["source"].startswith("cache")
