"""The codec under 100 000 seeded hostile datagrams: never raises, counts every byte."""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterator

import pytest

from ipi_mav.errors import ConfigError
from ipi_mav.mavlink.codec import MavCodec, mavlink2
from ipi_mav.mavlink.fuzz import (
    FUZZ_KINDS,
    MAX_UDP_PAYLOAD,
    DatagramFuzzer,
    FuzzConfig,
    FuzzDatagram,
)
from ipi_mav.mavlink.signing import MavSigning, SigningConfig

N_FUZZ = 100_000
GENUINE_EVERY = 16  # one genuine frame after every 16 hostile datagrams
VICTIM = (1, 1)
GENUINE_IDS = (42, 200)  # sender ids of the genuine interleaved frames (not used by the fuzzer)
KEY = bytes(range(101, 133))
NOW_S = 1_800_000_000.0


def _addressed_to_victim(msg: mavlink2.MAVLink_message) -> bool:
    sysid = getattr(msg, "target_system", None)
    if sysid is None and msg.get_type() == "MANUAL_CONTROL":
        sysid = msg.target
    comp = getattr(msg, "target_component", None)
    return (sysid in (0, VICTIM[0]) if sysid is not None else True) and (
        comp is None or comp in (0, VICTIM[1]))


def _has_target(msg: mavlink2.MAVLink_message) -> bool:
    names = msg.get_fieldnames()
    return "target_system" in names or "target_component" in names or (
        msg.get_type() == "MANUAL_CONTROL")


def _interleaved(fuzzer: DatagramFuzzer, count: int,
                 genuine: MavCodec) -> Iterator[tuple[FuzzDatagram, int | None]]:
    """Hostile datagrams with a genuine HIL_SENSOR (time_usec = k) after every GENUINE_EVERY."""
    k = 0
    for i, d in enumerate(fuzzer.take(count)):
        yield d, None
        if i % GENUINE_EVERY == GENUINE_EVERY - 1:
            k += 1
            msg = genuine.mav.hil_sensor_encode(k, 0, 0, 9.81, 0, 0, 0, 0, 0, 0, 1113.25, 0, 0,
                                                12.0, 0x1FFF, 0)
            yield FuzzDatagram("genuine", genuine.encode(msg)), k


def test_codec_survives_100k_fuzz_datagrams_counts_every_byte_and_keeps_valid_frames() -> None:
    fuzzer = DatagramFuzzer(FuzzConfig(seed=20_261_213, victim_system=VICTIM[0],
                                       victim_component=VICTIM[1]))
    tx = MavCodec(system_id=GENUINE_IDS[0], component_id=GENUINE_IDS[1])
    rx = MavCodec(system_id=VICTIM[0], component_id=VICTIM[1])
    st = rx.stats
    n_data = n_bytes = n_msgs = 0
    genuine_sent: list[int] = []
    genuine_got: list[int] = []
    leaked: Counter[str] = Counter()
    decoded_by_kind: Counter[str] = Counter()
    for d, k in _interleaved(fuzzer, N_FUZZ, tx):
        bad0, unk0 = st.bad_bytes, st.unknown_messages
        msgs = rx.feed(d.data)  # must never raise
        n_data += 1
        n_bytes += len(d.data)
        n_msgs += len(msgs)
        if st.unknown_messages == unk0:  # conservation: every byte decoded or counted bad
            used = sum(len(m.get_msgbuf()) for m in msgs)
            assert st.bad_bytes - bad0 + used == len(d.data), (d.kind, d.data[:16].hex())
        if k is not None:
            genuine_sent.append(k)
        for m in msgs:
            if (m.get_srcSystem(), m.get_srcComponent()) == GENUINE_IDS:
                genuine_got.append(int(m.time_usec))
                continue
            decoded_by_kind[d.kind] += 1
            if _has_target(m) and _addressed_to_victim(m):
                leaked[f"{d.kind}:{m.get_type()}"] += 1
        # the kinds keep their promises
        if d.kind == "empty":
            assert d.data == b"" and msgs == []
        elif d.kind == "huge":
            assert len(d.data) == MAX_UDP_PAYLOAD
        elif d.kind == "oversize":
            assert 280 < len(d.data) <= 2048
        elif d.kind == "crc_valid_unknown":
            assert msgs == [] and st.unknown_messages == unk0 + 1
        elif d.kind in ("crc_valid_known", "wrong_target", "bad_signature"):
            assert len(msgs) == 1, d.kind  # valid CRC: they reach the decoder (no key here)
    assert n_data == N_FUZZ + N_FUZZ // GENUINE_EVERY
    assert (st.datagrams_in, st.bytes_in, st.messages_in) == (n_data, n_bytes, n_msgs)
    assert genuine_got == genuine_sent  # every genuine frame decoded, in order, none invented
    assert not leaked, f"fuzz frames addressed to the victim: {leaked.most_common(5)}"
    assert all(fuzzer.counts[k] > 0 for k in FUZZ_KINDS), fuzzer.counts
    assert sum(fuzzer.counts.values()) == N_FUZZ
    # the hostile stream exercised every stage of the parser
    assert st.bad_frames > 10_000 and st.unknown_messages > 5_000 and st.bad_bytes > 1_000_000
    assert decoded_by_kind["crc_valid_known"] > 10_000 and decoded_by_kind["wrong_target"] > 5_000


