"""MAVLink 2 message signing for the ground-station link, verified before any timestamp is kept.

What signing is (MAVLink 2 spec, ``en/guide/message_signing.md``; notes in
``mavlink-conventions.md`` §3.10 and §6.3): a frame with incompat flag 0x01
carries a 13-byte trailer ``link_id`` (8 bit) ‖ ``timestamp`` (48 bit, units of
10 µs since 2015-01-01 00:00 UTC) ‖ ``signature`` (the first 48 bits of
SHA-256(secret_key(32 B) ‖ header ‖ payload ‖ CRC ‖ link_id ‖ timestamp)). A
receiver keeps the last timestamp of every ``(sysid, compid, link_id)`` stream
and refuses a frame whose timestamp does not increase (replay), or, for a new
stream, lies more than one minute behind its own signing timestamp (stale).
Signing authenticates the sender and blocks replays; it gives no
confidentiality, and whatever is accepted unsigned stays unauthenticated.

The flaw this module exists to avoid
------------------------------------
pymavlink 2.4.50's ``MAVLink.check_signature`` stores the frame's timestamp in
``signing.stream_timestamps`` *before* it compares the signature. One forged
frame (any key) carrying the real ground station's ``(sysid, compid,
link_id)`` and a timestamp of 2**48 - 1 therefore makes every later genuine
frame "old" and locks the ground station out. :class:`MavSigning` replaces that
check on the codec's pymavlink object with :meth:`MavSigning.verify_frame`,
which compares the signature first (constant-time) and records a timestamp only
for a correctly signed, fresh frame, as the spec demands ("the link timestamp
must never be updated with the timestamp from an incorrectly signed packet")
and as the C library does (``mavlink_signature_check``).

Where it runs
-------------
:class:`ipi_mav.mavlink.codec.MavCodec` stays the one decoding place. Give it a
:class:`MavSigning` as ``signing=``; ``configure(mav)`` installs the key,
the outgoing signing and :meth:`MavSigning.verify_frame` on that codec's
pymavlink object. pymavlink's ``decode`` checks the frame length and CRC first,
then calls ``verify_frame`` on the raw frame bytes, then (for unsigned frames
and for frames that failed the check) the unsigned-acceptance policy, and only
then decodes the payload. A refused frame raises ``MAVError`` inside pymavlink,
which the codec counts as a bad frame; :attr:`MavSigning.stats` says why.

Unsigned exceptions
-------------------
ArduPilot (``libraries/GCS_MAVLink/GCS_Signing.cpp``, ``accept_unsigned_callback``)
accepts ``RADIO_STATUS`` (109) and ``RADIO`` (166) unsigned, or badly signed,
on every channel (plus everything on channel 0, USB, which has no equivalent
here): a radio modem injects them without the key. :data:`ARDUPILOT_UNSIGNED_IDS`
is that list and the default of :attr:`SigningConfig.allowed_unsigned_ids`.

The key
-------
32 bytes, from a file (64 hex digits, or 32 raw bytes; a warning is logged if
the file is accessible to group or others), from a hex parameter or from a
passphrase (SHA-256 of it, as MAVProxy's ``signing setup`` does). The key never
appears in ``repr``/``str``, log records or telemetry; :attr:`SigningConfig.key_id`
is a short one-way fingerprint for logs. The settings, the key's sources and the
timestamp file live in :mod:`ipi_mav.mavlink.signing_config` (re-exported here).

Time
----
Sans-IO: no clock is read here. The caller passes ``now_unix_s`` when it
creates the hook and may call :meth:`MavSigning.update_time` (a process shell,
e.g. once a second); our timestamp never goes backwards, grows by one per
signed frame sent, and follows the newest correctly signed timestamp received.
Persist it across restarts with :func:`save_timestamp` / :func:`load_timestamp`
and pass it back as :attr:`SigningConfig.initial_timestamp`.
"""

from __future__ import annotations

import hashlib
import hmac
import logging
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from ipi_mav.errors import ConfigError, LocalProtocolError
from ipi_mav.mavlink.signing_config import (
    ARDUPILOT_UNSIGNED_IDS,
    KEY_LEN,
    MAX_TIMESTAMP,
    SIGNING_EPOCH_UNIX_S,
    STALE_TICKS,
    TICKS_PER_S,
    SigningConfig,
    load_timestamp,
    save_timestamp,
    signing_timestamp,
)

__all__ = [
    "ARDUPILOT_UNSIGNED_IDS",
    "KEY_LEN",
    "MAX_TIMESTAMP",
    "SIGNING_EPOCH_UNIX_S",
    "STALE_TICKS",
    "TICKS_PER_S",
    "MavSigning",
    "SigningConfig",
    "SigningStats",
    "load_timestamp",
    "save_timestamp",
    "signing_timestamp",
]

_log = logging.getLogger(__name__)

_TRAILER_LEN = int(mavlink2.MAVLINK_SIGNATURE_BLOCK_LEN)  # link_id + 6 timestamp + 6 signature
_SIG_LEN = 6


