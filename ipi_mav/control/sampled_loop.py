"""Exact delay margin of a sampled loop: a linear plant behind a zero-order hold, a
discrete controller, and a delay ``e^{-s tau}`` that is never replaced by a Padé form.

The autopilot samples the measurement every ``h = 1/rate_hz`` s and holds its command
until the next sample (in lockstep the command answering the sample of ``t_n`` is
applied over ``[t_n, t_n + h)``). With a continuous plant ``x' = A x + B u``, ``y = C x``
(:class:`LinearPlant`; the actuator's lag belongs in ``A``), the hold makes the plant
exactly the discrete ``x_{k+1} = Ad x_k + Bd u_k`` with ``Ad = e^{Ah}``,
``Bd = int_0^h e^{As} ds B`` (:func:`discretise_zoh`). The controller is discrete
(:class:`DiscreteController`, ``u_k = Cc xc_k + Dc y_k``, ``xc_{k+1} = Ac xc_k + Bc y_k``):

* Kadam's I + PI's feedback path (:func:`ipi_feedback`, as :class:`ipi_mav.control.ipi.
  IpiController` computes it: the integral advanced by ``-(Kc/Ti) h y_k``, then
  ``u_k = integral - Kc y_k``), i.e. ``u = -(Kc + (Kc/Ti) h z/(z - 1)) y``;
* a static output feedback (:func:`static_feedback`: the heading hold's
  ``dr = s (k_psi psi + k_r r)``).

The loop broken at the plant input, ``L(z) = -K(z) P(z)`` with ``P(z) = C (zI - Ad)^{-1} Bd``
(the closed loop is ``1 + L = 0``). A dead time ``tau`` in the loop (the plant's own,
``LinearPlant.dead_time_s``, plus any extra link delay) multiplies it by ``e^{-j w tau}``
on the unit circle ``z = e^{j w h}``: exact for a whole number of periods (``z^{-k}``);
for a fraction of a period it neglects the aliased terms of the delayed hold, which are of
order ``(w_gc h)^2`` at the crossover (1e-5 here). The **delay margin** is the smallest
extra delay that puts a gain crossover on ``-1``:

    DM = min_i ((pi + arg L(j w_i)) mod 2 pi) / w_i     over every |L(j w_i)| = 1,

with ``L`` including the delay already in the loop, valid when the loop is stable without
the extra delay. It is computed on the delay-free loop, whose closed-loop eigenvalues must
lie inside the unit circle: that loop stays stable for every total delay below its margin
``DM0`` (closed-loop poles can cross the unit circle only at a crossover), so with the
delay ``tau`` already in the loop ``DM = DM0 - tau`` (negative: unstable). The crossovers
are found on a logarithmic grid of 4000 points from ``1e-5`` rad/s to the Nyquist
frequency ``pi/h`` and refined by Brent's method. Units: rad/s, s; degrees only in
:attr:`LoopMargin.phase_margin_deg`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ipi_mav.errors import ConfigError
from ipi_mav.validate import finite, nonnegative, positive

__all__ = ["DiscreteController", "LinearPlant", "LoopMargin", "discretise_zoh",
           "ipdt_plant", "ipi_feedback", "loop_frequency_response", "sampled_loop_margin",
           "static_feedback"]

FloatArray = NDArray[np.float64]
ComplexArray = NDArray[np.complex128]


@dataclass(frozen=True, eq=False)
class LinearPlant:
    """``x' = A x + B u``, ``y = C x`` with a dead time on the input (s); one input."""

    a: FloatArray
    b: FloatArray
    c: FloatArray
    dead_time_s: float = 0.0

    def __post_init__(self) -> None:
        a, b, c = (np.atleast_2d(np.asarray(m, dtype=np.float64)) for m in (self.a, self.b,
                                                                            self.c))
        n = a.shape[0]
        if a.shape != (n, n) or b.reshape(-1).shape != (n,) or c.shape[1] != n:
            raise ConfigError(f"LinearPlant: shapes A {a.shape}, B {b.shape}, C {c.shape} do "
                              "not fit one input and n states")
        if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b)) and np.all(np.isfinite(c))):
            raise ConfigError("LinearPlant: A, B and C must be finite")
        object.__setattr__(self, "a", a)
        object.__setattr__(self, "b", b.reshape(n, 1))
        object.__setattr__(self, "c", c)
        nonnegative("dead_time_s", self.dead_time_s, "s")


