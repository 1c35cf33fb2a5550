"""The record of a run: named, unit-bearing signals, and a CSV that streams to disk.

One row per **control update** of the autopilot (the depth loop's rate, 10 Hz
by default, in sim time). Every column name carries its unit
(``depth_m``, ``pitch_rate_rad_s``, ``saturated_flag`` for a 0/1 flag), so
``to_csv()`` needs no separate unit row and tools consume signals by name.

Signals (NED, z positive down; angles in radians):

===================== =====================================================================
``time_s``            sim time of the sensor message that triggered the update [s]
``setpoint_m``        depth target [m] (NaN while no target: depth loop not engaged)
``depth_m``           depth the autopilot computed from ``HIL_SENSOR.abs_pressure`` [m]
``true_depth_m``      ground-truth depth from ``HIL_STATE_QUATERNION.alt`` [m] (NaN if none yet)
``stern_rad``         stern-plane command sent, after saturation [rad]
``stern_unsat_rad``   controller output before saturation [rad]
``ff_i_rad``          feedforward I term (Kc/Ti ∫ r dt) [rad]
``fb_p_rad``          feedback P term (−Kc y) [rad]
``fb_i_rad``          feedback I term (−Kc/Ti ∫ y dt) [rad]
``saturated_flag``    1 when the stern command was clipped, else 0
``pitch_rad``         pitch θ from the ground-truth attitude quaternion [rad]
``pitch_rate_rad_s``  pitch rate q from ``HIL_SENSOR.ygyro`` [rad/s]
``heave_m_s``         body heave velocity w, ground-truth NED velocity rotated to body [m/s]
``surge_m_s``         body surge velocity u, the same way [m/s]
``heading_rad``       yaw ψ from the attitude quaternion [rad], wrapped to (−π, π]
``heading_setpoint_rad`` heading the rudder loop holds [rad]
``rudder_rad``        rudder command [rad]
``prop_rpm``          propeller command [rpm]
``engaged_flag``      1 when the depth loop is closed, else 0
===================== =====================================================================

:class:`CsvLogWriter` writes rows as they come and is flushed by its owner (the
autopilot shell flushes at least once per wall-clock second), so a run killed
mid-way leaves a CSV readable up to the last flush. Floats are written with
``repr`` (shortest round-trip form), which makes the file bit-reproducible for a
bit-reproducible run and exact to read back.
"""

from __future__ import annotations

import io
import os
from dataclasses import dataclass
from pathlib import Path
from typing import IO, NamedTuple

import numpy as np
from numpy.typing import NDArray

from ipi_mav.errors import ConfigError
from ipi_mav.fileio import StreamingFile, atomic_write_text

__all__ = ["RUNLOG_COLUMNS", "CsvLogWriter", "LogRecord", "RunLog", "RunLogRecorder"]


class LogRecord(NamedTuple):
    """One control update, as the autopilot core records it (see the module table for units).

    Immutable (a named tuple: built once per control update, about 3x faster than a
    frozen dataclass of 19 fields).
    """

    time_s: float
    setpoint_m: float
    depth_m: float
    true_depth_m: float
    stern_rad: float
    stern_unsat_rad: float
    ff_i_rad: float
    fb_p_rad: float
    fb_i_rad: float
    saturated_flag: float
    pitch_rad: float
    pitch_rate_rad_s: float
    heave_m_s: float
    surge_m_s: float
    heading_rad: float
    heading_setpoint_rad: float
    rudder_rad: float
    prop_rpm: float
    engaged_flag: float

    def as_tuple(self) -> tuple[float, ...]:
        """The values in :data:`RUNLOG_COLUMNS` order, as floats."""
        return tuple(map(float, self))


#: CSV header, in column order (each name ends in its unit).
RUNLOG_COLUMNS: tuple[str, ...] = LogRecord._fields

Array = NDArray[np.float64]


