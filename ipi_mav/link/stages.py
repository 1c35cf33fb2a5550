"""The random stages both link cores share: one generator per direction, jitter, burst loss.

Each direction draws from its own generator (:func:`direction_rng`:
``numpy.random.default_rng([seed, 0])`` for up, ``[seed, 1]`` for down), so the two
directions never share a random stream and a run is reproducible for a seed. The
real-time core draws :data:`N_DRAWS` uniform numbers per datagram whatever happens
to it (common random numbers); :func:`jitter_draw` turns one of them into a jitter by
inverse CDF; :class:`GilbertElliott` is the two-state burst-loss chain (see
:mod:`ipi_mav.link.realtime` for the pipeline).
"""

from __future__ import annotations

import math
from statistics import NormalDist

import numpy as np

from ipi_mav.link.config import Direction, DirectionConfig

__all__ = ["N_DRAWS", "GilbertElliott", "direction_rng", "jitter_draw"]

#: Uniform numbers drawn per datagram, whatever happens to it.
N_DRAWS = 7
_STD_NORMAL = NormalDist()


def jitter_draw(cfg: DirectionConfig, u: float) -> float:
    """Jitter [s] from one uniform number ``u`` in [0, 1), by inverse CDF (one draw, no loop)."""
    sigma = cfg.jitter_s
    if sigma == 0.0:
        return 0.0
    dist = cfg.jitter_distribution
    if dist == "exponential":
        return -sigma * math.log1p(-u)
    if dist == "uniform":
        half = min(math.sqrt(3.0) * sigma, cfg.delay_s)
        return (2.0 * u - 1.0) * half
    cut = min(3.0 * sigma, cfg.delay_s) / sigma
    if cut == 0.0:
        return 0.0
    lo = _STD_NORMAL.cdf(-cut)
    p = lo + u * (1.0 - 2.0 * lo)
    return sigma * _STD_NORMAL.inv_cdf(min(max(p, 1e-300), 1.0 - 1e-16))


class GilbertElliott:
    """Two-state loss chain, one transition per datagram."""

    __slots__ = ("bad", "cfg")

    def __init__(self, cfg: DirectionConfig) -> None:
        self.cfg = cfg
        self.bad = False

    def lost(self, u_transition: float, u_loss: float) -> bool:
        """Move the chain with ``u_transition``, then whether the datagram is lost (``u_loss``)."""
        cfg = self.cfg
        if cfg.ge_p > 0.0:
            if self.bad:
                if u_transition < cfg.ge_r:
                    self.bad = False
            elif u_transition < cfg.ge_p:
                self.bad = True
        p_loss = cfg.ge_loss_bad if self.bad else cfg.ge_loss_good
        return u_loss < p_loss


def direction_rng(seed: int, direction: Direction) -> np.random.Generator:
    """The random generator of ``direction``: ``default_rng([seed, 0])`` up, ``[seed, 1]`` down."""
    return np.random.default_rng([seed, 0 if direction is Direction.UP else 1])