@dataclass(frozen=True, eq=False)
class DiscreteController:
    """``xc_{k+1} = Ac xc_k + Bc y_k``, ``u_k = Cc xc_k + Dc y_k`` (y: the plant's outputs)."""

    ac: FloatArray
    bc: FloatArray
    cc: FloatArray
    dc: FloatArray


def ipdt_plant(kp: float, dead_time_s: float, lag_s: float | None = None) -> LinearPlant:
    """``Kp e^{-ds}/s`` or, with ``lag_s = T``, ``Kp e^{-ds}/(s (T s + 1))`` as a plant."""
    k = finite("kp", kp)
    d = nonnegative("dead_time_s", dead_time_s, "s")
    if lag_s is None:
        return LinearPlant(np.zeros((1, 1)), np.array([[k]]), np.array([[1.0]]), d)
    t = positive("lag_s", lag_s, "s")
    # x0 = y (integrator of the lag's output x1), x1' = (u - x1)/T
    return LinearPlant(np.array([[0.0, k], [0.0, -1.0 / t]]), np.array([[0.0], [1.0 / t]]),
                       np.array([[1.0, 0.0]]), d)


def ipi_feedback(kc: float, ti_s: float, dt_s: float) -> DiscreteController:
    """The I + PI's feedback path on ``y`` as :class:`~ipi_mav.control.ipi.IpiController` runs
    it at period ``dt_s``: state = the integral before the sample."""
    kc_f, ki_h = finite("kc", kc), finite("kc", kc) / positive("ti_s", ti_s) * positive(
        "dt_s", dt_s)
    return DiscreteController(np.array([[1.0]]), np.array([[-ki_h]]), np.array([[1.0]]),
                              np.array([[-(kc_f + ki_h)]]))


def static_feedback(gains: ArrayLike) -> DiscreteController:
    """``u = gains . y`` (no controller state): e.g. ``s [k_psi, k_r]`` on ``[psi, r]``."""
    g = np.asarray(gains, dtype=np.float64).reshape(1, -1)
    return DiscreteController(np.zeros((0, 0)), np.zeros((0, g.shape[1])), np.zeros((1, 0)), g)


def discretise_zoh(plant: LinearPlant, dt_s: float) -> tuple[FloatArray, FloatArray]:
    """``(Ad, Bd)`` of the plant behind a zero-order hold of period ``dt_s`` (exact)."""
    from scipy.linalg import expm

    h = positive("dt_s", dt_s, "s")
    n = plant.a.shape[0]
    aug = np.zeros((n + 1, n + 1))
    aug[:n, :n], aug[:n, n:] = plant.a, plant.b
    e = expm(aug * h)
    return e[:n, :n], e[:n, n:]


def loop_frequency_response(plant: LinearPlant, ctrl: DiscreteController, dt_s: float,
                            w_rad_s: ArrayLike) -> ComplexArray:
    """The rational part of ``L(e^{jwh}) = -K P`` (no dead time) at ``w_rad_s``."""
    ad, bd = discretise_zoh(plant, dt_s)
    w = np.asarray(w_rad_s, dtype=np.float64).reshape(-1)
    z = np.exp(1j * w * dt_s)
    n = ad.shape[0]
    eye = np.eye(n)
    p = plant.c @ np.linalg.solve(z[:, None, None] * eye - ad, np.broadcast_to(bd, (len(w), n,
                                                                                      1)))
    nc = ctrl.ac.shape[0]
    if nc:
        kz = ctrl.cc @ np.linalg.solve(z[:, None, None] * np.eye(nc) - ctrl.ac,
                                       np.broadcast_to(ctrl.bc, (len(w), *ctrl.bc.shape)))
        kz = kz + ctrl.dc
    else:
        kz = np.broadcast_to(ctrl.dc, (len(w), *ctrl.dc.shape))
    out: ComplexArray = -(kz @ p)[:, 0, 0]
    return out


