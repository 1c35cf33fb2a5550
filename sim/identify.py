"""Open-loop identification of the NPS AUV II depth dynamics as an IPDT process.

The paper's test (Kadam, Section "Application to depth control of an autonomous
underwater vehicle"): from level trim at depth, with the surge speed held, step the
stern planes by 0.03491 rad (2°) and record the depth; approximate the response by
``G(s) = Kp e^{−ds}/s`` (paper eq. (1)).

Two fits of the same record (:func:`fit_ipdt`, in :mod:`ipi_mav.control.ipdt_fit`; re-exported
here), and a third model, integrator + first-order lag + dead time by least squares
(:mod:`ipi_mav.control.identification`, ``IdentifyResult.fits``):

* **Tangent** (the paper's graphical method): ``Kp`` is the steady depth rate divided by
  the step, the steady rate being the least-squares slope over the last
  ``steady_window_s`` of the record; ``d`` is where that steady-slope asymptote crosses
  the depth level at the step time, measured from the step.
* **Least squares** (a cross-check): ``scipy.optimize.least_squares`` on (Kp, d) of the
  ideal IPDT step response ``y0 + Kp·δ·max(0, t − t_step − d)`` over the whole record
  after the step (d >= 0), started from the tangent values.

Both report their fit quality over the post-step record: RMS residual (m) and R².
Steadiness is checked: the slope over the last window is compared with the slope over the
window before it; ``slope_change`` (relative) says how far from steady the dive still is.

Units: ``kp`` in m/s of depth rate per rad of stern plane (depth positive down; a
positive stern plane, trailing edge down, dives), ``dead_time_s`` in s.
"""

from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ipi_mav.control.identification import StepModelFit, fit_all_methods, fit_ipdt_lag
from ipi_mav.control.ipdt_fit import IpdtFit, TangentFit, fit_ipdt, ipdt_step_response
from ipi_mav.errors import ConfigError
from ipi_mav.validate import finite, nonnegative, positive
from sim.actuators import ActuatorCommand, ActuatorConfig
from sim.core import SimConfig, SimCore
from sim.sensors import SensorConfig
from sim.vehicles.npsauv.params import NpsAuvParams

__all__ = [
    "IdentifyConfig",
    "IdentifyResult",
    "IpdtFit",
    "StepModelFit",
    "TangentFit",
    "fit_ipdt",
    "fit_ipdt_lag",
    "identify_ipdt",
    "ipdt_step_response",
]

FloatArray = NDArray[np.float64]

#: The paper's stern-plane step, rad (2°).
PAPER_STEP_RAD = 0.03491
#: The paper's held surge speed, m/s.
PAPER_SPEED_M_S = 0.8