@dataclass
class SigningStats:
    """Counters of one :class:`MavSigning` (mutable; read them, do not write).

    Attributes
    ----------
    good : int
        Correctly signed, fresh frames accepted.
    unsigned_accepted : int
        Unsigned frames accepted (signing not required, or an allowed id).
    unsigned_refused : int
        Unsigned frames refused (signing required, id not allowed).
    bad_signature : int
        Signed frames refused: the signature does not match our key.
    replayed : int
        Correctly signed frames refused: timestamp not above the stream's last.
    stale : int
        Correctly signed frames of a new stream refused: > 1 minute behind us.
    failed_but_allowed : int
        Signed frames that failed a check but carry an allowed unsigned id
        (accepted as unauthenticated, like ArduPilot).
    """

    good: int = 0
    unsigned_accepted: int = 0
    unsigned_refused: int = 0
    bad_signature: int = 0
    replayed: int = 0
    stale: int = 0
    failed_but_allowed: int = 0

    @property
    def refused(self) -> int:
        """All refused frames: unsigned + bad signature + replayed + stale."""
        return self.unsigned_refused + self.bad_signature + self.replayed + self.stale

    def as_dict(self) -> dict[str, int]:
        """The counters by name (for telemetry and summaries; never the key)."""
        return {
            "good": self.good, "unsigned_accepted": self.unsigned_accepted,
            "unsigned_refused": self.unsigned_refused, "bad_signature": self.bad_signature,
            "replayed": self.replayed, "stale": self.stale,
            "failed_but_allowed": self.failed_but_allowed, "refused": self.refused,
        }


_REASONS = ("bad_signature", "replayed", "stale")


