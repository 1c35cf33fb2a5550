"""The paper's AUV section (Kadam, "Application to depth control of an autonomous underwater
vehicle (NPS AUV II)"), regenerated on this project's NPS AUV II.

What :func:`run_auv_section` computes, once per run (every identification is cached in
the run: the 0.8 m/s record gives the identification figure, the identified Kp and its
row of Kp(u)):

* **Identification** (:func:`sim.identify.identify_ipdt`): the paper's open-loop test, a
  2° (0.03491 rad) stern-plane step at a held surge speed, 200 s recorded after it, fitted
  by the three methods of :mod:`ipi_mav.control.identification` (``tangent``, the paper's
  construction; ``ipdt-lsq``; ``ipdt-lag``), at :data:`SPEEDS` (0.5-2 m/s; ``quick``:
  :data:`QUICK_SPEEDS`). Kp in m/s of depth rate per rad of stern plane, d and T in s.
* **The paper's case beside ours**, both flown on the full 6-DOF model in lockstep in this
  process (:func:`ipi_mav.experiments.inprocess.run_inprocess`, the simulator's numba step
  when numba is installed, else Python: same bytes): the I + PI tuned by eq. (10) with
  ``zeta = 0.7``, ``wn = 0.03 rad/s`` (the paper's specification) from the paper's
  ``Kp = 0.7918`` and from the identified tangent ``Kp`` at 0.8 m/s (0.5888), the same
  10 m depth step from the 20 m trim at t = 10 s, surge held at 0.8 m/s, the heading hold
  on, seed 0, :data:`FLIGHT_DURATION_S` of sim time (``quick``: :data:`QUICK_FLIGHT_S`).
  Step metrics from the run's ``summary.json`` (rise 10-90 %, 2 % band settling,
  overshoot in % of the step, against the target). Each row also gives the damping and
  natural frequency the gains give on the plant as identified (``Kp_id Kc = 2 zeta wn``,
  ``Kp_id Kc / Ti = wn^2``, eq. (8)) and the depth loop's delay margin on the linearised
  vehicle (:mod:`sim.loop_models`, model ``linear``; sampling and actuator lag included).

Files (in the paper's output directory): :data:`AUV_FILES` figures, ``auv.json``,
``auv.md``, ``auv.csv`` (the cases' rows), ``auv_identification.csv`` (every speed's
fits) and each flight's run directory under ``auv_runs/``.
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ipi_mav.experiments.paper.rows import fmt_or_dash, json_num
from ipi_mav.fileio import atomic_write_json, atomic_write_text

__all__ = ["AUV_FILES", "FLIGHT_DURATION_S", "PAPER_AUV_KP", "QUICK_FLIGHT_S", "QUICK_SPEEDS",
           "SPEEDS", "AuvCase", "AuvSection", "run_auv_section"]

#: The paper's identified process gain at 0.8 m/s, m/s per rad (Kadam, AUV section).
PAPER_AUV_KP = 0.7918
#: The paper's specification (eq. (10)): damping and natural frequency, rad/s.
ZETA, WN_RAD_S = 0.7, 0.03
#: The paper's surge speed, m/s, and the identification speeds of Kp(u), d(u).
SPEED_M_S = 0.8
SPEEDS: tuple[float, ...] = (0.5, 0.8, 1.0, 1.5, 2.0)
QUICK_SPEEDS: tuple[float, ...] = (0.8, 2.0)
#: Sim time of each flight, s (the paper-gain case settles about 330 s after the step).
FLIGHT_DURATION_S = 500.0
QUICK_FLIGHT_S = 120.0
#: The depth step: from the trim depth at t = 0 to +10 m at t = 10 s.
TRIM_DEPTH_M, STEP_M, STEP_TIME_S = 20.0, 10.0, 10.0

#: Figure files of the section, in order.
AUV_FILES: tuple[str, ...] = (
    "fig_auv_identification.png",
    "fig_auv_depth_step.png",
    "fig_auv_states.png",
    "fig_auv_kp_d_vs_speed.png",
)


@dataclass(frozen=True)
class AuvCase:
    """One flown case: the Kp the loop is tuned on, the gains, the measured step metrics."""

    key: str
    label: str
    kp_m_s_per_rad: float
    kc_rad_per_m: float
    ti_s: float
    zeta_on_plant: float
    wn_on_plant_rad_s: float
    delay_margin_s: float
    metrics: dict[str, float | None]
    run_dir: Path
    backend: str

    def as_json(self) -> dict[str, Any]:
        """JSON-ready dict (NaN as null)."""
        return {"key": self.key, "label": self.label, "kp_m_s_per_rad": self.kp_m_s_per_rad,
                "kc_rad_per_m": self.kc_rad_per_m, "ti_s": self.ti_s,
                "zeta_on_plant": self.zeta_on_plant,
                "wn_on_plant_rad_s": self.wn_on_plant_rad_s,
                "delay_margin_linear_s": json_num(self.delay_margin_s), **self.metrics,
                "run_dir": self.run_dir.name, "model_backend": self.backend}


@dataclass(frozen=True)
class AuvSection:
    """What :func:`run_auv_section` produced."""

    identification: dict[float, Any]  # speed -> sim.identify.IdentifyResult
    cases: tuple[AuvCase, ...]
    files: tuple[Path, ...]
    quick: bool
    flight_duration_s: float

    def as_json(self) -> dict[str, Any]:
        """``auv.json``: the test, the identification per speed, the cases."""
        return {
            "quick": self.quick,
            "flight": {"vehicle": "npsauv", "surge_speed_m_s": SPEED_M_S,
                       "trim_depth_m": TRIM_DEPTH_M, "step_m": STEP_M,
                       "step_time_s": STEP_TIME_S, "duration_s": self.flight_duration_s,
                       "zeta": ZETA, "wn_rad_s": WN_RAD_S, "lockstep": True, "seed": 0,
                       "metrics": "rise 10-90 %, settling 2 % band, overshoot % of the step"},
            "identification": [{"speed_m_s": u, "steady": bool(r.steady),
                                "fits": {m: f.to_dict() for m, f in r.fits.items()}}
                               for u, r in sorted(self.identification.items())],
            "cases": [c.as_json() for c in self.cases],
            "figures": list(AUV_FILES),
        }


def _plant_view(kp_plant: float, kc: float, ti_s: float) -> tuple[float, float]:
    """(zeta, wn) that gains Kc, Ti give on ``Kp_plant e^{-ds}/s`` by eq. (8)."""
    wn = math.sqrt(kp_plant * kc / ti_s)
    return kp_plant * kc / (2.0 * wn), wn


def _fly(key: str, label: str, kp: float, dead_time_s: float, kp_plant: float, out: Path,
         duration_s: float) -> tuple[AuvCase, Path]:
    """Fly one case in-process; its row and its run directory."""
    from ipi_mav.autopilot.config import DepthLoopConfig
    from ipi_mav.autopilot.schedule import parse_depth_steps
    from ipi_mav.experiments.inprocess import run_inprocess
    from ipi_mav.experiments.specs import RunSpec
    from sim.loop_models import loop_predictions

    loop = DepthLoopConfig(kp_m_s_per_rad=kp, dead_time_s=dead_time_s, zeta=ZETA,
                           wn_rad_s=WN_RAD_S)
    steps = parse_depth_steps(f"0:{TRIM_DEPTH_M:g},{STEP_TIME_S:g}:{TRIM_DEPTH_M + STEP_M:g}")
    spec = RunSpec(schedule=steps, duration_s=duration_s, vehicle="npsauv", lockstep=True,
                   seed=0, depth_loop=loop, surge_speed_m_s=SPEED_M_S,
                   initial_depth_m=TRIM_DEPTH_M, model_backend="auto")
    run_dir = out / "auv_runs" / key
    res = run_inprocess(spec, run_dir, plot=False, title=f"ipi-mav paper: {label}")
    step = res.summary["steps"][0]
    metrics: dict[str, float | None] = {
        "rise_s": step.get("rise_time_s"), "settling_s": step.get("settling_time_s"),
        "overshoot_pct": step.get("overshoot_pct"), "iae_m_s": step.get("iae"),
        "peak_stern_deg": json_num(math.degrees(step.get("peak_stern_rad") or math.nan)),
        "saturated_fraction": res.summary.get("saturated_fraction"),
    }
    tuning = loop.tuning()
    zeta_p, wn_p = _plant_view(kp_plant, tuning.kc, tuning.ti_s)
    margin = loop_predictions(vehicle="npsauv", model="linear", kc=tuning.kc,
                              ti_s=tuning.ti_s, rate_hz=loop.rate_hz,
                              speed_m_s=SPEED_M_S).depth_critical_link_delay_s
    case = AuvCase(key=key, label=label, kp_m_s_per_rad=kp, kc_rad_per_m=tuning.kc,
                   ti_s=tuning.ti_s, zeta_on_plant=zeta_p, wn_on_plant_rad_s=wn_p,
                   delay_margin_s=margin, metrics=metrics, run_dir=run_dir,
                   backend=str(res.summary.get("sim_model_backend")))
    return case, res.csv_path


def run_auv_section(out: Path, *, quick: bool = False,
                    progress: Callable[[str], None] | None = None) -> AuvSection:
    """Identify, fly both cases, draw :data:`AUV_FILES` and write the section's tables.

    Raises
    ------
    SimulationError
        A flight stalled (nothing of it is left then).
    """
    from ipi_mav.experiments.paper.auv_figures import draw_auv_figures
    from sim.identify import IdentifyConfig, identify_ipdt

    say = progress or (lambda _msg: None)
    speeds = QUICK_SPEEDS if quick else SPEEDS
    say(f"AUV: identification at {', '.join(f'{u:g}' for u in speeds)} m/s")
    ident = {u: identify_ipdt(IdentifyConfig(speed_m_s=u)) for u in speeds}
    ours = ident[SPEED_M_S]
    duration = QUICK_FLIGHT_S if quick else FLIGHT_DURATION_S
    say(f"AUV: flying the paper's Kp = {PAPER_AUV_KP} and the identified Kp = {ours.kp:.4f} "
        f"({duration:g} s each, 6-DOF, in-process lockstep)")
    paper_case = _fly("paper_kp", f"paper's Kp = {PAPER_AUV_KP}", PAPER_AUV_KP,
                      ours.dead_time_s, ours.kp, out, duration)
    our_case = _fly("identified_kp", f"identified Kp = {ours.kp:.4f} (tangent)", ours.kp,
                    ours.dead_time_s, ours.kp, out, duration)
    cases = (paper_case[0], our_case[0])
    say("AUV: drawing figures")
    figs = draw_auv_figures(out, ident, SPEED_M_S, PAPER_AUV_KP,
                            [(c, p) for c, p in (paper_case, our_case)],
                            setpoint_m=TRIM_DEPTH_M + STEP_M)
    section = AuvSection(identification=ident, cases=cases, files=(), quick=quick,
                         flight_duration_s=duration)
    paths = [out / "auv.json", out / "auv.md", out / "auv.csv", out / "auv_identification.csv"]
    atomic_write_json(paths[0], section.as_json(), indent=2)
    atomic_write_text(paths[1], auv_md(section))
    atomic_write_text(paths[2], auv_csv(cases))
    atomic_write_text(paths[3], identification_csv(ident))
    return AuvSection(identification=ident, cases=cases, files=tuple(figs + paths),
                      quick=quick, flight_duration_s=duration)


_CASE_FIELDS = ("key", "kp_m_s_per_rad", "kc_rad_per_m", "ti_s", "zeta_on_plant",
                "wn_on_plant_rad_s", "delay_margin_linear_s", "rise_s", "settling_s",
                "overshoot_pct", "iae_m_s", "peak_stern_deg", "saturated_fraction")


def auv_csv(cases: tuple[AuvCase, ...]) -> str:
    """``auv.csv``: one line per flown case."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(_CASE_FIELDS)
    for c in cases:
        js = c.as_json()
        w.writerow(["" if js[f] is None else (f"{js[f]:.6g}" if isinstance(js[f], float)
                                              else js[f]) for f in _CASE_FIELDS])
    return buf.getvalue()