@dataclass(frozen=True, slots=True)
class IdentifyConfig:
    """The open-loop stern-plane step test.

    Parameters
    ----------
    speed_m_s
        Held surge speed through the water, m/s, in (0, 2.5]. Default 0.8 (the paper).
    step_rad
        Stern-plane step, rad, non-zero, |step| <= 20°. Default 0.03491 (2°, the paper).
    duration_s
        Record length after the step, s, > 2·steady_window_s. Default 200 s: at 0.8 m/s the
        pitch settles with a time constant of about 8 s (the BG righting moment against the
        pitch damping), so the dive rate over the last 50 s is steady to ~1e-4 relative;
        at 0.5 m/s (weaker damping, slower) it is still steady to < 1 %.
    pre_step_s
        Level flight recorded before the step, s, >= 0. Default 10.
    steady_window_s
        Length of the end window whose slope is the steady dive rate, s, > 0. Default 50.
    initial_depth_m
        Trim depth, m. Default 20.
    physics_dt_s
        Physics step, s. Default 0.01.
    record_dt_s
        Sampling of the recorded response, s; a multiple of ``physics_dt_s``. Default 0.1.
    params
        NPS AUV II parameters (None = defaults); surge is held at ``speed_m_s``.
    actuators
        Actuator model the step goes through (default: 0.1 s lag, 10 °/s rate limit).
    """

    speed_m_s: float = PAPER_SPEED_M_S
    step_rad: float = PAPER_STEP_RAD
    duration_s: float = 200.0
    pre_step_s: float = 10.0
    steady_window_s: float = 50.0
    initial_depth_m: float = 20.0
    physics_dt_s: float = 0.01
    record_dt_s: float = 0.1
    params: NpsAuvParams | None = None
    actuators: ActuatorConfig = field(default_factory=ActuatorConfig)

    def __post_init__(self) -> None:
        u = finite("speed_m_s", self.speed_m_s, "m/s")
        if not 0.0 < u <= 2.5:
            raise ConfigError(f"speed_m_s={u!r} is out of range: must be in (0, 2.5] m/s")
        step = finite("step_rad", self.step_rad, "rad")
        if step == 0.0 or abs(step) > math.radians(20.0):
            raise ConfigError(f"step_rad={step!r} is out of range: must be non-zero and "
                              f"within ±{math.radians(20.0):.4f} rad (±20°)")
        win = positive("steady_window_s", self.steady_window_s, "s")
        dur = finite("duration_s", self.duration_s, "s")
        if not 2.0 * win < dur <= 5000.0:
            raise ConfigError(f"duration_s={dur!r} is out of range: must be in "
                              f"(2·steady_window_s = {2 * win:g}, 5000] s")
        nonnegative("pre_step_s", self.pre_step_s, "s")
        finite("initial_depth_m", self.initial_depth_m, "m")
        dt = positive("physics_dt_s", self.physics_dt_s, "s")
        rec = positive("record_dt_s", self.record_dt_s, "s")
        ratio = rec / dt
        if abs(ratio - round(ratio)) > 1e-9 * ratio or round(ratio) < 1:
            raise ConfigError(f"record_dt_s={rec!r} is invalid: must be a whole multiple of "
                              f"physics_dt_s={dt!r}")
        pre = self.pre_step_s / rec
        if abs(pre - round(pre)) > 1e-9 * max(1.0, pre):
            raise ConfigError(f"pre_step_s={self.pre_step_s!r} is invalid: must be a whole "
                              f"multiple of record_dt_s={rec!r}")


@dataclass(frozen=True)
class IdentifyResult:
    """The step test's record and both fits.

    Attributes
    ----------
    config
        The test.
    time_s, depth_m, stern_rad, pitch_rad, heave_m_s, pitch_rate_rad_s
        The record (true states; stern = actual plane position).
    step_time_s
        When the stern-plane command stepped, s.
    tangent
        The tangent construction; ``tangent.fit.kp``/``dead_time_s`` are the headline
        Kp and d.
    least_squares
        The least-squares cross-check.
    fits
        Every identification method's model (:data:`ipi_mav.control.identification.METHODS`):
        ``tangent``, ``ipdt-lsq`` (the two above) and ``ipdt-lag``.
    """

    config: IdentifyConfig
    time_s: FloatArray
    depth_m: FloatArray
    stern_rad: FloatArray
    pitch_rad: FloatArray
    heave_m_s: FloatArray
    pitch_rate_rad_s: FloatArray
    step_time_s: float
    tangent: TangentFit
    least_squares: IpdtFit
    fits: dict[str, StepModelFit]

    @property
    def kp(self) -> float:
        """Kp by the tangent method, m/s per rad."""
        return self.tangent.fit.kp

    @property
    def dead_time_s(self) -> float:
        """d by the tangent method, s."""
        return self.tangent.fit.dead_time_s

    @property
    def steady(self) -> bool:
        """True when the dive rate changed by < 1 % between the last two windows."""
        return self.tangent.slope_change < 0.01

    def to_dict(self) -> dict[str, Any]:
        """Machine form (``ipi-mav identify --json``): keys in SI units."""
        return {
            "speed_m_s": self.config.speed_m_s,
            "step_rad": self.config.step_rad,
            "kp": self.kp,
            "dead_time_s": self.dead_time_s,
            "steady_rate_m_s": self.tangent.steady_rate_m_s,
            "slope_change": self.tangent.slope_change,
            "steady": self.steady,
            "tangent_fit": self.tangent.fit.to_dict(),
            "least_squares_fit": self.least_squares.to_dict(),
            "duration_s": self.config.duration_s,
            "steady_window_s": self.config.steady_window_s,
            "fits": {name: fit.to_dict() for name, fit in self.fits.items()},
        }

    def method_dict(self, method: str) -> dict[str, Any]:
        """One method's model (``ipi-mav identify --method M --json``): ``method``, ``kp``,
        ``dead_time_s``, ``lag_s`` (None for the IPDT models), ``fit_rmse``, ``r_squared``,
        ``record_s``, with the test's ``speed_m_s`` and ``step_rad``."""
        return {"speed_m_s": self.config.speed_m_s, "step_rad": self.config.step_rad,
                **self.fits[method].to_dict()}

    def to_csv(self) -> str:
        """The record as CSV with unit-suffixed headers."""
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(["time_s", "depth_m", "stern_rad", "pitch_rad", "heave_m_s",
                    "pitch_rate_rad_s"])
        for row in zip(self.time_s, self.depth_m, self.stern_rad, self.pitch_rad,
                       self.heave_m_s, self.pitch_rate_rad_s, strict=True):
            w.writerow([f"{v:.9g}" for v in row])
        return buf.getvalue()