@dataclass(frozen=True, eq=False)
class RunLog:
    """A run's signals as equal-length numpy arrays (see the module table for units).

    Build one with :class:`RunLogRecorder`, :meth:`from_records` or :meth:`from_csv`.
    """

    time_s: Array
    setpoint_m: Array
    depth_m: Array
    true_depth_m: Array
    stern_rad: Array
    stern_unsat_rad: Array
    ff_i_rad: Array
    fb_p_rad: Array
    fb_i_rad: Array
    saturated_flag: Array
    pitch_rad: Array
    pitch_rate_rad_s: Array
    heave_m_s: Array
    surge_m_s: Array
    heading_rad: Array
    heading_setpoint_rad: Array
    rudder_rad: Array
    prop_rpm: Array
    engaged_flag: Array

    def __post_init__(self) -> None:
        n = None
        for name in RUNLOG_COLUMNS:
            arr = getattr(self, name)
            if not isinstance(arr, np.ndarray) or arr.ndim != 1:
                raise ConfigError(f"RunLog.{name} must be a 1-D numpy array, got {type(arr)!r}")
            if n is None:
                n = arr.shape[0]
            elif arr.shape[0] != n:
                raise ConfigError(
                    f"RunLog.{name} has {arr.shape[0]} samples but time_s has {n}: "
                    "all signals must have the same length"
                )

    def __len__(self) -> int:
        return int(self.time_s.shape[0])

    @property
    def names(self) -> tuple[str, ...]:
        """Signal names, in CSV column order."""
        return RUNLOG_COLUMNS

    def signal(self, name: str) -> Array:
        """The signal called ``name`` (a :data:`RUNLOG_COLUMNS` entry)."""
        if name not in RUNLOG_COLUMNS:
            raise ConfigError(
                f"unknown RunLog signal {name!r}: valid names are {', '.join(RUNLOG_COLUMNS)}"
            )
        arr: Array = getattr(self, name)
        return arr

    @classmethod
    def from_records(cls, records: list[LogRecord] | tuple[LogRecord, ...]) -> RunLog:
        """Stack records into arrays."""
        rows = [r.as_tuple() for r in records]
        return cls._from_rows(rows)

    @classmethod
    def _from_rows(cls, rows: list[tuple[float, ...]]) -> RunLog:
        data = np.asarray(rows, dtype=np.float64).reshape(len(rows), len(RUNLOG_COLUMNS))
        return cls(**{name: data[:, i].copy() for i, name in enumerate(RUNLOG_COLUMNS)})

    @classmethod
    def empty(cls) -> RunLog:
        """A log with no samples."""
        return cls._from_rows([])

    def to_csv(self, path: str | os.PathLike[str] | None = None) -> str:
        """Write (if ``path`` is given) and return the CSV text: header, then one row per sample.

        Written atomically: to a temporary file next to ``path``, then renamed.
        """
        buf = io.StringIO()
        buf.write(_header_line())
        for row in zip(*(getattr(self, n) for n in RUNLOG_COLUMNS), strict=True):
            buf.write(_format_row(tuple(float(v) for v in row)))
        text = buf.getvalue()
        if path is not None:
            atomic_write_text(path, text)
        return text

    @classmethod
    def from_csv(cls, path: str | os.PathLike[str]) -> RunLog:
        """Read a CSV written by :meth:`to_csv` or :class:`CsvLogWriter`.

        A last line cut short by a kill mid-write is dropped; any other bad line
        raises :class:`~ipi_mav.errors.ConfigError`.
        """
        text = Path(path).read_text(encoding="utf-8")
        lines = text.split("\n")
        if not lines or lines[0] != ",".join(RUNLOG_COLUMNS):
            raise ConfigError(
                f"{path}: not an ipi-mav run CSV (header must be {','.join(RUNLOG_COLUMNS)})"
            )
        body = lines[1:]
        # A complete file ends with "\n", so the final element is "" ; a partial one is dropped.
        if body and not text.endswith("\n"):
            body = body[:-1]
        rows: list[tuple[float, ...]] = []
        for lineno, line in enumerate(body, start=2):
            if not line:
                continue
            parts = line.split(",")
            if len(parts) != len(RUNLOG_COLUMNS):
                raise ConfigError(
                    f"{path}:{lineno}: {len(parts)} fields, expected {len(RUNLOG_COLUMNS)}"
                )
            try:
                rows.append(tuple(float(p) for p in parts))
            except ValueError:
                raise ConfigError(f"{path}:{lineno}: non-numeric field in {line!r}") from None
        return cls._from_rows(rows)


class RunLogRecorder:
    """Collects :class:`LogRecord` rows in memory (lists, not per-row ``vstack``)."""

    def __init__(self) -> None:
        self._rows: list[tuple[float, ...]] = []

    def append(self, record: LogRecord) -> None:
        """Add one record."""
        self._rows.append(record.as_tuple())

    def __len__(self) -> int:
        return len(self._rows)

    def to_runlog(self) -> RunLog:
        """The rows so far as a :class:`RunLog`."""
        return RunLog._from_rows(list(self._rows))


class CsvLogWriter(StreamingFile):
    """Streams :class:`LogRecord` rows to a CSV file.

    The header is written on open. :meth:`flush` pushes buffered rows to the OS
    (the owner calls it at least once per wall-clock second); :meth:`close`
    flushes and closes. Usable as a context manager. A full disk stops the
    logging, not the writer's owner (:class:`ipi_mav.fileio.StreamingFile`).
    """

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        self._fh: IO[str] | None = open(self.path, "w", encoding="utf-8", newline="")  # noqa: SIM115
        self._fh.write(_header_line())
        self._fh.flush()  # readers never see a file without its header
        self.rows_written = 0

    def write(self, record: LogRecord) -> None:
        """Append one row (buffered)."""
        if self._put(_format_row(record.as_tuple())):
            self.rows_written += 1



def _header_line() -> str:
    return ",".join(RUNLOG_COLUMNS) + "\n"


def _format_row(values: tuple[float, ...]) -> str:
    # repr: the shortest text that reads back to the same float; every NaN is "nan"
    # (a loop in C: one row per control update of a flight)
    return ",".join(map(repr, values)) + "\n"
