"""MAVLink 2 signing: round trips, refusals, replay, the forged-timestamp lock-out, key hygiene."""

from __future__ import annotations

import hashlib
import logging
import os
from pathlib import Path

import pytest

from ipi_mav.errors import ConfigError, LocalProtocolError
from ipi_mav.mavlink.codec import MavCodec, mavlink2
from ipi_mav.mavlink.signing import (
    ARDUPILOT_UNSIGNED_IDS,
    MAX_TIMESTAMP,
    STALE_TICKS,
    MavSigning,
    SigningConfig,
    load_timestamp,
    save_timestamp,
    signing_timestamp,
)

KEY = bytes.fromhex("8f2c1e77a0b94d3365e1c0ffee42d00d1234abcd5678ef90a1b2c3d4e5f60718")
WRONG_KEY = bytes(b ^ 0x5A for b in KEY)
NOW_S = 1_800_000_000.0  # a fixed "wall clock" (2027-01-15): tests never read the real one
GCS_IDS = (255, 190)
ROV_IDS = (1, 1)


def _codec(ids: tuple[int, int], cfg: SigningConfig | None,
           now_s: float = NOW_S) -> tuple[MavCodec, MavSigning | None]:
    hook = MavSigning(cfg, now_unix_s=now_s) if cfg is not None else None
    return MavCodec(system_id=ids[0], component_id=ids[1], signing=hook), hook


def _heartbeat(codec: MavCodec) -> bytes:
    return codec.encode(codec.mav.heartbeat_encode(6, 8, 0, 0, 4))


def _radio_status(codec: MavCodec) -> bytes:
    return codec.encode(codec.mav.radio_status_encode(200, 180, 90, 40, 35, 0, 0))


def _types(msgs: list[mavlink2.MAVLink_message]) -> list[str]:
    return [m.get_type() for m in msgs]


def _trailer(frame: bytes) -> tuple[int, int]:
    """(link_id, timestamp) of a signed frame's trailer."""
    return frame[-13], int.from_bytes(frame[-12:-6], "little")


# -- round trips -----------------------------------------------------------------
def test_signed_round_trip_both_ways_with_the_same_key() -> None:
    cfg = SigningConfig(secret_key=KEY, link_id=7)
    gcs, _ = _codec(GCS_IDS, cfg)
    rov, rov_hook = _codec(ROV_IDS, cfg)
    frame = gcs.encode(gcs.mav.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))
    assert frame[2] & 0x01, "incompat flag 'signed' must be set"
    assert len(frame) == frame[1] + 12 + 13  # header+CRC+payload+13-byte trailer
    assert _trailer(frame) == (7, signing_timestamp(NOW_S))
    (msg,) = rov.feed(frame)
    assert msg.get_type() == "COMMAND_LONG" and msg.command == 400 and msg.param1 == 1.0
    assert msg._signed is True
    assert rov_hook is not None and rov_hook.stats.good == 1 and rov_hook.stats.refused == 0
    assert rov_hook.stream_timestamps == {(255, 190, 7): signing_timestamp(NOW_S)}
    (back,) = gcs.feed(_heartbeat(rov))
    assert back.get_type() == "HEARTBEAT" and back._signed is True


def test_several_signed_frames_in_one_datagram_take_the_robust_path() -> None:
    cfg = SigningConfig(secret_key=KEY)
    gcs, _ = _codec(GCS_IDS, cfg)
    rov, hook = _codec(ROV_IDS, cfg)
    data = _heartbeat(gcs) + _heartbeat(gcs) + _heartbeat(gcs)
    assert _types(rov.feed(data)) == ["HEARTBEAT"] * 3
    assert rov.stats.fast_path == 0 and hook is not None and hook.stats.good == 3


def test_outgoing_timestamps_strictly_increase_and_never_go_back() -> None:
    gcs, hook = _codec(GCS_IDS, SigningConfig(secret_key=KEY))
    assert hook is not None
    stamps = [_trailer(_heartbeat(gcs))[1] for _ in range(5)]
    assert stamps == list(range(stamps[0], stamps[0] + 5))
    hook.update_time(NOW_S - 3600.0)  # an earlier wall clock must not move us back
    assert _trailer(_heartbeat(gcs))[1] == stamps[-1] + 1
    hook.update_time(NOW_S + 10.0)
    assert _trailer(_heartbeat(gcs))[1] == signing_timestamp(NOW_S + 10.0)


