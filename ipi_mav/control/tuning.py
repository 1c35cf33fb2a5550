"""Kadam's I + PI tuning rule for an IPDT process, exactly as the paper states it.

Equation numbering used in ``ipi_mav``: the paper (``kadam-ipi-paper.tex``) has
fourteen ``equation`` environments; numbered in order of appearance they are

=====  =======================  ===================================================
 eq.    ``\\label``               content
=====  =======================  ===================================================
 (1)    ``eq:IPDT``              ``G(s) = Kp e^{-ds}/s``
 (2)    (none)                   ``G_ff(s) = Kc/(Ti s)``  (feedforward I)
 (3)    (none)                   ``G_fb(s) = Kc(1 + 1/(Ti s))``  (feedback PI)
 (4)    (none)                   ``C/(U+D)`` with the dead time
 (5)    ``eq:IPI_cltf0``         the same with ``d = 0``
 (6)    ``eq:IPI_cltf1``         ``Kp s / (s^2 + Kp Kc s + Kp Kc/Ti)``
 (7)    ``eq:IPI_cltf2``         the same split into a 2nd-order term times ``Ti s/Kc``
 (8)    ``eq:2nd_order``         ``wn^2/(s^2 + 2 zeta wn s + wn^2)``
 (9)    ``eq:zeta_Wn``           ``2 zeta wn = Kp Kc``, ``wn^2 = Kp Kc/Ti``
 (10)   ``eq:IPI_settings``      ``Kc = 2 zeta wn/Kp``, ``Ti = 2 zeta/wn``
 (11)   ``eq:specify_Wn``        ``wn = 4 k/(zeta (Ts + d))``
 (12)   ``eq:specify_Ts``        ``Ts = d/Kp``
 (13)   ``eq:IPI_ff``            ``U/R = (Kc/Ti)/s``
 (14)   ``eq:IPDTsim``           the benchmark ``0.0506 e^{-6s}/s``
=====  =======================  ===================================================

(The paper as printed may number them differently; the labels are authoritative.)
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from ipi_mav.control.ipdt import IpdtModel
from ipi_mav.errors import ConfigError
from ipi_mav.validate import positive

__all__ = [
    "KC_MAX_RAD_PER_M",
    "KC_MIN_RAD_PER_M",
    "TI_MAX_S",
    "TI_MIN_S",
    "IpiTuning",
    "gains_error",
    "settling_time_spec_s",
    "tune_ipi",
]

#: The physical bound on the gains a tuning may produce (issue 14, item 1). A tuning is
#: accepted only if ``Kc`` and ``Ti`` are finite, representable as float32 (every message
#: that carries them: NAMED_VALUE_FLOAT, PARAM_VALUE, PID_TUNING) and within these bounds.
#: ``|Kc| <= 100 rad/m``: a full 45 deg plane deflection (0.785 rad) for no less than
#: 7.9 mm of depth error (the default 20 deg limit: 3.5 mm); ``|Kc| >= 1e-6 rad/m``: below,
#: a full deflection would need kilometres of error (and the gain underflows float32 to
#: zero long before the protocol's range does). ``Ti`` in [0.1, 1e5] s: from ten times the
#: fastest loop period (100 Hz) to about a day. The default tuning (Kc 0.053 rad/m,
#: Ti 46.7 s) and the paper's benchmark (Kc 1.27, Ti 30.5 s) are well inside.
KC_MAX_RAD_PER_M = 100.0
KC_MIN_RAD_PER_M = 1e-6
TI_MIN_S = 0.1
TI_MAX_S = 1e5


@dataclass(frozen=True)
class IpiTuning:
    """The result of :func:`tune_ipi`: PI settings shared by the feedforward I and feedback PI.

    Attributes
    ----------
    kc : float
        Controller gain ``Kc`` (eq. (10)), input units per output unit (rad per m for depth).
    ti_s : float
        Integral time ``Ti`` (eq. (10)), s.
    wn_rad_s : float
        Natural frequency ``wn`` of the design second-order loop (eq. (8)), rad/s.
    zeta : float
        Damping factor ``zeta`` (eq. (8)), dimensionless.
    k : float or None
        Aggressiveness factor of eq. (11), when ``wn`` was derived from it; else None.
    ts_s : float or None
        "Settling time" ``Ts = d/Kp`` of eq. (12) used to derive ``wn``; else None.
    """

    kc: float
    ti_s: float
    wn_rad_s: float
    zeta: float
    k: float | None = None
    ts_s: float | None = None

    @property
    def ki_per_s(self) -> float:
        """Integral gain ``Kc/Ti`` (feedforward I gain, eq. (13)), input per output units per s."""
        return self.kc / self.ti_s


def gains_error(kc: float, ti_s: float) -> str:
    """Empty if the gains ``Kc`` [rad/m] and ``Ti`` [s] may be flown, else why not.

    The one rule (:data:`KC_MAX_RAD_PER_M` and neighbours) shared by the command line,
    the parameter protocol and a loaded ``--params`` file (through :func:`tune_ipi`).
    """
    if not (math.isfinite(kc) and math.isfinite(ti_s)):
        return f"gains not finite (Kc {kc!r}, Ti {ti_s!r})"
    if not KC_MIN_RAD_PER_M <= abs(kc) <= KC_MAX_RAD_PER_M:
        return (f"Kc {kc:.3g} rad/m outside |Kc| in [{KC_MIN_RAD_PER_M:g}, "
                f"{KC_MAX_RAD_PER_M:g}] rad/m")
    if not TI_MIN_S <= ti_s <= TI_MAX_S:
        return f"Ti {ti_s:.3g} s outside [{TI_MIN_S:g}, {TI_MAX_S:g}] s"
    return ""


def settling_time_spec_s(model: IpdtModel) -> float:
    """Return the paper's "desired settling time" ``Ts = d/Kp`` (eq. (12), ``eq:specify_Ts``).

    Implemented exactly as written. Note that it is dimensionally odd: ``d`` is in
    seconds and ``Kp`` in output units per second per input unit (m/s per rad), so
    ``d/Kp`` is in s^2·rad/m, not seconds; it is only a number in seconds when the
    plant's units make ``Kp`` dimensionless per second. For the paper's benchmark
    (``Kp = 0.0506``, ``d = 6 s``) it gives ``Ts = 118.6`` "s".
    """
    return model.dead_time_s / model.kp


def tune_ipi(
    model: IpdtModel,
    *,
    zeta: float,
    wn_rad_s: float | None = None,
    k: float | None = None,
) -> IpiTuning:
    """Tune the I + PI controller for ``model`` by Kadam's rule (paper eqs. (10)-(12)).

    The feedback PI ``Kc(1 + 1/(Ti s))`` around ``Kp/s`` (dead time ignored, eq. (5))
    gives the characteristic polynomial ``s^2 + Kp Kc s + Kp Kc/Ti`` (eq. (6));
    matching it to ``s^2 + 2 zeta wn s + wn^2`` (eqs. (8), (9), ``eq:zeta_Wn``) gives
    the settings (eq. (10), ``eq:IPI_settings``)::

        Kc = 2 zeta wn / Kp,    Ti = 2 zeta / wn.

    ``wn`` is either given, or specified indirectly (eq. (11), ``eq:specify_Wn``)::

        wn = 4 k / (zeta (Ts + d)),   with   Ts = d / Kp   (eq. (12), ``eq:specify_Ts``).

    Eq. (12) is implemented *as written*, although it is dimensionally odd: ``d`` is
    in seconds and ``Kp`` in m/s per rad (output units per second per input unit),
    so ``Ts = d/Kp`` is not a time unless ``Kp`` is read as a pure number per second.
    This is what lets the dead time enter the tuning (the paper's stated purpose).

    Parameters
    ----------
    model : IpdtModel
        The process ``Kp e^{-ds}/s`` (eq. (1)).
    zeta : float
        Damping factor, > 0 (finite).
    wn_rad_s : float, optional
        Natural frequency, rad/s, > 0. Give exactly one of ``wn_rad_s`` and ``k``.
    k : float, optional
        Aggressiveness factor of eq. (11), > 0; needs ``Ts + d > 0`` (so ``d > 0``,
        and ``Kp > 0`` or ``Kp < -1`` since ``Ts + d = d (1/Kp + 1)``).

    Returns
    -------
    IpiTuning
        ``kc`` (same sign as ``Kp``), ``ti_s``, ``wn_rad_s``, ``zeta``, and ``k``,
        ``ts_s`` when the ``k`` form was used.

    Raises
    ------
    ConfigError
        ``zeta``, ``wn_rad_s`` or ``k`` not finite or <= 0; both or neither of
        ``wn_rad_s`` and ``k`` given; ``Ts + d <= 0`` in the ``k`` form; the
        resulting gains outside the bound of :func:`gains_error`.

    Examples
    --------
    >>> from ipi_mav.control.ipdt import IpdtModel
    >>> t = tune_ipi(IpdtModel(kp=0.7918, dead_time_s=2.0), zeta=0.7, wn_rad_s=0.03)
    >>> round(t.kc, 5), round(t.ti_s, 3)
    (0.05304, 46.667)
    """
    if not isinstance(model, IpdtModel):
        raise ConfigError(f"model must be an IpdtModel, got {type(model).__name__}")
    z = positive("zeta", zeta)
    if (wn_rad_s is None) == (k is None):
        raise ConfigError(
            "give exactly one of wn_rad_s (natural frequency, rad/s) and k (eq. (11) factor), "
            f"got wn_rad_s={wn_rad_s!r}, k={k!r}"
        )
    if wn_rad_s is not None:
        wn = positive("wn_rad_s", wn_rad_s)
        k_used = ts_s = None
    else:
        k_used = positive("k", k)
        ts_s = settling_time_spec_s(model)
        wn = _wn_of_k(model, z, k_used, ts_s)
    kc = 2.0 * z * wn / model.kp
    ti_s = 2.0 * z / wn
    why = gains_error(kc, ti_s)
    if why:
        raise ConfigError(f"tuning refused: {why}")
    return IpiTuning(kc=kc, ti_s=ti_s, wn_rad_s=wn, zeta=z, k=k_used, ts_s=ts_s)


def _wn_of_k(model: IpdtModel, z: float, k: float, ts_s: float) -> float:
    """``wn = 4 k / (zeta (Ts + d))`` (eq. (11)); ConfigError unless ``Ts + d > 0``."""
    horizon = ts_s + model.dead_time_s
    if not horizon > 0.0:
        raise ConfigError(
            f"the k form needs Ts + d > 0 (Ts = d/Kp = {ts_s!r}, d = {model.dead_time_s!r} s); "
            "it is undefined for a zero dead time or -1 <= Kp < 0: give wn_rad_s instead"
        )
    return 4.0 * k / (z * horizon)
