"""The depth sensor's plausibility check, sans-IO (issue 7; used by the failsafes).

:class:`SensorGate` is run by :class:`ipi_mav.autopilot.core.AutopilotCore` on every
pressure sample: a non-finite or negative pressure, or a depth that would imply a depth
rate above ``FS_DRATE_MAX`` [m/s] since the last *accepted* sample, is **rejected**
(the controller keeps the last good depth) and counted. Because the rate is measured
against the last accepted sample, a true depth change is accepted again as soon as the
elapsed time makes it plausible; a single spike is dropped. A cross-check with the INS
vertical velocity (``FS_PRESS_XTOL``) catches a sensor stuck while the vehicle moves.
The failsafe that acts on it is :class:`ipi_mav.autopilot.failsafe.FailsafeMonitor`.
"""

from __future__ import annotations

import math

__all__ = ["SensorGate"]


class SensorGate:
    """Accepts or rejects depth samples (see the module docstring).

    Three checks, each on sim time (the samples' own stamps):

    1. the depth must be finite (a non-finite or negative pressure arrives as NaN);
    2. **rate**: ``|depth - last accepted| <= max_rate_m_s * dt + noise_allowance_m``
       (the allowance, 5 cm by default, keeps sensor noise -- about 2 mm RMS
       for the simulated MS5837 -- from ever tripping it at 100 Hz);
    3. **cross-check** with the INS vertical velocity ``vd_m_s`` (NED, down
       positive; from ``HIL_STATE_QUATERNION``, independent of the pressure
       sensor), when given and ``xtol_m > 0``: a prediction integrates
       ``vd`` from sample to sample and is pulled towards every sample that
       passed the rate check with the time constant ``xcheck_tau_s`` (20 s),
       so ``depth - prediction`` is the sensor's depth change over the last
       ~20 s minus what the INS says happened (a high-pass residual: a DVL
       bias or a long gap decays instead of locking the sensor out). A
       **stuck** sensor on a moving vehicle makes it grow towards
       ``|vd| * tau``; above ``xtol_m`` the sample is implausible (with the
       defaults: a vertical speed above 0.05 m/s is needed, 0.2 m/s is
       caught in about 6 s). A stuck sensor on a vehicle at rest is
       undetectable (and then harmless). Samples rejected for being non-finite
       or too fast do not correct the prediction (it dead-reckons on the INS
       alone), so a sensor back from a dropout is accepted at once; one back
       from being stuck must first agree with the INS over the window (the
       residual decays with ``tau``: about a minute after a 20 m climb). The
       prediction restarts when the gap between samples exceeds ``max_gap_s``
       (1 s) or ``vd`` is unknown.

    Attributes
    ----------
    rejected : int
        Samples rejected in total.
    consecutive : int
        Samples rejected since the last accepted one.
    good_since_s : float or None
        Sim time [s] of the first sample of the current run of accepted
        samples (None while the last one was rejected).
    last_time_s : float
        Sim time [s] of the last sample seen.
    last_reason : str
        Why the last rejected sample was rejected: ``"non-finite"``,
        ``"rate"``, ``"cross-check"`` or ``"dead reckoning"`` (see :meth:`latch`).
    latched : bool
        True between :meth:`latch` and :meth:`unlatch` (the failsafe is active).
    """

    def __init__(self, *, noise_allowance_m: float = 0.05, xcheck_tau_s: float = 20.0,
                 max_gap_s: float = 1.0) -> None:
        self.noise_allowance_m = noise_allowance_m
        self.xcheck_tau_s = xcheck_tau_s
        self.max_gap_s = max_gap_s
        self.rejected = 0
        self.consecutive = 0
        self.good_since_s: float | None = None
        self.last_time_s = math.nan
        self.last_reason = ""
        self._depth_m: float | None = None
        self._time_s = 0.0
        self._pred_m: float | None = None
        self._dr_m: float | None = None
        self.latched = False
        self._latched_dr_m: float | None = None
        self._latched_travel_m = 0.0

    def reset(self) -> None:
        """Forget the last accepted sample (the simulator restarted)."""
        self._depth_m = None
        self._pred_m = None
        self._dr_m = None
        self._latched_dr_m = None
        self.latched = False
        self.consecutive = 0
        self.good_since_s = None
        self.last_time_s = math.nan

    def latch(self) -> None:
        """The failsafe tripped: until :meth:`unlatch`, also demand agreement with dead reckoning.

        From now on the depth dead-reckoned from the last accepted sample by
        the INS vertical velocity is carried on (not reset by accepted
        samples), and a sample is plausible only within
        ``2 xtol + 5 % of the vertical distance travelled`` of it. Without it
        a stuck sensor would pass every check again once the vehicle is at
        rest (after the open-loop climb, say) and clear the failsafe with a
        reading 30 m too deep. Needs the cross-check on (``xtol_m > 0``) and a
        vertical velocity: across a gap between samples the velocity is held;
        without one the dead reckoning is dropped (then only the other checks
        apply).
        """
        self.latched = True
        dr = self.dead_reckoned_depth_m
        self._latched_dr_m = dr if math.isfinite(dr) else None
        self._latched_travel_m = 0.0

    def unlatch(self) -> None:
        """The failsafe cleared: back to the three checks alone."""
        self.latched = False
        self._latched_dr_m = None

    @property
    def last_good_depth_m(self) -> float:
        """Depth of the last accepted sample [m, down]; NaN if none."""
        return math.nan if self._depth_m is None else self._depth_m

    @property
    def dead_reckoned_depth_m(self) -> float:
        """The last accepted depth carried on by the INS vertical velocity [m]; NaN if none.

        Equal to :attr:`last_good_depth_m` when no vertical velocity was given.
        """
        if self._dr_m is not None:
            return self._dr_m
        return self.last_good_depth_m

    def accept(self, now_s: float, depth_m: float, max_rate_m_s: float,
               vd_m_s: float = math.nan, xtol_m: float = 0.0) -> bool:
        """True if the sample at sim time ``now_s`` [s] with ``depth_m`` [m, down] is plausible.

        ``vd_m_s`` is the INS vertical velocity [m/s, down positive] (NaN, or
        faster than ``max_rate_m_s``: unknown, no cross-check); ``xtol_m`` the
        cross-check tolerance [m] (0: off). See the class docstring for the
        three checks.
        """
        last_t = self.last_time_s
        gap = now_s - last_t if last_t == last_t else math.inf  # (NaN: first sample)
        self.last_time_s = now_s
        # a vertical velocity beyond the plausible depth rate is no reference either
        vd_known = vd_m_s == vd_m_s and abs(vd_m_s) <= max_rate_m_s
        vd_ok = vd_known and 0.0 <= gap <= self.max_gap_s
        pred = self._pred_m
        dr = self._dr_m
        if vd_ok:
            if pred is not None:
                pred += vd_m_s * gap
            if dr is not None:
                dr += vd_m_s * gap
        else:
            pred = dr = None
        ldr = self._latched_dr_m
        if ldr is not None:
            ldr = self._carry_latched(ldr, vd_known, vd_m_s, gap)
        reason = ""
        if not math.isfinite(depth_m):
            reason = "non-finite"
        else:
            last = self._depth_m
            if last is not None and abs(depth_m - last) > (
                    max_rate_m_s * max(now_s - self._time_s, 0.0) + self.noise_allowance_m):
                reason = "rate"
            else:
                if vd_ok:
                    if pred is None:
                        pred = depth_m
                    else:
                        resid = depth_m - pred
                        if abs(resid) > xtol_m > 0.0:
                            reason = "cross-check"
                        pred += resid * min(1.0, gap / self.xcheck_tau_s)
                if (not reason and ldr is not None and xtol_m > 0.0 and abs(depth_m - ldr)
                        > 2.0 * xtol_m + 0.05 * self._latched_travel_m):
                    reason = "dead reckoning"
        self._pred_m = pred
        if reason:
            self._reject(reason, dr)
            return False
        self._dr_m = depth_m if vd_ok else None
        self._depth_m = depth_m
        self._time_s = now_s
        self.consecutive = 0
        if self.good_since_s is None:
            self.good_since_s = now_s
        return True

    def _carry_latched(self, ldr: float, vd_known: bool, vd_m_s: float,
                       gap: float) -> float | None:
        """Carry the latched dead-reckoned depth [m] on by ``vd_m_s`` over ``gap`` [s]."""
        out: float | None
        if vd_known and 0.0 <= gap < math.inf:
            # across a gap too (the vertical velocity held): a failed sensor must not
            # be trusted again just because the link dropped a few samples
            out = ldr + vd_m_s * gap
            self._latched_travel_m += abs(vd_m_s) * gap
        else:
            out = None
        self._latched_dr_m = out
        return out

    def _reject(self, reason: str, dr: float | None) -> None:
        self._dr_m = dr
        self.rejected += 1
        self.consecutive += 1
        self.good_since_s = None
        self.last_reason = reason
