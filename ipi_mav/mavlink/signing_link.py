"""Signing of a vehicle's ground-station links, switched on at start or by SETUP_SIGNING.

:class:`LinkSigning` is the :class:`~ipi_mav.mavlink.codec.SigningHook` the
ground-station port gives every link's codec. It starts with a key (``ipi-mav up
--signing-passphrase`` / ``--signing-key-file``, or the key stored beside the
parameter file) or without one, and :meth:`LinkSigning.setup` changes it at run time,
as ArduPilot's ``GCS_MAVLINK::handle_setup_signing`` does
(``libraries/GCS_MAVLink/GCS_Signing.cpp``):

* the key and the initial timestamp of SETUP_SIGNING are stored (ArduPilot writes
  them to its ``StorageKeys`` area; here, with ``--params FILE``, the key goes to
  ``FILE.signing``, see :func:`stored_key_path`) and put to use at once on **every**
  ground-station link (``load_signing_key`` enables signing on all channels);
* from then on each link signs what it sends and refuses unsigned or badly signed
  frames except RADIO_STATUS and RADIO (``accept_unsigned_callback``'s
  ``accept_list``; ArduPilot also accepts everything on channel 0, its USB port,
  which has no equivalent here);
* a key of all zeros (MAVProxy's ``signing remove`` sends it with timestamp 0)
  switches signing off on every link and deletes the stored key. ArduPilot disables
  only when the timestamp is 0 too and would otherwise sign with the zero key; here
  the zero key always disables (a zero key authenticates nothing).

The frame check itself is :class:`ipi_mav.mavlink.signing.MavSigning` (signature
before timestamp, one table of streams for all links); a key change builds a new one
and installs it on every registered codec. Sans-IO except for the stored key file,
which is written atomically with mode 0600. No clock is read: the caller passes
``now_unix_s``.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path
from typing import Any

from ipi_mav.errors import ConfigError
from ipi_mav.fileio import atomic_path
from ipi_mav.mavlink.signing import KEY_LEN, MavSigning, SigningConfig

__all__ = ["LinkSigning", "stored_key_path"]

_log = logging.getLogger(__name__)


def stored_key_path(params_path: str | os.PathLike[str] | None) -> Path | None:
    """Where the key set by SETUP_SIGNING is kept: ``FILE.signing`` beside ``--params FILE``.

    The file holds the 32-byte key as 64 hex digits and a newline (the format
    ``--signing-key-file`` reads), mode 0600. ``None`` without a parameter file: the
    key then lives as long as the process (as ArduPilot's would without storage).
    """
    if params_path is None:
        return None
    p = Path(params_path)
    return p.with_name(p.name + ".signing")


class LinkSigning:
    """The signing state of all ground-station links of one vehicle (a ``SigningHook``).

    Parameters
    ----------
    config : SigningConfig or None
        The key to start with; None: unsigned until SETUP_SIGNING sets one.
    now_unix_s : float or None
        Wall clock at start [Unix s]; our signing timestamp starts no earlier.
    key_path : path or None
        Where SETUP_SIGNING's key is stored (:func:`stored_key_path`); None: not stored.
    """

    def __init__(self, config: SigningConfig | None = None, *, now_unix_s: float | None = None,
                 key_path: str | os.PathLike[str] | None = None) -> None:
        self._mavs: list[Any] = []
        self._now_unix_s = now_unix_s
        self._key_path = None if key_path is None else Path(key_path)
        self._signing = None if config is None else MavSigning(config, now_unix_s=now_unix_s)

    @classmethod
    def at_start(cls, config: SigningConfig | None, *,
                 params_path: str | os.PathLike[str] | None,
                 now_unix_s: float | None) -> LinkSigning:
        """The start-up state: ``config`` if given, else the key stored beside ``params_path``.

        ArduPilot loads its stored key at boot (``load_signing_key``); a key given on
        the command line wins over the stored one (and does not overwrite it).

        Raises
        ------
        ConfigError
            The stored key file exists but cannot be read or holds no valid key.
        """
        key_path = stored_key_path(params_path)
        if config is None and key_path is not None and key_path.is_file():
            config = SigningConfig.from_key_file(key_path)
            _log.info("signing key %s loaded from %s", config.key_id, key_path)
        return cls(config, now_unix_s=now_unix_s, key_path=key_path)

    @property
    def enabled(self) -> bool:
        """True while the links sign and require signed frames."""
        return self._signing is not None

    @property
    def signing(self) -> MavSigning | None:
        """The frame checker in use (its ``stats`` count refusals); None when off."""
        return self._signing

    @property
    def key_path(self) -> Path | None:
        """Where a key set by SETUP_SIGNING is stored, or None."""
        return self._key_path

    def update_time(self, unix_s: float) -> None:
        """Move the signing timestamp of every link up to the wall clock ``unix_s`` [Unix s].

        ArduPilot does the same from GPS time (``update_signing_timestamp``,
        GCS_Signing.cpp); without it an idle vehicle's timestamp, advanced only by the
        frames it sends, would fall behind and a newly connecting client would refuse
        its first frames as a stale stream. Never goes backwards.
        """
        self._now_unix_s = unix_s
        if self._signing is not None:
            self._signing.update_time(unix_s)

    def configure(self, mav: Any) -> None:
        """``SigningHook``: register a link's pymavlink object; sign it if a key is set."""
        if not any(m is mav for m in self._mavs):
            self._mavs.append(mav)
        if self._signing is not None:
            self._signing.configure(mav)

    def setup(self, secret_key: bytes, initial_timestamp: int) -> str:
        """Apply a SETUP_SIGNING: store the key, sign every link with it; "" or why not.

        Parameters
        ----------
        secret_key : bytes
            32 bytes; all zero switches signing off.
        initial_timestamp : int
            Signing timestamp to start from [10 µs ticks since 2015-01-01 UTC].

        Returns
        -------
        str
            Empty if applied; else the reason (nothing changed, e.g. the key file
            could not be written, or the timestamp is out of range).
        """
        key = bytes(secret_key)
        if len(key) != KEY_LEN:
            return f"SETUP_SIGNING key has {len(key)} bytes, not {KEY_LEN}"
        if not any(key):
            why = self._store(None)
            if why:
                return why
            self.disable()
            return ""
        try:
            config = SigningConfig(secret_key=key, initial_timestamp=int(initial_timestamp))
        except ConfigError as exc:
            return str(exc)
        why = self._store(key)
        if why:
            return why
        signing = MavSigning(config, now_unix_s=self._now_unix_s)
        for mav in self._mavs:
            signing.configure(mav)
        self._signing = signing
        _log.info("SETUP_SIGNING: key %s in use on %d link(s)", config.key_id, len(self._mavs))
        return ""

    def disable(self) -> None:
        """Switch signing off on every link: unsigned frames in and out again."""
        for mav in self._mavs:
            s = mav.signing
            s.secret_key = None
            s.sign_outgoing = False
            s.allow_unsigned_callback = None
            s.stream_timestamps = {}
            if "check_signature" in vars(mav):  # MavSigning's verifier on the instance
                del mav.check_signature
        if self._signing is not None:
            _log.info("signing switched off on %d link(s)", len(self._mavs))
        self._signing = None

    def _store(self, key: bytes | None) -> str:
        path = self._key_path
        if path is None:
            return ""
        try:
            if key is None:
                path.unlink(missing_ok=True)
                return ""
            with atomic_path(path) as tmp:
                os.chmod(tmp, 0o600)  # before the key is in it
                tmp.write_text(key.hex() + "\n", encoding="ascii")
        except OSError as exc:
            return f"signing key not stored in {path}: {exc.strerror or exc}"
        return ""
