"""``ipi-mav tune``: Kadam's I + PI settings and the loop's stability margins for an IPDT model.

Example::

    ipi-mav tune --kp 0.0506 --dead-time 6 --zeta 0.7 --k 1 --json

prints ``kc``, ``ti_s``, ``wn_rad_s``, ``ts_s`` (paper eqs. (10)-(12)), the gain
crossover, phase margin (degrees, at this CLI edge) and delay margin of the loop,
the critical total dead time and the largest stable ``k`` for this ``zeta``.
"""

from __future__ import annotations

import argparse
import json
import math
from typing import Any

__all__ = ["add_parser", "run", "tune_report"]


def add_parser(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Register the ``tune`` subcommand."""
    parser = subparsers.add_parser(
        "tune",
        help="I + PI settings and stability margins for an IPDT process",
        description=(
            "Tune Kadam's I + PI controller for G(s) = Kp e^(-d s)/s (Kc = 2 zeta wn/Kp, "
            "Ti = 2 zeta/wn; wn given, or wn = 4k/(zeta (Ts + d)) with Ts = d/Kp) and report "
            "the loop's gain crossover, phase margin and delay margin."
        ),
    )
    parser.add_argument("--kp", type=float, required=True,
                        help="process (integrator) gain Kp, output units/s per input unit "
                             "(m/s per rad for depth)")
    parser.add_argument("--dead-time", type=float, required=True, dest="dead_time_s",
                        metavar="SECONDS", help="dead time d, s (>= 0)")
    parser.add_argument("--zeta", type=float, required=True, help="damping factor (> 0)")
    spec = parser.add_mutually_exclusive_group(required=True)
    spec.add_argument("--k", type=float, help="aggressiveness factor k of wn = 4k/(zeta (Ts + d))")
    spec.add_argument("--wn", type=float, dest="wn_rad_s", metavar="RAD_S",
                      help="natural frequency wn, rad/s")
    parser.add_argument("--json", action="store_true", help="print JSON instead of a table")
    parser.set_defaults(func=run)


def _json_number(value: float | None) -> float | None:
    """JSON has no inf/NaN: map them to null."""
    if value is None or not math.isfinite(value):
        return None
    return value


def tune_report(
    *, kp: float, dead_time_s: float, zeta: float, k: float | None, wn_rad_s: float | None
) -> dict[str, Any]:
    """Compute the tuning and margins; return them as a JSON-ready dict (SI units, degrees for PM).

    Raises
    ------
    ConfigError
        Any invalid input (see :func:`ipi_mav.control.tuning.tune_ipi`).
    """
    from ipi_mav.control.analysis import loop_margins, max_stable_k
    from ipi_mav.control.ipdt import IpdtModel
    from ipi_mav.control.tuning import tune_ipi
    from ipi_mav.errors import ConfigError

    model = IpdtModel(kp=kp, dead_time_s=dead_time_s)
    tuning = tune_ipi(model, zeta=zeta, wn_rad_s=wn_rad_s, k=k)
    margins = loop_margins(model, kc=tuning.kc, ti_s=tuning.ti_s)
    try:
        k_max: float | None = max_stable_k(model, zeta=tuning.zeta)
    except ConfigError:
        k_max = None  # the k form is undefined for this model (Ts + d <= 0)
    return {
        "inputs": {
            "kp": model.kp,
            "dead_time_s": model.dead_time_s,
            "zeta": tuning.zeta,
            "k": k,
            "wn_rad_s": wn_rad_s,
        },
        "kc": tuning.kc,
        "ti_s": tuning.ti_s,
        "ki_per_s": tuning.ki_per_s,
        "wn_rad_s": tuning.wn_rad_s,
        "zeta": tuning.zeta,
        "k": tuning.k,
        "ts_s": tuning.ts_s,
        "gain_crossover_rad_s": margins.gain_crossover_rad_s,
        "phase_margin_deg": margins.phase_margin_deg,
        "phase_margin_no_delay_deg": math.degrees(margins.phase_margin_no_delay_rad),
        "delay_margin_s": margins.delay_margin_s,
        "critical_dead_time_s": margins.critical_dead_time_s,
        "stable": margins.stable,
        "max_stable_k": _json_number(k_max),
    }


_ROWS: tuple[tuple[str, str, str], ...] = (
    ("kc", "Kc (eq. 10)", "input/output units"),
    ("ti_s", "Ti (eq. 10)", "s"),
    ("ki_per_s", "Kc/Ti", "input/output units/s"),
    ("wn_rad_s", "wn", "rad/s"),
    ("ts_s", "Ts = d/Kp (eq. 12)", "s (as written; dimensionally odd)"),
    ("gain_crossover_rad_s", "gain crossover", "rad/s"),
    ("phase_margin_deg", "phase margin", "deg"),
    ("delay_margin_s", "delay margin", "s"),
    ("critical_dead_time_s", "critical dead time", "s"),
    ("stable", "stable", ""),
    ("max_stable_k", "max stable k", ""),
)


def _format_table(report: dict[str, Any]) -> str:
    inp = report["inputs"]
    spec = f"k = {inp['k']:g}" if inp["k"] is not None else f"wn = {inp['wn_rad_s']:g} rad/s"
    lines = [
        f"I + PI tuning for Kp = {inp['kp']:g}, d = {inp['dead_time_s']:g} s, "
        f"zeta = {inp['zeta']:g}, {spec}",
    ]
    for key, label, unit in _ROWS:
        value = report[key]
        if value is None:
            text = "-"
        elif isinstance(value, bool):
            text = "yes" if value else "NO"
        else:
            text = f"{value:.6g}"
        lines.append(f"  {label:<22} {text:>14} {unit}")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    """Run ``ipi-mav tune``; return the exit code (0)."""
    report = tune_report(
        kp=args.kp,
        dead_time_s=args.dead_time_s,
        zeta=args.zeta,
        k=args.k,
        wn_rad_s=args.wn_rad_s,
    )
    if args.json:
        print(json.dumps(report, indent=2, allow_nan=False))
    else:
        print(_format_table(report))
    return 0