def test_signed_codec_under_fuzz_accepts_every_genuine_frame_and_no_forgery() -> None:
    cfg = SigningConfig(secret_key=KEY)
    gcs_ids = (255, 190)
    fuzzer = DatagramFuzzer(FuzzConfig(seed=7, gcs_system=gcs_ids[0], gcs_component=gcs_ids[1],
                                       forge_targeted=True))
    gcs = MavCodec(system_id=gcs_ids[0], component_id=gcs_ids[1],
                   signing=MavSigning(cfg, now_unix_s=NOW_S))
    hook = MavSigning(cfg, now_unix_s=NOW_S)
    rx = MavCodec(system_id=VICTIM[0], component_id=VICTIM[1], signing=hook)
    sent = got = 0
    for i, d in enumerate(fuzzer.take(20_000)):
        for m in rx.feed(d.data):
            # only the documented unsigned exceptions may come through unauthenticated
            assert m.get_type() in ("RADIO_STATUS", "RADIO"), (d.kind, m.get_type())
        if i % 8 == 7:  # the real GCS keeps talking, signed, through the forgeries
            sent += 1
            msgs = rx.feed(gcs.encode(gcs.mav.command_long_encode(1, 1, 511, 0, 30, 1e6,
                                                                  0, 0, 0, 0, 0)))
            assert [m.get_type() for m in msgs] == ["COMMAND_LONG"], (i, hook.stats)
            assert msgs[0]._signed is True
            got += 1
    assert got == sent == 2_500
    s = hook.stats
    assert s.good == sent and s.bad_signature >= fuzzer.counts["bad_signature"]
    assert s.unsigned_refused > 5_000
    assert set(hook.stream_timestamps) == {(255, 190, 0)}  # only the genuine stream exists


def test_same_seed_same_bytes_other_seed_other_bytes() -> None:
    def first(seed: int) -> list[FuzzDatagram]:
        return list(DatagramFuzzer(FuzzConfig(seed=seed)).take(2_000))

    a, b, c = first(11), first(11), first(12)
    assert a == b
    assert a != c


def test_templates_are_mutated_and_excluded_ids_never_generated() -> None:
    tx = MavCodec(system_id=1, component_id=1)
    template = tx.encode(tx.mav.hil_actuator_controls_encode(123, [0.0] * 16, 0, 1))
    cfg = FuzzConfig(seed=3, weights={"bit_flip": 1, "truncate": 1, "crc_valid_known": 2},
                     exclude_msg_ids=frozenset({93, 107}))
    fuzzer = DatagramFuzzer(cfg, templates=[template])
    rx = MavCodec(system_id=1, component_id=1)
    for d in fuzzer.take(3_000):
        if d.kind == "truncate":
            assert template.startswith(d.data) and len(d.data) < len(template)
        elif d.kind == "bit_flip":
            assert len(d.data) == len(template) and d.data != template
            assert rx.feed(d.data) == []  # CRC-16 catches these flips
        else:
            assert all(m.get_msgId() not in (93, 107) for m in rx.feed(d.data))
    assert set(k for k, v in fuzzer.counts.items() if v) == {"bit_flip", "truncate",
                                                              "crc_valid_known"}


@pytest.mark.parametrize(("kwargs", "field"), [
    ({"seed": -1}, "seed"),
    ({"seed": 1, "victim_system": 0}, "victim_system"),
    ({"seed": 1, "weights": {"nonsense": 1.0}}, "unknown kinds"),
    ({"seed": 1, "weights": {"empty": -1.0}}, "weights"),
    ({"seed": 1, "weights": {"empty": 0.0}}, "positive sum"),
    ({"seed": 1, "huge_len": 70_000}, "huge_len"),
])
def test_fuzz_config_validation_names_the_field(kwargs: dict[str, object], field: str) -> None:
    with pytest.raises(ConfigError, match=field):
        FuzzConfig(**kwargs)  # type: ignore[arg-type]


def test_pool_reuses_packed_frames_but_keeps_the_kind_mix() -> None:
    cfg = FuzzConfig(seed=9, pool_size=8, weights={"wrong_target": 1, "bit_flip": 1})
    fuzzer = DatagramFuzzer(cfg)
    frames = list(fuzzer.take(400))
    packed = {d.data for d in frames if d.kind == "wrong_target"}
    assert len(packed) <= 8 and fuzzer.counts["wrong_target"] > 100
    assert len({d.data for d in frames if d.kind == "bit_flip"}) > 8  # mutations stay fresh
    assert frames == list(DatagramFuzzer(cfg).take(400))  # still a function of the seed
    with pytest.raises(ConfigError, match="pool_size"):
        FuzzConfig(seed=1, pool_size=-1)
