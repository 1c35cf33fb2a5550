"""The settings of MAVLink 2 signing: the key, its sources, the timestamp and its file.

:class:`SigningConfig` is one link's frozen settings (the 32-byte key, never shown by
``repr``; the link id; whether unsigned frames are refused and which ids are exempt;
the initial timestamp). The key comes from a file (64 hex digits or 32 raw bytes; a
warning is logged if group or others may read it), a hex parameter or a passphrase
(SHA-256 of it, as MAVProxy's ``signing setup``). Timestamps are 48-bit counts of
10 µs ticks since 2015-01-01 UTC (:func:`signing_timestamp`); :func:`save_timestamp` /
:func:`load_timestamp` keep ours across restarts. The frame check that uses all this
is :class:`ipi_mav.mavlink.signing.MavSigning` (which re-exports these names).
"""

from __future__ import annotations

import hashlib
import logging
import os
import stat
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from ipi_mav.errors import ConfigError
from ipi_mav.fileio import atomic_write_text

__all__ = [
    "ARDUPILOT_UNSIGNED_IDS",
    "KEY_LEN",
    "MAX_TIMESTAMP",
    "SIGNING_EPOCH_UNIX_S",
    "STALE_TICKS",
    "TICKS_PER_S",
    "SigningConfig",
    "load_timestamp",
    "save_timestamp",
    "signing_timestamp",
]

_log = logging.getLogger(__name__)

#: Length of a MAVLink 2 secret key, bytes.
KEY_LEN = 32
#: The signing epoch, 2015-01-01 00:00:00 UTC, in Unix seconds.
SIGNING_EPOCH_UNIX_S = 1_420_070_400
#: Signing timestamp ticks per second (one tick = 10 µs).
TICKS_PER_S = 100_000
#: Largest 48-bit signing timestamp.
MAX_TIMESTAMP = (1 << 48) - 1
#: A new stream more than this many ticks (1 minute) behind our timestamp is stale.
STALE_TICKS = 60 * TICKS_PER_S
#: Message ids ArduPilot accepts unsigned on a signed link (RADIO_STATUS, RADIO).
ARDUPILOT_UNSIGNED_IDS: frozenset[int] = frozenset(
    {int(mavlink2.MAVLINK_MSG_ID_RADIO_STATUS), int(mavlink2.MAVLINK_MSG_ID_RADIO)}
)

_MAX_MSG_ID = (1 << 24) - 1
_HEX_DIGITS = frozenset(b"0123456789abcdefABCDEF")


def signing_timestamp(unix_s: float) -> int:
    """MAVLink signing timestamp (10 µs ticks since 2015-01-01 UTC) of a Unix time.

    Parameters
    ----------
    unix_s : float
        Seconds since 1970-01-01 UTC. Times before the signing epoch give 0.

    Returns
    -------
    int
        ``floor((unix_s - 1420070400) * 1e5)``, clipped to 0..2**48 - 1.
    """
    ticks = int((unix_s - SIGNING_EPOCH_UNIX_S) * TICKS_PER_S)
    return min(max(ticks, 0), MAX_TIMESTAMP)


def _key_id(key: bytes) -> str:
    # Domain-separated one-way fingerprint: safe to log, useless to an attacker.
    return hashlib.sha256(b"ipi-mav signing key id\x00" + key).hexdigest()[:8]


