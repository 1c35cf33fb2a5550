"""Which implementation steps the NPS AUV II: pure Python or numba-compiled.

Two backends with the same interface (:class:`VehicleModel`) and the same arithmetic:

``"python"``
    :class:`sim.vehicles.npsauv.dynamics_fast.FastNpsAuv`, scalar CPython code (about 40-60 µs per
    10 ms RK4 step on the project's machine kind). Always available.
``"numba"``
    :class:`sim.vehicles.npsauv.dynamics_jit.JitNpsAuv`, the same kernel compiled by numba (about
    3-4 µs
    per step called from Python). Needs the optional ``numba`` package; a process pays
    about 0.5 s once to import numba and load the compiled step from numba's on-disk
    cache (a few seconds the very first time, when it compiles and fills the cache).

Both give bit-identical states (tested), so a lockstep run's outputs do not depend on
the backend; the choice only changes speed, start-up time and memory (numba and its LLVM
library add about 80-100 MB of shared, file-backed pages and about 35 MB of private memory
to the process: a sim process's peak RSS goes from about 45 MB to about 165 MB).

Selection (:func:`resolve_model_backend`): an explicit ``"python"`` or ``"numba"``
(``SimConfig.model_backend``) wins; ``"auto"`` (the default) reads the environment
variable ``IPI_MAV_MODEL`` (``python``, ``numba`` or ``auto``), and otherwise takes
numba when it can be imported, else Python.

The sim *process* asks for one only when it is told to (``--model-backend``); otherwise
:func:`default_process_backend` picks by the flight: numba for a lockstep flight of at
least :data:`NUMBA_DEFAULT_MIN_S` of sim time (its import is paid back), Python for
shorter, real-time and open-ended ones.
"""

from __future__ import annotations

import importlib.util
import logging
import os
from collections.abc import Mapping, Sequence
from typing import Literal, Protocol

from ipi_mav.errors import ConfigError
from sim.environment import Environment
from sim.vehicles.npsauv.dynamics_fast import FastNpsAuv
from sim.vehicles.npsauv.params import NpsAuvParams

__all__ = [
    "MODEL_BACKENDS",
    "MODEL_BACKEND_ENV",
    "NUMBA_DEFAULT_MIN_S",
    "ModelBackend",
    "VehicleModel",
    "default_process_backend",
    "make_model",
    "numba_available",
    "resolve_model_backend",
]

ModelBackend = Literal["auto", "python", "numba"]
#: The accepted backend names.
MODEL_BACKENDS: tuple[ModelBackend, ...] = ("auto", "python", "numba")
#: Environment variable consulted by ``"auto"``.
MODEL_BACKEND_ENV = "IPI_MAV_MODEL"

#: A lockstep flight at least this long [s of sim time] takes numba in the sim process
#: by default. Break-even, measured on a 2 vCPU AMD EPYC (docs/bench.md "Session 7"):
#: numba's import with the compiled step cached costs the process ≈ 0.6 CPU s more than
#: the Python model's, and saves ≈ 376 000 instructions per 100 Hz exchange (callgrind,
#: in-process flight: 818 585 → 442 181), ≈ 10 ms of CPU per sim second: ≈ 60 s.
NUMBA_DEFAULT_MIN_S = 60.0

_log = logging.getLogger(__name__)


class VehicleModel(Protocol):
    """What :class:`sim.core.SimCore` needs of a vehicle model (both backends satisfy it)."""

    @property
    def params(self) -> NpsAuvParams: ...

    @property
    def backend(self) -> str: ...

    def rhs(self, t_s: float, x: Sequence[float], u: Sequence[float],
            env: Environment | None = None) -> list[float]: ...

    def rk4_step(self, t_s: float, x: Sequence[float], u: Sequence[float], dt_s: float,
                 env: Environment | None = None) -> list[float]: ...


def numba_available() -> bool:
    """True when the ``numba`` package is installed (found without importing it)."""
    return importlib.util.find_spec("numba") is not None


def _check_name(name: object, where: str) -> ModelBackend:
    for b in MODEL_BACKENDS:
        if name == b:
            return b
    raise ConfigError(f"{where}={name!r} is invalid: must be one of {MODEL_BACKENDS}")


def resolve_model_backend(
    requested: ModelBackend = "auto", *, environ: Mapping[str, str] | None = None,
) -> Literal["python", "numba"]:
    """The backend ``requested`` means here (``"auto"``: environment, then availability).

    Parameters
    ----------
    requested
        ``"python"``, ``"numba"`` or ``"auto"``.
    environ
        Environment to read ``IPI_MAV_MODEL`` from; None = ``os.environ``.

    Raises
    ------
    ConfigError
        For an unknown name (argument or environment variable), or numba requested
        but not installed.
    """
    choice = _check_name(requested, "model_backend")
    if choice == "auto":
        env = os.environ if environ is None else environ
        raw = env.get(MODEL_BACKEND_ENV, "").strip().lower()
        if raw:
            choice = _check_name(raw, MODEL_BACKEND_ENV)
    if choice == "auto":
        return "numba" if numba_available() else "python"
    if choice == "numba" and not numba_available():
        raise ConfigError(
            "model backend 'numba' requested but numba is not installed: "
            "pip install numba, or use the pure-Python backend (IPI_MAV_MODEL=python)"
        )
    return choice


def default_process_backend(*, lockstep: bool, duration_s: float | None,
                            environ: Mapping[str, str] | None = None) -> ModelBackend:
    """The sim process's backend when none is asked for (``--model-backend`` absent).

    ``"auto"`` when ``IPI_MAV_MODEL`` is set (it decides), or for a lockstep flight of at
    least :data:`NUMBA_DEFAULT_MIN_S` of sim time (``duration_s``) with numba installed
    (``"auto"`` then takes numba, and falls back to Python with a warning if numba is
    broken); ``"python"`` otherwise: a real-time or open-ended flight gains little from
    numba and would carry its ≈ 110 MB, a short one would not earn back the import.
    Every backend flies the same bytes, so the choice changes speed only.
    """
    env = os.environ if environ is None else environ
    if MODEL_BACKEND_ENV in env:
        return "auto"
    if (lockstep and duration_s is not None and duration_s >= NUMBA_DEFAULT_MIN_S
            and numba_available()):
        return "auto"
    return "python"


def make_model(params: NpsAuvParams, backend: ModelBackend = "auto", *,
               environ: Mapping[str, str] | None = None) -> VehicleModel:
    """Build the NPS AUV II model with the backend :func:`resolve_model_backend` picks.

    With ``"auto"`` a numba that is installed but fails to import or compile is logged
    and the pure-Python backend used instead; an explicit ``"numba"`` raises.
    """
    explicit = backend != "auto"
    chosen = resolve_model_backend(backend, environ=environ)
    if chosen == "numba":
        env = os.environ if environ is None else environ
        explicit = explicit or bool(env.get(MODEL_BACKEND_ENV, "").strip().lower() == "numba")
        try:
            from sim.vehicles.npsauv.dynamics_jit import JitNpsAuv

            return JitNpsAuv(params)
        except Exception as exc:  # a broken numba install must not stop an "auto" run
            if explicit:
                raise
            _log.warning("numba backend unavailable (%s: %s); using the pure-Python model",
                         type(exc).__name__, exc)
    return FastNpsAuv(params)