def identify_ipdt(config: IdentifyConfig | None = None) -> IdentifyResult:
    """Run the open-loop stern-plane step on the NPS AUV II and fit an IPDT model.

    The vehicle starts in level straight flight at ``initial_depth_m`` with the planes at
    zero (an exact equilibrium at neutral buoyancy; otherwise at the level trim of
    :func:`sim.vehicles.npsauv.trim.trim_level`), surge held at ``speed_m_s``; the stern-plane
    command steps
    by ``step_rad`` from its trim at ``pre_step_s`` through the actuator model; noise-free
    true depth is recorded every ``record_dt_s``.
    """
    cfg = config if config is not None else IdentifyConfig()
    core = SimCore(SimConfig(
        vehicle="npsauv", physics_dt_s=cfg.physics_dt_s, initial_depth_m=cfg.initial_depth_m,
        surge="hold", u_m_s=cfg.speed_m_s, params=cfg.params, actuators=cfg.actuators,
        sensors=SensorConfig.noiseless(),
    ))
    n_pre = round(cfg.pre_step_s / cfg.record_dt_s)
    n_total = n_pre + round(cfg.duration_s / cfg.record_dt_s)
    cols = np.empty((6, n_total + 1), dtype=np.float64)
    # level trim: planes at zero at neutral buoyancy, else sim.vehicles.npsauv.trim's
    trim = core.command
    step_cmd = ActuatorCommand(stern_rad=trim.stern_rad + cfg.step_rad, prop_rpm=trim.prop_rpm)

    def record(k: int) -> None:
        x = core.state_vector()
        cols[:, k] = (core.t_s, x[2], core.truth().actuators.stern_rad, x[4], x[8], x[10])

    record(0)
    for k in range(1, n_total + 1):
        if k == n_pre + 1:
            core.set_command(step_cmd)
        core.advance(cfg.record_dt_s)
        record(k)
    step_time_s = n_pre * cfg.record_dt_s
    tangent, ls = fit_ipdt(cols[0], cols[1], step_time_s=step_time_s, step=cfg.step_rad,
                           steady_window_s=cfg.steady_window_s)
    fits = fit_all_methods(cols[0], cols[1], step_time_s=step_time_s, step=cfg.step_rad,
                           steady_window_s=cfg.steady_window_s)
    return IdentifyResult(
        config=cfg, time_s=cols[0], depth_m=cols[1], stern_rad=cols[2], pitch_rad=cols[3],
        heave_m_s=cols[4], pitch_rate_rad_s=cols[5], step_time_s=step_time_s,
        tangent=tangent, least_squares=ls, fits=fits,
    )