@dataclass(frozen=True)
class SigningConfig:
    """MAVLink 2 signing settings of one link (frozen; the key is hidden from repr).

    Parameters
    ----------
    secret_key : bytes
        The 32-byte shared secret (not all zero: ArduPilot treats an all-zero
        key as "signing disabled"). Never shown by ``repr``/``str``.
    link_id : int
        Our link id stamped on outgoing signed frames, 0..255.
    require_signing : bool
        True: refuse unsigned frames except :attr:`allowed_unsigned_ids`.
        False: accept unsigned frames (still refuse badly signed, replayed or
        stale signed ones, which are evidence of forgery).
    allowed_unsigned_ids : frozenset of int
        Message ids accepted unsigned or badly signed (default: ArduPilot's
        RADIO_STATUS and RADIO). Each 0..2**24 - 1.
    initial_timestamp : int
        Lower bound of our signing timestamp at start, 10 µs ticks since
        2015-01-01 UTC, 0..2**48 - 1 (e.g. from :func:`load_timestamp`).
    sign_outgoing : bool
        Sign every frame we encode (default True).
    """

    secret_key: bytes = field(repr=False)
    link_id: int = 0
    require_signing: bool = True
    allowed_unsigned_ids: frozenset[int] = ARDUPILOT_UNSIGNED_IDS
    initial_timestamp: int = 0
    sign_outgoing: bool = True

    def __post_init__(self) -> None:
        key = self.secret_key
        if not isinstance(key, bytes | bytearray):
            raise ConfigError(
                f"secret_key must be {KEY_LEN} bytes, got a {type(key).__name__}; "
                "load it with SigningConfig.from_key_file / from_hex / from_passphrase"
            )
        if len(key) != KEY_LEN:
            raise ConfigError(
                f"secret_key has {len(key)} bytes; a MAVLink 2 key has exactly {KEY_LEN}"
            )
        if not any(key):
            raise ConfigError("secret_key is all zero, which means 'signing disabled'; "
                              "use a random 32-byte key")
        object.__setattr__(self, "secret_key", bytes(key))
        if isinstance(self.link_id, bool) or not isinstance(self.link_id, int) or not (
                0 <= self.link_id <= 255):
            raise ConfigError(f"link_id={self.link_id!r} is out of range; use 0..255")
        for name in ("require_signing", "sign_outgoing"):
            if not isinstance(getattr(self, name), bool):
                raise ConfigError(f"{name}={getattr(self, name)!r} is not a bool; use True/False")
        ids = frozenset(self.allowed_unsigned_ids)
        bad = sorted(i for i in ids if isinstance(i, bool) or not isinstance(i, int)
                     or not 0 <= i <= _MAX_MSG_ID)
        if bad:
            raise ConfigError(f"allowed_unsigned_ids has {bad!r}; message ids are 0..{_MAX_MSG_ID}")
        object.__setattr__(self, "allowed_unsigned_ids", ids)
        ts = self.initial_timestamp
        if isinstance(ts, bool) or not isinstance(ts, int) or not 0 <= ts <= MAX_TIMESTAMP:
            raise ConfigError(
                f"initial_timestamp={ts!r} is out of range; use 0..{MAX_TIMESTAMP} "
                "(10 µs ticks since 2015-01-01 UTC)"
            )

    @property
    def key_id(self) -> str:
        """8-hex-digit one-way fingerprint of the key (safe to log; not the key)."""
        return _key_id(self.secret_key)

    # -- constructors ----------------------------------------------------
    @classmethod
    def from_hex(cls, text: str, **kwargs: Any) -> SigningConfig:
        """Key from 64 hex digits (whitespace ignored), e.g. a command-line parameter.

        Raises
        ------
        ConfigError
            If ``text`` is not exactly 64 hex digits (the text is not echoed).
        """
        digits = "".join(text.split())
        if len(digits) != 2 * KEY_LEN or not set(digits.encode("ascii", "replace")) <= _HEX_DIGITS:
            raise ConfigError(
                f"signing key parameter is not {2 * KEY_LEN} hex digits "
                f"(got {len(digits)} characters); give the 32-byte key as hex"
            )
        return cls(secret_key=bytes.fromhex(digits), **kwargs)

    @classmethod
    def from_passphrase(cls, passphrase: str, **kwargs: Any) -> SigningConfig:
        """Key = SHA-256(passphrase, UTF-8), as MAVProxy's ``signing setup PASSPHRASE``."""
        if not passphrase:
            raise ConfigError("signing passphrase is empty; give a non-empty passphrase")
        return cls(secret_key=hashlib.sha256(passphrase.encode("utf-8")).digest(), **kwargs)

    @classmethod
    def from_key_file(cls, path: str | os.PathLike[str], **kwargs: Any) -> SigningConfig:
        """Key from a file: 64 hex digits (whitespace ignored) or exactly 32 raw bytes.

        A warning is logged (without the key) if the file is readable or
        writable by group or others; ``chmod 600`` it.

        Raises
        ------
        ConfigError
            If the file cannot be read or holds neither form (contents not echoed).
        """
        p = Path(path)
        try:
            raw = p.read_bytes()
            mode = p.stat().st_mode
        except OSError as exc:
            raise ConfigError(
                f"cannot read signing key file {str(p)!r}: {exc.strerror or exc}; "
                "give a readable file holding 64 hex digits or 32 raw bytes"
            ) from exc
        if mode & (stat.S_IRWXG | stat.S_IRWXO):
            _log.warning(
                "signing key file %s has mode %03o: other users may read the key; "
                "run chmod 600 on it", p, stat.S_IMODE(mode),
            )
        digits = b"".join(raw.split())
        if len(digits) == 2 * KEY_LEN and set(digits) <= _HEX_DIGITS:
            key = bytes.fromhex(digits.decode("ascii"))
        elif len(raw) == KEY_LEN:
            key = raw
        else:
            raise ConfigError(
                f"signing key file {str(p)!r} holds {len(raw)} bytes, neither {2 * KEY_LEN} "
                f"hex digits nor {KEY_LEN} raw bytes; write the key in one of those forms"
            )
        return cls(secret_key=key, **kwargs)


def save_timestamp(path: str | os.PathLike[str], timestamp: int) -> None:
    """Write a signing timestamp (decimal ticks) atomically (temp file + ``os.replace``).

    Raises
    ------
    ConfigError
        If ``timestamp`` is out of 0..2**48 - 1 or the file cannot be written.
    """
    if isinstance(timestamp, bool) or not isinstance(timestamp, int) or not (
            0 <= timestamp <= MAX_TIMESTAMP):
        raise ConfigError(f"timestamp={timestamp!r} is out of range; use 0..{MAX_TIMESTAMP}")
    p = Path(path)
    try:
        atomic_write_text(p, f"{timestamp}\n")
    except OSError as exc:
        raise ConfigError(f"cannot write signing timestamp file {str(p)!r}: "
                          f"{exc.strerror or exc}") from exc


def load_timestamp(path: str | os.PathLike[str], *, default: int = 0) -> int:
    """Read a timestamp written by :func:`save_timestamp`; ``default`` if the file is absent.

    Raises
    ------
    ConfigError
        If the file exists but does not hold one integer in 0..2**48 - 1.
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="ascii").strip()
    except FileNotFoundError:
        return default
    except (OSError, UnicodeError) as exc:
        raise ConfigError(f"cannot read signing timestamp file {str(p)!r}: {exc}") from exc
    if not text.isdigit() or int(text) > MAX_TIMESTAMP:
        raise ConfigError(f"signing timestamp file {str(p)!r} does not hold an integer in "
                          f"0..{MAX_TIMESTAMP}; delete it or write a valid timestamp")
    return int(text)