def test_signing_timestamp_units_are_10_us_since_2015() -> None:
    assert signing_timestamp(1_420_070_400.0) == 0
    assert signing_timestamp(1_420_070_401.5) == 150_000
    assert signing_timestamp(0.0) == 0  # before the epoch clips to 0
    assert signing_timestamp(1e12) == MAX_TIMESTAMP


def test_interoperates_with_pymavlinks_own_signer_and_checker() -> None:
    # The signature algorithm is the spec's: frames signed by pymavlink's packer
    # verify with ours, and ours verify with pymavlink's checker (fresh stream).
    ts0 = signing_timestamp(NOW_S)
    peer = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
    peer.signing.secret_key, peer.signing.link_id = KEY, 2
    peer.signing.timestamp, peer.signing.sign_outgoing = ts0, True
    frame = peer.heartbeat_encode(6, 8, 0, 0, 4).pack(peer)
    rov, _ = _codec(ROV_IDS, SigningConfig(secret_key=KEY))
    assert _types(rov.feed(frame)) == ["HEARTBEAT"]
    ours = _heartbeat(rov)
    checker = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
    checker.signing.secret_key, checker.signing.timestamp = KEY, ts0
    assert checker.check_signature(bytearray(ours), 1, 1) is True
    assert checker.check_signature(bytearray(_heartbeat(_codec(ROV_IDS, SigningConfig(
        secret_key=WRONG_KEY))[0])), 1, 1) is False


# -- refusals ----------------------------------------------------------------------
def test_unsigned_refused_when_required_but_ardupilot_exceptions_pass() -> None:
    plain, _ = _codec(GCS_IDS, None)
    rov, hook = _codec(ROV_IDS, SigningConfig(secret_key=KEY, require_signing=True))
    assert hook is not None
    assert rov.feed(_heartbeat(plain)) == []
    assert rov.feed(plain.encode(plain.mav.set_mode_encode(1, 1, 2))) == []
    assert _types(rov.feed(_radio_status(plain))) == ["RADIO_STATUS"]
    radio = plain.encode(plain.mav.radio_encode(200, 180, 90, 40, 35, 0, 0))
    assert _types(rov.feed(radio)) == ["RADIO"]
    assert hook.stats.unsigned_refused == 2 and hook.stats.unsigned_accepted == 2
    assert rov.stats.bad_frames == 2 and rov.stats.messages_in == 2
    assert {109, 166} == set(ARDUPILOT_UNSIGNED_IDS)


def test_mavlink1_frames_count_as_unsigned() -> None:
    v1 = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
    frame = v1.heartbeat_encode(6, 8, 0, 0, 4).pack(v1, force_mavlink1=True)
    assert frame[0] == 0xFE
    rov, hook = _codec(ROV_IDS, SigningConfig(secret_key=KEY))
    assert rov.feed(frame) == [] and hook is not None and hook.stats.unsigned_refused == 1


def test_unsigned_accepted_when_not_required_but_forgeries_still_refused() -> None:
    plain, _ = _codec(GCS_IDS, None)
    forger, _ = _codec(GCS_IDS, SigningConfig(secret_key=WRONG_KEY))
    rov, hook = _codec(ROV_IDS, SigningConfig(secret_key=KEY, require_signing=False))
    assert hook is not None
    (msg,) = rov.feed(_heartbeat(plain))
    assert msg._signed is False
    assert rov.feed(_heartbeat(forger)) == []
    assert hook.stats.unsigned_accepted == 1 and hook.stats.bad_signature == 1


def test_bad_signature_refused_wrong_key_and_flipped_bits() -> None:
    cfg = SigningConfig(secret_key=KEY)
    gcs, _ = _codec(GCS_IDS, cfg)
    forger, _ = _codec(GCS_IDS, SigningConfig(secret_key=WRONG_KEY))
    rov, hook = _codec(ROV_IDS, cfg)
    assert hook is not None
    assert rov.feed(_heartbeat(forger)) == []
    for offset in (-1, -6, -8, -13):  # signature, timestamp and link id are all covered
        frame = bytearray(_heartbeat(gcs))
        frame[offset] ^= 0x10  # the CRC does not cover the trailer, so only our check can catch it
        assert rov.feed(bytes(frame)) == [], offset
    assert hook.stats.bad_signature == 5 and hook.stats.good == 0
    assert hook.stream_timestamps == {}  # nothing recorded from any refused frame


