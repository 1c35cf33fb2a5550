"""SETUP_SIGNING and signed ground-station links, in memory, as ArduPilot handles them.

ArduPilot (``libraries/GCS_MAVLink/GCS_Signing.cpp``): ``handle_setup_signing`` stores the key
and initial timestamp and ``load_signing_key`` enables signing on *all* channels; from then on
unsigned or badly signed frames are refused except RADIO_STATUS and RADIO
(``accept_unsigned_callback``); a key and timestamp of all zeros disables signing. No ACK.
"""

from __future__ import annotations

import hashlib
import os
import stat
from pathlib import Path

from gcs_harness import M

from ipi_mav.autopilot.vehicle_state import VehicleState
from ipi_mav.gcs.core import GcsCore
from ipi_mav.mavlink.codec import MavCodec
from ipi_mav.mavlink.signing import SigningConfig, signing_timestamp
from ipi_mav.mavlink.signing_link import LinkSigning, stored_key_path

NOW_S = 1_800_000_000.0  # a fixed wall clock (2027): the tests read no real one
KEY = hashlib.sha256(b"correct horse battery staple").digest()  # MAVProxy `signing setup`


class Vehicle:
    """A GcsCore behind ``n`` codecs (links) sharing one LinkSigning, as GcsPort builds them."""

    def __init__(self, signing: LinkSigning, n_links: int = 1) -> None:
        self.core = GcsCore(VehicleState())
        self.core.signing_link = signing
        self.links = [MavCodec(system_id=1, component_id=1, signing=signing)
                      for _ in range(n_links)]

    def exchange(self, frame: bytes, link: int = 0) -> list[bytes]:
        """Feed one datagram on ``link``; the replies encoded by that link's codec."""
        codec = self.links[link]
        out: list[bytes] = []
        for msg in codec.feed(frame):
            out.extend(codec.encode(r) for r in self.core.handle(msg, 1.0))
        return out


def client(key: bytes | None = None, sysid: int = 255) -> MavCodec:
    hook = None if key is None else LinkSigning(SigningConfig(secret_key=key),
                                                now_unix_s=NOW_S + 1.0)
    return MavCodec(system_id=sysid, component_id=190, signing=hook)


def arm_cmd(c: MavCodec) -> bytes:
    return c.encode(c.mav.command_long_encode(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0,
                                              M.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                                              0, 0, 0, 0, 0, 0))


def acks(c: MavCodec, frames: list[bytes]) -> list[int]:
    return [m.command for f in frames for m in c.feed(f) if m.get_type() == "COMMAND_ACK"]


def setup_frame(c: MavCodec, key: bytes, ts: int) -> bytes:
    return c.encode(c.mav.setup_signing_encode(1, 1, list(key), ts))


def is_signed(frame: bytes) -> bool:
    return frame[0] == 0xFD and bool(frame[2] & 0x01)


def test_setup_signing_then_unsigned_refused_signed_accepted_zero_key_disables() -> None:
    link = LinkSigning(None, now_unix_s=NOW_S)
    rov = Vehicle(link)
    plain = client()
    assert acks(plain, rov.exchange(arm_cmd(plain))) == [M.MAV_CMD_REQUEST_MESSAGE]
    # MAVProxy's `signing setup PHRASE`: SETUP_SIGNING(key = SHA-256(PHRASE), now), unsigned
    assert rov.exchange(setup_frame(plain, KEY, signing_timestamp(NOW_S))) == []  # no ACK
    assert link.enabled
    assert acks(plain, rov.exchange(arm_cmd(plain))) == []  # unsigned: refused
    assert link.signing is not None and link.signing.stats.unsigned_refused == 1
    # RADIO_STATUS (and RADIO) stay accepted unsigned, as accept_unsigned_callback
    radio = plain.encode(plain.mav.radio_status_encode(200, 190, 80, 10, 20, 0, 0))
    before = rov.core.counters["unhandled"]
    rov.exchange(radio)
    assert rov.core.counters["unhandled"] == before + 1  # decoded (and not handled)
    signed = client(KEY)
    replies = rov.exchange(arm_cmd(signed))
    assert acks(signed, replies) == [M.MAV_CMD_REQUEST_MESSAGE]
    assert replies and all(is_signed(f) for f in replies)  # the vehicle signs now
    # A wrong key is refused as well.
    wrong = client(bytes(b ^ 0x55 for b in KEY), sysid=254)
    assert acks(wrong, rov.exchange(arm_cmd(wrong))) == []
    assert link.signing.stats.bad_signature == 1
    # MAVProxy's `signing remove`: all-zero key and timestamp 0, sent signed.
    assert rov.exchange(setup_frame(signed, bytes(32), 0)) == []
    assert not link.enabled
    replies = rov.exchange(arm_cmd(plain))
    assert acks(plain, replies) == [M.MAV_CMD_REQUEST_MESSAGE]
    assert not any(is_signed(f) for f in replies)


