"""``ipi-mav tune``: Kadam's I + PI settings and the loop's stability margins for an IPDT model.

Examples::

    ipi-mav tune --kp 0.0506 --dead-time 6 --zeta 0.7 --k 1 --json
    ipi-mav tune --vehicle npsauv --speed-m-s 0.8 --zeta 0.7 --wn 0.03 --model linear --json

The first prints ``kc``, ``ti_s``, ``wn_rad_s``, ``ts_s`` (paper eqs. (10)-(12)), the gain
crossover, phase margin (degrees, at this CLI edge) and delay margin of the loop
(continuous closed forms), the critical total dead time and the largest stable ``k``.

The second tunes on the vehicle's model ``--model`` (``tangent``, ``ipdt-lsq``,
``ipdt-lag``: identified by the stern-plane step at the speed; ``linear``: the 6-DOF model
linearised at trim) and returns the margins of the sampled loop (zero-order hold at
``--rate-hz``, the actuator lag, the delay exact): ``phase_margin_deg``,
``delay_margin_s`` (the largest extra link delay the depth loop tolerates) and
``heading_delay_margin_s`` (the same for the PD heading hold, from the linearised
sway-yaw plant).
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
    parser.add_argument("--kp", type=float, default=None,
                        help="process (integrator) gain Kp, output units/s per input unit "
                             "(m/s per rad for depth)")
    parser.add_argument("--dead-time", type=float, default=None, dest="dead_time_s",
                        metavar="SECONDS", help="dead time d, s (>= 0)")
    parser.add_argument("--vehicle", choices=("npsauv",), default=None,
                        help="tune on this vehicle's model instead of --kp/--dead-time")
    parser.add_argument("--speed-m-s", type=float, default=0.8, dest="speed_m_s",
                        help="held surge speed of the vehicle, m/s (default 0.8)")
    parser.add_argument("--model", choices=("tangent", "ipdt-lsq", "ipdt-lag", "linear"),
                        default="linear",
                        help="the vehicle's depth model (default linear: the linearised 6-DOF)")
    parser.add_argument("--rate-hz", type=float, default=10.0, dest="rate_hz",
                        help="control rate of the sampled loop, Hz (default 10; --vehicle)")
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


def vehicle_report(*, vehicle: str, speed_m_s: float, model: str, zeta: float,
                   k: float | None, wn_rad_s: float | None, rate_hz: float) -> dict[str, Any]:
    """Tune on ``model`` of ``vehicle`` at ``speed_m_s`` and report the sampled loops' margins.

    Raises
    ------
    ConfigError
        Bad speed, rate or tuning.
    """
    from ipi_mav.autopilot.config import HeadingLoopConfig
    from ipi_mav.control.ipdt import IpdtModel
    from ipi_mav.control.tuning import tune_ipi
    from ipi_mav.validate import in_range, positive
    from sim.loop_models import identified_fits, loop_predictions, model_gain

    in_range("speed_m_s", speed_m_s, 0.0, 2.5)
    positive("rate_hz", rate_hz, "Hz")
    kp, d = model_gain(model, speed_m_s)
    tuning = tune_ipi(IpdtModel(kp=kp, dead_time_s=d), zeta=zeta, wn_rad_s=wn_rad_s, k=k)
    hd = HeadingLoopConfig()
    pred = loop_predictions(vehicle=vehicle, model=model, kc=tuning.kc, ti_s=tuning.ti_s,
                            rate_hz=rate_hz, speed_m_s=speed_m_s,
                            heading_gains=(hd.k_psi, hd.k_r_s, hd.sign))
    fit = identified_fits(speed_m_s).get(model)
    heading = pred.heading
    return {
        "vehicle": vehicle, "speed_m_s": speed_m_s, "model": model, "rate_hz": rate_hz,
        "kp": kp, "dead_time_s": None if fit is None else fit.dead_time_s,
        "lag_s": None if fit is None else fit.lag_s,
        "kc": tuning.kc, "ti_s": tuning.ti_s, "wn_rad_s": tuning.wn_rad_s, "zeta": tuning.zeta,
        "k": tuning.k,
        "gain_crossover_rad_s": _json_number(pred.depth.gain_crossover_rad_s),
        "phase_margin_deg": _json_number(pred.depth.phase_margin_deg),
        "delay_margin_s": _json_number(pred.depth_critical_link_delay_s),
        "stable": pred.depth.nominal_stable,
        "heading_gain_crossover_rad_s": (None if heading is None
                                         else _json_number(heading.gain_crossover_rad_s)),
        "heading_phase_margin_deg": (None if heading is None
                                     else _json_number(heading.phase_margin_deg)),
        "heading_delay_margin_s": _json_number(pred.heading_critical_link_delay_s),
    }


def run(args: argparse.Namespace) -> int:
    """Run ``ipi-mav tune``; return the exit code (0)."""
    from ipi_mav.errors import ConfigError

    if args.vehicle is not None:
        if args.kp is not None or args.dead_time_s is not None:
            raise ConfigError("give either --vehicle or --kp and --dead-time, not both")
        rep = vehicle_report(vehicle=args.vehicle, speed_m_s=args.speed_m_s, model=args.model,
                             zeta=args.zeta, k=args.k, wn_rad_s=args.wn_rad_s,
                             rate_hz=args.rate_hz)
        if args.json:
            print(json.dumps(rep, indent=2, allow_nan=False))
        else:
            print("\n".join(f"  {key:<28} {val}" for key, val in rep.items()))
        return 0
    if args.kp is None or args.dead_time_s is None:
        raise ConfigError("give --kp and --dead-time (an IPDT model), or --vehicle npsauv")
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