def test_badly_signed_exception_id_is_accepted_unauthenticated() -> None:
    forger, _ = _codec(GCS_IDS, SigningConfig(secret_key=WRONG_KEY))
    rov, hook = _codec(ROV_IDS, SigningConfig(secret_key=KEY))
    (msg,) = rov.feed(_radio_status(forger))
    assert msg.get_type() == "RADIO_STATUS" and msg._signed is False
    assert hook is not None and hook.stats.failed_but_allowed == 1 and hook.stream_timestamps == {}


def test_replayed_frame_refused() -> None:
    cfg = SigningConfig(secret_key=KEY)
    gcs, _ = _codec(GCS_IDS, cfg)
    rov, hook = _codec(ROV_IDS, cfg)
    assert hook is not None
    first, second = _heartbeat(gcs), _heartbeat(gcs)
    assert _types(rov.feed(first)) == ["HEARTBEAT"]
    assert rov.feed(first) == []  # exact replay
    assert _types(rov.feed(second)) == ["HEARTBEAT"]
    assert rov.feed(first) == []  # older than the stream's last
    assert hook.stats.replayed == 2 and hook.stats.good == 2


def test_streams_are_per_sysid_compid_link_id() -> None:
    rov, hook = _codec(ROV_IDS, SigningConfig(secret_key=KEY))
    gcs_a, _ = _codec((255, 190), SigningConfig(secret_key=KEY, link_id=0))
    gcs_b, _ = _codec((255, 190), SigningConfig(secret_key=KEY, link_id=1))
    gcs_c, _ = _codec((250, 190), SigningConfig(secret_key=KEY, link_id=0))
    for c in (gcs_a, gcs_b, gcs_c):  # same timestamp on three streams: all fresh
        assert _types(rov.feed(_heartbeat(c))) == ["HEARTBEAT"]
    assert hook is not None and len(hook.stream_timestamps) == 3


def test_stale_new_stream_refused_recent_one_accepted() -> None:
    rov, hook = _codec(ROV_IDS, SigningConfig(secret_key=KEY), now_s=NOW_S)
    assert hook is not None
    late, _ = _codec((254, 190), SigningConfig(secret_key=KEY), now_s=NOW_S - 120.0)
    recent, _ = _codec((253, 190), SigningConfig(secret_key=KEY), now_s=NOW_S - 30.0)
    assert rov.feed(_heartbeat(late)) == []
    assert _types(rov.feed(_heartbeat(recent))) == ["HEARTBEAT"]
    assert hook.stats.stale == 1 and STALE_TICKS == 6_000_000


def test_receiver_adopts_a_newer_genuine_timestamp() -> None:
    cfg = SigningConfig(secret_key=KEY)
    ahead, _ = _codec(GCS_IDS, cfg, now_s=NOW_S + 500.0)
    rov, hook = _codec(ROV_IDS, cfg, now_s=NOW_S)
    assert hook is not None
    rov.feed(_heartbeat(ahead))
    assert hook.timestamp == signing_timestamp(NOW_S + 500.0)
    assert _trailer(_heartbeat(rov))[1] == signing_timestamp(NOW_S + 500.0)


# -- THE forged-huge-timestamp lock-out --------------------------------------------------
def _forgery_sequence() -> tuple[bytes, bytes, bytes, SigningConfig]:
    """Genuine GCS frame, forged frame (wrong key, timestamp 2**48-1, GCS's stream), genuine."""
    cfg = SigningConfig(secret_key=KEY, link_id=0)
    gcs, _ = _codec(GCS_IDS, cfg)
    forger, _ = _codec(GCS_IDS, SigningConfig(secret_key=WRONG_KEY, link_id=0,
                                              initial_timestamp=MAX_TIMESTAMP))
    g1 = _heartbeat(gcs)
    forged = gcs_like = _heartbeat(forger)
    g2 = gcs.encode(gcs.mav.set_mode_encode(1, 1, 2))
    assert _trailer(gcs_like) == (0, MAX_TIMESTAMP)
    assert gcs_like[5:7] == g1[5:7]  # same sysid/compid: the forgery targets the GCS's stream
    return g1, forged, g2, cfg