@dataclass(frozen=True)
class LoopMargin:
    """What :func:`sampled_loop_margin` found.

    Attributes
    ----------
    gain_crossover_rad_s
        The crossover that sets the delay margin, rad/s (NaN: no crossover).
    phase_margin_deg
        ``180 + arg L`` there (the loop's delay included), deg (``w_gc DM``).
    delay_margin_s
        The largest extra delay the loop tolerates, s (< 0: the loop is unstable with the
        delay already in it; inf: no crossover; NaN: unstable without any delay).
    nominal_stable
        The closed loop is stable with the delay already in it.
    crossovers_rad_s
        Every gain crossover below the Nyquist frequency, rad/s.
    """

    gain_crossover_rad_s: float
    phase_margin_deg: float
    delay_margin_s: float
    nominal_stable: bool
    crossovers_rad_s: tuple[float, ...]


def _closed_loop_stable(plant: LinearPlant, ctrl: DiscreteController, dt_s: float) -> bool:
    """Eigenvalues of the sampled closed loop without any dead time inside the unit circle."""
    ad, bd = discretise_zoh(plant, dt_s)
    n, nc = ad.shape[0], ctrl.ac.shape[0]
    big = np.zeros((n + nc, n + nc))
    # u_k = Cc xc_k + Dc C x_k
    big[:n, :n] = ad + bd @ ctrl.dc @ plant.c
    big[:n, n:] = bd @ ctrl.cc
    big[n:, :n] = ctrl.bc @ plant.c
    big[n:, n:] = ctrl.ac
    return bool(np.max(np.abs(np.linalg.eigvals(big))) < 1.0 - 1e-12)


def sampled_loop_margin(plant: LinearPlant, ctrl: DiscreteController, dt_s: float, *,
                        extra_delay_s: float = 0.0, w_min_rad_s: float = 1e-5) -> LoopMargin:
    """Gain crossovers, phase margin and exact delay margin of the sampled loop (module doc).

    ``extra_delay_s`` is added to the plant's dead time before the margin is taken (the
    margin is then what is left beyond it).
    """
    from scipy.optimize import brentq

    h = positive("dt_s", dt_s, "s")
    tau = plant.dead_time_s + nonnegative("extra_delay_s", extra_delay_s, "s")
    stable0 = _closed_loop_stable(plant, ctrl, h)
    w = np.geomspace(w_min_rad_s, math.pi / h * (1.0 - 1e-9), 4000)
    logmag = np.log(np.abs(loop_frequency_response(plant, ctrl, h, w)))

    def f(x: float) -> float:
        return float(np.log(np.abs(loop_frequency_response(plant, ctrl, h, [x])[0])))

    cross = tuple(float(brentq(f, float(w[i]), float(w[i + 1]), xtol=1e-14, rtol=1e-13))
                  for i in np.nonzero(np.sign(logmag[:-1]) != np.sign(logmag[1:]))[0])
    if not cross:
        return LoopMargin(math.nan, math.nan, math.inf if stable0 else math.nan, stable0, ())
    # the delay-free loop's margin: the loop is stable for every total delay below it
    best = (math.inf, math.nan)
    for wc in cross:
        pm0 = (float(np.angle(loop_frequency_response(plant, ctrl, h, [wc])[0])) + math.pi) % (
            2.0 * math.pi)
        if pm0 / wc < best[0]:
            best = (pm0 / wc, wc)
    dm0, wc = best
    if not stable0:
        return LoopMargin(wc, math.nan, math.nan, False, cross)
    pm = math.degrees(wc * (dm0 - tau))
    return LoopMargin(wc, pm, dm0 - tau, dm0 > tau, cross)
