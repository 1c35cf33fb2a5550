"""Our Table: each method's row beside the paper's, and the files it is written as."""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from ipi_mav.control.metrics import StepMetrics
from ipi_mav.errors import SimulationError
from ipi_mav.experiments.paper.published import PAPER_TABLE, paper_row
from ipi_mav.experiments.paper.search import IpiSearchResult, rel_errors

__all__ = ["REPRODUCED_REL_TOL", "TableRow", "build_rows", "fmt_or_dash", "json_num",
           "metric_json", "search_csv", "table_csv", "table_md"]

#: Relative tolerance under which a row counts as reproduced (each of rise, settling, overshoot).
REPRODUCED_REL_TOL = 0.05


def json_num(value: float) -> float | None:
    """``value`` for JSON: None when it is not finite (no value)."""
    return float(value) if math.isfinite(value) else None


def fmt_or_dash(value: float, digits: int = 2) -> str:
    """``value`` with ``digits`` decimals, or "-" when it is not finite."""
    return f"{value:.{digits}f}" if math.isfinite(value) else "-"


def metric_json(m: StepMetrics) -> dict[str, float | None]:
    """Rise, settling and overshoot of ``m`` for JSON (null when there is no value)."""
    return {
        "rise_s": json_num(m.rise_time_s),
        "settling_s": json_num(m.settling_time_s),
        "overshoot_pct": json_num(m.overshoot_pct),
    }


@dataclass(frozen=True)
class TableRow:
    """One row of our Table: our values, the paper's, the differences, and a status."""

    key: str
    method: str
    rise_s: float
    settling_s: float
    overshoot_pct: float
    paper_rise_s: float
    paper_settling_s: float
    paper_overshoot_pct: float
    status: str
    note: str

    @property
    def diff_rise_s(self) -> float:
        """Ours minus the paper's rise time, s (NaN when we have no value)."""
        return self.rise_s - self.paper_rise_s

    @property
    def diff_settling_s(self) -> float:
        """Ours minus the paper's settling time, s."""
        return self.settling_s - self.paper_settling_s

    @property
    def diff_overshoot_pct(self) -> float:
        """Ours minus the paper's overshoot, percentage points."""
        return self.overshoot_pct - self.paper_overshoot_pct

    def as_json(self) -> dict[str, Any]:
        """JSON-ready dict; NaN (no value) becomes null."""
        out: dict[str, Any] = {"method": self.method, "key": self.key}
        for name in ("rise_s", "settling_s", "overshoot_pct"):
            out[name] = json_num(getattr(self, name))
        for name in ("rise_s", "settling_s", "overshoot_pct"):
            out[f"paper_{name}"] = getattr(self, f"paper_{name}")
        for name in ("rise_s", "settling_s", "overshoot_pct"):
            out[f"diff_{name}"] = json_num(getattr(self, f"diff_{name}"))
        out["status"] = self.status
        out["note"] = self.note
        return out


def build_rows(search: IpiSearchResult) -> tuple[TableRow, ...]:
    """Our Table: the I + PI row from ``search``, then the peers' rows, in the paper's order."""
    return (_ipi_row(search), *_peer_rows())


def _ipi_row(search: IpiSearchResult) -> TableRow:
    p = paper_row("ipi")
    m = search.metrics
    errs = rel_errors(m, p)
    reproduced = all(math.isfinite(e) and abs(e) <= REPRODUCED_REL_TOL for e in errs)
    settings = (
        f"zeta = {search.zeta:.4f}, k = {search.k:.4f} (found by search, the paper does not "
        f"state them): Kc = {search.kc:.4f}, Ti = {search.ti_s:.3f} s, "
        f"wn = {search.wn_rad_s:.5f} rad/s; RMS relative error {100 * search.cost:.2f} %"
    )
    if reproduced:
        status = "reproduced (zeta, k fitted)"
        note = settings + (
            f"; every metric within {100 * REPRODUCED_REL_TOL:.0f} %. This shows the row is "
            "attainable with the paper's tuning rule; being fitted, it does not confirm the "
            "paper's (unstated) zeta and k"
        )
    else:
        status = "not reproduced"
        worst = max(range(3), key=lambda i: abs(errs[i]))
        name = ("rise time", "settling time", "overshoot")[worst]
        note = (
            settings + f"; closest pair still misses the {name} by {100 * errs[worst]:+.1f} %. "
            "Likely reasons: zeta and k are not stated in the paper (only 2 free parameters for "
            "3 targets), and the paper's simulation details (solver, step, settling definition) "
            "are not stated"
        )
    if search.quick:
        note += " [quick search: coarse grid, short refinement]"
    return TableRow(
        key="ipi",
        method=p.method,
        rise_s=m.rise_time_s,
        settling_s=m.settling_time_s,
        overshoot_pct=m.overshoot_pct,
        paper_rise_s=p.rise_s,
        paper_settling_s=p.settling_s,
        paper_overshoot_pct=p.overshoot_pct,
        status=status,
        note=note,
    )


