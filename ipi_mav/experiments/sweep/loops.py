"""Every loop the link delays, predicted and watched: which one lost stability first.

A link delays every loop the autopilot closes through it: on the NPS AUV II the depth
loop (I + PI on the stern plane), the heading loop (PD on the rudder) and the surge loop
(PI on the propeller; with the simulator holding the speed it acts on nothing). A depth
step excites the depth loop; the heading loop only sees noise and the weak coupling of the
planes, so past its own delay margin it grows from noise into a rudder-saturated limit
cycle whose lateral motion couples back into heave and pitch. So each point is watched on
every loop (:func:`watched_columns`), after the step, with the record split into thirds:

* ``stern_sat_frac``, ``rudder_sat_frac``: the fraction of the last third with the plane /
  rudder command at its limit (within 0.1 %);
* ``yaw_envelope_deg``, ``yaw_envelope_ratio``: the largest heading error in the last
  third and its ratio to the middle third's; the heading loop is **unstable** if that
  error exceeds ``HEADING_BAND_DEG`` (1°) and does not decay (ratio >= 0.9, the depth
  rule's threshold), stable otherwise. The band sits between the noise a stable heading
  loop shows (0.04° without a link, at most 0.24° at 10.0 s of link delay, 0.1 s past its
  predicted margin, where the growth is too slow to show in 1500 s) and the limit cycle
  of an unstable one (10-45°); with 2° the 10.2 s point (1.7°, grown from 0.24° at 10 s)
  would count as stable;
* surge: unstable if the speed error's last-third envelope exceeds 0.05 m/s and does not
  decay;
* ``unstable_loop``: ``none`` when every loop is stable, else the unstable loop whose
  instability began first: a heading or surge loop at the first sample outside its band,
  the depth loop at the first error peak (between zero crossings, from the second on) that
  is not 10 % below the one before (the oscillation stopped decaying).

The prediction (:func:`predicted_loop_columns`) is every model's critical link delay of
the depth loop (``critical_link_delay_<model>_s``, :data:`sim.loop_models.MODELS`), the
chosen model's in ``critical_link_delay_s``, the heading loop's in
``heading_critical_link_delay_s`` and ``pred_unstable_loop``: the loop with the smallest
critical link delay below the point's link delay (``none`` if there is none).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping
from typing import Any

import numpy as np
import numpy.typing as npt

from ipi_mav.experiments.sweep.point import SweepPoint

__all__ = ["HEADING_BAND_DEG", "SURGE_BAND_M_S", "predicted_loop_columns", "watched_columns"]

FloatArray = npt.NDArray[np.float64]

#: A heading error beyond this in the last third, not decaying: the heading loop is unstable
#: (the module docstring says why 1°).
HEADING_BAND_DEG = 1.0
#: The same for the surge speed error, m/s.
SURGE_BAND_M_S = 0.05
_RATIO = 0.9


def _thirds(t: FloatArray) -> tuple[npt.NDArray[np.bool_], npt.NDArray[np.bool_]]:
    t0, t1 = float(t[0]), float(t[-1])
    third = (t1 - t0) / 3.0
    return (t >= t0 + third) & (t < t0 + 2.0 * third), t >= t0 + 2.0 * third


def _band_verdict(t: FloatArray, err: FloatArray, band: float
                  ) -> tuple[bool, float, float, float]:
    """(stable, last-third envelope, envelope ratio, onset time) of an error against a band."""
    mid, last = _thirds(t)
    ae = np.abs(err)
    e_mid = float(np.max(ae[mid])) if np.any(mid) else math.nan
    e_last = float(np.max(ae[last])) if np.any(last) else math.nan
    ratio = e_last / e_mid if e_mid > 0.0 else math.nan
    stable = not (e_last > band and not ratio < _RATIO)
    outside = np.nonzero(ae > band)[0]
    onset = float(t[outside[0]]) if len(outside) else math.inf
    return stable, e_last, ratio, onset


def _depth_onset(t: FloatArray, err: FloatArray) -> float:
    """When the depth error's oscillation stopped decaying (inf: it never did)."""
    sign = np.signbit(err)
    cuts = np.nonzero(sign[1:] != sign[:-1])[0] + 1
    bounds = [0, *cuts.tolist(), len(err)]
    peaks = [(float(np.max(np.abs(err[a:b]))), a + int(np.argmax(np.abs(err[a:b]))))
             for a, b in itertools.pairwise(bounds) if b > a]
    for (p0, _), (p1, i1) in itertools.pairwise(peaks[1:]):
        if p1 >= _RATIO * p0:
            return float(t[i1])
    return math.inf


