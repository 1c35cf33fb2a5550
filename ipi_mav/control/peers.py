"""The peer methods of Kadam's Table and the discrete PID they need.

The paper compares its I + PI controller with three PID tunings for integrating
processes, refs. ``[wang2]``, ``[sree]`` and ``[ali]`` of the tex source (the
bibliography itself is not in ``kadam-ipi-paper.tex``; the citations below are
the published papers those keys most plausibly denote):

* **Wang & Cluett (1997)**: L. Wang, W. R. Cluett, "Tuning PID controllers for
  integrating processes", *IEE Proc. Control Theory Appl.* 144(5), 385-392.
* **Sree & Chidambaram**: most likely M. Chidambaram, R. Padma Sree, "A simple
  method of tuning PID controllers for integrator/dead-time processes",
  *Comput. Chem. Eng.* 27(2), 211-215 (2003) -- unverified: the tex gives only
  the key ``sree``.
* **Ali & Majhi (2010)**: A. Ali, S. Majhi, "PID controller tuning for
  integrating processes", *ISA Trans.* 49(1), 70-78 (verified: title, journal,
  pages and abstract at https://c.coek.info/pdf-pid-controller-tuning-for-integrating-processes-.html;
  the method minimises ISE subject to a specified slope of the Nyquist curve at
  the gain crossover, and the paper gives analytical expressions for the
  settings -- which the stored copy did not let us read).

**Formula status: not found.** The tuning formulas (and, for each, the exact PID
form, derivative filter and setpoint weighting the authors use) could not be
recovered from the reference material available to this project (the search
is recorded in ``docs/paper.md``). Per the project's rule they are *not*
invented: :data:`PEER_METHODS` records each method with ``formula_found=False``
and :func:`peer_settings` raises :class:`PeerFormulaNotFound` for it. The paper
Table rows for these methods are reported as "formula not found".

What *is* here, ready for the formulas (in :mod:`ipi_mav.control.pid`, re-exported
here): :class:`PidController`, a discrete PID
in the ideal (ISA "standard", non-interacting) form with a first-order
derivative filter and setpoint weights, which covers the forms those papers
use (a series/interacting PID maps onto it exactly with
:func:`series_to_ideal`; a parallel one with :meth:`PidSettings.from_parallel`).
With ``b = c = 0`` and ``Td = 0`` it *is* Kadam's I + PI structure (integral of
the error, proportional on the measurement), which the tests use as a
cross-check against :class:`ipi_mav.control.ipi.IpiController`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from ipi_mav.control.ipdt import IpdtModel
from ipi_mav.control.pid import PidController, PidSettings, PidStep, series_to_ideal
from ipi_mav.errors import ConfigError

__all__ = [
    "PEER_METHODS",
    "PeerFormulaNotFound",
    "PeerMethod",
    "PidController",
    "PidSettings",
    "PidStep",
    "peer_method",
    "peer_settings",
    "series_to_ideal",
]


class PeerFormulaNotFound(ConfigError):
    """The published tuning formula of a peer method is not available in ipi-mav."""


@dataclass(frozen=True)
class PeerMethod:
    """One peer method of the paper's Table, with what is known about it.

    Attributes
    ----------
    key : str
        Short identifier (``"wang_cluett"``, ``"sree_chidambaram"``, ``"ali_majhi"``).
    name : str
        Name as in the paper's Table.
    tex_key : str
        Citation key in ``kadam-ipi-paper.tex``.
    citation : str
        The published paper (see the module docstring for how certain it is).
    controller_form : str
        The PID form the authors use, as far as known.
    formula_found : bool
        Whether the tuning formula is implemented (``tune`` is not None).
    source : str
        Where the formula was found, or what was searched without success.
    tune : callable or None
        ``tune(model) -> PidSettings`` when the formula is known.
    """

    key: str
    name: str
    tex_key: str
    citation: str
    controller_form: str
    formula_found: bool
    source: str
    tune: Callable[[IpdtModel], PidSettings] | None = None

    def __post_init__(self) -> None:
        if self.formula_found != (self.tune is not None):
            raise ConfigError(
                f"peer {self.key!r}: formula_found={self.formula_found!r} but tune is "
                f"{'set' if self.tune is not None else 'None'}"
            )


_NOT_FOUND = (
    "formula not found: searched the project's stored reference corpora (web pages, "
    "documentation, public code, issue threads) for the paper, O'Dwyer's handbook entries and "
    "code citing it; see docs/paper.md"
)

#: The three peers of the paper's Table, in the Table's order.
PEER_METHODS: tuple[PeerMethod, ...] = (
    PeerMethod(
        key="wang_cluett",
        name="Wang - Cluett",
        tex_key="wang2",
        citation=(
            "L. Wang, W. R. Cluett, 'Tuning PID controllers for integrating processes', "
            "IEE Proc. Control Theory Appl. 144(5):385-392, 1997"
        ),
        controller_form="PID (Kadam: 'standard form PID'); exact form not verified",
        formula_found=False,
        source=_NOT_FOUND,
    ),
    PeerMethod(
        key="sree_chidambaram",
        name="Sree - Chidambaram",
        tex_key="sree",
        citation=(
            "probably M. Chidambaram, R. Padma Sree, 'A simple method of tuning PID controllers "
            "for integrator/dead-time processes', Comput. Chem. Eng. 27(2):211-215, 2003 "
            "(unverified)"
        ),
        controller_form=(
            "PID (Kadam: 'standard form PID' with an aggressive D mode); exact form not verified"
        ),
        formula_found=False,
        source=_NOT_FOUND,
    ),
    PeerMethod(
        key="ali_majhi",
        name="Ali - Majhi",
        tex_key="ali",
        citation=(
            "A. Ali, S. Majhi, 'PID controller tuning for integrating processes', "
            "ISA Trans. 49(1):70-78, 2010"
        ),
        controller_form=(
            "PID (Kadam: 'standard form PID' with an aggressive D mode); exact form not verified"
        ),
        formula_found=False,
        source=(
            "citation and abstract verified at "
            "https://c.coek.info/pdf-pid-controller-tuning-for-integrating-processes-.html "
            "(ISE minimisation with a Nyquist-slope constraint at the gain crossover; "
            "'analytical expressions correlating the controller parameters to plant model "
            "parameters are also given'); the expressions themselves: " + _NOT_FOUND
        ),
    ),
)


def peer_method(key: str) -> PeerMethod:
    """Return the :class:`PeerMethod` with this ``key``.

    Raises
    ------
    ConfigError
        Unknown key (the message lists the known ones).
    """
    for m in PEER_METHODS:
        if m.key == key:
            return m
    known = ", ".join(m.key for m in PEER_METHODS)
    raise ConfigError(f"unknown peer method {key!r}; known: {known}")


def peer_settings(key: str, model: IpdtModel) -> PidSettings:
    """Tune the peer method ``key`` for ``model`` by its published formula.

    Raises
    ------
    PeerFormulaNotFound
        The formula is not available (currently: all three peers).
    ConfigError
        Unknown key.
    """
    m = peer_method(key)
    if m.tune is None:
        raise PeerFormulaNotFound(
            f"{m.name}: the published tuning formula is not available in ipi-mav "
            "(formula not found; see docs/paper.md), so this peer cannot be simulated"
        )
    return m.tune(model)
