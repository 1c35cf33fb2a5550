"""The sim's ground truth: the rows of its truth CSV and the writer of the file.

One row per HIL_STATE_QUATERNION sent (:data:`TRUTH_CSV_COLUMNS`: SI units, NED, full
``repr`` precision). The program (:class:`sim.program.SimProgram`) returns them as
:class:`TruthRow` records; the shell (or the in-process flight) writes them with a
:class:`TruthCsvWriter`, so both write the same bytes.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import IO, NamedTuple

from ipi_mav.fileio import StreamingFile, temp_path
from sim.core import TruthState

__all__ = ["FLUSH_EVERY_ROWS", "TRUTH_CSV_COLUMNS", "TruthCsvWriter", "TruthRow"]

#: Rows between flushes of the truth file to the OS (25: one second of sim time at the
#: default 25 Hz truth rate), so a parent can salvage a killed simulator's rows.
FLUSH_EVERY_ROWS = 25

#: Columns of the optional ground-truth CSV (one row per HIL_STATE_QUATERNION sent).
TRUTH_CSV_COLUMNS = (
    "time_s", "north_m", "east_m", "depth_m", "roll_rad", "pitch_rad", "yaw_rad",
    "u_m_s", "v_m_s", "w_m_s", "p_rad_s", "q_rad_s", "r_rad_s",
    "rudder_rad", "stern_rad", "bow_port_rad", "bow_stbd_rad", "prop_rpm", "stern_cmd_rad",
)


class TruthRow(NamedTuple):
    """One truth row: the plant's state when a HIL_STATE_QUATERNION went out, and the
    stern-plane command [rad] of the step that led to it."""

    truth: TruthState
    stern_cmd_rad: float


class TruthCsvWriter(StreamingFile):
    """The sim's ground-truth CSV (:data:`TRUTH_CSV_COLUMNS`, SI units, NED, full ``repr``
    precision): rows written to a temp file beside ``path``
    (:func:`ipi_mav.fileio.temp_path`: ``.truth.PID-N.tmp.csv``, so a parent may salvage it
    after a kill -9 and the next start removes it if not), moved into place on close
    (``keep=False`` discards them). A full disk stops the rows, not the simulator
    (:class:`ipi_mav.fileio.StreamingFile`; the rows written are kept). Also used by
    :mod:`ipi_mav.experiments.inprocess`, which must write the sim process's bytes."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self._tmp = temp_path(self.path)
        self._fh: IO[str] | None = open(self._tmp, "x", encoding="utf-8", newline="")  # noqa: SIM115
        self._put(",".join(TRUTH_CSV_COLUMNS) + "\n")
        self.flush()
        self._unflushed = 0

    def write(self, tr: TruthState, stern_cmd_rad: float) -> None:
        """Append the row of ``tr`` with the stern-plane command ``stern_cmd_rad`` [rad]."""
        a = tr.actuators
        values = (tr.time_usec / 1e6, *tr.position_ned_m, *tr.euler_rad,
                  *tr.velocity_body_m_s, *tr.rates_body_rad_s,
                  a.rudder_rad, a.stern_rad, a.bow_port_rad, a.bow_stbd_rad, a.prop_rpm,
                  stern_cmd_rad)
        self._put(",".join(map(repr, map(float, values))) + "\n")  # full precision
        self._unflushed += 1
        if self._unflushed >= FLUSH_EVERY_ROWS:  # a kill -9 loses at most these rows
            self._unflushed = 0
            self.flush()

    def write_row(self, row: TruthRow) -> None:
        """Append a :class:`TruthRow` (a record of the program)."""
        self.write(row.truth, row.stern_cmd_rad)

    def close(self, *, keep: bool = True) -> None:
        """Close the file: moved into place (``keep``; also after a full disk stopped the
        rows: what was written is kept) or discarded. Idempotent."""
        if self._fh is None and (self.error is None or not self._tmp.exists()):
            return
        super().close()
        if keep:
            os.replace(self._tmp, self.path)
        else:
            self._tmp.unlink(missing_ok=True)
