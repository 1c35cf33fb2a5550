"""The ground-station links' telemetry log, ``gcs.tlog``: both directions, wall-clock stamps.

What MAVProxy and QGroundControl write for their link, and what ``mavlogdump.py``,
MAVExplorer and ``mavutil.mavlink_connection("gcs.tlog")`` read: records of an 8-byte
**big-endian** unsigned timestamp in **microseconds since the Unix epoch (wall clock)**
followed by one raw MAVLink frame (pymavlink's ``mavutil.mavlogfile``; the format of
:mod:`ipi_mav.mavlink.tlog`, whose simulator-link log is stamped in sim time instead).
A ground station lives in wall time, so this log is stamped as its own would be.

:class:`GcsTlog` records every frame the ground-station port
(:class:`ipi_mav.gcs.port.GcsPort`) decodes from a ground station and every frame it
sends, once per link (several clients on one ``udpin`` link get the same frame: it is
logged once), on every link (two links' frames interleave in one file, each link with
its own sequence numbers, as a MAVProxy that routes two links logs them).

Writes are batched: records collect in memory and go to the file in one write when
``flush_interval_s`` (1 s) of wall time has passed since the last write or the buffer
holds ``max_buffer_bytes``, and at :meth:`GcsTlog.close`; a killed process leaves a log
readable up to its last write. A write that fails (disk full, file system gone) is a
WARNING on the log and the end of recording; the flight goes on
(:attr:`GcsTlog.dropped` counts what was not written).
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import struct
import time
from pathlib import Path
from typing import IO

__all__ = ["GcsTlog"]

_log = logging.getLogger(__name__)

_STAMP = struct.Struct(">Q")


class GcsTlog:
    """Record ground-station frames into a ``.tlog`` with wall-clock stamps, batched.

    Parameters
    ----------
    path
        The file (created or truncated). If it cannot be opened, a WARNING is logged and
        nothing is recorded (:attr:`active` is False).
    epoch_offset_s
        Added to the ``wall_s`` given to :meth:`record` [s] to get seconds since the Unix
        epoch; default ``time.time() - time.monotonic()`` now (the autopilot shell's
        ``wall_s`` is ``time.monotonic``).
    flush_interval_s
        Longest time [s of wall_s] records wait in memory, > 0.
    max_buffer_bytes
        Write as soon as this many bytes wait, >= 1.
    """

    def __init__(self, path: str | os.PathLike[str], *, epoch_offset_s: float | None = None,
                 flush_interval_s: float = 1.0, max_buffer_bytes: int = 1 << 16) -> None:
        if not (math.isfinite(flush_interval_s) and flush_interval_s > 0.0):
            raise ValueError(f"flush_interval_s={flush_interval_s!r}: must be > 0 s")
        if max_buffer_bytes < 1:
            raise ValueError(f"max_buffer_bytes={max_buffer_bytes!r}: must be >= 1")
        self.path = Path(path)
        self._offset_s = (time.time() - time.monotonic() if epoch_offset_s is None
                          else float(epoch_offset_s))
        self._interval_s = float(flush_interval_s)
        self._max_bytes = int(max_buffer_bytes)
        self._buf = bytearray()
        self._pending = 0
        self._last_write_s: float | None = None
        #: Records written to the file so far.
        self.records = 0
        #: Records lost to a failed open or write.
        self.dropped = 0
        #: Writes to the file so far (each a batch).
        self.writes = 0
        self._fh: IO[bytes] | None = None
        try:
            self._fh = open(self.path, "wb", buffering=0)  # noqa: SIM115 - closed in close()
        except OSError as exc:
            _log.warning("gcs.tlog: cannot open %s (%s); the ground-station links are not "
                         "logged", self.path, exc)

    @property
    def active(self) -> bool:
        """True while records reach the file."""
        return self._fh is not None

    def record(self, frame: bytes, wall_s: float) -> None:
        """Append one raw MAVLink frame seen at ``wall_s`` [s, the shell's monotonic clock]."""
        if self._fh is None:
            self.dropped += 1
            return
        t_us = max(0, int((wall_s + self._offset_s) * 1e6))
        self._buf += _STAMP.pack(t_us)
        self._buf += frame
        self._pending += 1
        if self._last_write_s is None:
            self._last_write_s = wall_s
        if len(self._buf) >= self._max_bytes:
            self._write(wall_s)

    def tick(self, wall_s: float) -> None:
        """Write what waits if ``flush_interval_s`` has passed since the last write."""
        last = self._last_write_s
        if self._buf and last is not None and wall_s - last >= self._interval_s:
            self._write(wall_s)

    def close(self) -> None:
        """Write what waits and close the file (idempotent)."""
        if self._fh is None:
            return
        if self._buf:
            self._write(self._last_write_s or 0.0)
        if self._fh is not None:
            try:
                self._fh.close()
            except OSError as exc:
                _log.warning("gcs.tlog: closing %s failed: %s", self.path, exc)
            self._fh = None

    def _write(self, wall_s: float) -> None:
        fh = self._fh
        if fh is None:
            return
        try:
            data = bytes(self._buf)
            while data:  # an unbuffered file may take less than all of it
                n = fh.write(data)
                if not n:
                    raise OSError("the file took no bytes")
                data = data[n:]
        except OSError as exc:
            self.dropped += self._pending
            _log.warning("gcs.tlog: writing %s failed (%s); recording stops, the vehicle "
                         "flies on (%d records written)", self.path, exc, self.records)
            with contextlib.suppress(OSError):
                fh.close()
            self._fh = None
        else:
            self.records += self._pending
            self.writes += 1
        self._buf.clear()
        self._pending = 0
        self._last_write_s = wall_s
