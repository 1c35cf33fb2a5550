"""What a sweep's rows say: where each series goes unstable, and two sweeps side by side."""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import fields
from typing import Any

from ipi_mav.experiments.sweep.point import SweepPoint
from ipi_mav.experiments.sweep.results import finite_or_none

__all__ = ["compare_at_dead_time", "stability_boundary"]


def _series_key(row: Mapping[str, Any], along: str) -> tuple[tuple[str, Any], ...]:
    skip = {along, "seed"}
    return tuple((f.name, row.get(f.name)) for f in fields(SweepPoint) if f.name not in skip)


#: Per loop: the row's verdict and the predicted critical link delay.
_LOOP_KEYS = {"depth": ("stable", "critical_link_delay_s"),
              "heading": ("heading_stable", "heading_critical_link_delay_s")}


def stability_boundary(rows: Iterable[Mapping[str, Any]], *, along: str = "link_delay_s",
                       loop: str = "depth") -> list[dict[str, Any]]:
    """Where each series of rows goes unstable along ``along`` (default the link delay).

    ``loop``: ``depth`` (the stability rule on the depth, the default) or ``heading`` (the
    heading loop's verdict, :mod:`ipi_mav.experiments.sweep.loops`; the estimate is the
    bracket's midpoint: a stable heading error is noise, whose envelope ratio means nothing).

    A series is the rows that differ only in ``along`` (and the seed). For each,
    with the ``ok`` rows sorted by ``along``: the bracket is the last stable value
    before the first unstable one (by the stability rule, whose ``rho < 0.9``
    threshold leans towards "unstable"); the estimate is where ``log(envelope_ratio)``,
    interpolated linearly between consecutive oscillating (not settled) rows, first
    crosses 0 (``rho = 1``, the marginal loop), else the bracket's midpoint. Also
    returned: the predicted boundary (``critical_link_delay_s`` of the series' rows,
    along the link delay) and the relative difference.

    Returns
    -------
    list of dict
        Per series: ``series`` (the fixed parameters), ``stable_below``,
        ``unstable_from``, ``estimate``, ``predicted``, ``rel_error``, ``resolution``.
    """
    stable_key, pred_key = _LOOP_KEYS[loop]
    groups: dict[tuple[tuple[str, Any], ...], list[Mapping[str, Any]]] = {}
    for row in rows:
        if row.get("status") == "ok" and row.get(stable_key) is not None:
            groups.setdefault(_series_key(row, along), []).append(row)
    out = []
    for series, grp in groups.items():
        grp = sorted(grp, key=lambda r: float(r[along]))
        lo = hi = None
        for a, b in itertools.pairwise(grp):
            if a[stable_key] and not b[stable_key]:
                lo, hi = a, b
                break
        pred = (finite_or_none(grp[0].get(pred_key)) if along == "link_delay_s" else None)
        est: float | None = None
        if lo is not None and hi is not None:
            mid = 0.5 * (float(lo[along]) + float(hi[along]))
            est = _rho_crossing(grp, along, mid) if loop == "depth" else mid
        rel = None if (est is None or not pred) else (est - pred) / pred
        out.append({
            "series": dict(series),
            "stable_below": None if lo is None else lo[along],
            "unstable_from": None if hi is None else hi[along],
            "estimate": est, "predicted": pred, "rel_error": rel,
            "resolution": (1.0 / float(grp[0]["sim_rate_hz"])
                           if grp[0].get("mode") == "lockstep" else None),
            "loop": loop,
            "all_stable": all(bool(r[stable_key]) for r in grp),
            "all_unstable": not any(bool(r[stable_key]) for r in grp),
        })
    return out


def _rho_crossing(grp: list[Mapping[str, Any]], along: str, est: float) -> float:
    """Where ``log(rho)`` crosses 0 between consecutive oscillating rows (``rho`` is
    meaningless for a settled response: its envelopes are the noise); ``est`` if nowhere."""
    osc = [(float(r[along]), finite_or_none(r.get("envelope_ratio"))) for r in grp
           if r.get("stability_reason") != "settled"]
    for (x0, r0), (x1, r1) in itertools.pairwise(osc):
        if r0 is not None and r1 is not None and 0.0 < r0 < 1.0 <= r1:
            return x0 + (x1 - x0) * (0.0 - math.log(r0)) / (math.log(r1) - math.log(r0))
    return est


def compare_at_dead_time(reference: Iterable[Mapping[str, Any]],
                         rows: Iterable[Mapping[str, Any]], *,
                         metrics: Sequence[str] = ("overshoot_pct", "settling_s", "iae"),
                         ) -> list[dict[str, Any]]:
    """Compare ``rows`` (e.g. a real-time sweep) with ``reference`` (e.g. lockstep) at equal
    total dead time.

    For each ``ok`` row, each metric of the ``ok`` reference rows is interpolated
    linearly in ``dead_time_s`` (no extrapolation: ``None`` outside the reference's
    range, or where a bracketing value is missing) and the difference is reported.

    Returns
    -------
    list of dict
        Per row: ``key``, ``link_delay_s``, ``dead_time_s``, ``stable`` and, per
        metric, ``M``, ``ref_M`` and ``diff_M`` (``M - ref_M``).
    """
    ref = sorted((r for r in reference if r.get("status") == "ok"
                  and finite_or_none(r.get("dead_time_s")) is not None),
                 key=lambda r: float(r["dead_time_s"]))
    out = []
    for row in rows:
        if row.get("status") != "ok":
            continue
        d = float(row["dead_time_s"])
        item: dict[str, Any] = {"key": row.get("key"), "link_delay_s": row.get("link_delay_s"),
                                "dead_time_s": d, "stable": row.get("stable")}
        for name in metrics:
            val = finite_or_none(row.get(name))
            ref_val: float | None = None
            for a, b in itertools.pairwise(ref):
                xa, xb = float(a["dead_time_s"]), float(b["dead_time_s"])
                if xa <= d <= xb:
                    ya, yb = finite_or_none(a.get(name)), finite_or_none(b.get(name))
                    if ya is not None and yb is not None:
                        ref_val = ya if xb == xa else ya + (yb - ya) * (d - xa) / (xb - xa)
                    break
            item[name] = val
            item[f"ref_{name}"] = ref_val
            item[f"diff_{name}"] = (None if val is None or ref_val is None else val - ref_val)
        out.append(item)
    return out
