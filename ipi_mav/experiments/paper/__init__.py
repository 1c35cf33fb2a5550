"""Regenerate the results of Kadam's paper on the benchmark ``0.0506 e^{-6s}/s``.

:func:`run_paper` writes, into one output directory:

* ``table.csv``, ``table.md``, ``table.json``: the paper's Table ("Comparison of
  Time Domain specifications") with the paper's value, ours and the difference
  side by side for each method;
* ``search.csv``: every point of the search for the I + PI row's ``zeta`` and ``k``;
* five PNG figures like the paper's: ``fig_setpoint_tracking.png``,
  ``fig_regulatory.png``, ``fig_zeta_sweep.png``, ``fig_k_sweep.png``,
  ``fig_dead_time_mismatch.png``;
* the AUV section (:mod:`~ipi_mav.experiments.paper.auv`; ``auv=False`` skips it): the
  NPS AUV II's identification (tangent and least-squares fits) with its figure, the
  paper's ``Kp = 0.7918`` beside the identified ``Kp`` flown on the 6-DOF model
  (``auv.json``, ``auv.md``, ``auv.csv``, ``auv_identification.csv``, four
  ``fig_auv_*.png``, the flights under ``auv_runs/``) and Kp(u), d(u) over 0.5-2 m/s.

Nothing is adjusted to match the paper: a row that does not reproduce is
reported as such, with the likely reason.

The simulation (all figures and rows)
-------------------------------------
:func:`ipi_mav.control.loopsim.simulate_ipdt_loop` (exact dead time, zero-order hold)
with :class:`ipi_mav.control.ipi.IpiController` (no saturation: the paper's benchmark is
linear) at ``dt_s`` = 0.02 s over 300 s, unit setpoint step at ``t = 0`` from
rest; metrics by :func:`ipi_mav.control.metrics.step_metrics` against the setpoint step
(rise 10-90 %, 2 % settling band, overshoot in % of the step).

The search for the I + PI row's zeta and k
-------------------------------------------
The paper gives rise 18.91 s, settling 60.10 s and overshoot 7.68 % for its
I + PI row but not the ``zeta`` and ``k`` (eq. (11)) that produced them. We
look for the pair whose simulated response is closest, with the cost

.. math:: J(\\zeta, k) = \\sqrt{\\tfrac13 \\sum_{m \\in \\{t_r, t_s, M_p\\}}
          \\left(\\frac{m_{ours} - m_{paper}}{m_{paper}}\\right)^2}

(root-mean-square relative error; ``inf`` if the loop is unstable or does not
rise or settle within the run). Two stages:

1. **grid** at ``dt_s = 0.1`` s: ``zeta`` = 0.40, 0.45, ..., 1.20 and
   ``k`` = 0.25, 0.50, ..., 3.00, skipping ``k >= 0.98 max_stable_k(zeta)``
   (:func:`ipi_mav.control.analysis.max_stable_k`);
2. **refinement**: Nelder-Mead (``scipy.optimize.minimize``) on ``J`` from the
   best grid point, simulated at ``dt_s = 0.05`` s, at most 60 evaluations;
3. the best pair is simulated again at the table's ``dt_s`` (0.02 s) and that
   run gives the row and the reported ``J``.

``quick=True`` (for tests) uses a 0.1/0.5 grid and a shorter refinement; the
result is then coarser, and is labelled as such.

Modules
-------
:mod:`~ipi_mav.experiments.paper.published` (the paper's Table as printed),
:mod:`~ipi_mav.experiments.paper.simulate` (the loop simulation),
:mod:`~ipi_mav.experiments.paper.search` (the zeta/k search),
:mod:`~ipi_mav.experiments.paper.rows` (our Table and its files),
:mod:`~ipi_mav.experiments.paper.figures` (the five figures),
:mod:`~ipi_mav.experiments.paper.auv` and :mod:`~ipi_mav.experiments.paper.auv_figures`
(the AUV section),
:mod:`~ipi_mav.experiments.paper.run` (:func:`run_paper`, :func:`format_summary`).
"""

from ipi_mav.experiments.paper.auv import AUV_FILES, AuvCase, AuvSection, run_auv_section
from ipi_mav.experiments.paper.figures import FIGURE_FILES
from ipi_mav.experiments.paper.published import PAPER_TABLE, PaperRow
from ipi_mav.experiments.paper.rows import TableRow
from ipi_mav.experiments.paper.run import PaperReport, format_summary, run_paper
from ipi_mav.experiments.paper.search import IpiSearchResult, SearchPoint, search_ipi_row

__all__ = [
    "AUV_FILES",
    "FIGURE_FILES",
    "PAPER_TABLE",
    "AuvCase",
    "AuvSection",
    "IpiSearchResult",
    "PaperReport",
    "PaperRow",
    "SearchPoint",
    "TableRow",
    "format_summary",
    "run_auv_section",
    "run_paper",
    "search_ipi_row",
]
