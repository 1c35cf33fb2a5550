"""``run_paper``: the search, the rows, the figures and the table files, in one directory."""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ipi_mav.control.ipdt import PAPER_BENCHMARK, IpdtModel
from ipi_mav.control.metrics import DisturbanceMetrics
from ipi_mav.errors import ConfigError
from ipi_mav.experiments.paper.auv import AuvSection, run_auv_section
from ipi_mav.experiments.paper.figures import FIGURE_FILES, draw_figures
from ipi_mav.experiments.paper.rows import (
    TableRow,
    build_rows,
    fmt_or_dash,
    json_num,
    search_csv,
    table_csv,
    table_md,
)
from ipi_mav.experiments.paper.search import IpiSearchResult, search_ipi_row
from ipi_mav.experiments.paper.simulate import DT_S, T_END_S
from ipi_mav.fileio import atomic_write_json, atomic_write_text

__all__ = ["PaperReport", "format_summary", "run_paper"]


@dataclass(frozen=True)
class PaperReport:
    """What :func:`run_paper` produced."""

    out_dir: Path
    rows: tuple[TableRow, ...]
    search: IpiSearchResult
    regulatory: DisturbanceMetrics
    files: tuple[Path, ...]
    elapsed_s: float
    extra: dict[str, Any] = field(default_factory=dict)
    auv: AuvSection | None = None


def _prepare_out_dir(out_dir: str | os.PathLike[str]) -> Path:
    """``out_dir``, created if missing and checked writable (ConfigError otherwise)."""
    path = Path(out_dir)
    if path.exists() and not path.is_dir():
        raise ConfigError(f"--out {str(path)!r} exists and is not a directory; give a directory")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"cannot create output directory {str(path)!r}: {exc.strerror}") from exc
    if not os.access(path, os.W_OK | os.X_OK):
        raise ConfigError(f"output directory {str(path)!r} is not writable")
    return path


def run_paper(
    out_dir: str | os.PathLike[str],
    *,
    quick: bool = False,
    dt_s: float = DT_S,
    progress: Callable[[str], None] | None = None,
    auv: bool = True,
) -> PaperReport:
    """Regenerate the paper's Table and figures into ``out_dir`` (created if missing).

    Parameters
    ----------
    out_dir : path
        Output directory; every file is written atomically (temp file + rename).
    quick : bool
        Coarse zeta/k search (for tests); labelled in the outputs.
    dt_s : float
        Simulation step for the table and figures, s (> 0, <= 0.1).
    progress : callable, optional
        Called with a short message at each stage (the CLI prints them).
    auv : bool
        Also the AUV section (:mod:`ipi_mav.experiments.paper.auv`: identification, the
        paper's and the identified Kp flown on the 6-DOF model, Kp(u) and d(u)).

    Returns
    -------
    PaperReport

    Raises
    ------
    ConfigError
        ``out_dir`` exists and is not a directory, or cannot be created/written;
        bad ``dt_s``.
    """
    t0 = time.perf_counter()
    if not (isinstance(dt_s, int | float) and math.isfinite(dt_s) and 0.0 < dt_s <= 0.1):
        raise ConfigError(f"dt_s must be in (0, 0.1] s, got {dt_s!r}")
    out = _prepare_out_dir(out_dir)
    say = progress or (lambda _msg: None)
    model = PAPER_BENCHMARK

    say("searching zeta and k for the I + PI row" + (" (quick)" if quick else ""))
    search = search_ipi_row(model=model, quick=quick, dt_s=float(dt_s))
    rows = build_rows(search)

    say("drawing figures")
    fig_paths, extra, reg_m = draw_figures(out, model, search, float(dt_s))

    section = run_auv_section(out, quick=quick, progress=say) if auv else None
    if section is not None:
        extra = {**extra, "auv": section.as_json()}

    say("writing the table")
    paths = _write_tables(out, _table_json(model, float(dt_s), rows, search, reg_m, extra),
                          rows, search)
    return PaperReport(out_dir=out, rows=rows, search=search, regulatory=reg_m,
                       files=tuple(paths + fig_paths + list(section.files if section else ())),
                       elapsed_s=time.perf_counter() - t0, extra=extra, auv=section)


def _write_tables(out: Path, table_json: dict[str, Any], rows: tuple[TableRow, ...],
                  search: IpiSearchResult) -> list[Path]:
    """``table.csv``, ``table.md``, ``table.json``, ``search.csv`` into ``out``."""
    paths = [out / "table.csv", out / "table.md", out / "table.json", out / "search.csv"]
    atomic_write_text(paths[0], table_csv(rows))
    atomic_write_text(paths[1], table_md(rows, search))
    atomic_write_json(paths[2], table_json, indent=2)
    atomic_write_text(paths[3], search_csv(search))
    return paths