def identification_csv(ident: dict[float, Any]) -> str:
    """``auv_identification.csv``: every speed's model by every method."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["speed_m_s", "method", "kp", "dead_time_s", "lag_s", "fit_rmse", "r_squared",
                "record_s"])
    for u, res in sorted(ident.items()):
        for f in res.fits.values():
            w.writerow([f"{u:g}", f.method, f"{f.kp:.6g}", f"{f.dead_time_s:.6g}",
                        "" if f.lag_s is None else f"{f.lag_s:.6g}", f"{f.fit_rmse:.3g}",
                        f"{f.r_squared:.7f}", f"{f.record_s:g}"])
    return buf.getvalue()


def auv_md(section: AuvSection) -> str:
    """``auv.md``: the cases' table and the identification table, in Markdown."""
    lines = [
        "# Kadam, AUV section: NPS AUV II depth control at 0.8 m/s",
        "",
        f"I + PI by eq. (10) with zeta = {ZETA}, wn = {WN_RAD_S} rad/s; a {STEP_M:g} m step "
        f"from {TRIM_DEPTH_M:g} m at t = {STEP_TIME_S:g} s, flown on the 6-DOF model "
        f"(lockstep, {section.flight_duration_s:g} s). zeta, wn on plant: what the gains give "
        "on the identified Kp; DM: the depth loop's delay margin on the linearised vehicle.",
        "",
        "| Case | Kp | Kc (rad/m) | Ti (s) | zeta, wn on plant | DM (s) | Rise (s) | "
        "Settling (s) | Overshoot (%) | Peak stern (deg) |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    def v(c: AuvCase, name: str, digits: int = 2) -> str:
        x = c.metrics.get(name)
        return fmt_or_dash(math.nan if x is None else float(x), digits)

    for c in section.cases:
        lines.append(
            f"| {c.label} | {c.kp_m_s_per_rad:.4f} | {c.kc_rad_per_m:.4f} | {c.ti_s:.2f} | "
            f"{c.zeta_on_plant:.3f}, {c.wn_on_plant_rad_s:.4f} | "
            f"{fmt_or_dash(c.delay_margin_s)} | {v(c, 'rise_s')} | {v(c, 'settling_s')} | "
            f"{v(c, 'overshoot_pct')} | {v(c, 'peak_stern_deg', 1)} |")
    lines += ["", "## Identification (2 deg stern-plane step, 200 s record)", "",
              "| u (m/s) | method | Kp (m/s/rad) | d (s) | T (s) | RMS (m) |",
              "|---|---|---|---|---|---|"]
    for u, res in sorted(section.identification.items()):
        for f in res.fits.values():
            lag = "-" if f.lag_s is None else f"{f.lag_s:.2f}"
            lines.append(f"| {u:g} | {f.method} | {f.kp:.4f} | {f.dead_time_s:.2f} | {lag} | "
                         f"{f.fit_rmse:.2g} |")
    if section.quick:
        lines += ["", "[quick: fewer speeds, short flights; the settling time may be missing]"]
    lines.append("")
    return "\n".join(lines)