def watched_columns(p: SweepPoint, time_s: FloatArray, depth_error_m: FloatArray,
                    depth_stable: bool | None, channels: Mapping[str, FloatArray]
                    ) -> dict[str, Any]:
    """The loops' columns of a measured point (module docstring); ``channels``: the run's
    ``stern_rad``, ``rudder_rad``, ``heading_error_rad``, ``surge_error_m_s`` (any missing
    channel's columns are None)."""
    keep = time_s >= p.step_time_s
    t = time_s[keep]
    out: dict[str, Any] = {"stern_sat_frac": None, "rudder_sat_frac": None,
                           "yaw_envelope_deg": None, "yaw_envelope_ratio": None,
                           "heading_stable": None, "unstable_loop": None}
    if len(t) < 6:
        return out
    _, last = _thirds(t)
    limit = math.radians(20.0)
    for name in ("stern", "rudder"):
        ch = channels.get(f"{name}_rad")
        if ch is not None:
            out[f"{name}_sat_frac"] = float(np.mean(np.abs(ch[keep][last]) >= 0.999 * limit))
    onsets: dict[str, float] = {}
    yaw = channels.get("heading_error_rad")
    if yaw is not None and p.heading_loop == "on" and p.vehicle == "npsauv":
        stable, env, ratio, onset = _band_verdict(t, yaw[keep], math.radians(HEADING_BAND_DEG))
        out.update(heading_stable=stable, yaw_envelope_deg=math.degrees(env),
                   yaw_envelope_ratio=ratio if math.isfinite(ratio) else None)
        if not stable:
            onsets["heading"] = onset
    surge = channels.get("surge_error_m_s")
    if surge is not None:
        stable, _, _, onset = _band_verdict(t, surge[keep], SURGE_BAND_M_S)
        if not stable:
            onsets["surge"] = onset
    if depth_stable is False:
        onsets["depth"] = _depth_onset(t, depth_error_m[keep])
    if depth_stable is not None:
        out["unstable_loop"] = min(onsets, key=lambda k: onsets[k]) if onsets else "none"
    return out


def predicted_loop_columns(p: SweepPoint, link_s: float) -> dict[str, Any]:
    """Every model's critical link delay, the chosen one's margin and ``pred_unstable_loop``
    for a point whose loop has ``link_s`` of link delay (lockstep: as applied)."""
    from ipi_mav.autopilot.config import HeadingLoopConfig
    from ipi_mav.autopilot.core import DepthLoopConfig
    from sim.loop_models import MODELS, loop_predictions

    assert p.model_kp is not None and p.model_dead_time_s is not None
    tuning = DepthLoopConfig(kp_m_s_per_rad=p.model_kp, dead_time_s=p.model_dead_time_s,
                             zeta=p.zeta, wn_rad_s=p.wn_rad_s, k=p.k,
                             rate_hz=p.rate_hz).tuning()
    hd = HeadingLoopConfig()
    heading = (hd.k_psi, hd.k_r_s, hd.sign) if p.heading_loop == "on" else None
    out: dict[str, Any] = {}
    chosen = None
    models = MODELS if p.vehicle == "npsauv" else ("linear",)
    for model in models:
        pred = loop_predictions(vehicle=p.vehicle, model=model, kc=tuning.kc, ti_s=tuning.ti_s,
                                rate_hz=p.rate_hz, speed_m_s=p.speed_m_s,
                                ipdt_kp=p.model_kp, ipdt_dead_time_s=p.model_dead_time_s,
                                heading_gains=heading)
        out[f"critical_link_delay_{model.replace('-', '_')}_s"] = _num(
            pred.depth_critical_link_delay_s)
        if model == p.model:
            chosen = pred
    assert chosen is not None
    crit = chosen.depth_critical_link_delay_s
    head = chosen.heading_critical_link_delay_s
    loops = {"depth": crit, **({} if head is None else {"heading": head})}
    below = {k: v for k, v in loops.items() if not (math.isfinite(v) and v > link_s)}
    out.update({
        "critical_link_delay_s": _num(crit),
        "delay_margin_s": _num(crit - link_s),
        "pred_stable": bool(math.isfinite(crit) and crit > link_s),
        "critical_dead_time_s": _num(p.model_dead_time_s + crit + 0.5 / p.rate_hz),
        "heading_critical_link_delay_s": None if head is None else _num(head),
        "pred_heading_stable": None if head is None else bool(math.isfinite(head)
                                                             and head > link_s),
        "pred_unstable_loop": (min(below, key=lambda k: below[k] if math.isfinite(below[k])
                                   else -math.inf) if below else "none"),
    })
    return out


def _num(v: float) -> float | None:
    return v if math.isfinite(v) else None
