"""The integrating-plus-dead-time (IPDT) process model of Kadam's paper.

This module owns the plant model the I + PI controller is designed for:

.. math:: G(s) = \\frac{K_p}{s} e^{-ds}

(Kadam, "An I + PI Controller Structure for Integrating Processes with Dead-Time",
``\\label{eq:IPDT}``, eq. (1) when the paper's equation environments are numbered
(1)..(14) in order of appearance; this numbering is used throughout ``ipi_mav``).

Units: the model maps an input ``u`` (e.g. stern-plane angle, rad) to the *rate*
of an output ``y`` (e.g. depth, m) after a pure delay, so ``kp`` is in output
units per second per input unit (m/s per rad for depth) and ``dead_time_s`` in
seconds. The paper's benchmark process is ``IpdtModel(kp=0.0506, dead_time_s=6.0)``
(``\\label{eq:IPDTsim}``, eq. (14)); its NPS AUV II depth model is
``kp = 0.7918`` m/s per rad (Section III).
"""

from __future__ import annotations

import cmath
from dataclasses import dataclass

from ipi_mav.errors import ConfigError
from ipi_mav.validate import finite, nonnegative

__all__ = ["PAPER_BENCHMARK", "IpdtModel"]


@dataclass(frozen=True)
class IpdtModel:
    """An integrating process with dead time, ``G(s) = kp e^{-d s} / s`` (paper eq. (1)).

    Parameters
    ----------
    kp : float
        Integrator (process) gain ``K_p``, output units per second per input unit
        (m/s per rad for the AUV's depth). Finite and non-zero; a negative gain is
        allowed (reverse-acting process) and gives a negative controller gain.
    dead_time_s : float
        Pure time delay ``d``, s; finite and >= 0.

    Raises
    ------
    ConfigError
        If ``kp`` is zero or not finite, or ``dead_time_s`` is negative or not finite.
    """

    kp: float
    dead_time_s: float

    def __post_init__(self) -> None:
        kp = finite("kp", self.kp)
        if kp == 0.0:
            raise ConfigError("kp must be non-zero (an IPDT process needs a gain), got 0.0")
        d = nonnegative("dead_time_s", self.dead_time_s, "s")
        object.__setattr__(self, "kp", kp)
        object.__setattr__(self, "dead_time_s", d)

    def transfer(self, s: complex) -> complex:
        """Evaluate ``G(s) = kp e^{-d s} / s`` (paper eq. (1)) at a complex ``s`` != 0.

        Parameters
        ----------
        s : complex
            Laplace variable, rad/s (use ``1j * omega_rad_s`` for the frequency response).

        Returns
        -------
        complex
            ``G(s)`` in output units per input unit.
        """
        if s == 0:
            raise ConfigError("s must be non-zero: G(s) = kp e^{-ds}/s has a pole at s = 0")
        return self.kp * cmath.exp(-self.dead_time_s * s) / s

    def with_dead_time(self, dead_time_s: float) -> IpdtModel:
        """Return the same process with another dead time (e.g. the "real" plant of a mismatch)."""
        return IpdtModel(kp=self.kp, dead_time_s=dead_time_s)


#: The paper's benchmark process (eq. (14), ``\\label{eq:IPDTsim}``), from Wang & Cluett,
#: Sree & Chidambaram and Ali & Majhi: ``G(s) = 0.0506 e^{-6 s} / s``.
PAPER_BENCHMARK = IpdtModel(kp=0.0506, dead_time_s=6.0)
