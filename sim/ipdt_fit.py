"""Fitting ``G(s) = Kp e^{−ds}/s`` to a step response: moved to :mod:`ipi_mav.control.ipdt_fit`
(pure arithmetic on a record, usable by the autopilot side too); re-exported here for
:mod:`sim.identify` and existing callers."""

from ipi_mav.control.ipdt_fit import IpdtFit, TangentFit, fit_ipdt, ipdt_step_response

__all__ = ["IpdtFit", "TangentFit", "fit_ipdt", "ipdt_step_response"]