def test_an_unsigned_setup_signing_cannot_change_the_key_once_signed() -> None:
    link = LinkSigning(SigningConfig(secret_key=KEY), now_unix_s=NOW_S)
    rov = Vehicle(link)
    plain = client()
    other = hashlib.sha256(b"intruder").digest()
    assert rov.exchange(setup_frame(plain, other, signing_timestamp(NOW_S))) == []
    assert rov.exchange(setup_frame(plain, bytes(32), 0)) == []
    signed = client(KEY)
    assert acks(signed, rov.exchange(arm_cmd(signed))) == [M.MAV_CMD_REQUEST_MESSAGE]


def test_setup_signing_on_one_link_signs_every_link() -> None:
    # load_signing_key enables signing on all channels (GCS_Signing.cpp).
    link = LinkSigning(None, now_unix_s=NOW_S)
    rov = Vehicle(link, n_links=2)
    plain = client()
    rov.exchange(setup_frame(plain, KEY, signing_timestamp(NOW_S)), link=0)
    assert acks(plain, rov.exchange(arm_cmd(plain), link=1)) == []
    signed = client(KEY)
    assert acks(signed, rov.exchange(arm_cmd(signed), link=1)) == [M.MAV_CMD_REQUEST_MESSAGE]


def test_the_key_is_stored_beside_the_params_file_and_loaded_at_start(tmp_path: Path) -> None:
    params = tmp_path / "vehicle.parm"
    key_file = stored_key_path(params)
    assert key_file == tmp_path / "vehicle.parm.signing"
    link = LinkSigning.at_start(None, params_path=params, now_unix_s=NOW_S)
    assert not link.enabled
    rov = Vehicle(link)
    plain = client()
    rov.exchange(setup_frame(plain, KEY, signing_timestamp(NOW_S)))
    assert key_file.read_text() == KEY.hex() + "\n"
    assert stat.S_IMODE(os.stat(key_file).st_mode) == 0o600
    # The next start (ArduPilot: the next boot) signs with the stored key at once.
    again = LinkSigning.at_start(None, params_path=params, now_unix_s=NOW_S + 60.0)
    rov2 = Vehicle(again)
    assert acks(plain, rov2.exchange(arm_cmd(plain))) == []
    signed = client(KEY)
    assert acks(signed, rov2.exchange(arm_cmd(signed))) == [M.MAV_CMD_REQUEST_MESSAGE]
    # A key from the command line wins over the stored one and leaves it in place.
    cli = SigningConfig.from_passphrase("another phrase")
    third = LinkSigning.at_start(cli, params_path=params, now_unix_s=NOW_S)
    assert third.signing is not None and third.signing.config.key_id == cli.key_id
    assert key_file.read_text() == KEY.hex() + "\n"
    # Removing signing (zero key) deletes the stored key.
    rov2.exchange(setup_frame(signed, bytes(32), 0))
    assert not key_file.exists() and not again.enabled


def test_a_key_that_cannot_be_stored_is_refused_with_a_statustext(tmp_path: Path) -> None:
    params = tmp_path / "gone" / "vehicle.parm"  # the directory does not exist
    link = LinkSigning.at_start(None, params_path=params, now_unix_s=NOW_S)
    rov = Vehicle(link)
    plain = client()
    replies = rov.exchange(setup_frame(plain, KEY, signing_timestamp(NOW_S)))
    texts = [m.text for f in replies for m in plain.feed(f) if m.get_type() == "STATUSTEXT"]
    assert any(t.startswith("SETUP_SIGNING refused") for t in texts), texts
    assert not link.enabled  # nothing changed: unsigned still accepted
    assert acks(plain, rov.exchange(arm_cmd(plain))) == [M.MAV_CMD_REQUEST_MESSAGE]


def test_the_signing_timestamp_follows_the_wall_clock_on_every_link() -> None:
    # GCS_Signing.cpp update_signing_timestamp: the timestamp of every signing link moves
    # up to the clock (ArduPilot's from GPS), never back.
    link = LinkSigning(SigningConfig(secret_key=KEY), now_unix_s=NOW_S)
    rov = Vehicle(link, n_links=2)
    link.update_time(NOW_S + 3600.0)
    expected = signing_timestamp(NOW_S + 3600.0)
    assert [c.mav.signing.timestamp for c in rov.links] == [expected, expected]
    link.update_time(NOW_S)  # backwards: ignored
    assert all(c.mav.signing.timestamp >= expected for c in rov.links)
    # A client whose clock is an hour on from the vehicle's start is answered.
    signed = client(KEY)
    signed.mav.signing.timestamp = signing_timestamp(NOW_S + 3600.0)
    assert acks(signed, rov.exchange(arm_cmd(signed))) == [M.MAV_CMD_REQUEST_MESSAGE]