def test_forged_huge_timestamp_does_not_lock_out_the_real_gcs() -> None:
    g1, forged, g2, cfg = _forgery_sequence()
    rov, hook = _codec(ROV_IDS, cfg)
    assert hook is not None
    assert _types(rov.feed(g1)) == ["HEARTBEAT"]
    before = hook.stream_timestamps
    assert rov.feed(forged) == []
    assert hook.stream_timestamps == before  # nothing recorded from the forgery
    assert hook.timestamp < MAX_TIMESTAMP  # and our own clock was not dragged forward
    (msg,) = rov.feed(g2)
    assert msg.get_type() == "SET_MODE" and msg.custom_mode == 2 and msg._signed is True
    assert hook.stats.good == 2 and hook.stats.bad_signature == 1
    # also as the very first frame the forged one must not claim the stream
    rov2, _ = _codec(ROV_IDS, cfg)
    assert rov2.feed(forged) == [] and _types(rov2.feed(g1)) == ["HEARTBEAT"]


def test_plain_pymavlink_is_locked_out_by_the_same_forgery() -> None:
    """Demonstration of the pymavlink 2.4.50 defect the verifier avoids (skips once fixed)."""
    g1, forged, g2, _ = _forgery_sequence()
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    mav.robust_parsing = True
    mav.signing.secret_key = KEY
    mav.signing.timestamp = signing_timestamp(NOW_S)
    mav.signing.allow_unsigned_callback = lambda _mav, _msg_id: False
    got = [_types([m for m in mav.parse_buffer(f) or []
                   if not isinstance(m, mavlink2.MAVLink_bad_data)]) for f in (g1, forged, g2)]
    assert got[0] == ["HEARTBEAT"] and got[1] == []
    if got[2] == ["SET_MODE"]:
        pytest.skip("this pymavlink verifies before recording the timestamp (defect fixed)")
    assert got[2] == [], "the genuine frame was refused: the forgery locked the GCS out"
    assert mav.signing.stream_timestamps[(0, 255, 190)] == MAX_TIMESTAMP


# -- configuration, key handling --------------------------------------------------------
def test_key_never_in_repr_str_or_logs(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.DEBUG)
    path = tmp_path / "key.hex"
    path.write_text(KEY.hex() + "\n")
    path.chmod(0o644)  # provoke the permission warning too
    cfg = SigningConfig.from_key_file(path, link_id=3)
    rov, hook = _codec(ROV_IDS, cfg)
    forger, _ = _codec(GCS_IDS, SigningConfig(secret_key=WRONG_KEY))
    plain, _ = _codec(GCS_IDS, None)
    rov.feed(_heartbeat(forger))
    rov.feed(_heartbeat(plain))
    with pytest.raises(ConfigError) as err:
        SigningConfig.from_hex(KEY.hex()[:-1] + "z")
    texts = [repr(cfg), str(cfg), repr(hook), str(hook), str(err.value), str(hook.stats if hook
             else ""), caplog.text, *(r.getMessage() for r in caplog.records)]
    for text in texts:
        assert KEY.hex() not in text.lower()
        assert KEY.hex()[:16] not in text.lower()  # not even a prefix
        assert repr(KEY) not in text and str(list(KEY[:8]))[1:-1] not in text
    assert "chmod 600" in caplog.text and "refused a bad signature" in caplog.text
    assert cfg.key_id in repr(hook) and len(cfg.key_id) == 8


