"""MavCodec: MAVLink 2 round trips, several messages per datagram, garbage never raises."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ipi_mav.errors import ConfigError
from ipi_mav.mavlink.codec import MavCodec, mavlink2


def _sensor(codec: MavCodec, time_usec: int = 1_234_567) -> mavlink2.MAVLink_message:
    return codec.mav.hil_sensor_encode(
        time_usec, 0.1, -0.2, 9.81, 0.01, -0.02, 0.03, 0.0, 0.0, 0.0,
        1013.25 + 1005.0, 0.0, 0.0, 12.5, 0x1E3F, 0,
    )


def test_round_trip_is_mavlink2_with_our_ids() -> None:
    tx = MavCodec(system_id=7, component_id=42)
    rx = MavCodec(system_id=1, component_id=1)
    data = tx.encode(_sensor(tx))
    assert data[0] == 0xFD  # MAVLink 2 magic on the wire
    (msg,) = rx.feed(data)
    assert msg.get_type() == "HIL_SENSOR"
    assert msg.get_srcSystem() == 7 and msg.get_srcComponent() == 42
    assert msg.time_usec == 1_234_567
    assert msg.abs_pressure == pytest.approx(2018.25, rel=1e-7)  # float32 on the wire
    assert msg.fields_updated == 0x1E3F
    assert rx.stats.fast_path == 1 and rx.stats.messages_in == 1 and rx.stats.bad_bytes == 0


def test_actuator_controls_round_trip_keeps_all_16_controls() -> None:
    tx = MavCodec(system_id=1, component_id=1)
    rx = MavCodec(system_id=1, component_id=1)
    controls = [(-1.0) ** i * i / 16.0 for i in range(16)]
    (msg,) = rx.feed(tx.encode(tx.mav.hil_actuator_controls_encode(99, controls, 129, 1)))
    assert msg.get_type() == "HIL_ACTUATOR_CONTROLS"
    np.testing.assert_allclose(msg.controls, controls, rtol=1e-7)
    assert (msg.time_usec, msg.mode, msg.flags) == (99, 129, 1)


def test_sequence_numbers_increment_and_wrap() -> None:
    tx = MavCodec(system_id=1, component_id=1)
    rx = MavCodec(system_id=2, component_id=1)
    seqs = [rx.feed(tx.encode(tx.mav.heartbeat_encode(18, 8, 0, 0, 4)))[0].get_seq()
            for _ in range(300)]
    assert seqs[:3] == [0, 1, 2]
    assert seqs[255] == 255 and seqs[256] == 0


def test_several_messages_in_one_datagram_in_order() -> None:
    tx = MavCodec(system_id=1, component_id=1)
    rx = MavCodec(system_id=2, component_id=1)
    data = b"".join(tx.encode(_sensor(tx, time_usec=t)) for t in (10, 20, 30))
    msgs = rx.feed(data)
    assert [m.time_usec for m in msgs] == [10, 20, 30]
    assert rx.stats.fast_path == 0 and rx.stats.bad_bytes == 0


def test_garbage_around_frames_is_counted_and_valid_frames_survive() -> None:
    tx = MavCodec(system_id=1, component_id=1)
    rx = MavCodec(system_id=2, component_id=1)
    frame = tx.encode(_sensor(tx))
    msgs = rx.feed(b"\x00\x01garbage" + frame + b"\x11\x22")
    assert [m.get_type() for m in msgs] == ["HIL_SENSOR"]
    assert rx.stats.bad_bytes == 11


def test_bad_crc_is_rejected_and_counted() -> None:
    tx = MavCodec(system_id=1, component_id=1)
    rx = MavCodec(system_id=2, component_id=1)
    frame = bytearray(tx.encode(_sensor(tx)))
    frame[20] ^= 0x40  # flip a payload bit
    assert rx.feed(bytes(frame)) == []
    assert rx.stats.bad_frames == 1 and rx.stats.messages_in == 0


def test_truncated_frame_does_not_leak_into_the_next_datagram() -> None:
    tx = MavCodec(system_id=1, component_id=1)
    rx = MavCodec(system_id=2, component_id=1)
    frame = tx.encode(_sensor(tx))
    assert rx.feed(frame[:30]) == []
    assert rx.stats.bad_bytes == 30
    # The rest of the frame alone is garbage, not a completion of the first half.
    assert rx.feed(frame[30:]) == []
    (msg,) = rx.feed(frame)
    assert msg.get_type() == "HIL_SENSOR"


def test_mavlink1_frames_are_accepted() -> None:
    tx = MavCodec(system_id=3, component_id=1)
    rx = MavCodec(system_id=2, component_id=1)
    data = tx.mav.heartbeat_encode(18, 8, 0, 0, 4).pack(tx.mav, force_mavlink1=True)
    assert data[0] == 0xFE
    (msg,) = rx.feed(data)
    assert msg.get_type() == "HEARTBEAT" and msg.get_srcSystem() == 3


def test_random_bytes_never_raise() -> None:
    rng = np.random.default_rng(20260101)
    tx = MavCodec(system_id=1, component_id=1)
    rx = MavCodec(system_id=2, component_id=1)
    frame = tx.encode(_sensor(tx))
    total = 0
    for i in range(3000):
        n = int(rng.integers(0, 300))
        junk = rng.integers(0, 256, size=n, dtype=np.uint8).tobytes()
        if i % 3 == 0:  # plausible headers: MAVLink 2 magic, then chaos
            junk = b"\xfd" + junk
        elif i % 3 == 1:  # a real frame with random bytes corrupted
            arr = bytearray(frame)
            for _ in range(int(rng.integers(1, 4))):
                arr[int(rng.integers(0, len(arr)))] = int(rng.integers(0, 256))
            junk = bytes(arr)
        total += len(rx.feed(junk))
    # Only undamaged frames (a corrupted byte may have been rewritten with itself) decode.
    assert total <= 1000
    assert rx.stats.bad_bytes > 0 and rx.stats.bad_frames > 0
    (msg,) = rx.feed(frame)  # the codec still works after all that
    assert msg.get_type() == "HIL_SENSOR"


def test_nan_floats_survive_the_codec() -> None:
    # Rejecting NaN is the application's job (hil.py), not the codec's.
    tx = MavCodec(system_id=1, component_id=1)
    rx = MavCodec(system_id=2, component_id=1)
    (msg,) = rx.feed(tx.encode(tx.mav.hil_actuator_controls_encode(1, [math.nan] * 16, 0, 1)))
    assert math.isnan(msg.controls[0])


def test_signing_hook_is_called_with_the_mavlink_object() -> None:
    seen: list[object] = []

    class Hook:
        def configure(self, mav: mavlink2.MAVLink) -> None:
            seen.append(mav)

    codec = MavCodec(system_id=1, component_id=1, signing=Hook())
    assert seen == [codec.mav]


@pytest.mark.parametrize(("sysid", "compid"), [(0, 1), (256, 1), (1, -1), (1, 256)])
def test_bad_ids_raise_config_error(sysid: int, compid: int) -> None:
    with pytest.raises(ConfigError, match="_id="):
        MavCodec(system_id=sysid, component_id=compid)


def test_oversize_datagram_is_refused_unparsed_and_counted() -> None:
    from ipi_mav.mavlink.codec import MAX_DATAGRAM_BYTES

    tx = MavCodec(system_id=1, component_id=1)
    rx = MavCodec(system_id=255, component_id=190)
    frame = tx.encode(tx.mav.heartbeat_encode(12, 3, 0, 0, 3))
    # a valid frame buried after 64 KiB of zeros: refused whole, cost bounded
    assert rx.feed(bytes(65_000) + frame) == []
    assert rx.stats.oversize_datagrams == 1
    assert rx.stats.bad_bytes == 65_000 + len(frame)
    # a datagram at the cap with leading garbage still yields its frame
    data = bytes(MAX_DATAGRAM_BYTES - len(frame)) + frame
    assert [m.get_type() for m in rx.feed(data)] == ["HEARTBEAT"]
    assert rx.stats.bad_bytes == 65_000 + len(frame) + MAX_DATAGRAM_BYTES - len(frame)