class MavSigning:
    """Stateful MAVLink 2 signer/verifier of one codec; implements the codec's ``SigningHook``.

    Parameters
    ----------
    config : SigningConfig
        Key, link id, policy, initial timestamp.
    now_unix_s : float or None
        The caller's wall clock (Unix seconds) at start; our timestamp starts at
        ``max(config.initial_timestamp, signing_timestamp(now_unix_s))``. ``None``:
        start from ``config.initial_timestamp`` alone.

    Notes
    -----
    One instance may serve several codecs (the ground-station links of one
    vehicle, as ArduPilot's channels share one key): the n-th codec configured
    signs with link id ``(config.link_id + n) % 256`` so that its outgoing
    stream is distinct, all share one table of accepted stream timestamps (a
    frame accepted on one link cannot be replayed on another) and one signing
    clock (the largest of the codecs' timestamps).

    Examples
    --------
    >>> from ipi_mav.mavlink.codec import MavCodec
    >>> cfg = SigningConfig.from_passphrase("correct horse")
    >>> gcs = MavCodec(system_id=255, component_id=190,
    ...                signing=MavSigning(cfg, now_unix_s=1.8e9))
    >>> rov = MavCodec(system_id=1, component_id=1, signing=MavSigning(cfg, now_unix_s=1.8e9))
    >>> [m.get_type() for m in rov.feed(gcs.encode(gcs.mav.heartbeat_encode(6, 8, 0, 0, 4)))]
    ['HEARTBEAT']
    """

    __slots__ = ("_allowed", "_config", "_key", "_mavs", "_pending", "_start_ts", "_streams",
                 "_warned", "stats")

    def __init__(self, config: SigningConfig, *, now_unix_s: float | None = None) -> None:
        if not isinstance(config, SigningConfig):
            raise ConfigError(f"config must be a SigningConfig, got {type(config).__name__}")
        self._config = config
        self._key = config.secret_key
        self._allowed = config.allowed_unsigned_ids
        start = config.initial_timestamp
        if now_unix_s is not None:
            start = max(start, signing_timestamp(now_unix_s))
        self._start_ts = start
        self._mavs: list[Any] = []
        self._streams: dict[tuple[int, int, int], int] = {}
        self._pending: str | None = None
        self._warned: set[str] = set()
        self.stats = SigningStats()

    def __repr__(self) -> str:
        c = self._config
        return (f"MavSigning(key_id={c.key_id}, link_id={c.link_id}, codecs={len(self._mavs)}, "
                f"require_signing={c.require_signing}, timestamp={self.timestamp}, "
                f"streams={len(self._streams)}, good={self.stats.good}, "
                f"refused={self.stats.refused})")

    __str__ = __repr__

    @property
    def config(self) -> SigningConfig:
        """The configuration (its repr hides the key)."""
        return self._config

    @property
    def timestamp(self) -> int:
        """Our current signing timestamp (the next signed frame carries it)."""
        return self._now()

    def _now(self) -> int:
        ts = self._start_ts
        for mav in self._mavs:
            t = int(mav.signing.timestamp)
            if t > ts:
                ts = t
        return ts

    @property
    def stream_timestamps(self) -> Mapping[tuple[int, int, int], int]:
        """Last accepted timestamp per ``(sysid, compid, link_id)`` (a copy)."""
        return dict(self._streams)

    # -- SigningHook ------------------------------------------------------
    def configure(self, mav: Any) -> None:
        """Install key, outgoing signing and :meth:`verify_frame` on a codec's pymavlink object.

        The n-th codec configured (n = 0, 1, ...) signs with link id
        ``config.link_id + n`` (mod 256).

        Raises
        ------
        LocalProtocolError
            If 256 codecs already use this instance (no link id left), or the
            installed pymavlink has no ``check_signature`` hook to replace.
        """
        if any(m is mav for m in self._mavs):
            return
        if len(self._mavs) >= 256:
            raise LocalProtocolError("this MavSigning already serves 256 codecs (every link id); "
                                     "use another SigningConfig for more links")
        if not callable(getattr(mav, "check_signature", None)):
            raise LocalProtocolError(
                "pymavlink's MAVLink object has no check_signature method to replace; "
                "this pymavlink version is not supported by ipi_mav.mavlink.signing"
            )
        cfg = self._config
        signing = mav.signing
        signing.secret_key = self._key
        link_id = (cfg.link_id + len(self._mavs)) % 256
        signing.link_id = link_id
        signing.timestamp = max(int(signing.timestamp), self._now())
        signing.sign_outgoing = cfg.sign_outgoing
        signing.allow_unsigned_callback = self._allow_unsigned
        # pymavlink's decode() calls self.check_signature(msgbuf, sysid, compid) for every
        # signed frame after the CRC check; ours verifies before recording anything.
        mav.check_signature = self.verify_frame
        signing.stream_timestamps = {}  # pymavlink's (poisonable) table is never used
        self._mavs.append(mav)
        _log.info("MAVLink 2 signing on: key %s, link_id %d, %s", cfg.key_id, link_id,
                  "signing required" if cfg.require_signing else "unsigned accepted")

    def update_time(self, unix_s: float) -> None:
        """Advance our signing timestamp to the wall clock ``unix_s`` (never backwards)."""
        self._advance(signing_timestamp(unix_s))

    def _advance(self, ts: int) -> None:
        if ts > self._start_ts:
            self._start_ts = ts
        for mav in self._mavs:
            if ts > mav.signing.timestamp:
                mav.signing.timestamp = ts

    # -- verification -------------------------------------------------------
    def verify_frame(self, msgbuf: bytes | bytearray, src_system: int, src_component: int) -> bool:
        """Check one signed MAVLink 2 frame: signature first, then freshness; True to accept.

        Parameters
        ----------
        msgbuf : bytes
            The whole frame, trailer included (length and CRC already checked).
        src_system, src_component : int
            The sender's ids from the header.

        Returns
        -------
        bool
            True if the signature matches our key and the timestamp is fresh;
            only then is the stream's timestamp recorded (and ours advanced to
            it if it is newer). False otherwise; nothing is recorded.
        """
        self._pending = None
        if len(msgbuf) < _TRAILER_LEN + 1:
            self._pending = "bad_signature"
            return False
        head = bytes(msgbuf[:-_SIG_LEN])
        expected = hashlib.sha256(self._key + head).digest()[:_SIG_LEN]
        if not hmac.compare_digest(expected, bytes(msgbuf[-_SIG_LEN:])):
            self._pending = "bad_signature"
            return False
        link_id = msgbuf[-_TRAILER_LEN]
        ts = int.from_bytes(msgbuf[-_TRAILER_LEN + 1:-_SIG_LEN], "little")
        stream = (int(src_system), int(src_component), int(link_id))
        last = self._streams.get(stream)
        ours = self._now()
        if last is not None:
            if ts <= last:
                self._pending = "replayed"
                return False
        elif ts + STALE_TICKS < ours:
            self._pending = "stale"
            return False
        self._streams[stream] = ts
        if ts > ours:
            self._advance(ts)
        self.stats.good += 1
        return True

    def _allow_unsigned(self, _mav: Any, msg_id: int) -> bool:
        # pymavlink calls this for unsigned frames and for frames verify_frame refused.
        reason, self._pending = self._pending, None
        stats = self.stats
        allowed = msg_id in self._allowed
        if reason is None:
            if allowed or not self._config.require_signing:
                stats.unsigned_accepted += 1
                return True
            stats.unsigned_refused += 1
            self._note("unsigned", msg_id)
            return False
        if allowed:
            stats.failed_but_allowed += 1
            return True
        setattr(stats, reason, getattr(stats, reason) + 1)
        self._note(reason, msg_id)
        return False

    def _note(self, reason: str, msg_id: int) -> None:
        # Log the first refusal of each kind; later ones are only counted (a flood
        # must not flood the log). Never logs key material.
        if reason not in self._warned:
            self._warned.add(reason)
            _log.warning("refused a %s MAVLink frame (msg id %d); further ones are only "
                         "counted", reason.replace("_", " "), msg_id)


# -- timestamp persistence ---------------------------------------------------
