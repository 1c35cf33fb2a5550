"""The telemetry log (``.tlog``): its writer, its reader, and the sequence numbers it logs.

The ``.tlog`` format of MAVProxy / QGroundControl / pymavlink's
``mavutil.mavlogfile``: a plain concatenation of records, each an 8-byte
**big-endian** unsigned timestamp in microseconds followed by one raw MAVLink
frame (``struct.pack(">Q", t_us) + msg.get_msgbuf()``). pymavlink's
``mavlogdump.py`` reads it.

ipi-mav writes **sim time** as the timestamp (microseconds since the sim's
t = 0, i.e. since the Unix epoch for tools that print dates: a run starts on
1970-01-01). Wall-clock stamps would make two runs of the same lockstep
experiment differ; sim-time stamps keep the log bit-identical for a given seed.

:class:`TlogPacker` numbers the logged frames of each source contiguously, so a
retransmission over the wire never shifts the sequence numbers in the log.
"""

from __future__ import annotations

import os
import struct
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import IO, Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from ipi_mav.fileio import StreamingFile

__all__ = ["TlogPacker", "TlogWriter", "read_tlog"]

_TLOG_STAMP = struct.Struct(">Q")


class TlogWriter(StreamingFile):
    """Append MAVLink frames to a ``.tlog`` with sim-time stamps.

    Parameters
    ----------
    path
        File to create (truncated if it exists).

    Notes
    -----
    Records are buffered; the owner calls :meth:`flush` at least once per
    wall-clock second so that a killed run leaves a log readable up to the last
    flush (a record cut short at the end is skipped by :func:`read_tlog` and by
    pymavlink).
    """

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        self._fh: IO[bytes] | None = open(self.path, "wb")  # noqa: SIM115
        self.records = 0

    def write(self, time_us: int, frame: bytes) -> None:
        """Append one record: ``time_us`` (sim time, µs, >= 0) then one raw MAVLink frame."""
        if self._put(_TLOG_STAMP.pack(time_us) + frame):
            self.records += 1

    def write_frames(self, time_us: int, frames: Sequence[bytes]) -> None:
        """Append one record per frame, all stamped ``time_us`` (sim time, µs, >= 0).

        The same bytes as :meth:`write` of each, in one call to the file (a sensor
        message and its answer: one buffered write per lockstep cycle).
        """
        if not frames:
            return
        stamp = _TLOG_STAMP.pack(time_us)
        if self._put(stamp + stamp.join(frames)):
            self.records += len(frames)


def read_tlog(path: str | os.PathLike[str]) -> Iterator[tuple[int, Any]]:
    """Yield ``(time_us, message)`` from a ``.tlog`` written by :class:`TlogWriter`.

    Frames are decoded with :class:`ipi_mav.mavlink.codec.MavCodec`; a truncated last
    record ends the iteration. Meant for tests and tools (pymavlink's
    ``mavutil.mavlink_connection(path)`` reads the same files).
    """
    from ipi_mav.mavlink.codec import MavCodec

    data = Path(path).read_bytes()
    codec = MavCodec(system_id=255, component_id=0)
    pos, n = 0, len(data)
    while pos + _TLOG_STAMP.size + 1 < n:
        (t_us,) = _TLOG_STAMP.unpack_from(data, pos)
        pos += _TLOG_STAMP.size
        length = _frame_length(data, pos)
        if length <= 0 or pos + length > n:
            return
        msgs = codec.feed(data[pos : pos + length])
        pos += length
        for msg in msgs:
            yield int(t_us), msg


def _frame_length(data: bytes, pos: int) -> int:
    marker = data[pos]
    if marker == 0xFD and pos + 3 <= len(data):
        return int(data[pos + 1]) + 12 + (13 if data[pos + 2] & 0x01 else 0)
    if marker == 0xFE and pos + 2 <= len(data):
        return int(data[pos + 1]) + 8
    return -1


class TlogPacker:
    """Gives the logged frames of each source a contiguous sequence number, 0, 1, 2, ...

    A received frame whose sequence number is already the next one of its source
    is logged as received (no cost); one that is not (the source re-sent a frame
    we do not log twice, or a frame was lost) is re-packed with the expected
    number. So the ``.tlog`` never depends on how many retransmissions went over
    the wire, and costs nothing extra when none did.
    """

    def __init__(self) -> None:
        self._next: dict[tuple[int, int], int] = {}
        self._mavs: dict[tuple[int, int], Any] = {}
        self.repacked = 0

    def pack(self, msg: Any) -> bytes:
        """The frame of ``msg`` to log, with its source's next sequence number."""
        head = msg.get_header()
        key = (head.srcSystem, head.srcComponent)
        nxt = self._next
        seq = nxt.get(key, 0)
        nxt[key] = (seq + 1) & 0xFF
        if head.seq == seq:
            raw: bytes = bytes(msg.get_msgbuf())
            return raw
        mav = self._mavs.get(key)
        if mav is None:
            mav = mavlink2.MAVLink(None, srcSystem=key[0], srcComponent=key[1])
            self._mavs[key] = mav
        mav.seq = seq
        self.repacked += 1
        data: bytes = msg.pack(mav)
        return data
