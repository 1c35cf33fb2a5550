"""A sweep's results: ``OUT/results.json`` and ``OUT/results.csv``, the rows keyed by point.

Both files are rewritten atomically (temp file + ``os.replace``) by
:meth:`SweepResult.save`; ``results.json`` holds the metadata (versions of ipi-mav,
pymavlink, numpy, python; the grid; ...) and the rows, ``results.csv`` one row per
point in the columns :data:`CSV_COLUMNS` (unit-suffixed names).
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import platform
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from ipi_mav.errors import ConfigError
from ipi_mav.experiments.sweep.point import SweepPoint
from ipi_mav.fileio import atomic_write_json, atomic_write_text

__all__ = ["CSV_COLUMNS", "MEASURED", "PREDICTED", "WATCHED", "SweepResult", "finite_or_none",
           "versions"]

#: The measured columns of a row (what a point executor reports).
MEASURED = ("rise_s", "settling_s", "overshoot_pct", "iae", "peak_stern_deg",
            "latency_median_s", "latency_p99_s", "realtime_factor",
            "autotune_kp", "autotune_dead_time_s")
#: The predicted columns of a row (:func:`ipi_mav.control.predict.predict_point`).
PREDICTED = ("pred_rise_s", "pred_settling_s", "pred_overshoot_pct", "pred_iae",
             "pred_stable", "pred_sim_stable", "pred_envelope_ratio", "pred_peak_stern_deg",
             "critical_dead_time_s", "critical_link_delay_s", "delay_margin_s",
             "sampling_delay_s", "heading_critical_link_delay_s", "pred_heading_stable",
             "pred_unstable_loop", "critical_link_delay_tangent_s",
             "critical_link_delay_ipdt_lsq_s", "critical_link_delay_ipdt_lag_s",
             "critical_link_delay_linear_s")
#: Every delayed loop watched (:mod:`ipi_mav.experiments.sweep.loops`).
WATCHED = ("unstable_loop", "heading_stable", "yaw_envelope_deg", "yaw_envelope_ratio",
           "stern_sat_frac", "rudder_sat_frac")

#: Columns of ``results.csv``, in order (the axes, then results, then predictions).
CSV_COLUMNS: tuple[str, ...] = (
    "key", "status", "error",
    *(f.name for f in fields(SweepPoint)),
    "link_delay_applied_s", "transport_delay_s", "dead_time_s",
    "stable", "stability_reason", "envelope_ratio",
    *WATCHED,
    *MEASURED,
    *PREDICTED,
    "wall_time_s", "run_dir",
)


def finite_or_none(v: Any) -> float | None:
    """``v`` as a finite float, or None (None, a bool, not a number, NaN or infinite)."""
    if v is None or isinstance(v, bool):
        return None
    try:
        f = float(v)
    except (TypeError, ValueError):
        return None
    return f if math.isfinite(f) else None


def versions() -> dict[str, str]:
    """Versions of ipi-mav, python, numpy, pymavlink and scipy (for the metadata)."""
    from importlib import metadata

    from ipi_mav import __version__

    out = {"ipi-mav": __version__, "python": platform.python_version(),
           "numpy": np.__version__}
    for dist in ("pymavlink", "scipy"):
        try:
            out[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            out[dist] = "not installed"
    return out



def _csv_text(rows: Sequence[Mapping[str, Any]]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(CSV_COLUMNS)
    for row in rows:
        out = []
        for col in CSV_COLUMNS:
            v = row.get(col)
            if v is None:
                out.append("")
            elif isinstance(v, bool):
                out.append("true" if v else "false")
            elif isinstance(v, float):
                out.append(repr(v) if math.isfinite(v) else "")
            else:
                out.append(str(v))
        w.writerow(out)
    return buf.getvalue()


@dataclass
class SweepResult:
    """The rows of a sweep (``results.json``'s ``rows``, keyed by point) and its metadata."""

    out_dir: Path
    rows: dict[str, dict[str, Any]] = field(default_factory=dict)
    meta: dict[str, Any] = field(default_factory=dict)
    ran: int = 0
    skipped: int = 0

    @property
    def json_path(self) -> Path:
        """``OUT/results.json``."""
        return self.out_dir / "results.json"

    @property
    def csv_path(self) -> Path:
        """``OUT/results.csv``."""
        return self.out_dir / "results.csv"

    def failed(self) -> list[dict[str, Any]]:
        """Rows with ``status != "ok"``."""
        return [r for r in self.rows.values() if r.get("status") != "ok"]

    @classmethod
    def load(cls, out_dir: str | os.PathLike[str]) -> SweepResult:
        """Read ``OUT/results.json`` (an empty result if there is none).

        Raises
        ------
        ConfigError
            The file exists but is not a sweep's results.
        """
        out = Path(out_dir)
        res = cls(out_dir=out)
        try:
            data = json.loads(res.json_path.read_text(encoding="utf-8"))
        except FileNotFoundError:
            return res
        except (OSError, json.JSONDecodeError) as exc:
            raise ConfigError(f"{res.json_path}: not a readable sweep result ({exc}); "
                              "move it away or choose another --out") from None
        rows = data.get("rows") if isinstance(data, dict) else None
        if not isinstance(rows, list):
            raise ConfigError(f"{res.json_path}: no 'rows' list; not a sweep result")
        res.meta = {k: v for k, v in data.items() if k != "rows"}
        res.rows = {str(r["key"]): dict(r) for r in rows if isinstance(r, dict) and "key" in r}
        return res

    def save(self) -> None:
        """Write ``results.json`` and ``results.csv`` atomically."""
        self.out_dir.mkdir(parents=True, exist_ok=True)
        rows = list(self.rows.values())
        payload = {**self.meta, "rows": rows}
        atomic_write_json(self.json_path, payload, indent=1)
        atomic_write_text(self.csv_path, _csv_text(rows))