def _peer_rows() -> list[TableRow]:
    """The peers' rows: not simulated while their published tuning formula is missing."""
    from ipi_mav.control.peers import peer_method

    rows: list[TableRow] = []
    for p in PAPER_TABLE[1:]:
        peer = peer_method(p.key)
        if peer.tune is None:
            rows.append(
                TableRow(
                    key=p.key,
                    method=p.method,
                    rise_s=math.nan,
                    settling_s=math.nan,
                    overshoot_pct=math.nan,
                    paper_rise_s=p.rise_s,
                    paper_settling_s=p.settling_s,
                    paper_overshoot_pct=p.overshoot_pct,
                    status="formula not found",
                    note=(
                        f"not simulated: the published tuning formula of {peer.citation} "
                        "could not be found in the available literature, and is not invented "
                        "(see docs/paper.md)"
                    ),
                )
            )
        else:  # pragma: no cover - no peer formula is available yet
            raise SimulationError(f"peer {p.key} has a formula but no simulation path yet")
    return rows


_CSV_FIELDS = (
    "method",
    "rise_s",
    "paper_rise_s",
    "diff_rise_s",
    "settling_s",
    "paper_settling_s",
    "diff_settling_s",
    "overshoot_pct",
    "paper_overshoot_pct",
    "diff_overshoot_pct",
    "status",
    "note",
)


def table_csv(rows: Sequence[TableRow]) -> str:
    """``table.csv``: one line per method, ours, the paper's and the difference."""
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(_CSV_FIELDS)
    for row in rows:
        js = row.as_json()
        writer.writerow(
            ["" if js[f] is None else (f"{js[f]:.4f}" if isinstance(js[f], float) else js[f])
             for f in _CSV_FIELDS]
        )
    return buf.getvalue()


def table_md(rows: Sequence[TableRow], search: IpiSearchResult) -> str:
    """``table.md``: the Table in Markdown, with the notes and the search's size."""
    lines = [
        "# Kadam, Table I: comparison of time-domain specifications",
        "",
        "Plant `0.0506 e^(-6 s)/s`, unit setpoint step at t = 0; rise 10-90 %, settling into a "
        "2 % band, overshoot in % of the step. Each cell: ours / paper (ours - paper).",
        "",
        "| Method | Rise time (s) | Settling time (s) | Overshoot (%) | Status |",
        "|---|---|---|---|---|",
    ]
    for r in rows:
        def cell(ours: float, paper: float) -> str:
            if not math.isfinite(ours):
                return f"- / {paper:g}"
            return f"{ours:.2f} / {paper:g} ({ours - paper:+.2f})"

        lines.append(
            f"| {r.method} | {cell(r.rise_s, r.paper_rise_s)} | "
            f"{cell(r.settling_s, r.paper_settling_s)} | "
            f"{cell(r.overshoot_pct, r.paper_overshoot_pct)} | {r.status} |"
        )
    lines += ["", "Notes:", ""]
    lines += [f"- **{r.method}**: {r.note}." for r in rows]
    lines += [
        "",
        f"I + PI search: {sum(1 for p in search.points if p.stage == 'grid')} grid points, "
        f"{sum(1 for p in search.points if p.stage == 'refine')} refinement evaluations "
        "(all in `search.csv`); cost = RMS relative error over rise, settling and overshoot.",
        "",
    ]
    return "\n".join(lines)


def search_csv(search: IpiSearchResult) -> str:
    """``search.csv``: every (zeta, k) the search evaluated, grid then refinement."""
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(
        ["stage", "zeta", "k", "kc", "ti_s", "rise_s", "settling_s", "overshoot_pct", "cost"]
    )
    for p in search.points:
        writer.writerow(
            [p.stage]
            + [
                "" if not math.isfinite(v) else f"{v:.6g}"
                for v in (p.zeta, p.k, p.kc, p.ti_s, p.rise_s, p.settling_s, p.overshoot_pct,
                          p.cost)
            ]
        )
    return buf.getvalue()