def test_key_file_hex_and_raw_forms(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    hexfile, rawfile = tmp_path / "k.hex", tmp_path / "k.bin"
    hexfile.write_text(" " + KEY.hex()[:32] + "\n" + KEY.hex()[32:].upper() + "\n")
    rawfile.write_bytes(KEY)
    for p in (hexfile, rawfile):
        p.chmod(0o600)
    with caplog.at_level(logging.WARNING):
        assert SigningConfig.from_key_file(hexfile).secret_key == KEY
        assert SigningConfig.from_key_file(rawfile).secret_key == KEY
    assert caplog.records == []  # 0600: no permission warning


@pytest.mark.parametrize("content", [b"", b"abcd", KEY + b"\x00", (KEY.hex()[:-2] + "zz").encode()])
def test_bad_key_files_are_refused_without_echoing(tmp_path: Path, content: bytes) -> None:
    p = tmp_path / "bad.key"
    p.write_bytes(content)
    os.chmod(p, 0o600)
    with pytest.raises(ConfigError, match=r"bad\.key") as err:
        SigningConfig.from_key_file(p)
    if content:
        assert content.hex() not in str(err.value) and content.decode("latin-1") not in str(
            err.value)


def test_missing_key_file_names_the_path(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"cannot read signing key file .*nope\.key"):
        SigningConfig.from_key_file(tmp_path / "nope.key")


def test_passphrase_and_hex_parameter_give_the_mavproxy_key() -> None:
    assert SigningConfig.from_passphrase("secret").secret_key == hashlib.sha256(b"secret").digest()
    assert SigningConfig.from_hex(KEY.hex().upper()).secret_key == KEY
    with pytest.raises(ConfigError, match="passphrase is empty"):
        SigningConfig.from_passphrase("")


@pytest.mark.parametrize(("kwargs", "field"), [
    ({"secret_key": KEY[:31]}, "secret_key"),
    ({"secret_key": bytes(32)}, "all zero"),
    ({"secret_key": KEY, "link_id": 256}, "link_id"),
    ({"secret_key": KEY, "link_id": -1}, "link_id"),
    ({"secret_key": KEY, "allowed_unsigned_ids": frozenset({1 << 24})}, "allowed_unsigned_ids"),
    ({"secret_key": KEY, "initial_timestamp": MAX_TIMESTAMP + 1}, "initial_timestamp"),
    ({"secret_key": KEY, "require_signing": 1}, "require_signing"),
])
def test_config_validation_names_the_field(kwargs: dict[str, object], field: str) -> None:
    with pytest.raises(ConfigError, match=field):
        SigningConfig(**kwargs)  # type: ignore[arg-type]


def test_one_hook_serves_several_links_with_distinct_link_ids_and_one_replay_table() -> None:
    hook = MavSigning(SigningConfig(secret_key=KEY, link_id=4), now_unix_s=NOW_S)
    link_a = MavCodec(system_id=1, component_id=1, signing=hook)
    link_b = MavCodec(system_id=1, component_id=1, signing=hook)
    MavSigning.configure(hook, link_a.mav)  # configuring the same codec again is a no-op
    assert [_trailer(_heartbeat(c))[0] for c in (link_a, link_b)] == [4, 5]
    gcs, _ = _codec(GCS_IDS, SigningConfig(secret_key=KEY))
    frame = _heartbeat(gcs)
    assert _types(link_a.feed(frame)) == ["HEARTBEAT"]
    assert link_b.feed(frame) == []  # accepted on one link: a replay on the other
    assert hook.stats.replayed == 1
    hook.update_time(NOW_S + 60.0)
    assert {_trailer(_heartbeat(c))[1] for c in (link_a, link_b)} == {
        signing_timestamp(NOW_S + 60.0)}
    assert "codecs=2" in repr(hook)
    with pytest.raises(LocalProtocolError, match="256 codecs"):
        for _ in range(255):
            MavCodec(system_id=1, component_id=1, signing=hook)


def test_timestamp_persists_atomically(tmp_path: Path) -> None:
    p = tmp_path / "signing.ts"
    assert load_timestamp(p, default=5) == 5
    gcs, hook = _codec(GCS_IDS, SigningConfig(secret_key=KEY))
    assert hook is not None
    _heartbeat(gcs)
    save_timestamp(p, hook.timestamp)
    assert sorted(x.name for x in tmp_path.iterdir()) == ["signing.ts"]  # no temp file left
    restored = MavSigning(SigningConfig(secret_key=KEY, initial_timestamp=load_timestamp(p)))
    assert restored.timestamp == hook.timestamp  # a restart never reuses a timestamp
    p.write_text("12x\n")
    with pytest.raises(ConfigError, match="does not hold an integer"):
        load_timestamp(p)
    with pytest.raises(ConfigError, match="out of range"):
        save_timestamp(p, -1)
