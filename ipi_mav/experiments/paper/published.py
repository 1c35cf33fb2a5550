"""The paper's Table as printed (Kadam, Table I): what every row is compared with."""

from __future__ import annotations

from dataclasses import dataclass

from ipi_mav.errors import ConfigError

__all__ = ["PAPER_TABLE", "PaperRow", "paper_row"]


@dataclass(frozen=True)
class PaperRow:
    """One row of the paper's Table, as printed (Kadam, Table I)."""

    key: str
    method: str
    rise_s: float
    settling_s: float
    overshoot_pct: float


#: The paper's Table, "Comparison of Time Domain specifications", in its order.
PAPER_TABLE: tuple[PaperRow, ...] = (
    PaperRow("ipi", "Proposed I + PI", 18.91, 60.10, 7.68),
    PaperRow("wang_cluett", "Wang - Cluett", 14.63, 146.45, 22.03),
    PaperRow("sree_chidambaram", "Sree - Chidambaram", 4.49, 70.7, 52.06),
    PaperRow("ali_majhi", "Ali - Majhi", 4.1, 51.6, 51.51),
)


def paper_row(key: str) -> PaperRow:
    """The row ``key`` of :data:`PAPER_TABLE` (``ipi``, ``wang_cluett``, ...)."""
    for row in PAPER_TABLE:
        if row.key == key:
            return row
    raise ConfigError(f"no paper row {key!r}")