def _table_json(model: IpdtModel, dt_s: float, rows: tuple[TableRow, ...],
                search: IpiSearchResult, reg_m: DisturbanceMetrics,
                extra: dict[str, Any]) -> dict[str, Any]:
    """``table.json``: the plant, the simulation, the rows, the search, the figures' data."""
    return {
        "plant": {"kp": model.kp, "dead_time_s": model.dead_time_s},
        "simulation": {
            "dt_s": dt_s,
            "t_end_s": T_END_S,
            "setpoint_step": 1.0,
            "metrics": "rise 10-90 %, settling 2 % band, overshoot % of the setpoint step",
        },
        "rows": [r.as_json() for r in rows],
        "ipi_search": {
            "zeta": search.zeta,
            "k": search.k,
            "kc": search.kc,
            "ti_s": search.ti_s,
            "wn_rad_s": search.wn_rad_s,
            "cost_rms_relative_error": search.cost,
            "quick": search.quick,
            "n_grid": sum(1 for p in search.points if p.stage == "grid"),
            "n_refine": sum(1 for p in search.points if p.stage == "refine"),
            "cost_definition": (
                "sqrt(mean(((ours - paper)/paper)^2)) over rise, settling, overshoot"
            ),
        },
        "regulatory": {
            "disturbance": "unit step at the plant input at t = 20 s, setpoint 0",
            **{k: json_num(v) for k, v in reg_m.as_dict().items()},
        },
        "figures": list(FIGURE_FILES),
        **{k: v for k, v in extra.items()},
    }


def format_summary(report: PaperReport) -> str:
    """A short plain-text summary of a :class:`PaperReport` (what the CLI prints)."""
    s = report.search
    lines = [
        f"Kadam Table I on 0.0506 e^(-6s)/s (ours / paper), written to {report.out_dir}",
        f"  {'method':<20} {'rise s':>16} {'settling s':>18} {'overshoot %':>16}  status",
    ]
    for r in report.rows:
        def cell(a: float, b: float) -> str:
            return f"{fmt_or_dash(a)} / {b:g}"

        lines.append(
            f"  {r.method:<20} {cell(r.rise_s, r.paper_rise_s):>16} "
            f"{cell(r.settling_s, r.paper_settling_s):>18} "
            f"{cell(r.overshoot_pct, r.paper_overshoot_pct):>16}  {r.status}"
        )
    lines.append(
        f"  I + PI: zeta = {s.zeta:.4f}, k = {s.k:.4f} (search{', quick' if s.quick else ''}; "
        f"Kc = {s.kc:.4f}, Ti = {s.ti_s:.2f} s), RMS relative error {100 * s.cost:.2f} %"
    )
    g = report.regulatory
    lines.append(
        f"  regulatory (unit input step): peak deviation {g.peak_deviation:.3f}, "
        f"{g.peak_time_s:.1f} s after the step; recovery {fmt_or_dash(g.recovery_time_s, 1)} s, "
        f"IAE {g.iae:.1f}"
    )
    if report.auv is not None:
        lines += _auv_summary(report.auv)
    lines.append(f"  {len(report.files)} files in {report.elapsed_s:.1f} s")
    return "\n".join(lines)


def _auv_summary(section: AuvSection) -> list[str]:
    """The AUV section's lines of :func:`format_summary`."""
    lines = ["NPS AUV II at 0.8 m/s, zeta = 0.7, wn = 0.03, 10 m step, 6-DOF "
             f"({section.flight_duration_s:g} s{', quick' if section.quick else ''}):"]
    for c in section.cases:
        m = {k: (math.nan if v is None else float(v)) for k, v in c.metrics.items()}
        lines.append(
            f"  {c.label:<34} Kc = {c.kc_rad_per_m:.4f}: rise {fmt_or_dash(m['rise_s'])} s, "
            f"settling {fmt_or_dash(m['settling_s'])} s, overshoot "
            f"{fmt_or_dash(m['overshoot_pct'])} %, peak stern {fmt_or_dash(m['peak_stern_deg'], 1)}"
            " deg")
    kps = ", ".join(f"{u:g}: {r.kp:.4g}" for u, r in sorted(section.identification.items()))
    lines.append(f"  Kp(u) by the tangent, m/s per rad: {kps}")
    return lines
