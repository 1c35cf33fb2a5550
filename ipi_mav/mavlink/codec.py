"""MAVLink 2 codec: bytes in, messages out, and back; no sockets, no clocks.

:class:`MavCodec` wraps one :class:`pymavlink.dialects.v20.ardupilotmega.MAVLink`
instance (MAVLink 2 on the wire, the ``ardupilotmega`` dialect, which
contains ``common.xml``). It is the only place where ipi-mav turns bytes into
messages, so every process (sim, autopilot, link emulator, ground-station
side) shares one behaviour for garbage, counters and signing.

Datagram semantics
------------------
:meth:`MavCodec.feed` takes **one whole datagram** (UDP: one ``recvfrom``),
which may hold zero, one or several MAVLink frames, and returns the decoded
messages. Nothing is carried over to the next datagram: a frame truncated at
the end of a datagram is counted as bad bytes, never glued to the next one.

Two paths, one result:

* **fast path**: the datagram is exactly one MAVLink 2 (or 1) frame, judged
  from the header length byte; it goes straight to ``MAVLink.decode`` (about
  30 % cheaper than ``parse_char``, see ``perf-baselines.md``);
* **robust path**: anything else (several frames, garbage, truncation) goes
  through pymavlink's ``parse_buffer`` with ``robust_parsing=True``.

Garbage never raises: bad prefixes, bad lengths, CRC failures, unknown
message ids and rejected signatures are dropped and counted in
:attr:`MavCodec.stats` (:class:`CodecStats`).

Hostile input is bounded in cost: pymavlink's parser walks garbage one byte
at a time in Python, so a datagram longer than ``max_datagram_bytes``
(default :data:`MAX_DATAGRAM_BYTES`, room for 14 full-size MAVLink 2 frames)
is refused whole and counted (``oversize_datagrams``, ``bad_bytes``), and
garbage before the first start byte is skipped with one ``bytes.find``.

Signing
-------
``signing`` takes a :class:`SigningHook`, an object whose ``configure(mav)``
sets up ``mav.signing`` (secret key, ``sign_outgoing``, unsigned-message
policy). MAVLink 2 signing itself is issue 7's job; the hook is the seam, so
both decode paths and :meth:`MavCodec.encode` already honour whatever the hook
configures (pymavlink checks signatures inside ``decode`` and signs inside
``pack``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple, Protocol

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from ipi_mav.errors import ConfigError

__all__ = ["CodecStats", "EncodedAhead", "ExpectedFrame", "MavCodec", "SigningHook",
           "mavlink2"]

_V2_MARKER = 0xFD
_V1_MARKER = 0xFE
_V2_OVERHEAD = 12  # 10 header bytes + 2 CRC bytes
_V1_OVERHEAD = 8  # 6 header bytes + 2 CRC bytes
_SIGNATURE_LEN = 13
_IFLAG_SIGNED = 0x01

#: Largest datagram :meth:`MavCodec.feed` parses (bytes); larger ones are refused and counted.
MAX_DATAGRAM_BYTES = 4096


class SigningHook(Protocol):
    """Seam for MAVLink 2 signing (issue 7): configures ``mav.signing`` once."""

    def configure(self, mav: mavlink2.MAVLink) -> None:
        """Set ``mav.signing`` (key, ``sign_outgoing``, unsigned policy) on a new MAVLink."""


@dataclass
class CodecStats:
    """Running counters of one :class:`MavCodec` (mutable; read them, do not write).

    Attributes
    ----------
    datagrams_in : int
        Datagrams given to :meth:`MavCodec.feed`.
    bytes_in : int
        Bytes given to :meth:`MavCodec.feed`.
    messages_in : int
        Messages decoded and returned.
    messages_out, bytes_out : int
        Messages and bytes produced by :meth:`MavCodec.encode`.
    bad_bytes : int
        Bytes discarded: garbage prefixes, truncated or rejected frames.
    bad_frames : int
        Framed messages rejected: bad CRC, bad length, bad flags, bad signature.
    unknown_messages : int
        Well-framed messages with an id unknown to the dialect (dropped).
    fast_path : int
        Datagrams decoded by the single-frame fast path.
    oversize_datagrams : int
        Datagrams longer than the codec's ``max_datagram_bytes``, refused unparsed.
    predicted : int
        Datagrams recognised as a frame predicted by :meth:`MavCodec.expect` (no decoding;
        also counted in ``fast_path``).
    """

    datagrams_in: int = 0
    bytes_in: int = 0
    messages_in: int = 0
    messages_out: int = 0
    bytes_out: int = 0
    bad_bytes: int = 0
    bad_frames: int = 0
    unknown_messages: int = 0
    fast_path: int = 0
    oversize_datagrams: int = 0
    predicted: int = 0


class EncodedAhead(NamedTuple):
    """Frames packed by :meth:`MavCodec.encode_ahead`, not yet sent (see there)."""

    seq: int  #: the codec's sequence number when they were packed (the first frame's)
    msgs: tuple[mavlink2.MAVLink_message, ...]
    frames: tuple[bytes, ...]


class ExpectedFrame(NamedTuple):
    """A frame a peer will probably send, packed ahead by :meth:`MavCodec.expect`."""

    frame: bytes
    msg: mavlink2.MAVLink_message  #: what decoding ``frame`` gives (it was packed from this)


class MavCodec:
    """Sans-IO MAVLink 2 encoder/decoder for one local identity.

    Parameters
    ----------
    system_id : int
        Our MAVLink system id, 1..255 (stamped on every encoded message).
    component_id : int
        Our MAVLink component id, 0..255.
    signing : SigningHook or None
        Optional MAVLink 2 signing set-up (issue 7). ``None``: unsigned.
    max_datagram_bytes : int
        Datagrams longer than this are refused unparsed (bounded cost under a flood).

    Attributes
    ----------
    mav : pymavlink.dialects.v20.ardupilotmega.MAVLink
        The underlying pymavlink object. Use its ``*_encode`` methods to build
        messages (``codec.mav.hil_sensor_encode(...)``) and :meth:`encode` to
        turn them into bytes; never call ``mav.send`` (there is no file).
    stats : CodecStats
        Running counters.

    Examples
    --------
    >>> codec = MavCodec(system_id=1, component_id=1)
    >>> data = codec.encode(codec.mav.heartbeat_encode(12, 3, 0, 0, 3))
    >>> [m.get_type() for m in MavCodec(system_id=255, component_id=190).feed(data)]
    ['HEARTBEAT']
    """

    __slots__ = ("_decode", "_max_datagram_bytes", "_peer_mavs", "mav", "stats")

    def __init__(self, *, system_id: int, component_id: int,
                 signing: SigningHook | None = None,
                 max_datagram_bytes: int = MAX_DATAGRAM_BYTES) -> None:
        if max_datagram_bytes < 280:
            raise ConfigError(
                f"max_datagram_bytes={max_datagram_bytes} cannot hold one MAVLink 2 frame; "
                "use >= 280"
            )
        self._max_datagram_bytes = max_datagram_bytes
        if not 1 <= system_id <= 255:
            raise ConfigError(f"system_id={system_id} is out of range; use 1..255")
        if not 0 <= component_id <= 255:
            raise ConfigError(f"component_id={component_id} is out of range; use 0..255")
        mav = mavlink2.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        mav.robust_parsing = True
        if signing is not None:
            signing.configure(mav)
        self.mav = mav
        self.stats = CodecStats()
        self._decode = mav.decode
        self._peer_mavs: dict[tuple[int, int], mavlink2.MAVLink] = {}

    @property
    def system_id(self) -> int:
        """Our MAVLink system id."""
        return int(self.mav.srcSystem)

    @property
    def component_id(self) -> int:
        """Our MAVLink component id."""
        return int(self.mav.srcComponent)

    def encode(self, msg: mavlink2.MAVLink_message) -> bytes:
        """Pack ``msg`` as one MAVLink 2 frame with our ids and the next sequence number.

        Parameters
        ----------
        msg : MAVLink_message
            A message built with ``codec.mav.*_encode`` or a dialect class.

        Returns
        -------
        bytes
            The frame, ready to send as one datagram (or to concatenate).
        """
        mav = self.mav
        data: bytes = msg.pack(mav)
        mav.seq = (mav.seq + 1) & 0xFF
        stats = self.stats
        stats.messages_out += 1
        stats.bytes_out += len(data)
        return data

    def encode_ahead(self, msgs: Sequence[mavlink2.MAVLink_message]) -> EncodedAhead | None:
        """Pack ``msgs`` as the next frames *without* using up their sequence numbers.

        For a shell that knows what it will probably send next (the sim's speculative
        lockstep step): :meth:`take_ahead` later returns these frames, and only then
        advances the sequence number and the counters, as :meth:`encode` of each would
        have. ``None`` when signing is on (a signature's timestamp cannot be taken back).
        """
        mav = self.mav
        signing = mav.signing
        if signing is not None and signing.sign_outgoing:
            return None
        seq0 = mav.seq
        frames: list[bytes] = []
        try:
            for msg in msgs:
                frames.append(msg.pack(mav))
                mav.seq = (mav.seq + 1) & 0xFF
        finally:
            mav.seq = seq0
        return EncodedAhead(seq0, tuple(msgs), tuple(frames))

    def take_ahead(self, ahead: EncodedAhead,
                   msgs: Sequence[mavlink2.MAVLink_message]) -> tuple[bytes, ...] | None:
        """The frames of :meth:`encode_ahead` if ``msgs`` are the very message objects it
        packed and nothing was encoded since (same sequence number); else ``None``.

        On success the sequence number and counters advance as after :meth:`encode`
        of each message, so the bytes on the wire do not depend on the shortcut.
        """
        mav = self.mav
        packed = ahead.msgs
        n = len(packed)
        if mav.seq != ahead.seq or len(msgs) != n:
            return None
        for i in range(n):
            if msgs[i] is not packed[i]:
                return None
        frames = ahead.frames
        mav.seq = (ahead.seq + n) & 0xFF
        stats = self.stats
        stats.messages_out += n
        stats.bytes_out += len(frames[0]) if n == 1 else sum(map(len, frames))
        return frames

    def expect(self, msg: mavlink2.MAVLink_message, *, seq: int, src_system: int,
               src_component: int) -> ExpectedFrame | None:
        """Pack ``msg`` as the frame a peer with these ids would send with sequence ``seq``.

        For a shell that can predict the peer's next message (the sim, when the
        autopilot repeats its controls): :meth:`feed` given the result recognises a
        datagram equal to that frame byte for byte and returns ``msg`` itself instead
        of decoding it; equal bytes decode to equal fields, so nothing downstream can
        tell. ``None`` when this codec checks signatures (a peer's signature cannot
        be predicted). ``msg`` should carry wire values (floats that survive float32),
        e.g. the fields of a message decoded earlier.
        """
        mav = self.mav
        if mav.signing.secret_key is not None:
            return None
        key = (src_system, src_component)
        peer = self._peer_mavs.get(key)
        if peer is None:
            if len(self._peer_mavs) > 16:
                self._peer_mavs.clear()
            peer = mavlink2.MAVLink(None, srcSystem=src_system, srcComponent=src_component)
            self._peer_mavs[key] = peer
        peer.seq = seq & 0xFF
        return ExpectedFrame(msg.pack(peer), msg)

    def feed(self, data: bytes,
             expected: ExpectedFrame | None = None) -> list[mavlink2.MAVLink_message]:
        """Decode one whole datagram into messages; garbage is counted, never raised.

        Parameters
        ----------
        data : bytes
            One datagram (zero or more concatenated MAVLink 1/2 frames).
        expected : ExpectedFrame, optional
            A prediction from :meth:`expect`: if ``data`` equals its frame, its
            message is returned without decoding (counted as a fast-path datagram).

        Returns
        -------
        list of MAVLink_message
            The valid messages in arrival order (unknown ids and bad frames dropped).
        """
        stats = self.stats
        n = len(data)
        stats.datagrams_in += 1
        stats.bytes_in += n
        if expected is not None and data == expected.frame:
            stats.predicted += 1
            stats.fast_path += 1
            stats.messages_in += 1
            return [expected.msg]
        if n >= _V2_OVERHEAD and data[0] == _V2_MARKER:
            iflags = data[2]
            length = data[1] + _V2_OVERHEAD + (_SIGNATURE_LEN if iflags & _IFLAG_SIGNED else 0)
            if length == n and not iflags & ~_IFLAG_SIGNED:
                stats.fast_path += 1
                return self._decode_one(data)
        elif n >= _V1_OVERHEAD and data[0] == _V1_MARKER and data[1] + _V1_OVERHEAD == n:
            stats.fast_path += 1
            return self._decode_one(data)
        if n > self._max_datagram_bytes:
            stats.oversize_datagrams += 1
            stats.bad_bytes += n
            return []
        start = _first_start_byte(data)
        if start < 0:
            stats.bad_bytes += n
            return []
        if start:
            stats.bad_bytes += start
            data = data[start:]
        return self._decode_robust(data)

    def _decode_one(self, data: bytes) -> list[mavlink2.MAVLink_message]:
        stats = self.stats
        try:
            msg = self._decode(bytearray(data))
        except Exception:  # MAVError, or anything pymavlink lets escape on hostile input
            stats.bad_frames += 1
            stats.bad_bytes += len(data)
            return []
        if isinstance(msg, mavlink2.MAVLink_unknown):
            stats.unknown_messages += 1
            return []
        stats.messages_in += 1
        return [msg]

    def _decode_robust(self, data: bytes) -> list[mavlink2.MAVLink_message]:
        stats = self.stats
        mav = self.mav
        out: list[mavlink2.MAVLink_message] = []
        try:
            parsed = mav.parse_buffer(data) or []
        except Exception:  # robust_parsing should prevent it; never let garbage raise
            parsed = []
            stats.bad_frames += 1
        for msg in parsed:
            if isinstance(msg, mavlink2.MAVLink_bad_data):
                stats.bad_bytes += len(msg.data)
                if msg.reason != "Bad prefix":
                    stats.bad_frames += 1
            elif isinstance(msg, mavlink2.MAVLink_unknown):
                stats.unknown_messages += 1
            else:
                out.append(msg)
        leftover = mav.buf_len()
        if leftover:
            stats.bad_bytes += leftover  # a truncated frame: datagrams never continue
        # Reset the parser so that nothing carries over to the next datagram.
        mav.buf = bytearray()
        mav.buf_index = 0
        mav.expected_length = mavlink2.HEADER_LEN_V1 + 2
        mav.have_prefix_error = False
        stats.messages_in += len(out)
        return out


def _first_start_byte(data: bytes) -> int:
    """Index of the first MAVLink 1 or 2 start byte in ``data``, or -1 if there is none."""
    v2 = data.find(_V2_MARKER)
    v1 = data.find(_V1_MARKER)
    if v2 < 0:
        return v1
    if v1 < 0:
        return v2
    return min(v1, v2)
